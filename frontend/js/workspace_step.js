// The session page's "patient's workspace" step: with the motors armed (a low stiffness lets
// the hand move freely, or a free-exploration exercise), the therapist records, guides the
// patient's hand around the region they can reach, and saves; the service makes it the
// patient's next workspace version, drawn here on the table. Exercises and prescriptions are
// then placed inside it.

import { get, post } from "./api.js";
import { html } from "./html.js";
import { drawTable } from "./table.js";
import { fmt } from "./units.js";

/** The step's markup (the session page places it below the Control panel). */
export function workspaceStepHtml() {
  return html`
  <section class="panel" id="ws-step" aria-labelledby="ws-step-title">
    <h2 id="ws-step-title">Patient's workspace</h2>
    <p class="muted">With the motors armed and a low stiffness, press Record, guide the patient's
      hand around everything they can reach on the table, then Save. Exercises and prescriptions
      are then placed inside it.</p>
    <div class="big-controls">
      <button type="button" id="ws-record" class="secondary">Record the workspace</button>
      <button type="button" id="ws-save" disabled>Save the workspace</button>
    </div>
    <p id="ws-msg" role="status" aria-live="polite"></p>
    <canvas id="ws-table" class="table-view" width="340" height="200" style="max-width:340px" aria-label="the patient's recorded workspace on the table"></canvas>
  </section>`;
}

/** Wire the step. `session()` returns the page's latest session; `linkLengthsM` the arm. */
export function mountWorkspaceStep(root, { sessionId, patientId, canControl, session, linkLengthsM }) {
  const $ = (x) => root.querySelector(`#${x}`);
  const panel = $("ws-step");
  const st = { recording: false, busy: false, region: null, hand: null };
  const arm = { linkLengthsM, reachM: [Math.abs(linkLengthsM[0] - linkLengthsM[1]), linkLengthsM[0] + linkLengthsM[1]] };

  function setMsg(text, isError = false) {
    if (!panel.isConnected) return;
    $("ws-msg").className = isError ? "error-text" : "";
    $("ws-msg").textContent = text;
  }

  function draw(hand = [NaN, NaN]) {
    if (panel.isConnected) drawTable($("ws-table"), { arm, q: [NaN, NaN], hand, region: st.region });
  }

  function describe(w) {
    return `Version ${w.version}, recorded ${new Date(w.created_at).toLocaleString()} by ${w.created_by || "—"}: ${fmt(w.area_m2 * 1e4, 0)} cm² from ${w.samples} hand positions.`;
  }

  function refresh() {
    if (!panel.isConnected) return;
    panel.hidden = !canControl && !st.region;
    const s = session();
    const armed = s.holds_robot && (s.state === "armed" || s.state === "running");
    $("ws-record").disabled = !(canControl && armed) || st.busy;
    $("ws-record").textContent = st.recording ? "Record again from now" : "Record the workspace";
    $("ws-save").disabled = !(canControl && armed && st.recording) || st.busy;
  }

  $("ws-record").addEventListener("click", async () => {
    st.busy = true; refresh();
    try {
      await post(`/api/sessions/${sessionId}/workspace/record`);
      st.recording = true;
      setMsg("Recording: guide the patient's hand around the whole region they can reach, then save.");
    } catch (err) { setMsg(err.message, true); }
    st.busy = false; refresh();
  });
  $("ws-save").addEventListener("click", async () => {
    st.busy = true; refresh();
    try {
      const w = await post(`/api/sessions/${sessionId}/workspace/save`);
      st.recording = false;
      st.region = w.polygon_m;
      setMsg(`Saved. ${describe(w)}`);
      draw();
    } catch (err) { setMsg(err.message, true); }
    st.busy = false; refresh();
  });

  get(`/api/patients/${patientId}/workspace`).then((w) => {
    st.region = w.polygon_m;
    if (!st.recording) setMsg(describe(w));
    draw(); refresh();
  }).catch((err) => {
    if (!st.recording) {
      setMsg(err.status === 404 ? "No workspace is recorded for this patient yet."
        : `The patient's workspace could not be loaded: ${err.message}`, err.status !== 404);
    }
    draw(); refresh();
  });

  return {
    refresh,
    onLive(robot) { st.hand = robot && robot.p_m ? robot.p_m : null; },
    draw() { if (st.recording && st.hand) draw(st.hand); }, // (the page calls it a few times a second)
  };
}
