// A patient's session history: summary figures, a plot of each recording, CSV download, each
// session's outcome measures and FHIR bundle, and the progress over sessions (one chart per
// measure with the assistance drawn under it, so a gain is never read without the help).

import { get } from "./api.js";
import { doseCell, doseSectionHtml, loadClinic, mountNotes, mountReport, noteCell, reportSectionHtml } from "./clinic.js";
import { drawLinePlot } from "./draw.js";
import { html, setHtml } from "./html.js";
import { renderProgress } from "./progress.js";
import { fmt, fmtPct, measureUnit } from "./units.js";

function duration(s) {
  if (!s.started_at) return null;
  const end = s.ended_at ? new Date(s.ended_at) : new Date();
  return (end - new Date(s.started_at)) / 1000;
}

const BADGE = { ended: "ok", aborted: "bad", running: "warn", paused: "warn", stopped: "bad" };

export async function renderHistory(root, patientId, { canEdit = false } = {}) {
  setHtml(root, html`<p>Loading…</p>`);
  let patient, sessions, clinic;
  try {
    [patient, sessions, clinic] = await Promise.all([
      get(`/api/patients/${patientId}`), get(`/api/patients/${patientId}/sessions`), loadClinic(patientId),
    ]);
  } catch (err) {
    setHtml(root, html`<h1>History</h1><p class="error-text">${err.message}</p>`);
    return;
  }
  sessions.sort((a, b) => new Date(b.created_at) - new Date(a.created_at));
  const total = sessions.reduce((acc, s) => acc + (duration(s) || 0), 0);
  setHtml(root, html`
  <h1>History of ${patient.code}</h1>
  <p><a href="#/patients/${patientId}">← Patient</a></p>
  <section class="panel"><dl class="kv">
    <dt>sessions</dt><dd>${sessions.length}</dd>
    <dt>time on the robot</dt><dd>${fmt(total / 60, 1, "min")}</dd>
    <dt>aborted</dt><dd>${sessions.filter((s) => s.state === "aborted").length}</dd></dl></section>
  <section class="panel">
    <table aria-label="sessions"><thead><tr><th>Date</th><th>State</th><th>Duration</th><th>Samples</th><th>Dose</th>${clinic.notesShown && html`<th>Therapist's note</th>`}<th>Stopped because</th><th>Recording, measures, exports</th></tr></thead>
    <tbody id="hs-rows">${sessions.length ? sessions.map((s) => html`
      <tr data-session="${s.id}"><td>${new Date(s.created_at).toLocaleString()}</td>
      <td><span class="badge ${BADGE[s.state] || ""}">${s.state}</span>${s.interrupted && html` <span class="badge bad">interrupted</span>`}</td>
      <td class="num">${duration(s) === null ? "—" : fmt(duration(s), 0, "s")}</td>
      <td class="num">${s.recording_samples}</td>
      <td>${doseCell(clinic.doseById[s.id])}</td>
      ${clinic.notesShown && html`<td>${noteCell(s.id, clinic.notes[s.id], canEdit)}</td>`}
      <td data-abort>${s.abort_reason || s.end_reason || (s.stops ? `stopped ${s.stops}× (last: ${s.stop_reason})` : "")}</td>
      <td><div class="row-actions">${s.has_recording ? html`
        <a class="button" href="/api/sessions/${s.id}/recording.csv" download data-csv="${s.id}" title="every recorded control cycle">CSV</a>
        <button class="secondary" type="button" data-plot="${s.id}">Plot</button>
        <button class="secondary" type="button" data-measures="${s.id}">Measures</button>
        <a class="button" href="/api/sessions/${s.id}/fhir" download="session-${s.id}-fhir.json" data-fhir="${s.id}" title="the session's measures as a FHIR R4 bundle">FHIR</a>`
        : html`<span class="muted" data-no-recording="${s.id}">No recording yet: the arm records once the session is calibrated.</span>`}
        <a class="button" href="#/sessions/${s.id}">Open</a></div></td></tr>`)
      : html`<tr><td colspan="8" class="muted">No sessions yet.</td></tr>`}</tbody></table>
  </section>
  <section class="panel" aria-labelledby="dose-title"><h2 id="dose-title">Dose</h2>
    <div id="dose-body">${doseSectionHtml(clinic.dose)}</div></section>
  <section class="panel" aria-labelledby="rp-title"><h2 id="rp-title">Progress report</h2>
    ${reportSectionHtml(patientId, patient.code)}</section>
  <section class="panel" id="hs-measures-panel" hidden aria-labelledby="hs-measures-title">
    <h2 id="hs-measures-title">Measures</h2>
    <div id="hs-measures"></div></section>
  <section class="panel" id="hs-plot-panel" hidden><h2 id="hs-plot-title">Recording</h2>
    <canvas id="hs-plot" style="height:260px" aria-label="recorded force over time"></canvas>
    <p id="hs-plot-msg" class="muted"></p></section>
  <section class="panel" aria-labelledby="pg-title">
    <h2 id="pg-title">Progress over sessions</h2>
    <p class="muted">Each measure per session (upper chart) with the assistance it had (lower chart:
      mean stiffness scale and share of time assisted). A gain that came with more help is flagged.</p>
    <div id="pg-root"></div>
  </section>`);
  mountNotes(root, clinic.notes);
  mountReport(root);
  root.querySelectorAll("[data-plot]").forEach((b) => b.addEventListener("click", () => plot(root, b.dataset.plot)));
  root.querySelectorAll("[data-measures]").forEach((b) => b.addEventListener("click", () => {
    const s = sessions.find((x) => x.id === b.dataset.measures);
    showMeasures(root, b.dataset.measures, s ? new Date(s.created_at).toLocaleString() : "");
  }));
  await renderProgress(root.querySelector("#pg-root"), patientId, { code: patient.code });
}

let measuresAsked = 0; // the latest request wins when two are out

async function showMeasures(root, sessionId, when) {
  const asked = ++measuresAsked;
  const $ = (x) => root.querySelector(`#${x}`);
  $("hs-measures-panel").hidden = false;
  $("hs-measures-title").textContent = `Measures of the session of ${when}`;
  setHtml($("hs-measures"), html`<p class="muted">Computing the measures…</p>`);
  const box = $("hs-measures");
  let m;
  try {
    m = await get(`/api/sessions/${sessionId}/measures`);
  } catch (err) {
    if (asked !== measuresAsked) return;
    setHtml(box, html`<p class="error-text" data-measures-error>${err.message}</p>`);
    return;
  }
  if (asked !== measuresAsked) return;
  setHtml(box, html`
    <dl class="kv"><dt>assistance</dt><dd id="hs-m-help">mean stiffness scale ${fmtPct(m.mean_k_scale)} of the prescription;
      assisted ${fmtPct(m.assisted_share)} of the exercise time</dd>
      <dt>movements</dt><dd>${m.movements.length}</dd>
      <dt>versions</dt><dd class="muted">segmentation ${m.segmentation_version}, measures ${m.measures_version}</dd></dl>
    <table aria-label="measures of the session" data-session="${sessionId}"><thead><tr><th>Measure</th><th>Value</th><th>Unit</th></tr></thead>
    <tbody id="hs-m-rows">${m.values.map((v) => {
      const u = measureUnit(v.unit, v.measure);
      return html`<tr data-measure="${v.measure}"><td>${v.label}</td>
        <td class="num">${fmt(v.value === null ? null : v.value * u.factor, u.digits)}</td><td>${u.unit || "none"}</td></tr>`;
    })}</tbody></table>`);
}

async function plot(root, sessionId) {
  const $ = (x) => root.querySelector(`#${x}`);
  $("hs-plot-panel").hidden = false;
  $("hs-plot-msg").textContent = "Loading the recording…";
  try {
    const res = await fetch(`/api/sessions/${sessionId}/recording.csv`, { credentials: "same-origin" });
    if (!res.ok) throw new Error(`HTTP ${res.status}`);
    const lines = (await res.text()).trim().split("\n");
    const head = lines[0].split(",");
    const it = head.indexOf("t_monotonic_s"), ix = head.indexOf("force_n_1"), iy = head.indexOf("force_n_2");
    const rows = lines.slice(1);
    const step = Math.max(1, Math.floor(rows.length / 2000));
    const t = [], fx = [], fy = [];
    for (let i = 0; i < rows.length; i += step) {
      const c = rows[i].split(",");
      t.push(Number(c[it])); fx.push(Number(c[ix])); fy.push(Number(c[iy]));
    }
    const t0 = t[0] ?? 0;
    drawLinePlot($("hs-plot"), [
      { x: t.map((v) => v - t0), y: fx, color: "#1f5fa8", label: "F_x" },
      { x: t.map((v) => v - t0), y: fy, color: "#d9480f", label: "F_y" },
    ], { xlabel: "time since start (s; blue F_x, orange F_y)", ylabel: "arm force on the hand (N)" });
    $("hs-plot-msg").textContent = `${rows.length} samples recorded${step > 1 ? `, every ${step}th shown` : ""}.`;
  } catch (err) {
    $("hs-plot-msg").textContent = `The recording could not be loaded: ${err.message}`;
  }
}
