// The session page's Exercise panel: what to run (kind, mode, the parameters of that kind,
// assistance bounds, the simulator's virtual patient), Start / Stop, and a live top-down view
// of the workspace (path, targets with the current one highlighted, the moving reference
// point, the hand) with the trial progress and the assistance level. SI in requests and in
// the live state; cm, cm/s, % and degrees only in the inputs and labels of this page.

import { get, post } from "./api.js";
import { html } from "./html.js";
import { cmToM, fmt, fmtPct, pctToShare, readNumber } from "./units.js";

const SVG = "http://www.w3.org/2000/svg";
const KIND_TEXT = { reach: "Reach to targets (centre-out)", trace: "Trace a path", free_exploration: "Free exploration" };
const MODE_TEXT = {
  passive: "Passive: the reference moves the arm",
  assist_as_needed: "Assist-as-needed: helps only when behind",
  active: "Active: no reference motion",
};
const MODE_SHORT = { passive: "passive", assist_as_needed: "assist-as-needed", active: "active" };
const PATH_TEXT = { line: "Line (out and back)", circle: "Circle", figure_eight: "Figure eight" };
const TRAIL_S = 6;

const num = (id, label, unit, value, { min, max, step }) => html`
  <label for="${id}">${label} <span class="unit">(${unit})</span>
    <input id="${id}" type="number" inputmode="decimal" value="${value}" min="${min}" max="${max}" step="${step}"></label>`;

/** The panel's markup (the session page places it). */
export function exercisePanelHtml({ simulated }) {
  return html`
  <section class="panel" id="ex-panel" aria-labelledby="ex-title">
    <h2 id="ex-title">Exercise</h2>
    <div class="grid ex-grid">
      <form id="ex-form" novalidate>
        <div class="row">
          <label for="ex-kind">Exercise<select id="ex-kind">
            ${Object.entries(KIND_TEXT).map(([v, t]) => html`<option value="${v}">${t}</option>`)}</select></label>
          <label for="ex-mode">Mode<select id="ex-mode">
            ${Object.entries(MODE_TEXT).map(([v, t]) => html`<option value="${v}" ${v === "assist_as_needed" && html`selected`}>${t}</option>`)}</select></label>
        </div>
        <fieldset id="ex-reach" class="ex-set"><legend>Targets</legend><div class="row">
          ${num("ex-n", "Number of targets", "1–32", 8, { min: 1, max: 32, step: 1 })}
          ${num("ex-dist", "Distance", "cm", 8, { min: 1, max: 30, step: 0.5 })}
          ${num("ex-mt", "Movement time", "s", 1.5, { min: 0.3, max: 30, step: 0.1 })}
          ${num("ex-reps", "Repetitions", "times each target", 1, { min: 1, max: 50, step: 1 })}
        </div></fieldset>
        <fieldset id="ex-trace" class="ex-set" hidden><legend>Path</legend><div class="row">
          <label for="ex-path">Shape<select id="ex-path">
            ${Object.entries(PATH_TEXT).map(([v, t]) => html`<option value="${v}" ${v === "circle" && html`selected`}>${t}</option>`)}</select></label>
          ${num("ex-size", "Size", "cm, radius / half-width", 6, { min: 1, max: 30, step: 0.5 })}
          ${num("ex-speed", "Speed", "cm/s", 5, { min: 0.5, max: 50, step: 0.5 })}
          ${num("ex-laps", "Laps", "count", 1, { min: 1, max: 50, step: 1 })}
        </div></fieldset>
        <fieldset id="ex-free" class="ex-set" hidden><legend>Free exploration</legend><div class="row">
          ${num("ex-dur", "Duration", "s", 60, { min: 5, max: 3600, step: 5 })}
        </div></fieldset>
        <fieldset class="ex-set"><legend>Assistance (share of the prescribed stiffness)</legend><div class="row">
          ${num("ex-kmax", "Most help", "%", 100, { min: 1, max: 100, step: 5 })}
          ${num("ex-kmin", "Least help", "%", 20, { min: 0, max: 100, step: 5 })}
        </div><p class="muted small">Assist-as-needed softens the spring after each successful trial and
          stiffens it after a failed one, within these bounds; never above the prescription.</p></fieldset>
        ${simulated && html`<fieldset class="ex-set"><legend>Simulator</legend><div class="row">
          <label class="check" for="ex-vp"><input id="ex-vp" type="checkbox" checked> Virtual patient performs it</label>
          ${num("ex-weak", "Weakness", "%, 0 = healthy", 50, { min: 0, max: 100, step: 5 })}
        </div></fieldset>`}
        <div class="big-controls">
          <button type="button" id="ex-start">Start exercise</button>
          <button type="button" id="ex-stop" class="secondary">Stop exercise</button>
        </div>
        <p id="ex-why" class="muted" role="status"></p>
        <p id="ex-msg" role="status" aria-live="polite"></p>
      </form>
      <div>
        <svg id="ex-svg" class="drawing ex-svg" viewBox="0 0 400 400" role="img" aria-labelledby="ex-svg-title">
          <title id="ex-svg-title">Workspace from above: path, targets, the moving reference point and the hand</title></svg>
        <div class="legend" aria-hidden="true">
          <span><span class="swatch" style="background:#289696"></span>path</span>
          <span><span class="dot ring"></span>target</span>
          <span><span class="dot" style="background:#f0be14"></span>current target</span>
          <span><span class="dot ring" style="border-color:#00afe6;border-width:3px"></span>moving reference</span>
          <span><span class="dot" style="background:#2d3440"></span>hand</span>
        </div>
        <dl class="kv" id="ex-live">
          <dt>exercise</dt><dd id="ex-what">none running</dd>
          <dt>progress</dt><dd id="ex-trial">—</dd>
          <dt id="ex-ok-label">trials succeeded</dt><dd id="ex-ok">—</dd>
          <dt>assistance</dt><dd id="ex-k">—</dd>
          <dt>assisted now</dt><dd><span id="ex-assisted" class="badge">—</span></dd>
        </dl>
      </div>
    </div>
  </section>`;
}

function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

/**
 * Wire the panel. `session()` returns the page's latest session; `canControl` is the user's
 * role; `onStarted(run)` is told of a started run. Returns {onLive(msg), draw(), refresh()}.
 */
export function mountExercise(root, { sessionId, simulated, canControl, session }) {
  const $ = (x) => root.querySelector(`#${x}`);
  const panel = $("ex-panel");
  const gone = () => !panel.isConnected; // the page changed while a request was out
  const st = { run: null, live: null, hand: null, trail: [], busy: false, fetching: false, box: null };

  function setMsg(text, isError = false) {
    if (gone()) return;
    $("ex-msg").className = isError ? "error-text" : "";
    $("ex-msg").textContent = text;
  }

  function showKind() {
    const kind = $("ex-kind").value;
    $("ex-reach").hidden = kind !== "reach";
    $("ex-trace").hidden = kind !== "trace";
    $("ex-free").hidden = kind !== "free_exploration";
  }
  $("ex-kind").addEventListener("change", showKind);
  if (simulated) $("ex-vp").addEventListener("change", () => { $("ex-weak").disabled = !$("ex-vp").checked; });

  function field(id, label) {
    const v = readNumber($(id));
    if (!Number.isFinite(v)) throw new Error(`Enter a number for “${label}”.`);
    return v;
  }

  function request() {
    const kind = $("ex-kind").value;
    const body = {
      kind,
      mode: $("ex-mode").value,
      centre_m: null, // the prescription's reference endpoint
      assistance: {
        k_scale_max: pctToShare(field("ex-kmax", "Most help")),
        k_scale_min: pctToShare(field("ex-kmin", "Least help")),
      },
      virtual_patient: simulated && $("ex-vp").checked ? { weakness: pctToShare(field("ex-weak", "Weakness")) } : null,
    };
    if (kind === "reach") {
      Object.assign(body, {
        n_targets: field("ex-n", "Number of targets"),
        distance_m: cmToM(field("ex-dist", "Distance")),
        movement_time_s: field("ex-mt", "Movement time"),
        repetitions: field("ex-reps", "Repetitions"),
      });
    } else if (kind === "trace") {
      Object.assign(body, {
        path: $("ex-path").value,
        size_m: cmToM(field("ex-size", "Size")),
        speed_m_per_s: cmToM(field("ex-speed", "Speed")),
        laps: field("ex-laps", "Laps"),
      });
    } else {
      body.duration_s = field("ex-dur", "Duration");
    }
    return body;
  }

  // Running: the live status says so (a finished exercise only holds at its last target), or,
  // before the first live message, the service's latest run is still open.
  const running = () => (st.live ? !st.live.finished : Boolean(st.run && !st.run.ended_at));

  function refresh() {
    if (gone()) return;
    const s = session();
    const holds = canControl && s.holds_robot;
    const canStart = holds && s.state === "running" && !running() && !st.busy;
    const canStop = holds && running() && !st.busy;
    $("ex-start").disabled = !canStart;
    $("ex-stop").disabled = !canStop;
    let why = "";
    if (!canControl) why = "View only: only a therapist can run exercises.";
    else if (!s.holds_robot && s.state === "created") why = "Calibrate, arm and start the session to run an exercise.";
    else if (!s.holds_robot) why = "This page does not hold control of the robot.";
    else if (s.state !== "running" && !running()) why = "Start therapy first: an exercise runs on a running session.";
    else if (running()) why = "An exercise is running; stop it to start another.";
    else if (st.mode === "hold") why = "The arm holds its pose: pause and resume the session to render the prescription again.";
    $("ex-why").textContent = why;
  }

  // Only the Start button starts an exercise (motion): Enter in a field submits nothing.
  $("ex-form").addEventListener("submit", (ev) => ev.preventDefault());
  $("ex-start").addEventListener("click", async () => {
    if ($("ex-start").disabled) return;
    let body;
    try { body = request(); } catch (err) { setMsg(err.message, true); return; }
    st.busy = true; refresh();
    setMsg("Starting the exercise…");
    try {
      st.run = await post(`/api/sessions/${sessionId}/exercise`, body);
      st.box = null; st.trail = [];
      const nTrials = st.run.geometry.n_trials;
      setMsg(`Started: ${KIND_TEXT[st.run.spec?.kind ?? body.kind]}${nTrials ? `, ${nTrials} trial${nTrials === 1 ? "" : "s"}` : ""}.`);
    } catch (err) { setMsg(err.message, true); }
    st.busy = false; refresh(); draw();
  });

  $("ex-stop").addEventListener("click", async () => {
    st.busy = true; refresh();
    setMsg("Stopping the exercise…");
    try {
      st.run = await post(`/api/sessions/${sessionId}/exercise/stop`);
      setMsg(`Stopped${st.run.end_reason ? ` (${st.run.end_reason})` : ""}.`);
    } catch (err) { setMsg(err.message, true); }
    st.busy = false; refresh();
  });

  async function loadRuns() {
    if (st.fetching) return;
    st.fetching = true;
    try {
      const runs = await get(`/api/sessions/${sessionId}/exercises`);
      if (runs.length) {
        const last = runs[runs.length - 1];
        if (!st.run || st.run.id !== last.id) { st.box = null; st.trail = []; }
        st.run = last;
      }
    } catch { /* the panel then draws without geometry */ }
    st.fetching = false;
    refresh();
  }

  function onLive(msg) {
    const ex = msg.exercise ?? null;
    const r = msg.robot;
    if (r) {
      if (r.mode !== st.mode) { st.mode = r.mode; refresh(); }
      st.hand = r.p_m;
      st.trail.push({ t: r.t_monotonic_s, p: r.p_m });
      while (st.trail.length && st.trail[0].t < r.t_monotonic_s - TRAIL_S) st.trail.shift();
    }
    const was = st.live;
    st.live = ex;
    // A run started elsewhere (or before this page opened), or one that just ended or
    // finished: reload it (its geometry, its final counts).
    // A new run while the last one known here has ended (started by "next in plan" or a script).
    const newRun = ex && !ex.finished && st.run && st.run.ended_at;
    if ((ex && !st.run) || newRun || (was && !ex) || (was && ex && ex.finished && !was.finished)) {
      loadRuns(); refresh();
    }
  }

  function bounds() {
    const pts = [];
    const geo = st.run?.geometry;
    if (geo) {
      pts.push(...geo.targets_m);
      for (const p of geo.paths_m) pts.push(...p);
    }
    if (!pts.length) {
      if (st.box) return st.box;
      const c = st.live?.p_ref_m ?? st.hand;
      if (!c) return null;
      st.box = { x0: c[0] - 0.1, x1: c[0] + 0.1, y0: c[1] - 0.1, y1: c[1] + 0.1 };
      return st.box;
    }
    const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
    const cx = (Math.min(...xs) + Math.max(...xs)) / 2, cy = (Math.min(...ys) + Math.max(...ys)) / 2;
    const half = Math.max(0.03, (Math.max(...xs) - Math.min(...xs)) / 2, (Math.max(...ys) - Math.min(...ys)) / 2) + 0.025;
    return { x0: cx - half, x1: cx + half, y0: cy - half, y1: cy + half };
  }

  function drawSvg() {
    const svg = $("ex-svg");
    const title = svg.querySelector("title");
    svg.replaceChildren(title);
    const size = 400, pad = 16;
    const b = bounds();
    if (!b) {
      el("text", { x: size / 2, y: size / 2, "text-anchor": "middle", fill: "#5b6877", "font-size": 15 }, svg).textContent = "no arm state yet";
      return;
    }
    const scale = (size - 2 * pad) / (b.x1 - b.x0); // px per metre (square box)
    const X = (x) => pad + (x - b.x0) * scale;
    const Y = (y) => size - pad - (y - b.y0) * scale; // +Y (forward) up
    const geo = st.run?.geometry;
    const live = st.live;
    const tol = Math.max(0.008, st.run?.spec?.reach_tolerance_m ?? 0.01);
    // 1 cm grid and a scale bar
    const grid = el("g", { stroke: "#eef1f4", "stroke-width": 1 }, svg);
    for (let x = Math.ceil(b.x0 * 100) / 100; x <= b.x1; x += 0.01) el("line", { x1: X(x), y1: pad, x2: X(x), y2: size - pad }, grid);
    for (let y = Math.ceil(b.y0 * 100) / 100; y <= b.y1; y += 0.01) el("line", { x1: pad, y1: Y(y), x2: size - pad, y2: Y(y) }, grid);
    el("line", { x1: pad + 6, y1: size - pad - 8, x2: pad + 6 + 0.02 * scale, y2: size - pad - 8, stroke: "#1b2430", "stroke-width": 3 }, svg);
    el("text", { x: pad + 6, y: size - pad - 14, fill: "#1b2430", "font-size": 12 }, svg).textContent = "2 cm";
    if (geo) {
      for (const [i, p] of geo.paths_m.entries()) {
        el("polyline", { points: p.map((q) => `${X(q[0])},${Y(q[1])}`).join(" "), fill: "none", stroke: "#289696", "stroke-width": 3,
          "stroke-linecap": "round", "data-path": i }, svg);
      }
      const cue = live && !live.finished ? live.p_cue_m : null;
      let current = -1;
      if (cue) {
        let best = Infinity;
        geo.targets_m.forEach((t, i) => { const d = Math.hypot(t[0] - cue[0], t[1] - cue[1]); if (d < best) { best = d; current = i; } });
        if (best > tol) current = -1;
      }
      geo.targets_m.forEach((t, i) => {
        el("circle", { cx: X(t[0]), cy: Y(t[1]), r: Math.max(6, tol * scale), fill: i === current ? "#f0be14" : "#ffffff",
          stroke: "#1e5f64", "stroke-width": 2.5, "data-target": i, "data-current": i === current ? "true" : "false" }, svg);
      });
      if (cue && current < 0) el("circle", { cx: X(cue[0]), cy: Y(cue[1]), r: Math.max(6, tol * scale), fill: "#f0be14", opacity: 0.85, id: "ex-cue" }, svg);
    }
    if (st.trail.length > 1) {
      el("polyline", { points: st.trail.map((s) => `${X(s.p[0])},${Y(s.p[1])}`).join(" "), fill: "none", stroke: "#8a96a3",
        "stroke-width": 1.5, "stroke-dasharray": "4 3" }, svg);
    }
    // The hand under the reference: the reference is a ring, so both stay visible when they meet.
    if (st.hand) el("circle", { cx: X(st.hand[0]), cy: Y(st.hand[1]), r: 5, fill: "#2d3440", id: "ex-hand" }, svg);
    if (live?.p_ref_m) {
      el("circle", { cx: X(live.p_ref_m[0]), cy: Y(live.p_ref_m[1]), r: 9, fill: "none", stroke: "#00afe6", "stroke-width": 4, id: "ex-ref" }, svg);
    }
  }

  function drawText() {
    const ex = st.live;
    if (!ex) {
      const run = st.run;
      $("ex-what").textContent = run ? `last: ${KIND_TEXT[run.spec?.kind] ?? run.spec?.kind}${run.ended_at ? `, ended${run.end_reason ? ` (${run.end_reason})` : ""}` : ""}` : "none running";
      $("ex-trial").textContent = run ? `${run.trials_ended ?? "—"} of ${run.geometry.n_trials} trials ended` : "—";
      $("ex-ok-label").textContent = run?.spec?.mode === "passive" ? "trials completed" : "trials succeeded";
      $("ex-ok").textContent = run ? `${run.trials_succeeded ?? "—"} of ${run.trials_ended ?? "—"} ended trials` : "—";
      $("ex-k").textContent = run?.mean_k_scale != null ? `mean ${fmtPct(run.mean_k_scale)} of the prescribed stiffness` : "—";
      $("ex-assisted").textContent = "—"; $("ex-assisted").className = "badge";
      return;
    }
    $("ex-what").textContent = `${KIND_TEXT[ex.kind] ?? ex.kind}, ${MODE_SHORT[ex.mode] ?? ex.mode}${ex.virtual_patient ? " (virtual patient)" : ""}`;
    const k = ex.trial_index === null ? ex.trials_ended : ex.trial_index + 1;
    $("ex-trial").textContent = ex.kind === "free_exploration"
      ? `${fmt(ex.elapsed_s, 0)} of ${fmt(ex.duration_s, 0)} s`
      : ex.finished ? `finished: ${ex.trials_ended} of ${ex.n_trials} trials` : `trial ${Math.max(1, Math.min(k, ex.n_trials))} of ${ex.n_trials} · ${fmt(ex.elapsed_s, 0)} of ${fmt(ex.duration_s, 0)} s`;
    $("ex-trial").dataset.trialsEnded = ex.trials_ended;
    $("ex-trial").dataset.finished = ex.finished ? "true" : "false";
    // A passive trial is moved by the arm: it is completed, not succeeded by the patient.
    $("ex-ok-label").textContent = ex.mode === "passive" ? "trials completed" : "trials succeeded";
    $("ex-ok").textContent = `${ex.trials_succeeded} of ${ex.trials_ended} ended trials`;
    $("ex-k").textContent = ex.k_scale === null ? "—"
      : `stiffness ${fmtPct(ex.k_scale)} of the prescription (level ${fmtPct(ex.assistance_k_scale)}, mean ${fmtPct(ex.mean_k_scale)})`;
    $("ex-assisted").textContent = ex.assisted ? "assisted: the reference leads" : "not assisted";
    $("ex-assisted").className = `badge ${ex.assisted ? "warn" : "ok"}`;
  }

  function draw() { if (!gone()) { drawSvg(); drawText(); } }

  showKind();
  loadRuns();
  refresh();
  draw();
  return { onLive, draw, refresh };
}
