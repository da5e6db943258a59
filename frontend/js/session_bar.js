// The session page's e-stop bar: the e-stop button, the session state and the robot state,
// stuck to the top of the window at every scroll position (styles.css `.session-bar`), and the
// Esc key, which e-stops from whatever has the focus on this page.

import { html } from "./html.js";

/** The bar's markup (the session page places it above its panels). */
export function sessionBarHtml({ state, robotText }) {
  return html`
  <div class="session-bar" id="ss-bar" role="region" aria-label="E-stop, session and robot state">
    <div class="sb-status">
      <p><span class="sb-label">Session</span> <span class="state" id="ss-state">${state}</span></p>
      <p><span class="sb-label">Robot</span> <span id="ss-mode" class="sb-robot" role="status" aria-live="polite">${robotText}</span></p>
    </div>
    <button class="estop" id="ss-estop" type="button" aria-keyshortcuts="Escape">E-STOP <small>(Esc)</small></button>
  </div>`;
}

/**
 * Keep the page's scroll padding at the bar's height, so that focusing or scrolling to an
 * element never leaves it under the bar. Returns the function that undoes it.
 */
export function padForBar(bar) {
  const root = document.documentElement;
  const set = () => root.style.setProperty("--session-bar-h", `${Math.ceil(bar.getBoundingClientRect().height) + 12}px`);
  set();
  const observer = new ResizeObserver(set);
  observer.observe(bar);
  return () => { observer.disconnect(); root.style.removeProperty("--session-bar-h"); };
}

/**
 * Esc calls `estop()` from any focus on this page: a capture-phase listener on the window runs
 * before any element's own handler, so no input, select, button or plot can swallow it.
 * Returns the function that removes it.
 */
export function installEstopKey(estop) {
  const onKey = (e) => {
    if (e.key !== "Escape" && e.key !== "Esc") return;
    e.preventDefault();
    if (!e.repeat) estop();
  };
  window.addEventListener("keydown", onKey, { capture: true });
  return () => window.removeEventListener("keydown", onKey, { capture: true });
}

/** The e-stop gate's URL (the service gives it when a proxy routes it; else this host). */
function gateUrl(gate) {
  return gate.url || `${location.protocol}//${location.hostname}:${gate.port}/gate/estop`;
}

/**
 * The e-stop through the e-stop gate, a small process of the service's on a port of its own
 * that a flood of requests to the service does not delay (issue 15). The page sends it beside
 * the service's own e-stop route, never instead of it. A text body keeps the request "simple"
 * (no CORS preflight). Resolves to whether the gate stopped the arm; never throws.
 */
export async function gateEstop(gate) {
  if (!gate) return false;
  try {
    const res = await fetch(gateUrl(gate), {
      method: "POST", body: gate.capability, headers: { "Content-Type": "text/plain" },
      credentials: "omit", cache: "no-store", keepalive: true,
    });
    return res.ok;
  } catch {
    return false;
  }
}
