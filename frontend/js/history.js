// A patient's session history: summary figures, a plot of each recording, and CSV download.

import { get } from "./api.js";
import { drawLinePlot } from "./draw.js";
import { esc } from "./patients.js";
import { fmt } from "./units.js";

function duration(s) {
  if (!s.started_at) return null;
  const end = s.ended_at ? new Date(s.ended_at) : new Date();
  return (end - new Date(s.started_at)) / 1000;
}

const BADGE = { ended: "ok", aborted: "bad", running: "warn", paused: "warn" };

export async function renderHistory(root, patientId) {
  root.innerHTML = `<p>Loading…</p>`;
  let patient, sessions;
  try {
    [patient, sessions] = await Promise.all([
      get(`/api/patients/${patientId}`), get(`/api/patients/${patientId}/sessions`),
    ]);
  } catch (err) {
    root.innerHTML = `<h1>History</h1><p class="error-text">${esc(err.message)}</p>`;
    return;
  }
  sessions.sort((a, b) => new Date(b.created_at) - new Date(a.created_at));
  const total = sessions.reduce((acc, s) => acc + (duration(s) || 0), 0);
  root.innerHTML = `
  <h1>History of ${esc(patient.code)}</h1>
  <p><a href="#/patients/${patientId}">← Patient</a></p>
  <section class="panel"><dl class="kv">
    <dt>sessions</dt><dd>${sessions.length}</dd>
    <dt>time on the robot</dt><dd>${fmt(total / 60, 1, "min")}</dd>
    <dt>aborted</dt><dd>${sessions.filter((s) => s.state === "aborted").length}</dd></dl></section>
  <section class="panel">
    <table aria-label="sessions"><thead><tr><th>Date</th><th>State</th><th>Duration</th><th>Samples</th><th>Notes</th><th>Recording</th></tr></thead>
    <tbody id="hs-rows">${sessions.length ? sessions.map((s) => `
      <tr data-session="${s.id}"><td>${new Date(s.created_at).toLocaleString()}</td>
      <td><span class="badge ${BADGE[s.state] || ""}">${esc(s.state)}</span>${s.interrupted ? ` <span class="badge bad">interrupted</span>` : ""}</td>
      <td class="num">${duration(s) === null ? "—" : fmt(duration(s), 0, "s")}</td>
      <td class="num">${s.recording_samples}</td>
      <td>${esc(s.abort_reason || "")}</td>
      <td><a href="/api/sessions/${s.id}/recording.csv" download data-csv="${s.id}">CSV</a>
        · <button class="secondary" type="button" data-plot="${s.id}">Plot</button>
        · <a href="#/sessions/${s.id}">Open</a></td></tr>`).join("")
      : `<tr><td colspan="6" class="muted">No sessions yet.</td></tr>`}</tbody></table>
  </section>
  <section class="panel" id="hs-plot-panel" hidden><h2 id="hs-plot-title">Recording</h2>
    <canvas id="hs-plot" style="height:260px" aria-label="recorded force over time"></canvas>
    <p id="hs-plot-msg" class="muted"></p></section>`;
  root.querySelectorAll("[data-plot]").forEach((b) => b.addEventListener("click", () => plot(root, b.dataset.plot)));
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
