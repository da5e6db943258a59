// Log in and out. The token lives only in an HttpOnly cookie: nothing sensitive is kept in
// browser storage, and an expired session sends the user back to the login page.

import { api, get, post, setUnauthorizedHandler } from "./api.js";
import { html, setHtml } from "./html.js";

let me = null;

export function currentUser() { return me; }

export async function loadMe() {
  try {
    me = await api("GET", "/api/auth/me", undefined, { allow401: true });
  } catch {
    me = null;
  }
  return me;
}

export async function login(username, password) {
  await api("POST", "/api/auth/token", { username, password }, { form: true, allow401: true });
  return loadMe();
}

export async function logout() {
  try { await post("/api/auth/logout"); } catch { /* already logged out */ }
  me = null;
  location.hash = "#/login";
}

export function installExpiryRedirect(onExpired) {
  setUnauthorizedHandler(() => {
    me = null;
    onExpired();
  });
}

export function renderLogin(root, { onDone, expired = false }) {
  setHtml(root, html`
  <section class="panel login" aria-labelledby="login-title">
    <h1 id="login-title">Log in</h1>
    ${expired && html`<p class="error-text" role="alert">Your session has ended. Please log in again.</p>`}
    <form id="login-form" novalidate>
      <label for="login-user">User name<input id="login-user" name="username" autocomplete="username" required></label>
      <label for="login-pass">Password<input id="login-pass" name="password" type="password" autocomplete="current-password" required></label>
      <button type="submit" id="login-go">Log in</button>
      <p id="login-msg" class="error-text" role="alert"></p>
    </form>
  </section>`);
  const form = root.querySelector("#login-form");
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const msg = root.querySelector("#login-msg");
    msg.textContent = "";
    const u = root.querySelector("#login-user").value.trim();
    const p = root.querySelector("#login-pass").value;
    if (!u || !p) { msg.textContent = "Enter your user name and password."; return; }
    try {
      await login(u, p);
      root.querySelector("#login-pass").value = "";
      onDone();
    } catch (err) {
      msg.textContent = err.message;
    }
  });
  root.querySelector("#login-user").focus();
}

export { get };
