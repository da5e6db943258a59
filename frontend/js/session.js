// A therapy session: calibrate, arm, run, pause, end; a large e-stop (also the Esc key);
// alarms to acknowledge; live numbers and plots; exercises (exercise.js); the session's event
// log; the heartbeat that keeps this page's control.

import { get, post } from "./api.js";
import { drawLinePlot } from "./draw.js";
import { exercisePanelHtml, mountExercise } from "./exercise.js";
import { html, setHtml, setHtmlIfChanged } from "./html.js";
import { fmt, mToMm, radToDeg } from "./units.js";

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
const MODE_TEXT = {
  safe: "Safe state: motors limp (all gains and torques zero)",
  hold: "Holding the arm still",
  stiffness_kp: "Stiffness control (joint gains)",
  stiffness_hybrid: "Stiffness control (hybrid, every direction)",
};

let active = null; // the page's timers and socket, torn down when the page changes

export function leaveSession() {
  if (!active) return;
  clearInterval(active.heartbeat);
  clearInterval(active.poll);
  cancelAnimationFrame(active.raf);
  if (active.ws) active.ws.close();
  document.removeEventListener("keydown", active.onKey);
  active = null;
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
  <div id="ss-alarms" aria-live="assertive"></div>
  <div class="grid">
    <section class="panel" aria-labelledby="ss-ctl">
      <h2 id="ss-ctl">Control</h2>
      <p>Session: <span class="state" id="ss-state">${session.state}</span></p>
      <p id="ss-mode" class="state" role="status" aria-live="polite">—</p>
      <p id="ss-lease" class="muted" role="status"></p>
      <div class="big-controls" id="ss-actions"></div>
      <p id="ss-msg" role="status"></p>
      <button class="estop" id="ss-estop" type="button" aria-keyshortcuts="Escape">E-STOP <small>(Esc)</small></button>
      <p class="muted">The software e-stop sends the arm to the safe state within one control cycle.
        The hardware e-stop (power cut) is independent of this page.</p>
    </section>
    <section class="panel" aria-labelledby="ss-live-title">
      <h2 id="ss-live-title">Live</h2>
      <dl class="kv" id="ss-live"><dt>connection</dt><dd>connecting…</dd></dl>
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
  ${exercisePanelHtml({ simulated: robot.simulated })}
  <div class="grid">
    <section class="panel"><h2>Force over time</h2>
      <canvas id="ss-ft" style="height:240px" aria-label="force over time"></canvas></section>
    <section class="panel"><h2>Force against displacement (along the prescription's direction)</h2>
      <canvas id="ss-fd" style="height:240px" aria-label="force against displacement"></canvas></section>
  </div>
  <section class="panel" id="ss-viewer-panel" hidden><h2>3D view</h2>
    <iframe class="viewer" id="ss-viewer" title="3D view of the arm, its stiffness ellipses and the exercise"></iframe></section>
  <section class="panel" aria-labelledby="ss-ev-title"><h2 id="ss-ev-title">Events</h2>
    <p class="muted">Session steps, safety events and every assistance adaptation, newest first.</p>
    <ol id="ss-events" class="events" aria-live="polite"><li class="muted">Loading…</li></ol></section>`);
  const $ = (x) => root.querySelector(`#${x}`);
  const state = { session, last: null, hist: [], connected: false };
  active = { ws: null, heartbeat: null, poll: null, raf: 0, onKey: null };
  const mine = active;

  function setMsg(text, isError = false) {
    if (active !== mine) return; // the page changed while a request was out
    $("ss-msg").className = isError ? "error-text" : "";
    $("ss-msg").textContent = text;
  }

  const exercise = mountExercise(root, { sessionId: id, simulated: robot.simulated, canControl, session: () => state.session });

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

  function drawActions() {
    if (active !== mine) return;
    const s = state.session;
    $("ss-state").textContent = s.state;
    const allowed = canControl ? ACTIONS[s.state] || [] : [];
    const redrawn = setHtmlIfChanged($("ss-actions"), allowed.length
      ? html`${allowed.map((a) => html`<button type="button" data-action="${a}" class="${a === "end" ? "secondary" : ""}">${LABELS[a]}</button>`)}`
      : html`<span class="muted">${s.state === "ended" || s.state === "aborted" ? html`This session is ${s.state}${s.abort_reason && html`: ${s.abort_reason}`}.` : "View only."}</span>`);
    if (redrawn) $("ss-actions").querySelectorAll("[data-action]").forEach((b) => b.addEventListener("click", () => act(b.dataset.action)));
    $("ss-lease").textContent = s.holds_robot
      ? "This page holds control of the robot (kept alive by its heartbeat)."
      : (s.state === "ended" || s.state === "aborted" ? "" : "This page does not hold the robot: it only views.");
    exercise.refresh();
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

  async function estop() {
    try {
      state.session = await post(`/api/sessions/${id}/estop`);
      setMsg("E-stop sent: the arm is going to the safe state.");
    } catch (err) { setMsg(`E-stop failed: ${err.message}. Use the hardware e-stop.`, true); }
    drawActions();
  }
  $("ss-estop").addEventListener("click", estop);
  active.onKey = (e) => { if (e.key === "Escape") { e.preventDefault(); estop(); } };
  document.addEventListener("keydown", active.onKey);

  if (robot.simulated) {
    const push = async (f) => {
      try { await post(`/api/sessions/${id}/external-force`, { f_n: [f * dir[0], f * dir[1]] }); setMsg(f ? `Pushing with ${f} N.` : "Released."); }
      catch (err) { setMsg(err.message, true); }
    };
    $("ss-push-go").addEventListener("click", () => push(Number($("ss-push").value)));
    $("ss-push-off").addEventListener("click", () => push(0));
  }

  // Heartbeat: only the page that holds the lease renews it.
  mine.heartbeat = setInterval(async () => {
    if (!state.session.holds_robot) return;
    try {
      const lease = await post(`/api/sessions/${id}/heartbeat`);
      if (active !== mine) return;
      $("ss-lease").textContent = `This page holds control of the robot (lease ${fmt(lease.lease_remaining_s, 1)} s).`;
    } catch (err) {
      state.session.holds_robot = false;
      if (active !== mine) return;
      $("ss-lease").textContent = `Control lost: ${err.message}`;
    }
  }, 1000);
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
    }
    exercise.onLive(msg);
    state.link = msg.robot_link;
    if (!r) return;
    state.last = r;
    const dx = r.p_m[0] - p0[0], dy = r.p_m[1] - p0[1];
    const s = dx * dir[0] + dy * dir[1];
    // the force the patient applies (the arm's restoring force is its negative)
    const f = -(r.force_n[0] * dir[0] + r.force_n[1] * dir[1]);
    state.hist.push({ t: r.t_monotonic_s, s, f, fx: r.force_n[0], fy: r.force_n[1] });
    const t0 = r.t_monotonic_s - 10;
    while (state.hist.length && state.hist[0].t < t0) state.hist.shift();
  }

  function drawLive() {
    const r = state.last;
    if (r) {
      // The control process ended: its last state is stale and nothing commands the motors.
      const lost = r.stale || (state.link && !state.link.up && state.link.state !== "disabled");
      $("ss-mode").textContent = lost ? "Robot connection lost — restarting" : MODE_TEXT[r.mode] || r.mode;
      $("ss-mode").dataset.mode = lost ? "lost" : r.mode;
      setHtml($("ss-live"), html`
        <dt>connection</dt><dd>${state.connected ? "live" : "reconnecting…"}</dd>
        <dt>motors</dt><dd id="ss-armed">${lost ? html`robot connection lost — restarting${state.link && state.link.reason ? html` (${state.link.reason})` : ""}` : html`${r.armed ? "armed" : "not armed"}; ${r.calibrated ? "calibrated" : "not calibrated"}`}</dd>
        <dt>joint angles</dt><dd id="ss-q">${fmt(radToDeg(r.q_rad[0]), 2)}° / ${fmt(radToDeg(r.q_rad[1]), 2)}°</dd>
        <dt>endpoint</dt><dd id="ss-p">x ${fmt(mToMm(r.p_m[0]), 1)} mm, y ${fmt(mToMm(r.p_m[1]), 1)} mm</dd>
        <dt>force</dt><dd id="ss-f">${fmt(r.force_n[0], 2)} N, ${fmt(r.force_n[1], 2)} N</dd>
        <dt>joint stiffness</dt><dd id="ss-kp">${fmt(r.kp_nm_per_rad[0], 1)} / ${fmt(r.kp_nm_per_rad[1], 1)} N·m/rad</dd>
        <dt>loop</dt><dd>${fmt(r.loop_rate_hz, 0)} Hz</dd>`);
      const alarms = r.alarms || [];
      const alarmsRedrawn = setHtmlIfChanged($("ss-alarms"), html`${alarms.map((a) => html`<div class="alarm" role="alert"><span><strong>${a.code}</strong>: ${a.message}</span>
        ${canControl && state.session.state === "calibrated" ? html`<button type="button" data-ack>Acknowledge</button>` : html`<span>${state.session.state === "aborted" || state.session.state === "ended" ? "Latched: check the patient, then start a new session, calibrate it and acknowledge the alarm there." : "Acknowledge once the session is calibrated."}</span>`}</div>`)}`);
      if (alarmsRedrawn) $("ss-alarms").querySelectorAll("[data-ack]").forEach((b) => b.addEventListener("click", () => act("recover")));
    }
    const h = state.hist;
    if (h.length > 1) {
      const t1 = h[h.length - 1].t;
      drawLinePlot($("ss-ft"), [
        { x: h.map((v) => v.t - t1), y: h.map((v) => v.fx), color: "#1f5fa8", label: "F_x" },
        { x: h.map((v) => v.t - t1), y: h.map((v) => v.fy), color: "#d9480f", label: "F_y" },
      ], { xlabel: "time (s; blue F_x, orange F_y)", ylabel: "arm force on the hand (N)", xlim: [-10, 0] });
      drawLinePlot($("ss-fd"), [
        { x: h.map((v) => mToMm(v.s)), y: h.map((v) => v.f), color: "#d9480f", label: "measured", points: true },
      ], { xlabel: "displacement (mm)", ylabel: "holding force (N)" });
    }
  }
  let lastDraw = 0;
  const loop = (t) => {
    if (active !== mine) return;
    if (t - lastDraw > 80) { drawLive(); exercise.draw(); lastDraw = t; }
    mine.raf = requestAnimationFrame(loop);
  };
  mine.raf = requestAnimationFrame(loop);

  function connect() {
    if (active !== mine) return;
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const ws = new WebSocket(`${proto}://${location.host}/api/sessions/${id}/live`);
    mine.ws = ws;
    ws.onopen = () => { state.connected = true; };
    ws.onmessage = (ev) => { try { onMessage(JSON.parse(ev.data)); } catch { /* ignore a bad frame */ } };
    ws.onclose = () => { state.connected = false; if (active === mine) setTimeout(connect, 1000); };
  }
  connect();
  drawActions();

  // The embedded 3D view, when the service offers it.
  fetch("/viewer/", { credentials: "same-origin" }).then((res) => {
    if (res.ok && active === mine) { $("ss-viewer").src = "/viewer/"; $("ss-viewer-panel").hidden = false; }
  }).catch(() => {});
}
