// Patients: list with search, create and edit (pseudonymous code, side, notes, caps).

import { get, patch, post } from "./api.js";
import { html, setHtml } from "./html.js";
import { fmt } from "./units.js";

const SIDES = ["left", "right", "both", "none"];

function capsText(caps) {
  const parts = [];
  if (caps.k_max_n_per_m) parts.push(`≤ ${fmt(caps.k_max_n_per_m, 0)} N/m`);
  if (caps.force_max_n) parts.push(`≤ ${fmt(caps.force_max_n, 0)} N`);
  return parts.length ? parts.join(", ") : "clinic limits";
}

export function patientForm(prefix, p = null) {
  const caps = p?.caps || {};
  return html`
    <div class="row">
      <label for="${prefix}-side">Affected side<select id="${prefix}-side">
        ${SIDES.map((s) => html`<option value="${s}" ${p?.affected_side === s ? "selected" : ""}>${s}</option>`)}
      </select></label>
      <label for="${prefix}-kmax">Max stiffness <span class="unit">(N/m, empty = clinic limit)</span>
        <input id="${prefix}-kmax" type="number" min="1" value="${caps.k_max_n_per_m ?? ""}"></label>
      <label for="${prefix}-fmax">Max force <span class="unit">(N, empty = clinic limit)</span>
        <input id="${prefix}-fmax" type="number" min="1" value="${caps.force_max_n ?? ""}"></label>
    </div>
    <div class="row">
      <label for="${prefix}-notes">Notes (no names or other identifying details)
        <textarea id="${prefix}-notes">${p?.notes ?? ""}</textarea></label>
    </div>`;
}

export function readPatientForm(root, prefix) {
  const num = (id) => {
    const v = root.querySelector(`#${prefix}-${id}`).value.trim();
    return v === "" ? null : Number(v);
  };
  return {
    affected_side: root.querySelector(`#${prefix}-side`).value,
    notes: root.querySelector(`#${prefix}-notes`).value,
    caps: { k_max_n_per_m: num("kmax"), force_max_n: num("fmax") },
  };
}

export async function renderPatients(root, { canEdit }) {
  setHtml(root, html`
  <h1>Patients</h1>
  <section class="panel">
    <div class="row">
      <label for="pt-search">Search by code or notes<input id="pt-search" type="search" placeholder="e.g. P-7F3A"></label>
      ${canEdit && html`<button id="pt-new" type="button">New patient</button>`}
    </div>
    <div id="pt-create" hidden class="panel">
      <h2>New patient</h2>
      <p class="muted">A pseudonymous code is given automatically.</p>
      ${patientForm("new")}
      <div class="row"><button id="pt-save" type="button">Create patient</button>
        <button id="pt-cancel" type="button" class="secondary">Cancel</button></div>
      <p id="pt-msg" role="status"></p>
    </div>
  </section>
  <section class="panel">
    <table aria-label="patients"><thead><tr><th>Code</th><th>Side</th><th>Caps</th><th>Notes</th><th>Created</th></tr></thead>
    <tbody id="pt-rows"><tr><td colspan="5">Loading…</td></tr></tbody></table>
  </section>`);
  const $ = (id) => root.querySelector(`#${id}`);
  let patients = [];
  const draw = () => {
    if (!$("pt-rows")) return; // the page changed while the list was loading
    const q = $("pt-search").value.trim().toLowerCase();
    const rows = patients.filter((p) => !q || p.code.toLowerCase().includes(q) || (p.notes || "").toLowerCase().includes(q));
    setHtml($("pt-rows"), html`${rows.length ? rows.map((p) => html`
      <tr class="clickable" tabindex="0" data-id="${p.id}">
        <td><a href="#/patients/${p.id}">${p.code}</a></td><td>${p.affected_side}</td>
        <td>${capsText(p.caps)}</td><td>${(p.notes || "").slice(0, 60)}</td>
        <td>${new Date(p.created_at).toLocaleDateString()}</td></tr>`)
      : html`<tr><td colspan="5" class="muted">No patients${q ? " match this search" : " yet"}.</td></tr>`}`);
    $("pt-rows").querySelectorAll("tr[data-id]").forEach((tr) => {
      const go = () => { location.hash = `#/patients/${tr.dataset.id}`; };
      tr.addEventListener("click", go);
      tr.addEventListener("keydown", (e) => { if (e.key === "Enter") go(); });
    });
  };
  $("pt-search").addEventListener("input", draw);
  if (canEdit) {
    $("pt-new").addEventListener("click", () => { $("pt-create").hidden = false; $("new-side").focus(); });
    $("pt-cancel").addEventListener("click", () => { $("pt-create").hidden = true; });
    $("pt-save").addEventListener("click", async () => {
      const msg = $("pt-msg");
      msg.className = ""; msg.textContent = "Saving…";
      try {
        const p = await post("/api/patients", readPatientForm(root, "new"));
        location.hash = `#/patients/${p.id}`;
      } catch (err) { msg.className = "error-text"; msg.textContent = err.message; }
    });
  }
  try {
    patients = await get("/api/patients");
    draw();
  } catch (err) {
    if (!$("pt-rows")) return;
    setHtml($("pt-rows"), html`<tr><td colspan="5" class="error-text">${err.message}</td></tr>`);
  }
}

export async function savePatient(id, body) { return patch(`/api/patients/${id}`, body); }
export { capsText };
