// The session page's side of the control lease: starts the heartbeat Worker
// (heartbeat-worker.js), answers its pings from the main thread (the proof that this page can
// still act) and reports the lease to the page. The rule it keeps is in the README ("The
// control lease"): a page that is gone or frozen beyond the lease timeout loses control; a
// page that is alive, visible or not, keeps it.

const WORKER_URL = new URL("./heartbeat-worker.js", import.meta.url);

/**
 * Keep the lease of session `sessionId` while `setHolding(true)`.
 * `onLease(remainingS)` after each renewal, `onLost(message)` when the service refused it,
 * `onWithheld(silentMs)` when the Worker held a heartbeat back because this page was silent.
 * Returns `{ setHolding(bool), stop() }`.
 */
export function startHeartbeat(sessionId, { onLease, onLost, onWithheld }) {
  const worker = new Worker(WORKER_URL);
  worker.onmessage = (e) => {
    const msg = e.data;
    if (msg.type === "ping") worker.postMessage({ type: "alive" });
    else if (msg.type === "lease") onLease(msg.remainingS);
    else if (msg.type === "lost") onLost(msg.message, msg.status);
    else if (msg.type === "withheld") onWithheld(msg.silentMs);
  };
  worker.postMessage({ type: "start", url: `/api/sessions/${sessionId}/heartbeat` });
  return {
    setHolding(holding) { worker.postMessage({ type: "hold", holding: Boolean(holding) }); },
    stop() { worker.postMessage({ type: "stop" }); worker.terminate(); },
  };
}
