// The prescription editor: k_x, k_y (or an ellipse), method, where the hand rests on the table
// (cm; the joint angles only under "Advanced"), predicted displacement. As the values change,
// the mapper API is asked and the page shows the requested and the achieved ellipse, the joint
// stiffnesses, the force along the predicted path and feasibility. With a patient, their
// recorded workspace is drawn on the table and a hand position outside it is refused.

import { get, post } from "./api.js";
import { drawEllipses, drawLinePlot } from "./draw.js";
import { html, setHtml } from "./html.js";
import { cmToM, degToRad, fmt, mToCm, mToMm, mmToM, radToDeg, readNumber } from "./units.js";
import { drawTable, outsideByM, TABLE_SPAN_M } from "./table.js";

const DEFAULTS = { kx: 1500, ky: 1500, kxy: 0, t1: 30, t2: 30, dx: 0, dy: 30, method: "hybrid",
  shape: "axes", kmaj: 2000, kmin: 800, angle: 0 };

function field(id, label, unit, value, attrs = null) {
  return html`<label for="${id}">${label} <span class="unit">(${unit})</span>
    <input id="${id}" name="${id}" type="number" inputmode="decimal" value="${value}" ${attrs}></label>`;
}

/** Convert a stored prescription (SI) to the editor's fields (degrees, mm). */
export function fieldsFromPrescription(p) {
  if (!p) return { ...DEFAULTS };
  const f = { ...DEFAULTS, method: p.method };
  if (p.ellipse) {
    f.shape = "ellipse";
    f.kmaj = p.ellipse.k_major_n_per_m; f.kmin = p.ellipse.k_minor_n_per_m;
    f.angle = radToDeg(p.ellipse.angle_rad);
  } else {
    f.kx = p.kx_n_per_m; f.ky = p.ky_n_per_m; f.kxy = p.kxy_n_per_m || 0;
  }
  f.t1 = +radToDeg(p.q_rad[0]).toFixed(3); f.t2 = +radToDeg(p.q_rad[1]).toFixed(3);
  f.dx = +mToMm(p.displacement_m[0]).toFixed(3); f.dy = +mToMm(p.displacement_m[1]).toFixed(3);
  return f;
}

// How close the endpoint's stiffness comes to the prescription, as the worst relative error
// over every direction (the service's worst_error through the motor protocol).
const EXACT_SHARE = 0.02; // up to 2 %: "exact in every direction"
const CLOSE_SHARE = 0.10; // up to 10 %: a plain "Feasible"
const FAR_SHARE = 0.25; // above 25 %: far from what was asked

/** The feasibility line of a feasible result: badge, title and what the accuracy means. */
export function verdict(res) {
  const err = res.worst_error;
  const pct = err === null || err === undefined ? null : fmt(100 * err, 1, "%");
  const along = res.method !== "hybrid";
  if (!res.feasible) return { kind: "infeasible", panel: "infeasible", badge: "bad", title: "Not feasible", text: "" };
  if (pct === null) {
    return { kind: "unknown", panel: "approximate", badge: "warn", title: "Feasible, accuracy unknown",
      text: "The motors can render it, but the stiffness the hand feels cannot be computed here." };
  }
  if (err <= EXACT_SHARE) {
    return { kind: "exact", panel: "feasible", badge: "ok", title: "Feasible",
      text: `The motors render this stiffness exactly in every direction (within ${pct}).` };
  }
  const where = along
    ? `exact only along the predicted movement: up to ${pct} off in other directions`
    : `up to ${pct} off in some directions`;
  if (err <= CLOSE_SHARE) {
    return { kind: "close", panel: "feasible", badge: "ok", title: "Feasible", text: `The motors can render it, ${where}.` };
  }
  if (err <= FAR_SHARE) {
    return { kind: "approximate", panel: "approximate", badge: "warn", title: "Feasible, approximate",
      text: `The motors can render it, ${where}.${along ? " The hybrid method renders every direction." : ""}` };
  }
  return { kind: "far", panel: "approximate", badge: "warn", title: "Far from the prescription",
    text: `The motors can render it, but ${where}.${along ? " The hybrid method renders every direction." : ""}` };
}

/** An ellipse in words; a round one (axes within 1 %) has no direction to name. */
function ellipseText(e) {
  const size = `${fmt(e.k_major_n_per_m, 0)} × ${fmt(e.k_minor_n_per_m, 0)} N/m`;
  const round = Math.abs(e.k_major_n_per_m - e.k_minor_n_per_m) <= 0.01 * Math.abs(e.k_major_n_per_m);
  return round ? `${size}, the same in every direction` : `${size} at ${fmt(radToDeg(e.angle_rad), 0)}°`;
}

/** A service message as a sentence (capital first letter, full stop). */
function sentence(text) {
  const t = String(text || "").trim();
  if (!t) return "";
  const s = t[0].toUpperCase() + t.slice(1);
  return /[.!?]$/.test(s) ? s : `${s}.`;
}

export function renderEditor(root, { initial = null, onSave = null, patientId = null } = {}) {
  const f = fieldsFromPrescription(initial);
  setHtml(root, html`
  <div class="grid">
    <section class="panel" aria-labelledby="ed-title">
      <h2 id="ed-title">Prescription</h2>
      <div class="row">
        <label for="ed-shape">Target given as
          <select id="ed-shape">
            <option value="axes" ${f.shape === "axes" && html`selected`}>k_x and k_y</option>
            <option value="ellipse" ${f.shape === "ellipse" && html`selected`}>an ellipse</option>
          </select></label>
        <label for="ed-method">Method
          <select id="ed-method">
            <option value="hybrid">hybrid (every direction, recommended)</option>
            <option value="paper">paper (closed form, along the predicted move)</option>
            <option value="secant">secant (exact at the predicted move)</option>
          </select></label>
      </div>
      <div class="row" id="ed-axes">
        ${field("ed-kx", "k_x", "N/m", f.kx, html`min="1" step="50"`)}
        ${field("ed-ky", "k_y", "N/m", f.ky, html`min="1" step="50"`)}
        ${field("ed-kxy", "k_xy", "N/m", f.kxy, html`step="50"`)}
      </div>
      <div class="row" id="ed-ellipse">
        ${field("ed-kmaj", "major stiffness", "N/m", f.kmaj, html`min="1" step="50"`)}
        ${field("ed-kmin", "minor stiffness", "N/m", f.kmin, html`min="1" step="50"`)}
        ${field("ed-angle", "major axis angle", "deg from +X", f.angle, html`step="5"`)}
      </div>
      <div class="row">
        ${field("ed-hx", "hand position x (right of the shoulder)", "cm", "", html`step="0.5"`)}
        ${field("ed-hy", "hand position y (away from the shoulder)", "cm", "", html`step="0.5"`)}
      </div>
      <canvas id="ed-table" class="table-view" width="340" height="200" style="max-width:340px"
        aria-label="the table seen from above: the arm, its reach, the patient's workspace and the hand; click to place the hand"></canvas>
      <p class="muted small" id="ed-table-note">Click on the table to place the hand.</p>
      <details id="ed-advanced"><summary>Advanced: joint angles</summary>
        <div class="row">
          ${field("ed-t1", "shoulder joint θ1", "deg", f.t1, html`step="1"`)}
          ${field("ed-t2", "elbow link θ2", "deg", f.t2, html`step="1"`)}
        </div>
      </details>
      <div class="row">
        ${field("ed-dx", "predicted move x", "mm", f.dx, html`step="1"`)}
        ${field("ed-dy", "predicted move y", "mm", f.dy, html`step="1"`)}
      </div>
      <p class="muted" id="ed-help">The paper and secant methods are computed for this predicted
        endpoint move; hybrid renders the stiffness in every direction.</p>
      <div class="row" id="ed-actions"></div>
      <p id="ed-save-msg" role="status"></p>
    </section>
    <section class="panel" aria-labelledby="res-title">
      <h2 id="res-title">What the patient will feel</h2>
      <div id="ed-feas" class="panel" role="status" aria-live="polite">Computing…</div>
      <div id="ed-result">
      <svg id="ed-svg" class="drawing" aria-label="stiffness ellipses" style="max-width:340px"></svg>
      <div class="legend">
        <span><span class="swatch" style="background:var(--requested)"></span>requested</span>
        <span><span class="swatch" style="background:var(--achieved)"></span>achieved (dashed)</span>
      </div>
      <dl class="kv" id="ed-numbers"></dl>
      </div>
    </section>
  </div>
  <section class="panel" aria-labelledby="prof-title" id="ed-profile-panel">
    <h2 id="prof-title">Force along the predicted path (exact kinematics)</h2>
    <canvas id="ed-profile" style="height:260px" aria-label="force against displacement"></canvas>
    <p id="ed-sides" class="num"></p>
  </section>`);
  const $ = (id) => root.querySelector(`#${id}`);
  $("ed-method").value = f.method;
  const showShape = () => {
    const ell = $("ed-shape").value === "ellipse";
    $("ed-axes").hidden = ell; $("ed-ellipse").hidden = !ell;
  };
  showShape();
  let last = null; // { request, response }

  function request() {
    const body = {
      q_rad: [degToRad(readNumber($("ed-t1"))), degToRad(readNumber($("ed-t2")))],
      displacement_m: [mmToM(readNumber($("ed-dx"))), mmToM(readNumber($("ed-dy")))],
      method: $("ed-method").value,
    };
    if ($("ed-shape").value === "ellipse") {
      body.ellipse = { k_major_n_per_m: readNumber($("ed-kmaj")), k_minor_n_per_m: readNumber($("ed-kmin")),
        angle_rad: degToRad(readNumber($("ed-angle"))) };
    } else {
      body.kx_n_per_m = readNumber($("ed-kx")); body.ky_n_per_m = readNumber($("ed-ky"));
      body.kxy_n_per_m = readNumber($("ed-kxy"));
    }
    return body;
  }

  /** What is wrong with the typed values, as sentences (empty: nothing). */
  function invalidFields(body) {
    const missing = [];
    const positive = [];
    const check = (v, name) => { if (!Number.isFinite(v)) missing.push(name); };
    const stiffness = (v, name) => { check(v, name); if (Number.isFinite(v) && v <= 0) positive.push(name); };
    check(body.q_rad[0], "shoulder joint θ1"); check(body.q_rad[1], "elbow link θ2");
    check(body.displacement_m[0], "predicted move x"); check(body.displacement_m[1], "predicted move y");
    if (body.ellipse) {
      stiffness(body.ellipse.k_major_n_per_m, "major stiffness"); stiffness(body.ellipse.k_minor_n_per_m, "minor stiffness");
      check(body.ellipse.angle_rad, "major axis angle");
    } else { stiffness(body.kx_n_per_m, "k_x"); stiffness(body.ky_n_per_m, "k_y"); check(body.kxy_n_per_m, "k_xy"); }
    const out = [];
    if (missing.length) out.push(`Enter a number for ${missing.join(", ")}.`);
    if (positive.length) out.push(`A stiffness must be more than 0 N/m: ${positive.join(", ")}.`);
    return out;
  }

  // Results belong to the inputs they were computed for: hidden while the inputs are invalid
  // or the service refused them, so no earlier prescription's numbers stand beside an error.
  function showResults(shown) {
    $("ed-result").hidden = !shown;
    $("ed-profile-panel").hidden = !shown;
  }

  function render(res) {
    const feas = $("ed-feas");
    const v = verdict(res);
    feas.className = `panel ${v.panel}`;
    feas.dataset.verdict = v.kind;
    setHtml(feas, res.feasible
      ? html`<strong class="badge ${v.badge}">${v.title}</strong> <span id="ed-accuracy">${v.text}</span>`
      : html`<strong class="badge bad">Not feasible</strong> It can be saved as a draft, not activated:
         <ul class="violations">${res.violations.map((x) => html`<li data-limit="${x.limit}">${sentence(x.message)}</li>`)}</ul>`);
    showResults(true);
    const req = res.ellipse.requested, ach = res.ellipse.achieved;
    drawEllipses($("ed-svg"), [
      { ...req, color: "#1f5fa8", label: "requested" },
      ach && { ...ach, color: "#d9480f", label: "achieved", dashed: true },
    ]);
    const kt = res.k_theta_nm_per_rad;
    setHtml($("ed-numbers"), html`
      <dt>joint 1 stiffness</dt><dd id="ed-kt1">${fmt(kt[0], 1, "N·m/rad")}</dd>
      <dt>joint 2 stiffness</dt><dd id="ed-kt2">${fmt(kt[1], 1, "N·m/rad")}</dd>
      <dt>damping</dt><dd>${fmt(res.kd_nms_per_rad[0], 2)} / ${fmt(res.kd_nms_per_rad[1], 2)} N·m·s/rad</dd>
      <dt>requested</dt><dd>${ellipseText(req)}</dd>
      <dt>achieved</dt><dd>${ach ? ellipseText(ach) : "cannot be computed here"}</dd>
      <dt>worst direction error</dt><dd>${res.worst_error === null ? "—" : fmt(100 * res.worst_error, 1, "%")}</dd>
      <dt>predicted joint move</dt><dd>${fmt(radToDeg(res.delta_q_rad[0]), 1)}° / ${fmt(radToDeg(res.delta_q_rad[1]), 1)}°</dd>`);
    const p = res.force_profile;
    const smm = p.s_m.map(mToMm);
    const ideal = p.s_m.map((s) => s * p.k_designated_n_per_m);
    drawLinePlot($("ed-profile"), [
      { x: smm, y: ideal, color: "#1f5fa8", label: "requested spring", dashed: true },
      { x: smm, y: p.force_along_n, color: "#d9480f", label: "this prescription", points: true },
    ], { xlabel: "displacement along the predicted direction (mm)", ylabel: "holding force (N)" });
    setHtml($("ed-sides"), html`+ side ${fmt(p.k_plus_n_per_m, 0, "N/m")}, − side ${fmt(p.k_minus_n_per_m, 0, "N/m")}
      (designated ${fmt(p.k_designated_n_per_m, 0, "N/m")}; asymmetry ${fmt(Math.abs(p.asymmetry) < 5e-4 ? 0 : 100 * p.asymmetry, 1, "%")}).
      <span class="muted">Blue dashed: the requested spring; orange: what the joints give.</span>`);
  }

  let seq = 0;
  let timer = null;
  async function update() {
    const body = request();
    const bad = invalidFields(body);
    const pose = poseProblem();
    if (pose && !bad.length) bad.push(pose);
    const feas = $("ed-feas");
    if (bad.length) {
      feas.className = "panel infeasible";
      setHtml(feas, html`<span class="error-text">${bad.join(" ")}</span>`);
      showResults(false);
      last = null; updateActions(); return;
    }
    const mine = ++seq;
    try {
      const res = await post("/api/stiffness/map", body);
      if (mine !== seq) return;
      last = { request: body, response: res };
      render(res);
    } catch (err) {
      if (mine !== seq) return;
      last = null;
      feas.className = "panel infeasible";
      showResults(false);
      setHtml(feas, html`<span class="error-text" data-testid="mapper-error">${sentence(err.message)}</span>`);
    }
    updateActions();
  }
  const schedule = () => { clearTimeout(timer); timer = setTimeout(update, 150); };
  const POSE_IDS = new Set(["ed-hx", "ed-hy", "ed-t1", "ed-t2"]);
  root.querySelectorAll("input, select").forEach((node) => {
    if (!POSE_IDS.has(node.id)) node.addEventListener("input", () => { showShape(); schedule(); });
  });

  // The pose: the hand on the table (cm) is what the therapist gives; the service solves the
  // joint angles (the Advanced fields), and the other way round when those are typed.
  let region = null; // the patient's recorded workspace, [[x, y], ...] m
  let arm = null; // { linkLengthsM, reachM } from the pose answer
  let poseError = null;
  let poseSeq = 0;
  let poseTimer = null;
  function drawPose() {
    const q = [degToRad(readNumber($("ed-t1"))), degToRad(readNumber($("ed-t2")))];
    const hand = [cmToM(readNumber($("ed-hx"))), cmToM(readNumber($("ed-hy")))];
    if (arm) drawTable($("ed-table"), { arm, q, hand, region });
  }
  async function solve(from) {
    const mine = ++poseSeq;
    const body = from === "hand"
      ? { hand_m: [cmToM(readNumber($("ed-hx"))), cmToM(readNumber($("ed-hy")))] }
      : { q_rad: [degToRad(readNumber($("ed-t1"))), degToRad(readNumber($("ed-t2")))] };
    const values = body.hand_m || body.q_rad;
    if (!values.every(Number.isFinite)) {
      poseError = from === "hand" ? "Enter the hand's position in cm." : "Enter both joint angles.";
      update(); return;
    }
    try {
      const res = await post("/api/stiffness/pose", body);
      if (mine !== poseSeq) return;
      arm = { linkLengthsM: res.link_lengths_m, reachM: res.reach_m };
      poseError = null;
      if (from === "hand") {
        $("ed-t1").value = +radToDeg(res.q_rad[0]).toFixed(2);
        $("ed-t2").value = +radToDeg(res.q_rad[1]).toFixed(2);
      } else {
        $("ed-hx").value = +mToCm(res.hand_m[0]).toFixed(1);
        $("ed-hy").value = +mToCm(res.hand_m[1]).toFixed(1);
      }
    } catch (err) {
      if (mine !== poseSeq) return;
      poseError = sentence(err.message);
    }
    drawPose();
    update();
  }
  const schedulePose = (from) => {
    last = null; updateActions(); // the shown result is for the previous pose: nothing to save
    clearTimeout(poseTimer); poseTimer = setTimeout(() => solve(from), 150);
  };
  ["ed-hx", "ed-hy"].forEach((id) => $(id).addEventListener("input", () => schedulePose("hand")));
  ["ed-t1", "ed-t2"].forEach((id) => $(id).addEventListener("input", () => schedulePose("angles")));
  $("ed-table").addEventListener("click", (e) => {
    // the inverse of drawTable's mapping, over the canvas's content box (inside its border)
    const canvas = $("ed-table");
    const c = canvas.getBoundingClientRect();
    const w = canvas.clientWidth, h = canvas.clientHeight;
    const px = e.clientX - c.left - canvas.clientLeft, py = e.clientY - c.top - canvas.clientTop;
    const x = (px / w - 0.5) * 2 * TABLE_SPAN_M;
    const y = (h - py) * (2 * TABLE_SPAN_M / w);
    $("ed-hx").value = +mToCm(x).toFixed(1);
    $("ed-hy").value = +mToCm(y).toFixed(1);
    solve("hand");
  });
  if (patientId) {
    get(`/api/patients/${patientId}/workspace`).then((w) => {
      region = w.polygon_m;
      $("ed-table-note").textContent = `Click on the table to place the hand. Green: the patient's workspace (recorded ${new Date(w.created_at).toLocaleDateString()}, version ${w.version}).`;
      drawPose(); update();
    }).catch((err) => {
      $("ed-table-note").textContent = err.status === 404
        ? "Click on the table to place the hand. No workspace is recorded for this patient yet (record it in a session)."
        : `Click on the table to place the hand. The patient's workspace could not be loaded (${err.message}); saving checks it.`;
    });
  }

  /** Why the pose cannot be used (a sentence), or null. */
  function poseProblem() {
    if (poseError) return poseError;
    if (!region) return null;
    const hand = [cmToM(readNumber($("ed-hx"))), cmToM(readNumber($("ed-hy")))];
    const d = outsideByM(region, hand);
    return d > 0.005
      ? `The hand at (${fmt(mToCm(hand[0]), 1)}, ${fmt(mToCm(hand[1]), 1)}) cm lies ${fmt(mToCm(d), 1)} cm outside the patient's recorded workspace: place it inside (green).`
      : null;
  }

  function updateActions() {
    const actions = $("ed-actions");
    if (!onSave) { actions.replaceChildren(); return; }
    if (!actions.childElementCount) {
      setHtml(actions, html`<button id="ed-draft" class="secondary" type="button">Save as draft</button>
        <button id="ed-activate" type="button">Save and activate</button>`);
      $("ed-draft").addEventListener("click", () => save(false));
      $("ed-activate").addEventListener("click", () => save(true));
    }
    $("ed-draft").disabled = !last;
    $("ed-activate").disabled = !(last && last.response.feasible);
    $("ed-activate").title = last && !last.response.feasible ? "Not feasible: see the reasons" : "";
  }

  async function save(activate) {
    if (!last) return;
    const msg = $("ed-save-msg");
    msg.className = ""; msg.textContent = "Saving…";
    try {
      await onSave(last.request, { activate });
      msg.textContent = activate ? "Saved and activated." : "Saved as draft.";
    } catch (err) {
      msg.className = "error-text"; msg.textContent = err.message;
    }
  }

  solve("angles");
  return { refresh: update, current: () => last };
}
