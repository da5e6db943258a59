// The session page's 3D view (viser at /viewer/, same origin through the service's proxy) and
// its 2D stand-in (arm2d.js).
//
// Why the choice: the 3D view shares this page's main thread (a same-origin iframe). Where the
// computer draws WebGL in software (SwiftShader, llvmpipe: no graphics card, or it is turned
// off), its first frames blocked that thread for 6–78 s on a 2-core machine: the page's
// heartbeat stopped and the session lost the robot (benchmarks/page_stall.py). There the panel
// shows the 2D view, drawn from the page's own live stream, and loads the 3D view only when
// the therapist asks for it, warned. With a graphics card the 3D view loads when its panel
// first comes near the screen (nothing is fetched or drawn for a panel nobody scrolled to);
// viser itself stops drawing while it is out of sight.

import { mountArm2d } from "./arm2d.js";
import { html } from "./html.js";

const SOFTWARE_RENDERERS = /swiftshader|llvmpipe|softpipe|software|basic render/i;

let renderer = null; // asked once per page load: a WebGL context costs in software

/** The browser's WebGL renderer: {available, software, renderer}. */
export function webglRenderer() {
  if (!renderer) renderer = probeRenderer();
  return renderer;
}

function probeRenderer() {
  let gl;
  try {
    const canvas = document.createElement("canvas");
    gl = canvas.getContext("webgl2") || canvas.getContext("webgl");
  } catch { gl = null; }
  if (!gl) return { available: false, software: true, renderer: "" };
  const info = gl.getExtension("WEBGL_debug_renderer_info");
  // Without the extension the renderer is unknown: assumed a graphics card (as viser does).
  const name = info ? String(gl.getParameter(info.UNMASKED_RENDERER_WEBGL) || "") : "";
  gl.getExtension("WEBGL_lose_context")?.loseContext();
  return { available: true, software: SOFTWARE_RENDERERS.test(name), renderer: name };
}

/** The panel's markup (the session page places it; hidden until the service offers a view). */
export function viewerPanelHtml() {
  return html`
  <section class="panel" id="ss-viewer-panel" hidden aria-labelledby="ss-viewer-title">
    <h2 id="ss-viewer-title">3D view</h2>
    <div id="ss-arm2d-box" hidden>
      <p id="ss-viewer-why" class="muted"></p>
      <canvas id="ss-arm2d" style="width:100%;height:380px" role="img"
        aria-label="The arm from above: links, reference point, stiffness ellipses and the patient's force"></canvas>
      <div class="legend" aria-hidden="true">
        <span><span class="swatch" style="background:#2d3440"></span>arm</span>
        <span><span class="swatch" style="background:#1f5fa8"></span>requested stiffness</span>
        <span><span class="swatch" style="background:#d9480f"></span>achieved stiffness (dashed)</span>
        <span><span class="swatch" style="background:#2b8a3e"></span>patient's force</span>
      </div>
      <p class="small"><button type="button" class="secondary" id="ss-viewer-3d-window">Open the 3D view in its own window</button>
        <span class="muted">A window of its own does not slow this page (Esc in it stops the arm too).</span></p>
      <p class="small"><button type="button" class="secondary" id="ss-viewer-3d-anyway">Show the 3D view here anyway</button>
        <span class="muted">It may freeze this page for many seconds; a page frozen for 5 s loses
          control of the robot and the arm goes to its safe state.</span></p>
    </div>
    <iframe class="viewer" id="ss-viewer" hidden title="3D view of the arm, its stiffness ellipses and the exercise"></iframe>
  </section>`;
}

/**
 * Wire the panel. `prescription`: the session's mapped prescription (its result's p0_m and
 * ellipses); `linkLengthsM`: [l1, l2] (m); `isActive()`: the page is still this session's.
 * Returns {onLive(robotState), draw(), close()} for the session page's live loop.
 */
export function mountViewer(root, { prescription, linkLengthsM, isActive }) {
  const $ = (x) => root.querySelector(`#${x}`);
  const panel = $("ss-viewer-panel");
  let arm2d = null, lazy = null, closed = false;

  function load3d() {
    if (lazy) { lazy.disconnect(); lazy = null; }
    if (arm2d) { arm2d.close(); arm2d = null; }
    $("ss-arm2d-box").hidden = true;
    panel.dataset.view = "3d";
    $("ss-viewer").hidden = false;
    if (!$("ss-viewer").getAttribute("src")) $("ss-viewer").src = "/viewer/";
  }

  function show2d(gl) {
    panel.dataset.view = "2d";
    panel.dataset.reason = gl.available ? "software-webgl" : "no-webgl";
    panel.dataset.renderer = gl.renderer;
    $("ss-viewer-title").textContent = "Arm view (2D)";
    $("ss-viewer-why").textContent = gl.available
      ? "This computer draws 3D graphics without a graphics card, and the 3D view would freeze this page. "
        + "This is the arm seen from above, from the same live data."
      : "This browser cannot draw 3D graphics. This is the arm seen from above, from the same live data.";
    $("ss-arm2d-box").hidden = false;
    arm2d = mountArm2d($("ss-arm2d"), {
      linkLengthsM,
      p0M: prescription.result.p0_m,
      ellipses: prescription.result.ellipse || {},
    });
    // A window of its own, without an opener: the browser gives it a renderer process of its
    // own, so its software-drawn frames never block this page's main thread (and heartbeat).
    $("ss-viewer-3d-window").addEventListener("click", () => {
      window.open("/viewer/", "rehab-3d-view", "noopener");
    });
    $("ss-viewer-3d-anyway").addEventListener("click", () => {
      $("ss-viewer-title").textContent = "3D view";
      load3d();
    });
  }

  function show3dWhenNear() {
    panel.dataset.view = "3d-waiting";
    lazy = new IntersectionObserver((entries) => {
      if (entries.some((e) => e.isIntersecting)) load3d();
    }, { rootMargin: "200px" });
    lazy.observe(panel);
  }

  // Is the 3D view offered (and this log-in allowed to see it)? A HEAD that does not follow
  // the proxy's redirect to its page: the probe loads nothing of the 3D view itself.
  fetch("/viewer/", { method: "HEAD", credentials: "same-origin", redirect: "manual" }).then((res) => {
    const offered = res.ok || res.type === "opaqueredirect";
    if (!offered || closed || !isActive()) return;
    panel.hidden = false;
    const gl = webglRenderer();
    if (gl.software) show2d(gl); else show3dWhenNear();
  }).catch(() => {});

  return {
    onLive(robot) { if (arm2d) arm2d.update(robot); },
    draw() { if (arm2d) arm2d.draw(); },
    close() {
      closed = true;
      if (lazy) lazy.disconnect();
      if (arm2d) arm2d.close();
    },
  };
}
