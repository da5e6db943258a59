// One patient: details and caps, prescriptions (versioned), the editor, and starting a session.

import { get, post } from "./api.js";
import { renderEditor } from "./editor.js";
import { html, setHtml } from "./html.js";
import { capsText, patientForm, readPatientForm, savePatient } from "./patients.js";
import { fmt, mToCm, radToDeg } from "./units.js";

function describeRx(rx) {
  const r = rx.request;
  const target = r.ellipse
    ? `ellipse ${fmt(r.ellipse.k_major_n_per_m, 0)} × ${fmt(r.ellipse.k_minor_n_per_m, 0)} N/m at ${fmt(radToDeg(r.ellipse.angle_rad), 0)}°`
    : `k_x ${fmt(r.kx_n_per_m, 0)} N/m, k_y ${fmt(r.ky_n_per_m, 0)} N/m${r.kxy_n_per_m ? `, k_xy ${fmt(r.kxy_n_per_m, 0)}` : ""}`;
  const p0 = rx.result && rx.result.p0_m;
  const where = p0
    ? `hand at (${fmt(mToCm(p0[0]), 1)}, ${fmt(mToCm(p0[1]), 1)}) cm`
    : `pose (${fmt(radToDeg(r.q_rad[0]), 0)}°, ${fmt(radToDeg(r.q_rad[1]), 0)}°)`;
  return `${target}; ${r.method}; ${where}`;
}

const STATUS_BADGE = { active: "ok", draft: "warn", retired: "" };

export async function renderPatient(root, id, { canEdit }) {
  setHtml(root, html`<p>Loading…</p>`);
  let patient;
  try {
    patient = await get(`/api/patients/${id}`);
  } catch (err) {
    setHtml(root, html`<h1>Patient</h1><p class="error-text">${err.message}</p>`);
    return;
  }
  setHtml(root, html`
  <h1>Patient ${patient.code}</h1>
  <p><a href="#/patients">← All patients</a> · <a href="#/patients/${id}/history" id="pt-history">Session history and progress</a> · <a href="#/patients/${id}/plans" id="pt-plans">Therapy plans</a></p>
  <div class="grid">
    <section class="panel" aria-labelledby="pi-title">
      <h2 id="pi-title">Details and caps</h2>
      <dl class="kv"><dt>code</dt><dd>${patient.code}</dd><dt>affected side</dt><dd>${patient.affected_side}</dd>
        <dt>caps</dt><dd id="pi-caps">${capsText(patient.caps)}</dd><dt>notes</dt><dd>${patient.notes ?? "(withheld)"}</dd></dl>
      ${canEdit && html`<details><summary>Edit details and caps</summary>${patientForm("ed", patient)}
        <button id="pi-save" type="button">Save changes</button><p id="pi-msg" role="status"></p></details>`}
    </section>
    <section class="panel" aria-labelledby="rx-title">
      <h2 id="rx-title">Prescriptions</h2>
      <table aria-label="prescriptions"><thead><tr><th>Version</th><th>Status</th><th>Target</th><th>Feasible</th><th>Saved</th><th></th></tr></thead>
      <tbody id="rx-rows"></tbody></table>
      <div class="row" style="margin-top:.8rem">
        ${canEdit && html`<button id="rx-start" type="button" disabled>Start a session with the active prescription</button>`}
      </div>
      <p id="rx-msg" role="status"></p>
    </section>
  </div>
  ${canEdit && html`<h2>New prescription version</h2><div id="rx-editor"></div>`}`);
  const $ = (x) => root.querySelector(`#${x}`);
  const rows = $("rx-rows");
  const gone = () => !rows.isConnected; // the page changed while a request was out
  let prescriptions = [];

  function showError(err) {
    if (gone()) return;
    $("rx-msg").className = "error-text"; $("rx-msg").textContent = err.message;
  }

  async function loadRx() {
    const list = await get(`/api/patients/${id}/prescriptions`);
    if (gone()) return;
    prescriptions = list;
    prescriptions.sort((a, b) => b.version - a.version);
    setHtml($("rx-rows"), html`${prescriptions.length ? prescriptions.map((rx) => html`
      <tr data-rx="${rx.id}"><td>v${rx.version}</td><td><span class="badge ${STATUS_BADGE[rx.status] ?? ""}">${rx.status}</span></td>
      <td>${describeRx(rx)}</td><td>${rx.feasible ? "yes" : html`<span class="error-text">no</span>`}</td>
      <td>${new Date(rx.created_at).toLocaleString()}${rx.created_by && html` by ${rx.created_by}`}</td>
      <td>${canEdit && rx.status === "draft" && rx.feasible && html`<button class="secondary" data-activate="${rx.id}" type="button">Activate</button>`}</td></tr>`)
      : html`<tr><td colspan="6" class="muted">No prescription yet.</td></tr>`}`);
    root.querySelectorAll("[data-activate]").forEach((b) => b.addEventListener("click", async () => {
      try { await post(`/api/prescriptions/${b.dataset.activate}/activate`); await loadRx(); }
      catch (err) { showError(err); }
    }));
    if (canEdit) $("rx-start").disabled = !prescriptions.some((p) => p.status === "active");
  }

  if (canEdit) {
    $("pi-save").addEventListener("click", async () => {
      const msg = $("pi-msg");
      try {
        const p = await savePatient(id, readPatientForm(root, "ed"));
        if (gone()) return;
        $("pi-caps").textContent = capsText(p.caps);
        msg.className = ""; msg.textContent = "Saved.";
      } catch (err) { msg.className = "error-text"; msg.textContent = err.message; }
    });
    $("rx-start").addEventListener("click", async () => {
      const active = prescriptions.find((p) => p.status === "active");
      const msg = $("rx-msg");
      if (!active) { // enabled only once the list is in; say so rather than fail on a race
        msg.className = "error-text"; msg.textContent = "This patient has no active prescription.";
        return;
      }
      try {
        const s = await post(`/api/patients/${id}/sessions`, { prescription_id: active.id });
        location.hash = `#/sessions/${s.id}`;
      } catch (err) { msg.className = "error-text"; msg.textContent = err.message; }
    });
    const latest = () => prescriptions.find((p) => p.status === "active") || prescriptions[0] || null;
    await loadRx().catch(showError);
    if (gone()) return;
    renderEditor($("rx-editor"), {
      initial: latest()?.request ?? null,
      patientId: id,
      onSave: async (request, { activate }) => {
        await post(`/api/patients/${id}/prescriptions`, { ...request, activate });
        await loadRx();
      },
    });
  } else {
    await loadRx().catch(showError);
  }
}
