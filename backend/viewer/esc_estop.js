// The 3D view's Esc key (added to viser's page by the proxy, backend/viewer/proxy.py): with the
// focus anywhere inside the view, also when the dashboard embeds it in an iframe, Esc sends the
// robot-wide software e-stop, the same one as the view's E-STOP button (POST to the URL in
// this tag's data-estop-url, with the dashboard's log-in cookie). The hardware e-stop is
// independent of all software.
(() => {
  "use strict";
  const tag = document.currentScript;
  const url = tag && tag.dataset.estopUrl;
  if (!url) return;
  let note = null;

  function say(text, ok) {
    if (!document.body) return;
    if (!note) {
      note = document.createElement("div");
      note.id = "rehab-estop-note";
      note.setAttribute("role", "alert");
      note.style.cssText = "position:fixed;left:12px;top:12px;z-index:2147483647;padding:8px 12px;" +
        "border-radius:6px;font:600 15px system-ui,sans-serif;color:#fff;max-width:60%";
      document.body.appendChild(note);
    }
    note.style.background = ok ? "#b02a2a" : "#000";
    note.textContent = text;
  }

  async function estop() {
    say("E-stop…", true);
    try {
      const res = await fetch(url, { method: "POST", credentials: "same-origin", cache: "no-store" });
      if (res.ok) say("E-stop sent: the arm is going to the safe state.", true);
      else say(`E-stop failed (${res.status}): use the hardware e-stop.`, false);
    } catch {
      say("E-stop failed (no connection): use the hardware e-stop.", false);
    }
  }

  // Capture phase on the window: no control of the view can swallow the key first.
  window.addEventListener("keydown", (e) => {
    if (e.key !== "Escape") return;
    e.preventDefault();
    e.stopPropagation();
    estop();
  }, { capture: true });
})();
