// Drawing helpers: stiffness ellipses (SVG) and line plots / heat maps (canvas). No libraries.

const SVG = "http://www.w3.org/2000/svg";

function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

/**
 * Draw requested and achieved stiffness ellipses on one consistent scale.
 * ellipses: [{k_major_n_per_m, k_minor_n_per_m, angle_rad, color, label, dashed}]
 * A negative principal value (an indefinite achieved stiffness) is drawn with its magnitude
 * and flagged in the legend text by the caller.
 */
export function drawEllipses(svg, ellipses, { size = 320 } = {}) {
  svg.replaceChildren();
  svg.setAttribute("viewBox", `0 0 ${size} ${size}`);
  svg.setAttribute("role", "img");
  const c = size / 2;
  const kmax = Math.max(1, ...ellipses.filter(Boolean).map((e) => Math.abs(e.k_major_n_per_m)),
    ...ellipses.filter(Boolean).map((e) => Math.abs(e.k_minor_n_per_m)));
  const scale = (0.42 * size) / kmax; // px per N/m, the same for every ellipse
  el("line", { x1: 10, y1: c, x2: size - 10, y2: c, stroke: "#c9d1d9" }, svg);
  el("line", { x1: c, y1: 10, x2: c, y2: size - 10, stroke: "#c9d1d9" }, svg);
  el("text", { x: size - 16, y: c - 6, fill: "#5b6877", "font-size": 12 }, svg).textContent = "X";
  el("text", { x: c + 6, y: 18, fill: "#5b6877", "font-size": 12 }, svg).textContent = "Y";
  for (const e of ellipses) {
    if (!e) continue;
    // SVG's y axis points down: the angle from +X counter-clockwise becomes negative.
    const deg = (-e.angle_rad * 180) / Math.PI;
    el("ellipse", {
      cx: c, cy: c,
      rx: Math.abs(e.k_major_n_per_m) * scale, ry: Math.abs(e.k_minor_n_per_m) * scale,
      transform: `rotate(${deg} ${c} ${c})`,
      fill: "none", stroke: e.color, "stroke-width": 3,
      "stroke-dasharray": e.dashed ? "8 5" : "none",
      "data-label": e.label,
    }, svg);
  }
  const title = el("title", {}, svg);
  title.textContent = "Stiffness ellipses: " + ellipses.filter(Boolean).map((e) => e.label).join(", ");
  return scale;
}

function niceTicks(lo, hi, n = 5) {
  if (!(hi > lo)) { hi = lo + 1; }
  const span = hi - lo;
  const step0 = span / n;
  const mag = 10 ** Math.floor(Math.log10(step0));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= step0) || mag * 10;
  const ticks = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + 1e-12; t += step) ticks.push(+t.toFixed(10));
  return ticks;
}

/** Line plot. series: [{x:[], y:[], color, label, dashed, points}]; xInteger: whole-number x ticks. */
// xTicks: explicit x-axis ticks [{ at, label }] (e.g. session dates) instead of numbers.
// yMinSpan / xMinSpan: the smallest range an axis shows (centred on the data), so that noise
// at rest is not blown up to the plot's full height.
export function drawLinePlot(canvas, series, { xlabel = "", ylabel = "", xlim = null, ylim = null, xInteger = false, xTicks = null, yMinSpan = 0, xMinSpan = 0 } = {}) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth || 480;
  const h = canvas.clientHeight || 260;
  canvas.width = w * dpr; canvas.height = h * dpr;
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  const pad = { l: 70, r: 12, t: 12, b: 42 };
  const xs = series.flatMap((s) => s.x).filter(Number.isFinite);
  const ys = series.flatMap((s) => s.y).filter(Number.isFinite);
  if (!xs.length) {
    g.fillStyle = "#5b6877"; g.font = "14px sans-serif";
    g.fillText("no data yet", w / 2 - 35, h / 2);
    return;
  }
  let [x0, x1] = xlim || [Math.min(...xs), Math.max(...xs)];
  let [y0, y1] = ylim || [Math.min(...ys), Math.max(...ys)];
  if (x1 - x0 < xMinSpan) { const m = (x0 + x1) / 2; x0 = m - xMinSpan / 2; x1 = m + xMinSpan / 2; }
  if (y1 - y0 < yMinSpan) { const m = (y0 + y1) / 2; y0 = m - yMinSpan / 2; y1 = m + yMinSpan / 2; }
  if (x1 === x0) { x1 = x0 + 1; }
  if (y1 === y0) { y0 -= 1; y1 += 1; }
  canvas.dataset.yRange = `${y0},${y1}`; // (what the axis shows before its margins)
  const ym = 0.06 * (y1 - y0); y0 -= ym; y1 += ym;
  const px = (x) => pad.l + ((x - x0) / (x1 - x0)) * (w - pad.l - pad.r);
  const py = (y) => h - pad.b - ((y - y0) / (y1 - y0)) * (h - pad.t - pad.b);
  g.strokeStyle = "#e3e8ee"; g.fillStyle = "#5b6877"; g.font = "12px sans-serif"; g.lineWidth = 1;
  const ticks = xTicks || niceTicks(x0, x1).filter((v) => !xInteger || Number.isInteger(v)).map((t) => ({ at: t, label: String(t) }));
  for (const t of ticks) {
    g.beginPath(); g.moveTo(px(t.at), pad.t); g.lineTo(px(t.at), h - pad.b); g.stroke();
    g.fillText(t.label, px(t.at) - g.measureText(t.label).width / 2, h - pad.b + 16);
  }
  g.textAlign = "right";
  for (const t of niceTicks(y0, y1)) {
    g.beginPath(); g.moveTo(pad.l, py(t)); g.lineTo(w - pad.r, py(t)); g.stroke();
    g.fillText(String(t), pad.l - 6, py(t) + 4);
  }
  g.textAlign = "left";
  g.strokeStyle = "#8a96a3";
  g.strokeRect(pad.l, pad.t, w - pad.l - pad.r, h - pad.t - pad.b);
  g.fillStyle = "#1b2430"; g.font = "13px sans-serif";
  g.fillText(xlabel, pad.l + (w - pad.l - pad.r) / 2 - g.measureText(xlabel).width / 2, h - 8);
  g.save(); g.translate(14, pad.t + (h - pad.t - pad.b) / 2 + g.measureText(ylabel).width / 2);
  g.rotate(-Math.PI / 2); g.fillText(ylabel, 0, 0); g.restore();
  for (const s of series) {
    g.strokeStyle = s.color; g.fillStyle = s.color; g.lineWidth = 2.2;
    g.setLineDash(s.dashed ? [7, 5] : []);
    g.beginPath();
    let started = false;
    for (let i = 0; i < s.x.length; i++) {
      if (!Number.isFinite(s.x[i]) || !Number.isFinite(s.y[i])) { started = false; continue; }
      if (!started) { g.moveTo(px(s.x[i]), py(s.y[i])); started = true; } else g.lineTo(px(s.x[i]), py(s.y[i]));
    }
    g.stroke();
    if (s.points) for (let i = 0; i < s.x.length; i++) {
      if (Number.isFinite(s.y[i])) { g.beginPath(); g.arc(px(s.x[i]), py(s.y[i]), 2.5, 0, 2 * Math.PI); g.fill(); }
    }
  }
  g.setLineDash([]);
}

function viridis(t) {
  // A few viridis stops, linearly interpolated.
  const stops = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const x = Math.min(1, Math.max(0, t)) * (stops.length - 1);
  const i = Math.min(stops.length - 2, Math.floor(x));
  const f = x - i;
  return stops[i].map((a, k) => Math.round(a + f * (stops[i + 1][k] - a)));
}

function percentile(sorted, p) {
  if (!sorted.length) return NaN;
  const idx = Math.min(sorted.length - 1, Math.max(0, Math.round((p / 100) * (sorted.length - 1))));
  return sorted[idx];
}

/**
 * Heat map of grid[i1][i2] with theta1 on the vertical axis and theta2 horizontal (degrees).
 * Colour range: 2nd-98th percentile. Singular cells are red-hatched, infeasible cells dotted,
 * undefined (null) cells blank.
 */
export function drawHeatMap(canvas, { grid, t1Deg, t2Deg, singular, infeasible, label }) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth || 420;
  const h = canvas.clientHeight || 360;
  canvas.width = w * dpr; canvas.height = h * dpr;
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  const pad = { l: 52, r: 70, t: 10, b: 40 };
  const n1 = t1Deg.length, n2 = t2Deg.length;
  const cw = (w - pad.l - pad.r) / n2, ch = (h - pad.t - pad.b) / n1;
  const vals = grid.flat().filter((v) => v !== null && Number.isFinite(v)).sort((a, b) => a - b);
  const lo = percentile(vals, 2), hi = percentile(vals, 98);
  for (let i = 0; i < n1; i++) {
    for (let j = 0; j < n2; j++) {
      const x = pad.l + j * cw, y = h - pad.b - (i + 1) * ch;
      const v = grid[i][j];
      if (singular[i][j]) {
        g.fillStyle = "#f6d5d3"; g.fillRect(x, y, cw + 0.5, ch + 0.5);
        if ((i + j) % 3 === 0) { g.fillStyle = "#b3261e"; g.fillRect(x, y, cw + 0.5, ch + 0.5); }
        continue;
      }
      if (v === null || !Number.isFinite(v)) continue;
      const [r, gg, b] = viridis((v - lo) / (hi - lo || 1));
      g.fillStyle = `rgb(${r},${gg},${b})`;
      g.fillRect(x, y, cw + 0.5, ch + 0.5);
      if (infeasible[i][j] && (i % 3 === 0) && (j % 3 === 0)) {
        g.fillStyle = "rgba(255,255,255,0.85)"; g.fillRect(x, y, Math.max(1.5, cw), Math.max(1.5, ch));
      }
    }
  }
  g.fillStyle = "#1b2430"; g.font = "12px sans-serif";
  for (const t of niceTicks(t2Deg[0], t2Deg[n2 - 1])) {
    const x = pad.l + ((t - t2Deg[0]) / (t2Deg[n2 - 1] - t2Deg[0])) * (w - pad.l - pad.r);
    g.fillText(String(t), x - 8, h - pad.b + 15);
  }
  for (const t of niceTicks(t1Deg[0], t1Deg[n1 - 1])) {
    const y = h - pad.b - ((t - t1Deg[0]) / (t1Deg[n1 - 1] - t1Deg[0])) * (h - pad.t - pad.b);
    g.fillText(String(t), pad.l - 30, y + 4);
  }
  g.fillText("θ2 (deg)", pad.l + (w - pad.l - pad.r) / 2 - 20, h - 6);
  g.save(); g.translate(14, h / 2 + 20); g.rotate(-Math.PI / 2); g.fillText("θ1 (deg)", 0, 0); g.restore();
  // colour bar
  const bx = w - pad.r + 14, bh = h - pad.t - pad.b;
  for (let k = 0; k < bh; k++) {
    const [r, gg, b] = viridis(1 - k / bh);
    g.fillStyle = `rgb(${r},${gg},${b})`; g.fillRect(bx, pad.t + k, 14, 1);
  }
  g.fillStyle = "#1b2430";
  g.fillText(Number.isFinite(hi) ? hi.toPrecision(3) : "", bx + 17, pad.t + 10);
  g.fillText(Number.isFinite(lo) ? lo.toPrecision(3) : "", bx + 17, pad.t + bh);
  canvas.setAttribute("aria-label", label);
  return { lo, hi };
}
