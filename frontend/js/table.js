// The table seen from above, for placing the hand: the shoulder at the bottom centre, the arm's
// reach, the patient's recorded workspace (green), the arm's links and the hand. One scale on
// both axes: x from -TABLE_SPAN_M to +TABLE_SPAN_M across the width, y from 0 upwards.

export const TABLE_SPAN_M = 0.55;

/**
 * How far the point `p` [x, y] lies outside the convex polygon `polygon` ([[x, y], ...],
 * counter-clockwise), metres; 0 inside or on the outline.
 */
export function outsideByM(polygon, p) {
  let inside = true;
  let best = Infinity;
  for (let i = 0; i < polygon.length; i += 1) {
    const a = polygon[i], b = polygon[(i + 1) % polygon.length];
    const ex = b[0] - a[0], ey = b[1] - a[1];
    if (ex * (p[1] - a[1]) - ey * (p[0] - a[0]) < 0) inside = false; // right of a CCW edge
    const len2 = ex * ex + ey * ey || 1e-12;
    const t = Math.max(0, Math.min(1, ((p[0] - a[0]) * ex + (p[1] - a[1]) * ey) / len2));
    best = Math.min(best, Math.hypot(p[0] - (a[0] + t * ex), p[1] - (a[1] + t * ey)));
  }
  return inside ? 0 : best;
}

/** Draw the table: `arm` {linkLengthsM, reachM}, `q` [t1, t2] rad, `hand` [x, y] m, `region`. */
export function drawTable(canvas, { arm, q, hand, region }) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth || canvas.width, h = canvas.clientHeight || canvas.height;
  canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  const s = w / (2 * TABLE_SPAN_M); // px per metre
  const X = (x) => w / 2 + x * s, Y = (y) => h - y * s;
  ctx.clearRect(0, 0, w, h);
  ctx.fillStyle = "#f8f9fa"; ctx.fillRect(0, 0, w, h);
  // the reach: an annulus around the shoulder
  ctx.beginPath();
  ctx.arc(X(0), Y(0), arm.reachM[1] * s, 0, 2 * Math.PI);
  ctx.arc(X(0), Y(0), arm.reachM[0] * s, 0, 2 * Math.PI, true);
  ctx.fillStyle = "#e9ecef"; ctx.fill("evenodd");
  ctx.strokeStyle = "#adb5bd"; ctx.lineWidth = 1; ctx.stroke();
  if (region && region.length > 2) {
    ctx.beginPath();
    region.forEach(([x, y], i) => (i ? ctx.lineTo(X(x), Y(y)) : ctx.moveTo(X(x), Y(y))));
    ctx.closePath();
    ctx.fillStyle = "rgba(43, 138, 62, 0.25)"; ctx.fill();
    ctx.strokeStyle = "#2b8a3e"; ctx.lineWidth = 2; ctx.stroke();
  }
  // the arm (absolute angles: link 2 is driven through the parallelogram)
  if (q.every(Number.isFinite)) {
    const [l1, l2] = arm.linkLengthsM;
    const ex = l1 * Math.cos(q[0]), ey = l1 * Math.sin(q[0]);
    const hx = ex - l2 * Math.sin(q[1]), hy = ey + l2 * Math.cos(q[1]);
    ctx.strokeStyle = "#495057"; ctx.lineWidth = 5; ctx.lineCap = "round";
    ctx.beginPath(); ctx.moveTo(X(0), Y(0)); ctx.lineTo(X(ex), Y(ey)); ctx.lineTo(X(hx), Y(hy)); ctx.stroke();
  }
  ctx.fillStyle = "#212529";
  ctx.beginPath(); ctx.arc(X(0), Y(0), 5, 0, 2 * Math.PI); ctx.fill();
  if (hand.every(Number.isFinite)) {
    ctx.fillStyle = "#1f5fa8";
    ctx.beginPath(); ctx.arc(X(hand[0]), Y(hand[1]), 7, 0, 2 * Math.PI); ctx.fill();
  }
}
