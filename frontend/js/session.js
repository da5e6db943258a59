// A therapy session: calibrate, arm, run, pause, end; a large e-stop (also the Esc key);
// alarms to acknowledge; live numbers and plots; exercises (exercise.js); the session's event
// log; the heartbeat that keeps this page's control.

import { get, post } from "./api.js";
import { drawLinePlot } from "./draw.js";
import { exercisePanelHtml, mountExercise } from "./exercise.js";
import { html, setHtml, setHtmlIfChanged } from "./html.js";
import { mountPlanStep, planStepHtml } from "./plan_step.js";
import { mountWorkspaceStep, workspaceStepHtml } from "./workspace_step.js";
import { startHeartbeat } from "./lease.js";
import { gateEstop, installEstopKey, padForBar, sessionBarHtml } from "./session_bar.js";
import { fmt, mToMm, radToDeg } from "./units.js";
import { mountViewer, viewerPanelHtml } from "./viewer3d.js";

const ACTIONS = {
  created: ["calibrate", "end"],
  calibrated: ["arm", "recover", "end"],
  armed: ["start", "end"],
  running: ["pause", "end"],
  paused: ["resume", "end"],
  ended: [],
  aborted: [],
};
const LABELS = { calibrate: "Calibrate", arm: "Arm motors", start: "Start therapy", pause: "Pause",
  resume: "Resume", end: "End session", recover: "Acknowledge alarms" };
const STATE_TEXT = { created: "created", calibrated: "calibrated", armed: "armed", running: "running",
  paused: "paused", stopped: "stopped (motion ended)", ended: "ended", aborted: "aborted" };

// The way back after an e-stop or a fault, in order: each step's button is enabled only when it
// is the next one (a stopped session that must calibrate again shows Calibrate first).
function recoverySteps(s) {
  const first = s.needs_calibration ? "calibrate" : "recover";
  const go = s.started_at ? "resume" : "start";
  const next = { stopped: first, calibrated: "arm", armed: go }[s.state];
  return [first, "arm", go].map((a) => ({ action: a, enabled: a === next }));
}
function inRecovery(s) { return s.state === "stopped" || (s.stops > 0 && ["calibrated", "armed"].includes(s.state)); }
function recoveryHint(s) {
  const why = s.stop_reason || "the arm went to its safe state";
  if (s.state === "stopped") {
    return s.needs_calibration
      ? `Stopped — ${why}. The fault may have moved the joints' zero: calibrate again (this also acknowledges the alarm), then arm to continue.`
      : `Stopped — ${why}. Acknowledge the alarm, then arm to continue.`;
  }
  if (s.state === "calibrated") return `Stopped — ${why}. Alarm acknowledged: arm to continue.`;
  return `Stopped — ${why}. Armed: ${s.started_at ? "resume" : "start"} to continue the session.`;
}
const MODE_TEXT = {
  safe: "Safe state: motors limp (all gains and torques zero)",
  hold: "Holding the arm still",
  stiffness_kp: "Stiffness control (joint gains)",
  stiffness_hybrid: "Stiffness control (hybrid, every direction)",
};
// The e-stop button on the robot itself (a normally-closed contact: a broken wire reads as pressed).
const DEVICE_ESTOP_TEXT = {
  not_configured: "none on this robot",
  released: "released",
  pressed: "PRESSED (or its wire is broken): release it, then acknowledge the alarm",
  input_fault: "cannot be read: treated as pressed; check its wiring",
};

let active = null; // the page's timers and socket, torn down when the page changes

export function leaveSession() {
  if (!active) return;
  if (active.lease) active.lease.stop();
  clearInterval(active.poll);
  cancelAnimationFrame(active.raf);
  if (active.ws) active.ws.close();
  if (active.viewer) active.viewer.close();
  if (active.unkey) active.unkey();
  if (active.unpad) active.unpad();
  clearInterval(active.gatePoll);
  active = null;
}

const over = (s) => s.state === "ended" || s.state === "aborted";

/** The robot line while this page has no robot state: what to do next, never a placeholder. */
function robotWaitingText(s, canControl) {
  if (over(s)) return `Released: this session is ${s.state}.`;
  if (s.state === "created") return canControl ? "Calibrate to take control" : "Not under control yet: the therapist calibrates to take control";
  return "Waiting for the robot's first state…";
}

/** The lease line when this page does not hold the robot. */
function notHoldingText(s, canControl) {
  if (over(s)) return "";
  if (s.state === "created" && canControl) return "Calibrate to take control of the robot. Until then nothing moves.";
  return "This page does not hold the robot: it only views.";
}

/** The connection line: connecting until the socket opens, then connected (or live, with data). */
function connectionText(conn, hasRobot) {
  if (conn.open) return hasRobot ? "live" : "connected";
  return conn.everOpen ? "reconnecting…" : "connecting…";
}

export async function renderSession(root, id, { canControl }) {
  leaveSession();
  setHtml(root, html`<p>Loading…</p>`);
  let session, rx, robot;
  try {
    session = await get(`/api/sessions/${id}`);
    rx = await get(`/api/prescriptions/${session.prescription_id}`);
    robot = await get("/api/robot");
  } catch (err) {
    setHtml(root, html`<h1>Session</h1><p class="error-text">${err.message}</p>`);
    return;
  }
  const p0 = rx.result.p0_m;
  const dir = rx.result.force_profile.direction;
  setHtml(root, html`
  <h1>Session <span class="muted" style="font-size:1rem">${id.slice(0, 8)}</span></h1>
  <p><a href="#/patients/${session.patient_id}">← Patient</a> · <a href="#/patients/${session.patient_id}/history">History</a></p>
  ${sessionBarHtml({ state: session.state, robotText: robotWaitingText(session, canControl) })}
  <div id="ss-alarms" aria-live="assertive"></div>
  <div class="grid">
    <section class="panel" aria-labelledby="ss-ctl">
      <h2 id="ss-ctl">Control</h2>
      <p id="ss-lease" class="muted" role="status"></p>
      <div class="big-controls" id="ss-actions"></div>
      <p id="ss-msg" role="status"></p>
      <p class="muted">The e-stop at the top of the page (or the Esc key) sends the arm to the safe state within one control cycle.
        The hardware e-stop (power cut) is independent of this page.</p>
    </section>
    <section class="panel" aria-labelledby="ss-live-title">
      <h2 id="ss-live-title">Live</h2>
      <dl class="kv" id="ss-live"></dl>
      ${robot.simulated && html`
      <h2 style="margin-top:1rem">Simulated patient hand</h2>
      <p class="muted">Pushes the endpoint along the prescription's direction (${fmt(dir[0], 2)}, ${fmt(dir[1], 2)}).</p>
      <div class="row">
        <label for="ss-push">Force <span class="unit">(N, − pulls back)</span><input id="ss-push" type="number" value="10" min="-50" max="50" step="1"></label>
        <button id="ss-push-go" type="button" class="secondary">Push</button>
        <button id="ss-push-off" type="button" class="secondary">Release</button>
      </div>`}
    </section>
  </div>
  ${planStepHtml()}
  ${exercisePanelHtml({ simulated: robot.simulated })}
  ${workspaceStepHtml()}
  <div class="grid">
    <section class="panel"><h2>Force over time</h2>
      <canvas id="ss-ft" style="height:240px" aria-label="force over time"></canvas></section>
    <section class="panel"><h2>Force against displacement (along the prescription's direction)</h2>
      <canvas id="ss-fd" style="height:240px" aria-label="force against displacement"></canvas></section>
  </div>
  ${viewerPanelHtml()}
  <section class="panel" aria-labelledby="ss-ev-title"><h2 id="ss-ev-title">Events</h2>
    <p class="muted">Session steps, safety events and every assistance adaptation, newest first.</p>
    <ol id="ss-events" class="events" aria-live="polite"><li class="muted">Loading…</li></ol></section>`);
  const $ = (x) => root.querySelector(`#${x}`);
  const state = { session, last: null, hist: [], conn: { open: false, everOpen: false } };
  active = { ws: null, lease: null, poll: null, raf: 0, unkey: null, unpad: null, viewer: null, gatePoll: null };
  const mine = active;

  function setMsg(text, isError = false) {
    if (active !== mine) return; // the page changed while a request was out
    $("ss-msg").className = isError ? "error-text" : "";
    $("ss-msg").textContent = text;
  }

  const exercise = mountExercise(root, { sessionId: id, simulated: robot.simulated, canControl, session: () => state.session });
  // "Start next in plan" (plan_step.js): its own panel, its own polling.
  const planStep = mountPlanStep(root, { sessionId: id, simulated: robot.simulated, canControl, session: () => state.session });
  const workspace = mountWorkspaceStep(root, {
    sessionId: id, patientId: session.patient_id, canControl, session: () => state.session, linkLengthsM: robot.link_lengths_m,
  });

  let eventsShown = -1;
  async function loadEvents() {
    let evs;
    try { evs = await get(`/api/sessions/${id}/events`); } catch { return; }
    if (active !== mine || evs.length === eventsShown) return;
    eventsShown = evs.length;
    setHtml($("ss-events"), html`${evs.length ? evs.slice(-30).reverse().map((e) => html`
      <li data-kind="${e.kind}"><time>${new Date(e.at).toLocaleTimeString()}</time>
        <span class="badge ${/fault|estop|alarm|abort/.test(e.kind) ? "bad" : /assist|exercise|adapt/.test(e.kind) ? "warn" : ""}">${e.kind}</span>
        ${e.message}</li>`) : html`<li class="muted">No events yet.</li>`}`);
  }

  // "Arm motors" waits until no alarm is latched: the control process would refuse it.
  function armWhenClear() {
    const b = $("ss-actions").querySelector("[data-action=arm]");
    if (!b || b.dataset.next === "no") return;
    const latched = Boolean(state.last && state.last.alarms && state.last.alarms.length);
    b.disabled = latched;
    b.title = latched ? "An alarm is latched: acknowledge it first" : "";
  }

  function drawActions() {
    if (active !== mine) return;
    const s = state.session;
    $("ss-state").textContent = STATE_TEXT[s.state] || s.state;
    const steps = inRecovery(s) ? recoverySteps(s) : null;
    const allowed = canControl ? ACTIONS[s.state] || [] : [];
    const why = s.abort_reason || s.end_reason;
    const redrawn = setHtmlIfChanged($("ss-actions"), canControl && steps
      ? html`<p class="warning" id="ss-stopped" role="status">${recoveryHint(s)}</p>
        ${steps.map((st) => html`<button type="button" data-action="${st.action}" data-next="${st.enabled ? "yes" : "no"}">${LABELS[st.action]}</button>`)}
        <button type="button" data-action="end" class="secondary">${LABELS.end}</button>`
      : allowed.length
        ? html`${allowed.map((a) => html`<button type="button" data-action="${a}" class="${a === "end" ? "secondary" : ""}">${LABELS[a]}</button>`)}`
        : html`<span class="muted">${s.state === "ended" || s.state === "aborted" ? html`This session is ${s.state}${why && html`: ${why}`}.` : s.state === "stopped" ? html`Stopped — ${s.stop_reason || "the arm went to its safe state"}. View only.` : "View only."}</span>`);
    if (redrawn) {
      $("ss-actions").querySelectorAll("[data-action]").forEach((b) => b.addEventListener("click", () => act(b.dataset.action)));
      $("ss-actions").querySelectorAll("[data-next='no']").forEach((b) => { b.disabled = true; });
    }
    armWhenClear();
    if (mine.lease) mine.lease.setHolding(canControl && s.holds_robot);
    $("ss-lease").textContent = s.holds_robot
      ? "This page holds control of the robot (kept alive by its heartbeat)."
      : notHoldingText(s, canControl);
    exercise.refresh();
    planStep.refresh();
    workspace.refresh();
  }

  async function act(action) {
    setMsg(`${LABELS[action]}…`);
    try {
      state.session = await post(`/api/sessions/${id}/${action}`);
      setMsg(`${LABELS[action]}: done.`);
    } catch (err) { setMsg(err.message, true); }
    drawActions();
    loadEvents();
  }

  // The e-stop gate's capability, fetched again now and then (a restarted service signs new
  // ones when it has no fixed secret key).
  let gate = robot.estop_gate;
  mine.gatePoll = setInterval(async () => {
    try { gate = (await get("/api/robot")).estop_gate; } catch { /* the last one is kept */ }
  }, 600_000);

  async function estop() {
    const viaGate = gateEstop(gate); // at once, beside the route: whichever is first stops
    try {
      state.session = await post(`/api/sessions/${id}/estop`);
      setMsg("E-stop sent: the arm is going to the safe state.");
    } catch (err) {
      if (await viaGate) setMsg(`E-stop sent through the e-stop gate: the arm is going to the safe state. The service answered: ${err.message}`, true);
      else setMsg(`E-stop failed: ${err.message}. Use the hardware e-stop.`, true);
    }
    drawActions();
  }
  $("ss-estop").addEventListener("click", estop);
  mine.unkey = installEstopKey(estop);
  mine.unpad = padForBar($("ss-bar"));

  if (robot.simulated) {
    const push = async (f) => {
      try { await post(`/api/sessions/${id}/external-force`, { f_n: [f * dir[0], f * dir[1]] }); setMsg(f ? `Pushing with ${f} N.` : "Released."); }
      catch (err) { setMsg(err.message, true); }
    };
    $("ss-push-go").addEventListener("click", () => push(Number($("ss-push").value)));
    $("ss-push-off").addEventListener("click", () => push(0));
  }

  // Heartbeat (lease.js): only the page that holds the lease renews it, and only while this
  // page's main thread answers.
  mine.lease = startHeartbeat(id, {
    onLease: (remainingS) => {
      if (active === mine && state.session.holds_robot) $("ss-lease").textContent = `This page holds control of the robot (lease ${fmt(remainingS, 1)} s).`;
    },
    onLost: (message) => {
      state.session.holds_robot = false;
      if (active === mine) $("ss-lease").textContent = `Control lost: ${message}`;
    },
    onWithheld: (silentMs) => {
      if (active === mine) $("ss-lease").textContent = `This page did not respond for ${fmt(silentMs / 1000, 1)} s: its heartbeat was held back, so the lease may run out.`;
    },
  });
  mine.poll = setInterval(async () => {
    try {
      state.session = await get(`/api/sessions/${id}`);
      if (active === mine) drawActions();
    } catch { /* shown by the live view */ }
    loadEvents();
  }, 3000);
  loadEvents();

  function onMessage(msg) {
    const r = msg.robot;
    if (msg.session_state && msg.session_state !== state.session.state) {
      state.session.state = msg.session_state; drawActions();
      // the stop's reason and the way back come with the session itself
      get(`/api/sessions/${id}`).then((s) => { if (active === mine) { state.session = s; drawActions(); } }).catch(() => {});
    }
    exercise.onLive(msg);
    state.link = msg.robot_link;
    if (!r) return;
    state.last = r;
    if (mine.viewer) mine.viewer.onLive(r);
    workspace.onLive(r);
    const dx = r.p_m[0] - p0[0], dy = r.p_m[1] - p0[1];
    const s = dx * dir[0] + dy * dir[1];
    // the force the patient applies (the arm's restoring force is its negative)
    const f = -(r.force_n[0] * dir[0] + r.force_n[1] * dir[1]);
    state.hist.push({ t: r.t_monotonic_s, s, f, fx: r.force_n[0], fy: r.force_n[1] });
    const t0 = r.t_monotonic_s - 10;
    while (state.hist.length && state.hist[0].t < t0) state.hist.shift();
  }

  function drawWaiting() {
    const text = robotWaitingText(state.session, canControl);
    if ($("ss-mode").textContent !== text) $("ss-mode").textContent = text;
    setHtmlIfChanged($("ss-live"), html`
      <dt>connection</dt><dd id="ss-conn">${connectionText(state.conn, false)}</dd>
      <dt>robot</dt><dd>${text}</dd>`);
  }

  function drawLive() {
    const r = state.last;
    if (!r) drawWaiting();
    if (r) {
      // The control process ended: its last state is stale and nothing commands the motors.
      const lost = r.stale || (state.link && !state.link.up && state.link.state !== "disabled");
      $("ss-mode").textContent = lost ? "Robot connection lost — restarting" : MODE_TEXT[r.mode] || r.mode;
      $("ss-mode").dataset.mode = lost ? "lost" : r.mode;
      setHtml($("ss-live"), html`
        <dt>connection</dt><dd id="ss-conn">${connectionText(state.conn, true)}</dd>
        <dt>motors</dt><dd id="ss-armed">${lost ? html`robot connection lost — restarting${state.link && state.link.reason ? html` (${state.link.reason})` : ""}` : html`${r.armed ? "armed" : "not armed"}; ${r.calibrated ? "calibrated" : "not calibrated"}`}</dd>
        <dt>e-stop button</dt><dd id="ss-device-estop" class="device-estop" data-state="${r.device_estop}">${DEVICE_ESTOP_TEXT[r.device_estop] || "unknown"}</dd>
        <dt>joint angles</dt><dd id="ss-q">${fmt(radToDeg(r.q_rad[0]), 2)}° / ${fmt(radToDeg(r.q_rad[1]), 2)}°</dd>
        <dt>endpoint</dt><dd id="ss-p">x ${fmt(mToMm(r.p_m[0]), 1)} mm, y ${fmt(mToMm(r.p_m[1]), 1)} mm</dd>
        <dt>force</dt><dd id="ss-f">${fmt(r.force_n[0], 2)} N, ${fmt(r.force_n[1], 2)} N</dd>
        <dt>joint stiffness</dt><dd id="ss-kp">${fmt(r.kp_nm_per_rad[0], 1)} / ${fmt(r.kp_nm_per_rad[1], 1)} N·m/rad</dd>
        <dt>loop</dt><dd>${fmt(r.loop_rate_hz, 0)} Hz</dd>`);
      const alarms = r.alarms || [];
      const alarmsRedrawn = setHtmlIfChanged($("ss-alarms"), html`${alarms.map((a) => html`<div class="alarm" role="alert"><span><strong>${a.code}</strong>: ${a.message}</span>
        ${canControl && (state.session.state === "calibrated" || (state.session.state === "stopped" && !state.session.needs_calibration)) ? html`<button type="button" data-ack>Acknowledge</button>` : html`<span>${state.session.state === "aborted" || state.session.state === "ended" ? "Latched: check the patient, then start a new session, calibrate it and acknowledge the alarm there." : state.session.state === "stopped" ? "Calibrate again to acknowledge it." : "Acknowledge once the session is calibrated."}</span>`}</div>`)}`);
      if (alarmsRedrawn) $("ss-alarms").querySelectorAll("[data-ack]").forEach((b) => b.addEventListener("click", () => act("recover")));
      if (alarmsRedrawn) armWhenClear();
    }
    const h = state.hist;
    if (h.length > 1) {
      const t1 = h[h.length - 1].t;
      drawLinePlot($("ss-ft"), [
        { x: h.map((v) => v.t - t1), y: h.map((v) => v.fx), color: "#1f5fa8", label: "F_x" },
        { x: h.map((v) => v.t - t1), y: h.map((v) => v.fy), color: "#d9480f", label: "F_y" },
      ], { xlabel: "time (s; blue F_x, orange F_y)", ylabel: "arm force on the hand (N)", xlim: [-10, 0], yMinSpan: 4 });
      drawLinePlot($("ss-fd"), [
        { x: h.map((v) => mToMm(v.s)), y: h.map((v) => v.f), color: "#d9480f", label: "measured", points: true },
      ], { xlabel: "displacement (mm)", ylabel: "holding force (N)", yMinSpan: 4, xMinSpan: 20 });
    }
  }
  let lastDraw = 0;
  const loop = (t) => {
    if (active !== mine) return;
    if (t - lastDraw > 80) { drawLive(); exercise.draw(); workspace.draw(); if (mine.viewer) mine.viewer.draw(); lastDraw = t; }
    mine.raf = requestAnimationFrame(loop);
  };
  mine.raf = requestAnimationFrame(loop);

  function connect() {
    if (active !== mine) return;
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const ws = new WebSocket(`${proto}://${location.host}/api/sessions/${id}/live`);
    mine.ws = ws;
    ws.onopen = () => { state.conn.open = true; state.conn.everOpen = true; };
    ws.onmessage = (ev) => { try { onMessage(JSON.parse(ev.data)); } catch { /* ignore a bad frame */ } };
    ws.onclose = () => { state.conn.open = false; if (active === mine) setTimeout(connect, 1000); };
  }
  connect();
  drawActions();

  // The embedded 3D view when the service offers it (or its 2D stand-in: viewer3d.js).
  mine.viewer = mountViewer(root, { prescription: rx, linkLengthsM: robot.link_lengths_m, isActive: () => active === mine });
}
