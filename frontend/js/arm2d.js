// The arm seen from above, in 2D (canvas): the 3D view's stand-in where the computer draws
// WebGL in software (viewer3d.js decides). Drawn from the session page's own live stream: the
// links (shoulder → elbow → endpoint), the reference point p0, the requested and the achieved
// stiffness ellipses about p0, and the force the patient applies on the endpoint. The scales
// are the 3D view's (backend/viewer/scene.py): 50 mm per 1000 N/m of principal stiffness
// (semi-axes clipped at 300 mm), 4 mm per newton. SI in, pixels out; one frame costs well
// under a millisecond, and nothing is drawn while the canvas is out of sight.

const ELLIPSE_M_PER_N_PER_M = 5.0e-5;
const ELLIPSE_MAX_RADIUS_M = 0.30;
const FORCE_M_PER_N = 0.004;
const FORCE_MIN_DRAWN_N = 0.05;
const COLORS = { link: "#2d3440", joint: "#5b6877", requested: "#1f5fa8", achieved: "#d9480f",
  force: "#2b8a3e", reach: "#d6dde5", p0: "#868e96" };

/**
 * Mount the 2D view on `canvas`. `linkLengthsM`: [l1, l2] (m); `p0M`: the prescription's
 * reference endpoint (m, base frame); `ellipses`: {requested, achieved} as the mapper gives
 * them ({k_major_n_per_m, k_minor_n_per_m, angle_rad}; achieved may be null).
 * Returns {update(robotState), draw(), close()}; draw() only draws after a new state.
 */
export function mountArm2d(canvas, { linkLengthsM, p0M, ellipses }) {
  const [l1, l2] = linkLengthsM;
  const reach = l1 + l2;
  const st = { robot: null, dirty: true, visible: true, frames: 0 };
  const io = new IntersectionObserver((entries) => {
    for (const e of entries) st.visible = e.isIntersecting;
    if (st.visible) st.dirty = true;
  });
  io.observe(canvas);

  function fit(ctx, w, h) {
    // The reachable disc's upper part: x in [-reach, reach], y in [-0.25 reach, reach].
    const spanX = 2 * reach, spanY = 1.25 * reach;
    const s = 0.94 * Math.min(w / spanX, h / spanY); // px per m
    const ox = w / 2, oy = h / 2 + (s * spanY) / 2 - s * 0.25 * reach;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    return { s, px: (p) => [ox + s * p[0], oy - s * p[1]] };
  }

  function ellipse(ctx, t, e, color, dashed) {
    if (!e) return;
    const a = Math.min(Math.abs(e.k_major_n_per_m) * ELLIPSE_M_PER_N_PER_M, ELLIPSE_MAX_RADIUS_M);
    const b = Math.min(Math.abs(e.k_minor_n_per_m) * ELLIPSE_M_PER_N_PER_M, ELLIPSE_MAX_RADIUS_M);
    const [cx, cy] = t.px(p0M);
    ctx.beginPath();
    // The canvas's y axis points down: the angle from +X counter-clockwise becomes negative.
    ctx.ellipse(cx, cy, a * t.s, b * t.s, -e.angle_rad, 0, 2 * Math.PI);
    ctx.setLineDash(dashed ? [8, 5] : []);
    ctx.strokeStyle = color; ctx.lineWidth = 2.5; ctx.stroke();
    ctx.setLineDash([]);
  }

  function dot(ctx, [x, y], r, color) {
    ctx.beginPath(); ctx.arc(x, y, r, 0, 2 * Math.PI); ctx.fillStyle = color; ctx.fill();
  }

  function arrow(ctx, from, to, color) {
    const [x0, y0] = from, [x1, y1] = to;
    const ang = Math.atan2(y1 - y0, x1 - x0), head = 9;
    ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1);
    ctx.strokeStyle = color; ctx.lineWidth = 3; ctx.stroke();
    ctx.beginPath(); ctx.moveTo(x1, y1);
    ctx.lineTo(x1 - head * Math.cos(ang - 0.45), y1 - head * Math.sin(ang - 0.45));
    ctx.lineTo(x1 - head * Math.cos(ang + 0.45), y1 - head * Math.sin(ang + 0.45));
    ctx.closePath(); ctx.fillStyle = color; ctx.fill();
  }

  function draw() {
    if (!st.dirty || !st.visible || document.hidden || !canvas.isConnected) return;
    st.dirty = false;
    const dpr = window.devicePixelRatio || 1;
    const w = canvas.clientWidth, h = canvas.clientHeight;
    if (w === 0 || h === 0) return;
    if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
      canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
    }
    const ctx = canvas.getContext("2d");
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    const t = fit(ctx, w, h);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const base = t.px([0, 0]);
    ctx.beginPath(); ctx.arc(base[0], base[1], reach * t.s, Math.PI, 2 * Math.PI);
    ctx.strokeStyle = COLORS.reach; ctx.lineWidth = 1; ctx.stroke();
    ellipse(ctx, t, ellipses.requested, COLORS.requested, false);
    ellipse(ctx, t, ellipses.achieved, COLORS.achieved, true);
    const [rx, ry] = t.px(p0M);
    ctx.beginPath(); ctx.moveTo(rx - 6, ry); ctx.lineTo(rx + 6, ry); ctx.moveTo(rx, ry - 6); ctx.lineTo(rx, ry + 6);
    ctx.strokeStyle = COLORS.p0; ctx.lineWidth = 1.5; ctx.stroke();
    const r = st.robot;
    if (r) {
      const elbowM = [l1 * Math.cos(r.q_rad[0]), l1 * Math.sin(r.q_rad[0])];
      const elbow = t.px(elbowM), end = t.px(r.p_m);
      ctx.beginPath(); ctx.moveTo(...base); ctx.lineTo(...elbow); ctx.lineTo(...end);
      ctx.strokeStyle = COLORS.link; ctx.lineWidth = 7; ctx.lineCap = "round"; ctx.lineJoin = "round"; ctx.stroke();
      dot(ctx, base, 7, COLORS.joint); dot(ctx, elbow, 6, COLORS.joint); dot(ctx, end, 8, COLORS.link);
      // the force the patient applies on the endpoint: the arm's reported force, reversed
      const f = [-r.force_n[0], -r.force_n[1]];
      if (Math.hypot(f[0], f[1]) >= FORCE_MIN_DRAWN_N) {
        arrow(ctx, end, t.px([r.p_m[0] + FORCE_M_PER_N * f[0], r.p_m[1] + FORCE_M_PER_N * f[1]]), COLORS.force);
      }
      canvas.dataset.drawn = "arm";
    }
    st.frames += 1;
    canvas.dataset.frames = String(st.frames);
  }

  return {
    update(robot) { st.robot = robot; st.dirty = true; },
    draw,
    close() { io.disconnect(); },
  };
}
