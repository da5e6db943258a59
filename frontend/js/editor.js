// The prescription editor: k_x, k_y (or an ellipse), method, pose, predicted displacement.
// As the values change, the mapper API is asked and the page shows the requested and the
// achieved ellipse, the joint stiffnesses, the force along the predicted path and feasibility.

import { post } from "./api.js";
import { drawEllipses, drawLinePlot } from "./draw.js";
import { html, setHtml } from "./html.js";
import { degToRad, fmt, mToMm, mmToM, radToDeg, readNumber } from "./units.js";

const DEFAULTS = { kx: 1500, ky: 1500, kxy: 0, t1: 30, t2: 30, dx: 0, dy: 30, method: "paper",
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

export function renderEditor(root, { initial = null, onSave = null } = {}) {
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
            <option value="paper">paper (closed form)</option>
            <option value="secant">secant (exact at +d)</option>
            <option value="hybrid">hybrid (every direction, recommended)</option>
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
        ${field("ed-t1", "reference θ1", "deg", f.t1, html`step="1"`)}
        ${field("ed-t2", "reference θ2", "deg", f.t2, html`step="1"`)}
      </div>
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
      <svg id="ed-svg" class="drawing" aria-label="stiffness ellipses" style="max-width:340px"></svg>
      <div class="legend">
        <span><span class="swatch" style="background:var(--requested)"></span>requested</span>
        <span><span class="swatch" style="background:var(--achieved)"></span>achieved (dashed)</span>
      </div>
      <dl class="kv" id="ed-numbers"></dl>
    </section>
  </div>
  <section class="panel" aria-labelledby="prof-title">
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

  function invalidFields(body) {
    const bad = [];
    const check = (v, name) => { if (!Number.isFinite(v)) bad.push(name); };
    check(body.q_rad[0], "θ1"); check(body.q_rad[1], "θ2");
    check(body.displacement_m[0], "move x"); check(body.displacement_m[1], "move y");
    if (body.ellipse) {
      check(body.ellipse.k_major_n_per_m, "major stiffness"); check(body.ellipse.k_minor_n_per_m, "minor stiffness");
      check(body.ellipse.angle_rad, "angle");
    } else { check(body.kx_n_per_m, "k_x"); check(body.ky_n_per_m, "k_y"); check(body.kxy_n_per_m, "k_xy"); }
    return bad;
  }

  function render(res) {
    const feas = $("ed-feas");
    feas.className = "panel " + (res.feasible ? "feasible" : "infeasible");
    setHtml(feas, res.feasible
      ? html`<strong class="badge ok">Feasible</strong> The motors can render this prescription.`
      : html`<strong class="badge bad">Not feasible</strong> It can be saved as a draft, not activated:
         <ul class="violations">${res.violations.map((v) => html`<li data-limit="${v.limit}">${v.message}
         <span class="muted">(limit: ${v.limit}, value ${fmt(v.value, 3)} ${v.unit}, bound ${fmt(v.bound, 3)} ${v.unit})</span></li>`)}</ul>`);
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
      <dt>requested</dt><dd>${fmt(req.k_major_n_per_m, 0)} × ${fmt(req.k_minor_n_per_m, 0)} N/m at ${fmt(radToDeg(req.angle_rad), 0)}°</dd>
      <dt>achieved</dt><dd>${ach ? html`${fmt(ach.k_major_n_per_m, 0)} × ${fmt(ach.k_minor_n_per_m, 0)} N/m at ${fmt(radToDeg(ach.angle_rad), 0)}°` : "undefined"}</dd>
      <dt>worst direction error</dt><dd>${res.worst_error === null ? "—" : fmt(100 * res.worst_error, 1, "%")}</dd>
      <dt>predicted joint move</dt><dd>${fmt(radToDeg(res.delta_q_rad[0]), 2)}° / ${fmt(radToDeg(res.delta_q_rad[1]), 2)}°</dd>`);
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
    const feas = $("ed-feas");
    if (bad.length) {
      feas.className = "panel infeasible";
      setHtml(feas, html`<span class="error-text">Enter a number for: ${bad.join(", ")}.</span>`);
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
      setHtml(feas, html`<span class="error-text" data-testid="mapper-error">${err.message}</span>`);
    }
    updateActions();
  }
  const schedule = () => { clearTimeout(timer); timer = setTimeout(update, 150); };
  root.querySelectorAll("input, select").forEach((node) => node.addEventListener("input", () => {
    showShape(); schedule();
  }));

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

  update();
  return { refresh: update, current: () => last };
}
