// Accounts: the administrator's user management (create, deactivate, reset a password, a
// user's API tokens and their revocation) and everyone's own password change. A password set
// by someone else (the first start's printed one, a reset) must be replaced before anything
// else: the service refuses every other request until then, and the router shows only the
// password form.

import { del, get, patch, post } from "./api.js";
import { html, setHtml } from "./html.js";

const MIN_PASSWORD = 12;
const ROLE_WORDS = { admin: "administrator", therapist: "therapist", researcher: "researcher" };
const SCOPE_WORDS = { read: "read", write: "change data", control: "drive the robot" };
const ACTION_WORDS = {
  "auth.login": "logged in",
  "auth.logout": "logged out",
  "user.create": "created an account",
  "user.update": "changed an account",
  "user.password_change": "changed their own password",
  "api_token.create": "created an API token",
  "api_token.revoke": "revoked an API token",
  "api_token.revoke_all": "revoked all API tokens of an account",
  "access.denied": "was refused access",
};

const day = (iso) => new Date(iso).toLocaleDateString();
const dayTime = (iso) => new Date(iso).toLocaleString([], { dateStyle: "medium", timeStyle: "short" });

/** Why a new password is not acceptable, or "" (the service checks the same). */
function passwordProblem(pw, repeat) {
  if (pw.length < MIN_PASSWORD) return `The new password needs at least ${MIN_PASSWORD} characters.`;
  if (repeat !== undefined && pw !== repeat) return "The two new passwords differ.";
  return "";
}

/** Change one's own password. `forced`: the first log-in with a password someone else set. */
export function renderPasswordChange(root, { forced = false, username = "", onDone = () => {} } = {}) {
  setHtml(root, html`
  <section class="panel login" aria-labelledby="pw-title">
    <h1 id="pw-title">${forced ? "Choose your own password" : "Change my password"}</h1>
    ${forced && html`<p id="pw-forced" role="alert">Your password was given to you by someone else
      (at the first start or by an administrator). Choose one only you know; nothing else can be
      done until then.</p>`}
    <form id="pw-form" novalidate>
      <input type="text" name="username" autocomplete="username" value="${username}" hidden>
      <label for="pw-current">Current password<input id="pw-current" type="password" autocomplete="current-password" required></label>
      <label for="pw-new">New password <span class="unit">(at least ${MIN_PASSWORD} characters)</span>
        <input id="pw-new" type="password" autocomplete="new-password" minlength="${MIN_PASSWORD}" required></label>
      <label for="pw-repeat">New password again<input id="pw-repeat" type="password" autocomplete="new-password" required></label>
      <button type="submit" id="pw-go">Change password</button>
      <p id="pw-msg" role="status"></p>
    </form>
  </section>`);
  const $ = (id) => root.querySelector(`#${id}`);
  $("pw-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const msg = $("pw-msg");
    msg.className = "error-text";
    const current = $("pw-current").value;
    if (!current) { msg.textContent = "Enter your current password."; return; }
    const problem = passwordProblem($("pw-new").value, $("pw-repeat").value);
    if (problem) { msg.textContent = problem; return; }
    try {
      await post("/api/auth/password", { current_password: current, new_password: $("pw-new").value });
    } catch (err) {
      msg.textContent = sentence(err.message);
      return;
    }
    for (const id of ["pw-current", "pw-new", "pw-repeat"]) $(id).value = "";
    msg.className = "";
    msg.textContent = "Your password has been changed. Your other log-ins have ended.";
    onDone();
  });
  $("pw-current").focus();
}

/** A service message as a sentence (a capital first letter, a full stop). */
function sentence(text) {
  const t = String(text || "").trim();
  if (!t) return "";
  const s = t[0].toUpperCase() + t.slice(1);
  return /[.!?]$/.test(s) ? s : `${s}.`;
}

function userRow(u, me) {
  const self = u.id === me.id;
  return html`
  <tr data-user="${u.id}" data-name="${u.username}">
    <td><strong>${u.username}</strong>${self && html` <span class="muted">(you)</span>`}</td>
    <td>${ROLE_WORDS[u.role] || u.role}</td>
    <td>${u.active ? html`<span class="badge ok">active</span>` : html`<span class="badge bad">deactivated</span>`}
      ${u.password_change_required && html`<br><span class="small muted">must choose a new password</span>`}</td>
    <td>${day(u.created_at)}</td>
    <td class="actions">
      ${!self && html`<button type="button" class="secondary" data-act="${u.active ? "deactivate" : "activate"}">${u.active ? "Deactivate" : "Reactivate"}</button>`}
      <button type="button" class="secondary" data-act="reset">Reset password</button>
      <button type="button" class="secondary" data-act="tokens">API tokens</button>
    </td>
  </tr>
  <tr class="detail" data-detail="${u.id}" hidden><td colspan="5"></td></tr>`;
}

function tokenState(t) {
  if (t.revoked) return html`<span class="badge bad">revoked</span>`;
  if (new Date(t.expires_at) <= new Date()) return html`<span class="badge warn">expired</span>`;
  return html`<span class="badge ok">valid</span>`;
}

/** The administrator's home: every account, a form for a new one, recent account activity. */
export async function renderUsers(root, { me }) {
  setHtml(root, html`
  <h1>Users</h1>
  <section class="panel" aria-labelledby="nu-title">
    <h2 id="nu-title">New account</h2>
    <form id="nu-form" class="row" novalidate>
      <label for="nu-name">User name <span class="unit">(3–64 letters, digits, . _ -)</span>
        <input id="nu-name" autocomplete="off" required></label>
      <label for="nu-role">Role<select id="nu-role">
        <option value="therapist">therapist (own patients, sessions)</option>
        <option value="researcher">researcher (reads pseudonymised data)</option>
        <option value="admin">administrator (accounts only)</option>
      </select></label>
      <label for="nu-pass">Temporary password <span class="unit">(at least ${MIN_PASSWORD} characters)</span>
        <input id="nu-pass" type="text" autocomplete="off" required></label>
      <label class="check" for="nu-force"><input id="nu-force" type="checkbox" checked> must choose their own at the first log-in</label>
      <button type="submit" id="nu-go">Create account</button>
    </form>
    <p id="nu-msg" role="status"></p>
  </section>
  <section class="panel" aria-labelledby="us-title">
    <h2 id="us-title">Accounts</h2>
    <p id="us-msg" role="status"></p>
    <div class="table-wrap"><table aria-label="users"><thead><tr><th>User name</th><th>Role</th><th>Status</th><th>Created</th><th>Actions</th></tr></thead>
      <tbody id="us-rows"><tr><td colspan="5">Loading…</td></tr></tbody></table></div>
  </section>
  <section class="panel" aria-labelledby="au-title">
    <h2 id="au-title">Recent account activity</h2>
    <ol class="events" id="au-list"><li class="muted">Loading…</li></ol>
  </section>`);
  const $ = (id) => root.querySelector(`#${id}`);
  let users = [];

  const say = (id, text, error = false) => { $(id).className = error ? "error-text" : ""; $(id).textContent = text; };

  async function loadActivity() {
    let rows;
    try { rows = await get("/api/audit?limit=200"); } catch (err) { say("us-msg", sentence(err.message), true); return; }
    const names = new Map(users.map((u) => [`user ${u.id}`, u.username]));
    const about = (a) => {
      if (a.target === `user ${a.actor_id}`) return null; // one's own password
      const target = a.from_value?.user ? `user ${a.from_value.user}` : a.target;
      return names.get(target) || null;
    };
    const shown = rows.filter((a) => ACTION_WORDS[a.action] && a.action !== "auth.login" && a.action !== "auth.logout").slice(0, 15);
    setHtml($("au-list"), html`${shown.length ? shown.map((a) => html`<li>
      <time datetime="${a.at}">${dayTime(a.at)}</time>
      <span><strong>${a.actor}</strong> ${ACTION_WORDS[a.action]}${about(a) && html`: ${about(a)}`}${a.outcome !== "ok" && html` <span class="badge bad">${a.outcome}</span>`}</span></li>`)
      : html`<li class="muted">Nothing yet.</li>`}`);
  }

  async function load() {
    try { users = await get("/api/users"); } catch (err) { say("us-msg", sentence(err.message), true); return; }
    setHtml($("us-rows"), html`${users.map((u) => userRow(u, me))}`);
    $("us-rows").querySelectorAll("tr[data-user]").forEach((tr) => {
      tr.querySelectorAll("button[data-act]").forEach((b) => b.addEventListener("click", () => act(tr, b.dataset.act)));
    });
    await loadActivity();
  }

  function detailCell(tr) {
    const row = $("us-rows").querySelector(`tr[data-detail="${tr.dataset.user}"]`);
    row.hidden = false;
    return row.firstElementChild;
  }

  async function act(tr, what) {
    const id = tr.dataset.user, name = tr.dataset.name;
    if (what === "deactivate" || what === "activate") {
      const active = what === "activate";
      try {
        await patch(`/api/users/${id}`, { active });
        say("us-msg", active ? `${name} can log in again.` : `${name} is deactivated: their log-ins and API tokens have ended.`);
      } catch (err) { say("us-msg", sentence(err.message), true); return; }
      await load();
    } else if (what === "reset") {
      const cell = detailCell(tr);
      setHtml(cell, html`<form class="row reset-form" novalidate>
        <label>New temporary password for ${name} <span class="unit">(at least ${MIN_PASSWORD} characters)</span>
          <input type="text" class="reset-pass" autocomplete="off"></label>
        <button type="submit">Set password</button>
        <button type="button" class="secondary reset-cancel">Cancel</button>
        <p class="small muted">${name} must choose their own at the next log-in; their log-ins and API tokens end now.</p>
        <p class="reset-msg error-text" role="alert"></p></form>`);
      const form = cell.querySelector("form");
      cell.querySelector(".reset-cancel").addEventListener("click", () => { cell.parentElement.hidden = true; });
      form.addEventListener("submit", async (ev) => {
        ev.preventDefault();
        const pw = cell.querySelector(".reset-pass").value;
        const problem = passwordProblem(pw);
        if (problem) { cell.querySelector(".reset-msg").textContent = problem; return; }
        try {
          await patch(`/api/users/${id}`, { password: pw, password_change_required: true });
        } catch (err) { cell.querySelector(".reset-msg").textContent = sentence(err.message); return; }
        say("us-msg", `The password of ${name} has been reset. Give it to them in person.`);
        await load();
      });
      cell.querySelector(".reset-pass").focus();
    } else if (what === "tokens") {
      await showTokens(tr, detailCell(tr));
    }
  }

  async function showTokens(tr, cell) {
    const id = tr.dataset.user, name = tr.dataset.name;
    let tokens;
    try { tokens = await get(`/api/users/${id}/api-tokens`); } catch (err) { setHtml(cell, html`<p class="error-text">${sentence(err.message)}</p>`); return; }
    const live = tokens.filter((t) => !t.revoked && new Date(t.expires_at) > new Date());
    setHtml(cell, html`<div class="tokens">
      <h3 class="small">API tokens of ${name} <span class="muted">(for scripts; they can never arm the robot)</span></h3>
      ${tokens.length ? html`<table aria-label="API tokens of ${name}"><thead><tr><th>Name</th><th>May</th><th>Created</th><th>Expires</th><th>Status</th><th></th></tr></thead><tbody>
        ${tokens.map((t) => html`<tr data-token="${t.id}"><td>${t.name}</td><td>${t.scopes.map((s) => SCOPE_WORDS[s] || s).join(", ")}</td>
          <td>${day(t.created_at)}</td><td>${day(t.expires_at)}</td><td>${tokenState(t)}</td>
          <td>${!t.revoked && html`<button type="button" class="secondary" data-revoke="${t.id}">Revoke</button>`}</td></tr>`)}
        </tbody></table>` : html`<p class="muted">${name} has no API tokens.</p>`}
      <div class="row">${live.length > 1 && html`<button type="button" class="danger tok-all">Revoke all ${live.length}</button>`}
        <button type="button" class="secondary tok-close">Close</button></div>
      <p class="tok-msg" role="status"></p></div>`);
    cell.querySelector(".tok-close").addEventListener("click", () => { cell.parentElement.hidden = true; });
    cell.querySelectorAll("button[data-revoke]").forEach((b) => b.addEventListener("click", async () => {
      try { await del(`/api/users/${id}/api-tokens/${b.dataset.revoke}`); } catch (err) {
        cell.querySelector(".tok-msg").textContent = sentence(err.message); return;
      }
      await showTokens(tr, cell);
      cell.querySelector(".tok-msg").textContent = "The token has been revoked: it stops working at once.";
      await loadActivity();
    }));
    cell.querySelector(".tok-all")?.addEventListener("click", async () => {
      try { await del(`/api/users/${id}/api-tokens`); } catch (err) {
        cell.querySelector(".tok-msg").textContent = sentence(err.message); return;
      }
      await showTokens(tr, cell);
      cell.querySelector(".tok-msg").textContent = "Every token has been revoked.";
      await loadActivity();
    });
  }

  $("nu-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const username = $("nu-name").value.trim();
    const password = $("nu-pass").value;
    if (!/^[A-Za-z0-9_.-]{3,64}$/.test(username)) {
      say("nu-msg", "A user name has 3 to 64 characters: letters, digits, dot, underscore or hyphen.", true); return;
    }
    const problem = passwordProblem(password);
    if (problem) { say("nu-msg", problem.replace("new password", "temporary password"), true); return; }
    try {
      await post("/api/users", { username, password, role: $("nu-role").value, password_change_required: $("nu-force").checked });
    } catch (err) { say("nu-msg", sentence(err.message), true); return; }
    $("nu-name").value = ""; $("nu-pass").value = "";
    say("nu-msg", `Account ${username} created (${ROLE_WORDS[$("nu-role").value]}).`);
    await load();
  });

  await load();
}
