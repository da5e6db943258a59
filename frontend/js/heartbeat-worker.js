// The control lease's heartbeat, off the page's main thread (a dedicated Worker; lease.js
// starts it). Why a Worker: a hidden tab's timers are throttled (Chrome: to one wake-up a
// minute after some minutes hidden), which would let the lease of a page that is still alive
// run out. Why it still proves the page: the Worker pings the main thread every PING_MS and
// sends a heartbeat only while the main thread answered within `maxSilenceMs` (well below the
// lease timeout). A page that is frozen or gone answers no ping, so its heartbeats stop and
// the service lets the lease expire (the arm goes to the safe state). Messages are not timers:
// a hidden but working page still answers. See README ("The control lease").
//
// In:  {type: "start", url}  |  {type: "hold", holding}  |  {type: "alive"}  |  {type: "stop"}
// Out: {type: "ping"}  |  {type: "lease", remainingS}  |  {type: "withheld", silentMs}
//      |  {type: "lost", status, message}

const PING_MS = 200;
const DEFAULT_LEASE_S = 5;

let url = null;
let holding = false;
let leaseS = DEFAULT_LEASE_S;
let lastAliveMs = performance.now();
let lastBeatMs = -Infinity;
let inFlight = false;
let withheld = false;
let timer = 0;

/** Heartbeat period: 4 per lease, at most 1 s. */
const periodMs = () => Math.min(1000, (leaseS * 1000) / 4);
/** The longest main-thread silence that still counts as alive: a quarter of the lease, ≤ 1 s. */
const maxSilenceMs = () => Math.min(1000, (leaseS * 1000) / 4);

async function beat() {
  inFlight = true;
  lastBeatMs = performance.now();
  try {
    const res = await fetch(url, {
      method: "POST", credentials: "same-origin", headers: { Accept: "application/json" },
    });
    const text = await res.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch { data = null; }
    if (res.ok && data && typeof data.lease_remaining_s === "number") {
      leaseS = data.lease_remaining_s;
      postMessage({ type: "lease", remainingS: data.lease_remaining_s });
    } else if (res.status === 409 || res.status === 401 || res.status === 403 || res.status === 404) {
      holding = false; // the lease is gone; only the page may claim it again (by calibrating)
      const detail = data && typeof data.detail === "string" ? data.detail : `the service answered ${res.status}`;
      postMessage({ type: "lost", status: res.status, message: detail });
    }
    // other answers (a 5xx, a proxy's error page): try again at the next period
  } catch {
    // the network failed: try again at the next period; the lease times out if it stays down
  } finally {
    inFlight = false;
  }
}

function tick() {
  postMessage({ type: "ping" });
  if (!holding || url === null || inFlight) return;
  const now = performance.now();
  const silentMs = now - lastAliveMs;
  if (silentMs > maxSilenceMs()) {
    if (!withheld) postMessage({ type: "withheld", silentMs });
    withheld = true;
    return;
  }
  withheld = false;
  if (now - lastBeatMs >= periodMs() - PING_MS / 2) beat();
}

onmessage = (e) => {
  const msg = e.data;
  lastAliveMs = performance.now(); // any message is the main thread acting
  if (msg.type === "start") {
    url = msg.url;
    clearInterval(timer);
    timer = setInterval(tick, PING_MS);
  } else if (msg.type === "hold") {
    const was = holding;
    holding = Boolean(msg.holding);
    if (holding && !was) lastBeatMs = -Infinity; // renew at once after a calibrate
  } else if (msg.type === "stop") {
    clearInterval(timer);
    close();
  }
};
