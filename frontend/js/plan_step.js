// The session page's "next in plan" step: the patient's active therapy plan, how far this
// session (and all sessions) got through it, and one button that starts the next block exactly
// as the plan saved it. The exercise itself then shows in the Exercise panel (exercise.js).

import { get, post } from "./api.js";
import { html, setHtmlIfChanged } from "./html.js";
import { pctToShare, readNumber } from "./units.js";

const POLL_MS = 2000;

/** The step's markup (the session page places it above the Exercise panel). */
export function planStepHtml() {
  return html`
  <section class="panel" id="pl-step" aria-labelledby="pl-step-title" hidden>
    <h2 id="pl-step-title">Therapy plan</h2>
    <p id="pl-step-name" class="muted"></p>
    <ol id="pl-step-items" class="plan-progress"></ol>
    <div class="big-controls"><button type="button" id="pl-next">Start next in plan</button></div>
    <p id="pl-step-why" class="muted" role="status"></p>
    <p id="pl-step-msg" role="status" aria-live="polite"></p>
  </section>`;
}

/**
 * Wire the step. `session()` returns the page's latest session. Polls the plan's progress
 * while the page shows it (a block's end changes it).
 */
export function mountPlanStep(root, { sessionId, canControl, simulated, session }) {
  const $ = (x) => root.querySelector(`#${x}`);
  const panel = $("pl-step");
  const st = { progress: null, busy: false };
  const gone = () => !panel.isConnected;

  function setMsg(text, isError = false) {
    if (gone()) return;
    $("pl-step-msg").className = isError ? "error-text" : "";
    $("pl-step-msg").textContent = text;
  }

  function refresh() {
    if (gone()) return;
    const pg = st.progress;
    panel.hidden = !pg;
    if (!pg) return;
    const s = session();
    const running = pg.items.some((it) => it.running);
    const done = pg.next_item === null;
    $("pl-step-name").textContent = `${pg.plan.name} (version ${pg.plan.version}) · sessions with the whole plan done: ${pg.sessions_completed}`;
    setHtmlIfChanged($("pl-step-items"), html`${pg.items.map((it) => html`
      <li data-plan-item="${it.index}" data-done="${it.done_in_session}" class="${it.index === pg.next_item ? "next" : ""}">
        ${it.description} — <strong>${it.done_in_session} of ${it.blocks}</strong> block${it.blocks === 1 ? "" : "s"} done in this session
        <span class="muted">(${it.done_overall} in all sessions)</span>${it.running ? html` <span class="badge warn">running</span>` : ""}</li>`)}`);
    const next = done ? null : pg.items[pg.next_item];
    const button = $("pl-next");
    button.textContent = next ? `Start next in plan: exercise ${next.index + 1}, block ${next.done_in_session + 1} of ${next.blocks}` : "Plan done for this session";
    const can = canControl && s.holds_robot && s.state === "running" && !running && !done && !st.busy;
    button.disabled = !can;
    let why = "";
    if (!canControl) why = "View only: only a therapist can start a block.";
    else if (done) why = "Every block of the plan is done in this session.";
    else if (s.state !== "running") why = "Start therapy first: a block runs in a running session.";
    else if (!s.holds_robot) why = "This page does not hold control of the robot.";
    else if (running) why = "A block is running; it counts when it finishes.";
    $("pl-step-why").textContent = why;
  }

  async function load() {
    try { st.progress = await get(`/api/sessions/${sessionId}/plan`); } catch { /* keep the last */ }
    refresh();
  }

  $("pl-next").addEventListener("click", async () => {
    if ($("pl-next").disabled || !st.progress) return;
    // In the simulator the virtual patient of the Exercise panel performs the block too.
    const vpBox = root.querySelector("#ex-vp");
    const weak = root.querySelector("#ex-weak");
    const vp = simulated && vpBox?.checked && weak ? { weakness: pctToShare(readNumber(weak)) } : null;
    const item = st.progress.items[st.progress.next_item];
    st.busy = true; refresh();
    setMsg("Starting the next block…");
    try {
      await post(`/api/sessions/${sessionId}/plan/next`, { plan_id: st.progress.plan.id, virtual_patient: vp });
      setMsg(`Started block ${item.done_in_session + 1} of ${item.blocks} of exercise ${item.index + 1}.`);
    } catch (err) { setMsg(err.message, true); }
    st.busy = false;
    await load();
  });

  const timer = setInterval(() => { if (gone()) clearInterval(timer); else load(); }, POLL_MS);
  load();
  return { refresh };
}
