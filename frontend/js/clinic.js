// What History shows around the sessions: each session's dose and the therapist's note (edited
// in place), the dose per week and exercise kind, and the printable progress report (PDF) for
// a date range. Minutes and counts on this page; seconds (SI) in the service's answers.

import { api, get } from "./api.js";
import { html, setHtml } from "./html.js";

const KIND_TEXT = { reach: "Reaching", trace: "Tracing a path", free_exploration: "Free exploration" };

// A duration for people: seconds under two minutes, else minutes (as the PDF report).
const min = (s) => (s < 120 ? `${s.toFixed(0)} s` : `${(s / 60).toFixed(1)} min`);

/** The notes (by session id; {} for a reader who may not see them) and the patient's dose. */
export async function loadClinic(patientId) {
  const [notes, dose] = await Promise.all([
    get(`/api/patients/${patientId}/notes`).catch(() => null),
    get(`/api/patients/${patientId}/dose`).catch(() => null),
  ]);
  const byId = {};
  for (const n of notes || []) byId[n.session_id] = n;
  const doseById = {};
  for (const s of dose?.sessions || []) doseById[s.session_id] = s.total;
  return { notes: byId, notesShown: notes !== null, dose, doseById };
}

/** A session's dose in one line ("—" before it has ended or without exercises). */
export function doseCell(total) {
  if (!total || !total.runs) return html`<span class="muted">—</span>`;
  return html`<span data-dose>${total.repetitions} reps · moving ${min(total.active_time_s)} · assisted ${min(total.assisted_time_s)}</span>`;
}

/** The note cell of a session row: the text and, for the therapist, an Edit button. */
export function noteCell(sessionId, note, canEdit) {
  return html`<div class="note-cell" data-note="${sessionId}"><span class="note-text">${note?.text || ""}</span>
    ${canEdit && html`<button type="button" class="secondary small" data-edit-note="${sessionId}">${note?.text ? "Edit note" : "Add note"}</button>`}</div>`;
}

/** Wire the note cells: an inline text box with Save / Cancel; saved notes are audited. */
export function mountNotes(root, notes) {
  root.querySelectorAll("[data-edit-note]").forEach((b) => b.addEventListener("click", () => {
    const id = b.dataset.editNote;
    const cell = root.querySelector(`[data-note="${id}"]`);
    const current = notes[id]?.text || "";
    setHtml(cell, html`<label class="sr-only" for="note-${id}">Note on this session</label>
      <textarea id="note-${id}" rows="3" maxlength="4000" data-note-input>${current}</textarea>
      <div class="row"><button type="button" data-note-save>Save note</button>
        <button type="button" class="secondary" data-note-cancel>Cancel</button></div>
      <p class="note-msg" role="status"></p>`);
    const box = cell.querySelector("textarea");
    box.focus();
    const redraw = () => {
      setHtml(cell, noteCell(id, notes[id], true));
      mountNotes(cell, notes);
    };
    cell.querySelector("[data-note-cancel]").addEventListener("click", redraw);
    cell.querySelector("[data-note-save]").addEventListener("click", async () => {
      const msg = cell.querySelector(".note-msg");
      msg.className = "note-msg"; msg.textContent = "Saving…";
      try {
        notes[id] = await api("PUT", `/api/sessions/${id}/note`, { text: box.value });
        redraw();
      } catch (err) { msg.className = "note-msg error-text"; msg.textContent = err.message; }
    });
  }));
}

/** The dose panel: totals, per exercise kind and per week, and how it is counted. */
export function doseSectionHtml(dose) {
  if (!dose) return html`<p class="error-text">The dose could not be loaded.</p>`;
  const t = dose.total;
  if (!t.runs) return html`<p class="muted" id="dose-none">No exercise in an ended session yet: the dose shows here once one has run.</p>`;
  const rows = (list, first) => list.map((d) => html`<tr>${first(d)}<td class="num">${d.repetitions}</td>
    <td class="num">${min(d.exercise_time_s)}</td><td class="num">${min(d.active_time_s)}</td><td class="num">${min(d.assisted_time_s)}</td></tr>`);
  return html`
    <p id="dose-total"><strong>${t.repetitions} repetitions</strong> in ${dose.sessions.length} session${dose.sessions.length === 1 ? "" : "s"}:
      exercise time ${min(t.exercise_time_s)}, moving ${min(t.active_time_s)}, assisted ${min(t.assisted_time_s)}.</p>
    <div class="grid">
      <table aria-label="dose per exercise kind"><thead><tr><th>Exercise</th><th>Repetitions</th><th>Exercise time</th><th>Moving</th><th>Assisted</th></tr></thead>
        <tbody id="dose-kinds">${rows(dose.by_kind, (d) => html`<td>${KIND_TEXT[d.kind] || d.kind}</td>`)}</tbody></table>
      <table aria-label="dose per week"><thead><tr><th>Week of</th><th>Repetitions</th><th>Exercise time</th><th>Moving</th><th>Assisted</th></tr></thead>
        <tbody id="dose-weeks">${rows(dose.by_week, (d) => html`<td>${new Date(`${d.week_start}T00:00:00Z`).toLocaleDateString(undefined, { timeZone: "UTC" })} (${d.sessions} session${d.sessions === 1 ? "" : "s"})</td>`)}</tbody></table>
    </div>
    <p class="muted small" id="dose-method">How it is counted: ${dose.method}</p>`;
}

const isoDay = (d) => d.toISOString().slice(0, 10);

/** The report panel: a date range and the download link. */
export function reportSectionHtml(patientId, code) {
  const today = new Date();
  const from = new Date(today.getTime() - 30 * 86400e3);
  return html`
    <div class="row">
      <label for="rp-from">From<input id="rp-from" type="date" value="${isoDay(from)}"></label>
      <label for="rp-to">To<input id="rp-to" type="date" value="${isoDay(today)}"></label>
      <a class="button" id="rp-download" data-patient="${patientId}" data-code="${code}" download>Download report (PDF)</a>
    </div>
    <p class="muted small">Prescriptions over time, dose, measures with their trends, session notes and the
      workspace limits, for the sessions that started in the range (days in UTC).</p>
    <p id="rp-msg" role="status"></p>`;
}

/** Keep the download link in step with the chosen range; refuse a reversed range. */
export function mountReport(root) {
  const $ = (x) => root.querySelector(`#${x}`);
  const link = $("rp-download");
  const update = () => {
    const from = $("rp-from").value, to = $("rp-to").value;
    const bad = from && to && to < from;
    $("rp-msg").className = bad ? "error-text" : "";
    $("rp-msg").textContent = bad ? "The range ends before it starts." : "";
    link.toggleAttribute("aria-disabled", Boolean(bad));
    const q = new URLSearchParams();
    if (from) q.set("date_from", from);
    if (to) q.set("date_to", to);
    link.href = `/api/patients/${link.dataset.patient}/report.pdf?${q}`;
    link.download = `report-${link.dataset.code}-${from || "start"}-${to || "today"}.pdf`;
  };
  $("rp-from").addEventListener("change", update);
  $("rp-to").addEventListener("change", update);
  link.addEventListener("click", (ev) => { if (link.hasAttribute("aria-disabled")) ev.preventDefault(); });
  update();
}
