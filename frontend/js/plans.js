// A patient's therapy plans: named lists of exercises, each with its dose per session (blocks),
// saved, changed (a new version) or archived. Sessions start a plan's next block with one click
// (plan_step.js). cm, cm/s, s and % in the inputs; SI in the requests.

import { get, post, put } from "./api.js";
import { html, setHtml } from "./html.js";
import { cmToM, mToCm, pctToShare, readNumber, shareToPct } from "./units.js";

const KIND_TEXT = { reach: "Reach to targets", trace: "Trace a path", free_exploration: "Free exploration" };
const MODE_TEXT = { assist_as_needed: "Assist-as-needed", passive: "Passive", active: "Active" };
const PATH_TEXT = { circle: "Circle", line: "Line (out and back)", figure_eight: "Figure eight" };

const DEFAULT_ITEM = {
  exercise: { kind: "reach", mode: "assist_as_needed", n_targets: 8, distance_m: 0.08, repetitions: 1,
    path: "circle", size_m: 0.06, speed_m_per_s: 0.05, laps: 1, duration_s: 60,
    assistance: { k_scale_min: 0.2, k_scale_max: 1.0 } },
  blocks: 3,
};

const num = (cls, label, unit, value, { min, max, step }) => html`
  <label>${label} <span class="unit">(${unit})</span>
    <input class="${cls}" type="number" inputmode="decimal" value="${value}" min="${min}" max="${max}" step="${step}"></label>`;

const round = (x, d = 2) => Number(Number(x).toFixed(d));

function itemHtml(item, i) {
  const e = { ...DEFAULT_ITEM.exercise, ...item.exercise };
  const a = { ...DEFAULT_ITEM.exercise.assistance, ...(e.assistance || {}) };
  return html`
  <fieldset class="ex-set pl-item" data-item="${i}"><legend>Exercise ${i + 1}</legend>
    <div class="row">
      <label>Exercise<select class="pl-kind">${Object.entries(KIND_TEXT).map(([v, t]) => html`<option value="${v}" ${v === e.kind && html`selected`}>${t}</option>`)}</select></label>
      <label>Mode<select class="pl-mode">${Object.entries(MODE_TEXT).map(([v, t]) => html`<option value="${v}" ${v === e.mode && html`selected`}>${t}</option>`)}</select></label>
      ${num("pl-blocks", "Blocks per session", "count", item.blocks ?? 1, { min: 1, max: 20, step: 1 })}
    </div>
    <div class="row pl-reach" ${e.kind !== "reach" && html`hidden`}>
      ${num("pl-n", "Number of targets", "1–32", e.n_targets, { min: 1, max: 32, step: 1 })}
      ${num("pl-dist", "Distance", "cm", round(mToCm(e.distance_m), 1), { min: 1, max: 30, step: 0.5 })}
      ${num("pl-reps", "Repetitions", "times each target", e.repetitions, { min: 1, max: 50, step: 1 })}
    </div>
    <div class="row pl-trace" ${e.kind !== "trace" && html`hidden`}>
      <label>Shape<select class="pl-path">${Object.entries(PATH_TEXT).map(([v, t]) => html`<option value="${v}" ${v === e.path && html`selected`}>${t}</option>`)}</select></label>
      ${num("pl-size", "Size", "cm", round(mToCm(e.size_m), 1), { min: 1, max: 30, step: 0.5 })}
      ${num("pl-speed", "Speed", "cm/s", round(mToCm(e.speed_m_per_s), 1), { min: 0.5, max: 50, step: 0.5 })}
      ${num("pl-laps", "Laps", "count", e.laps, { min: 1, max: 50, step: 1 })}
    </div>
    <div class="row pl-free" ${e.kind !== "free_exploration" && html`hidden`}>
      ${num("pl-dur", "Duration", "s", e.duration_s, { min: 5, max: 3600, step: 5 })}
    </div>
    <div class="row">
      ${num("pl-kmax", "Most help", "%", round(shareToPct(a.k_scale_max), 0), { min: 1, max: 100, step: 5 })}
      ${num("pl-kmin", "Least help", "%", round(shareToPct(a.k_scale_min), 0), { min: 0, max: 100, step: 5 })}
      <button type="button" class="secondary pl-remove">Remove this exercise</button>
    </div>
  </fieldset>`;
}

function readItem(box, i) {
  const q = (c) => box.querySelector(`.${c}`);
  const n = (c, label) => {
    const input = q(c);
    const v = readNumber(input);
    if (!Number.isFinite(v)) throw new Error(`Exercise ${i + 1}: enter a number for “${label}”.`);
    const lo = Number(input.min), hi = Number(input.max);
    if (v < lo || v > hi) throw new Error(`Exercise ${i + 1}: “${label}” must be from ${lo} to ${hi}.`);
    return v;
  };
  const kind = q("pl-kind").value;
  const exercise = {
    kind, mode: q("pl-mode").value,
    assistance: { k_scale_max: pctToShare(n("pl-kmax", "Most help")), k_scale_min: pctToShare(n("pl-kmin", "Least help")) },
  };
  if (kind === "reach") {
    Object.assign(exercise, { n_targets: n("pl-n", "Number of targets"), distance_m: cmToM(n("pl-dist", "Distance")),
      repetitions: n("pl-reps", "Repetitions") });
  } else if (kind === "trace") {
    Object.assign(exercise, { path: q("pl-path").value, size_m: cmToM(n("pl-size", "Size")),
      speed_m_per_s: cmToM(n("pl-speed", "Speed")), laps: n("pl-laps", "Laps") });
  } else {
    exercise.duration_s = n("pl-dur", "Duration");
  }
  return { exercise, blocks: n("pl-blocks", "Blocks per session") };
}

export async function renderPlans(root, patientId, { canEdit }) {
  setHtml(root, html`<p>Loading…</p>`);
  let patient;
  try { patient = await get(`/api/patients/${patientId}`); } catch (err) {
    setHtml(root, html`<h1>Therapy plans</h1><p class="error-text">${err.message}</p>`);
    return;
  }
  setHtml(root, html`
  <h1>Therapy plans of ${patient.code}</h1>
  <p><a href="#/patients/${patientId}">← Patient</a> · <a href="#/patients/${patientId}/history">History</a></p>
  <p class="muted">A plan is a list of exercises with how many blocks of each to do in every session.
    In a session, “Start next in plan” runs the next block exactly as saved here.</p>
  <section class="panel" aria-labelledby="pl-list-title"><h2 id="pl-list-title">Saved plans</h2>
    <div id="pl-list"><p class="muted">Loading…</p></div></section>
  ${canEdit && html`<section class="panel" aria-labelledby="pl-form-title"><h2 id="pl-form-title">New plan</h2>
    <form id="pl-form" novalidate>
      <label for="pl-name">Name<input id="pl-name" type="text" maxlength="100" value="" placeholder="e.g. Reaching, weeks 1–2"></label>
      <div id="pl-items"></div>
      <div class="row"><button type="button" class="secondary" id="pl-add">Add an exercise</button>
        <button type="button" id="pl-save">Save plan</button>
        <button type="button" class="secondary" id="pl-cancel" hidden>Cancel the change</button></div>
      <p id="pl-msg" role="status" aria-live="polite"></p>
    </form></section>`}`);
  const $ = (x) => root.querySelector(`#${x}`);
  const list = $("pl-list");
  let plans = [];
  let editing = null; // the plan being changed, or null for a new one
  let items = [structuredClone(DEFAULT_ITEM)];

  function setMsg(text, isError = false) {
    if (!list.isConnected) return;
    $("pl-msg").className = isError ? "error-text" : "";
    $("pl-msg").textContent = text;
  }

  function drawList() {
    setHtml(list, plans.length ? html`${plans.map((p) => html`
      <article class="plan" data-plan="${p.id}">
        <h3>${p.name} <span class="badge ${p.archived ? "" : "ok"}">${p.archived ? "archived" : "active"}</span>
          <span class="muted small">version ${p.version}, saved ${new Date(p.updated_at).toLocaleDateString()}${p.created_by ? ` by ${p.created_by}` : ""}</span></h3>
        <ol>${p.items.map((it) => html`<li data-plan-item="${it.index}"><strong>${it.blocks} block${it.blocks === 1 ? "" : "s"}</strong> of: ${it.description}</li>`)}</ol>
        ${canEdit && html`<div class="row"><button type="button" class="secondary" data-edit="${p.id}">Change</button>
          ${!p.archived && html`<button type="button" class="secondary" data-archive="${p.id}">Archive</button>`}</div>`}
      </article>`)}` : html`<p class="muted" id="pl-none">No plan yet.</p>`);
    list.querySelectorAll("[data-edit]").forEach((b) => b.addEventListener("click", () => startEdit(b.dataset.edit)));
    list.querySelectorAll("[data-archive]").forEach((b) => b.addEventListener("click", () => archive(b.dataset.archive)));
  }

  async function load() {
    try { plans = await get(`/api/patients/${patientId}/plans`); } catch (err) {
      setHtml(list, html`<p class="error-text">${err.message}</p>`); return;
    }
    if (list.isConnected) drawList();
  }

  function readAll() { return [...$("pl-items").querySelectorAll(".pl-item")].map((box, i) => readItem(box, i)); }

  function drawItems() {
    setHtml($("pl-items"), html`${items.map((it, i) => itemHtml(it, i))}`);
    $("pl-items").querySelectorAll(".pl-item").forEach((box, i) => {
      box.querySelector(".pl-kind").addEventListener("change", (ev) => {
        const k = ev.target.value;
        box.querySelector(".pl-reach").hidden = k !== "reach";
        box.querySelector(".pl-trace").hidden = k !== "trace";
        box.querySelector(".pl-free").hidden = k !== "free_exploration";
      });
      box.querySelector(".pl-remove").addEventListener("click", () => {
        try { items = readAll(); } catch { /* keep what was there */ }
        items.splice(i, 1);
        if (!items.length) items = [structuredClone(DEFAULT_ITEM)];
        drawItems();
      });
    });
  }

  function startEdit(id) {
    const p = plans.find((x) => x.id === id);
    if (!p) return;
    editing = p;
    items = p.items.map((it) => ({ exercise: it.exercise, blocks: it.blocks }));
    $("pl-name").value = p.name;
    $("pl-form-title").textContent = `Change “${p.name}” (saved as version ${p.version + 1})`;
    $("pl-cancel").hidden = false;
    drawItems();
    setMsg("");
    $("pl-name").focus();
  }

  function resetForm() {
    editing = null;
    items = [structuredClone(DEFAULT_ITEM)];
    $("pl-name").value = "";
    $("pl-form-title").textContent = "New plan";
    $("pl-cancel").hidden = true;
    drawItems();
  }

  async function archive(id) {
    try { await post(`/api/plans/${id}/archive`); await load(); } catch (err) { setMsg(err.message, true); }
  }

  if (canEdit) {
    $("pl-form").addEventListener("submit", (ev) => ev.preventDefault());
    $("pl-add").addEventListener("click", () => {
      try { items = readAll(); } catch { /* keep */ }
      items.push(structuredClone(DEFAULT_ITEM));
      drawItems();
    });
    $("pl-cancel").addEventListener("click", () => { resetForm(); setMsg(""); });
    $("pl-save").addEventListener("click", async () => {
      const name = $("pl-name").value.trim();
      if (!name) { setMsg("Give the plan a name.", true); return; }
      let body;
      try { body = { name, items: readAll() }; } catch (err) { setMsg(err.message, true); return; }
      setMsg("Saving…");
      try {
        const saved = editing ? await put(`/api/plans/${editing.id}`, body) : await post(`/api/patients/${patientId}/plans`, body);
        resetForm();
        setMsg(`Saved “${saved.name}” (version ${saved.version}).`);
        await load();
      } catch (err) { setMsg(err.message, true); }
    });
    drawItems();
  }
  await load();
}
