// Entry point: a small hash router. Pages render into <main id="view">.

import { renderPasswordChange, renderUsers } from "./accounts.js";
import { currentUser, installExpiryRedirect, loadMe, logout, renderLogin } from "./auth.js";
import { renderEditor } from "./editor.js";
import { renderHistory } from "./history.js";
import { html, setHtml } from "./html.js";
import { renderMaps } from "./maps.js";
import { renderPatient } from "./patient.js";
import { renderPatients } from "./patients.js";
import { renderPlans } from "./plans.js";
import { leaveSession, renderSession } from "./session.js";
import { leaveValidation, renderValidation } from "./validation.js";

const view = document.getElementById("view");
const nav = document.getElementById("nav");
const who = document.getElementById("who");
let expired = false;

const canEdit = () => currentUser()?.role === "therapist";
// The administrator manages accounts (the service refuses them clinical data).
const home = () => (currentUser()?.role === "admin" ? "#/users" : "#/patients");

const routes = [
  { path: /^#\/login$/, title: "Log in", open: true, render: () => renderLogin(view, {
      expired, onDone: () => { expired = false; location.hash = home(); } }) },
  { path: /^#\/users$/, title: "Users", render: () => renderUsers(view, { me: currentUser() }) },
  { path: /^#\/account$/, title: "My password", render: () => renderPasswordChange(view, { username: currentUser().username }) },
  { path: /^#\/patients$/, title: "Patients", render: () => renderPatients(view, { canEdit: canEdit() }) },
  { path: /^#\/patients\/([0-9a-f-]+)$/, title: "Patient", render: (m) => renderPatient(view, m[1], { canEdit: canEdit() }) },
  { path: /^#\/patients\/([0-9a-f-]+)\/history$/, title: "History", render: (m) => renderHistory(view, m[1], { canEdit: canEdit() }) },
  { path: /^#\/patients\/([0-9a-f-]+)\/plans$/, title: "Therapy plans", render: (m) => renderPlans(view, m[1], { canEdit: canEdit() }) },
  { path: /^#\/sessions\/([0-9a-f-]+)$/, title: "Session", render: (m) => renderSession(view, m[1], { canControl: canEdit() }) },
  { path: /^#\/maps$/, title: "Maps", render: () => renderMaps(view) },
  { path: /^#\/validation$/, title: "Validation", render: () => renderValidation(view) },
  { path: /^#\/calculator$/, title: "Calculator", render: () => {
      setHtml(view, html`<h1>Stiffness calculator</h1><p class="muted">Try a prescription without a patient: nothing is saved.</p><div id="calc"></div>`);
      renderEditor(view.querySelector("#calc"));
    } },
];

function drawChrome(hash) {
  const me = currentUser();
  const first = me?.role === "admin" ? ["#/users", "Users"] : ["#/patients", "Patients"];
  const links = me && !me.password_change_required
    ? [first, ["#/calculator", "Calculator"], ["#/maps", "Maps"], ["#/validation", "Validation"]] : [];
  setHtml(nav, html`${links.map(([h, t]) => html`<a href="${h}" ${hash.startsWith(h) && html`aria-current="page"`}>${t}</a>`)}`);
  setHtml(who, html`${me && html`<span>${me.username} · ${me.role}</span>
    ${!me.password_change_required && html`<a href="#/account" id="my-password" class="who-link">My password</a>`}
    <button type="button" class="secondary" id="logout">Log out</button>`}`);
  if (me) document.getElementById("logout").addEventListener("click", logout);
}

async function navigate() {
  leaveSession();
  leaveValidation();
  const hash = location.hash || home();
  const route = routes.find((r) => r.path.test(hash));
  if (!route) { location.hash = home(); return; }
  if (!route.open && !currentUser() && !(await loadMe())) {
    location.hash = "#/login";
    return;
  }
  if (!route.open && currentUser().password_change_required) {
    // The service answers nothing else until the password is changed.
    document.title = "Choose your own password — Rehab stiffness";
    drawChrome(hash);
    renderPasswordChange(view, { forced: true, username: currentUser().username, onDone: async () => {
      await loadMe();
      location.hash = home();
      if (location.hash === hash) navigate();
    } });
    return;
  }
  document.title = `${route.title} — Rehab stiffness`;
  drawChrome(hash);
  await route.render(hash.match(route.path));
  view.focus();
}

installExpiryRedirect(() => {
  if (location.hash !== "#/login") { expired = true; location.hash = "#/login"; }
});
window.addEventListener("hashchange", navigate);
loadMe().then(navigate);
