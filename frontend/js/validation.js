// The stiffness validation experiment (the paper's Table I) on the simulated rig: start,
// watch the progress with the time left, cancel safely, resume, open the report.

import { get, post } from "./api.js";
import { html, setHtml, setHtmlIfChanged } from "./html.js";
import { degToRad, fmt } from "./units.js";

let timer = null;
export function leaveValidation() { clearInterval(timer); timer = null; }

function parseList(text) {
  return text.split(/[,;\s]+/).filter(Boolean).map(Number);
}

export async function renderValidation(root) {
  leaveValidation();
  setHtml(root, html`
  <h1>Stiffness validation</h1>
  <section class="panel" aria-labelledby="vl-new">
    <h2 id="vl-new">New run on the simulated rig</h2>
    <p class="muted">The paper's experiment: the rig pins the endpoint, moves it −30 … +30 mm and
      records the force. The defaults are the paper's Table I (24 tests). The real rig runs from
      the robot's command line (<code>python -m backend.validation run</code>).</p>
    <form id="vl-form" class="row" novalidate>
      <label for="vl-preset">Rig<select id="vl-preset">
        <option value="ideal">ideal (rigid, no friction)</option>
        <option value="nonideal">with backlash, compliance and friction</option></select></label>
      <label for="vl-method">Method<select id="vl-method">
        <option value="paper">paper</option><option value="secant">secant</option><option value="hybrid">hybrid</option></select></label>
      <label for="vl-k">Stiffnesses <span class="unit">(N/m, comma-separated)</span>
        <input id="vl-k" value="500, 1000, 1500, 2000, 2500, 3000"></label>
      <label for="vl-poses">Poses <span class="unit">(θ1 θ2 in deg; separate poses with ;)</span>
        <input id="vl-poses" value="0 0; 30 30"></label>
      <label for="vl-step">Step <span class="unit">(mm)</span><input id="vl-step" type="number" value="2" min="1" max="30"></label>
      <label for="vl-cycles">Cycles<input id="vl-cycles" type="number" value="3" min="1" max="5"></label>
      <button id="vl-start" type="submit">Start run</button>
    </form>
    <p id="vl-msg" role="status"></p>
  </section>
  <section class="panel"><h2>Runs</h2>
    <table aria-label="validation runs"><thead><tr><th>Started</th><th>Rig, method</th><th>Status</th><th>Progress</th><th></th></tr></thead>
    <tbody id="vl-rows"></tbody></table></section>`);
  const $ = (x) => root.querySelector(`#${x}`);

  async function refresh() {
    let runs;
    try { runs = await get("/api/validation/runs"); } catch (err) {
      setHtmlIfChanged($("vl-rows"), html`<tr><td colspan="5" class="error-text">${err.message}</td></tr>`); return;
    }
    // Rewritten only when a run changed: the 1.5 s refresh must not replace a link or a
    // button under the pointer.
    const redrawn = setHtmlIfChanged($("vl-rows"), html`${runs.length ? runs.map((r) => {
      const p = r.progress || {};
      const share = p.stops_total ? p.stops_done / p.stops_total : (r.status === "complete" ? 1 : 0);
      const running = r.status === "running" || r.status === "cancelling";
      return html`<tr data-run="${r.id}">
        <td>${new Date(r.created_at).toLocaleString()}<br><span class="muted">${r.created_by}</span></td>
        <td>${r.preset}, ${r.protocol.method}; ${r.protocol.stiffnesses_n_per_m.length} stiffnesses</td>
        <td><span class="badge ${r.status === "complete" ? "ok" : r.status === "failed" ? "bad" : "warn"}" data-status>${r.status}</span>
          ${r.error && html`<div class="error-text">${r.error}</div>`}</td>
        <td><progress max="1" value="${share}" aria-label="progress"></progress> ${fmt(100 * share, 0, "%")}
          ${running && p.test_position ? html`<div class="muted">test ${p.test_position} of ${p.tests_to_run}${p.eta_s != null ? `, about ${fmt(p.eta_s / 60, 1)} min left` : ""}</div>` : ""}</td>
        <td>${running && html`<button class="danger" type="button" data-cancel="${r.id}">Cancel</button>`}
          ${["cancelled", "incomplete", "interrupted", "failed"].includes(r.status) && html`<button class="secondary" type="button" data-resume="${r.id}">Resume</button>`}
          ${!running && html`<a href="/api/validation/runs/${r.id}/report" target="_blank" rel="noopener" data-report>Report</a>
            · <a href="/api/validation/runs/${r.id}/report" download="validation-${r.id}.html" data-report-download>Download</a>`}</td></tr>`;
    }) : html`<tr><td colspan="5" class="muted">No runs yet.</td></tr>`}`);
    if (!redrawn) return;
    root.querySelectorAll("[data-cancel]").forEach((b) => b.addEventListener("click", () => act(`/api/validation/runs/${b.dataset.cancel}/cancel`)));
    root.querySelectorAll("[data-resume]").forEach((b) => b.addEventListener("click", () => act(`/api/validation/runs/${b.dataset.resume}/resume`)));
  }
  async function act(path) {
    try { await post(path); $("vl-msg").className = ""; $("vl-msg").textContent = ""; }
    catch (err) { $("vl-msg").className = "error-text"; $("vl-msg").textContent = err.message; }
    refresh();
  }
  $("vl-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const msg = $("vl-msg");
    const poses = $("vl-poses").value.split(";").map((s) => parseList(s)).filter((q) => q.length);
    const body = {
      preset: $("vl-preset").value, method: $("vl-method").value,
      stiffnesses_n_per_m: parseList($("vl-k").value),
      poses_rad: poses.map((q) => q.map(degToRad)),
      step_m: Number($("vl-step").value) / 1000, cycles: Number($("vl-cycles").value),
    };
    if (poses.some((q) => q.length !== 2 || q.some((v) => !Number.isFinite(v)))) {
      msg.className = "error-text"; msg.textContent = "Each pose needs two angles in degrees, e.g. 0 0; 30 30."; return;
    }
    try {
      await post("/api/validation/runs", body);
      msg.className = ""; msg.textContent = "Started.";
    } catch (err) { msg.className = "error-text"; msg.textContent = err.message; }
    refresh();
  });
  await refresh();
  timer = setInterval(refresh, 1500);
}
