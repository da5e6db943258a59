// A patient's progress over sessions, for a clinician: one chart per measure with the session
// dates on the axis and the assistance drawn under it (a gain is never read without the help),
// filters by exercise kind and mode, aborted and very short sessions left out unless asked
// for, and a trend named only by the stated method (enough sessions, a clear slope).

import { get } from "./api.js";
import { drawLinePlot } from "./draw.js";
import { html, setHtml } from "./html.js";
import { measureUnit } from "./units.js";

const KINDS = [["", "every kind"], ["reach", "reaching"], ["trace", "tracing"], ["free_exploration", "free exploration"]];
const MODES = [["", "every mode"], ["passive", "passive (moved by the arm)"], ["assist_as_needed", "assist as needed"], ["active", "active"]];
const KIND_WORDS = Object.fromEntries(KINDS.slice(1));
const MODE_WORDS = { passive: "passive", assist_as_needed: "assist as needed", active: "active" };
const LABEL_BADGE = { improving: "ok", "getting worse": "bad", "no clear change": "", "too few sessions": "", "no better direction": "" };
const MAX_DATE_TICKS = 8;

const shortDate = (iso) => new Date(iso).toLocaleDateString([], { day: "numeric", month: "short" });
const longDate = (iso) => new Date(iso).toLocaleDateString([], { day: "numeric", month: "short", year: "numeric" });

function fmtSlope(slope, ucum, measure) {
  const u = measureUnit(ucum, measure);
  if (slope === null || slope === undefined) return "—";
  const v = slope * u.factor;
  return `${v >= 0 ? "+" : "−"}${Math.abs(v).toFixed(u.digits + 1)}${u.unit ? ` ${u.unit}` : ""} per session`;
}

function fmtInterval(ci, ucum, measure) {
  if (!ci) return "";
  const u = measureUnit(ucum, measure);
  const f = (v) => `${v * u.factor < 0 ? "−" : ""}${Math.abs(v * u.factor).toFixed(u.digits + 1)}`;
  return `95 % interval ${f(ci[0])} to ${f(ci[1])}${u.unit ? ` ${u.unit}` : ""}`;
}

const fmtPctSlope = (slope) => (slope === null || slope === undefined ? "—"
  : `${slope >= 0 ? "+" : "−"}${Math.abs(slope * 100).toFixed(1)} percentage points per session`);

/** The session-date ticks of an axis of sessions 1..n (at most MAX_DATE_TICKS, evenly thinned). */
function dateTicks(sessions) {
  const n = sessions.length;
  const every = Math.max(1, Math.ceil(n / MAX_DATE_TICKS));
  return sessions.map((s, i) => ({ at: i + 1, label: shortDate(s.started_at) })).filter((_, i) => i % every === 0 || i === n - 1);
}

function whyLeftOut(excluded) {
  const counts = {};
  for (const e of excluded) counts[e.reason.startsWith("only") ? "very short" : e.reason] = (counts[e.reason.startsWith("only") ? "very short" : e.reason] || 0) + 1;
  return Object.entries(counts).map(([r, n]) => `${n} ${r}`).join(", ");
}

/** Draw the progress panel of patient `patientId` into `root` (the history page's section). */
export async function renderProgress(root, patientId, { code = "" } = {}) {
  setHtml(root, html`
    <form class="row" id="pg-filters" aria-label="which sessions">
      <label for="pg-kind">Exercise<select id="pg-kind">${KINDS.map(([v, t]) => html`<option value="${v}">${t}</option>`)}</select></label>
      <label for="pg-mode">Mode<select id="pg-mode">${MODES.map(([v, t]) => html`<option value="${v}">${t}</option>`)}</select></label>
      <label class="check" for="pg-short"><input id="pg-short" type="checkbox"> include aborted and very short sessions</label>
      <a class="button" id="pg-csv" href="/api/patients/${patientId}/progress.csv" download="progress-${code}.csv">Download progress (CSV)</a>
    </form>
    <p class="muted" id="pg-method"></p>
    <div id="pg-body"><p class="muted">Loading…</p></div>`);
  const $ = (id) => root.querySelector(`#${id}`);
  let asked = 0;

  async function load() {
    const mine = ++asked;
    const q = new URLSearchParams();
    if ($("pg-kind").value) q.set("kind", $("pg-kind").value);
    if ($("pg-mode").value) q.set("mode", $("pg-mode").value);
    if ($("pg-short").checked) q.set("include_short", "true");
    const qs = q.toString() ? `?${q}` : "";
    $("pg-csv").href = `/api/patients/${patientId}/progress.csv${qs}`;
    let pg;
    try {
      pg = await get(`/api/patients/${patientId}/progress${qs}`);
    } catch (err) {
      if (mine === asked) setHtml($("pg-body"), html`<p class="error-text">${err.message}</p>`);
      return;
    }
    if (mine !== asked) return;
    draw(pg);
  }

  function draw(pg) {
    const body = $("pg-body");
    $("pg-method").textContent = pg.trend_method
      ? `How a trend is named: ${pg.trend_method}. The slope is per session in time order.` : "";
    const sessions = [...pg.sessions].sort((a, b) => new Date(a.started_at) - new Date(b.started_at));
    const trends = pg.trends.filter((t) => t.n > 0);
    const excluded = pg.excluded || [];
    const leftOut = excluded.length
      ? html` <span id="pg-excluded">${excluded.length} session${excluded.length === 1 ? "" : "s"} left out (${whyLeftOut(excluded)}).</span>` : "";
    if (!sessions.length || !trends.length) {
      setHtml(body, html`<p class="muted" id="pg-n">No measured session${$("pg-kind").value || $("pg-mode").value ? " with this exercise and mode" : " yet"}: run an exercise in a session to see progress here.${leftOut}</p>`);
      return;
    }
    const xs = sessions.map((_, i) => i + 1);
    const ticks = dateTicks(sessions);
    const dates = sessions.map((s) => longDate(s.started_at));
    const span = sessions.length > 1 ? `${dates[0]} to ${dates[dates.length - 1]}` : dates[0];
    setHtml(body, html`<p id="pg-n">${sessions.length} measured session${sessions.length === 1 ? "" : "s"}, ${span}; ${trends.length} measures.${leftOut}</p>
      <table class="small" id="pg-sessions" aria-label="sessions counted"><thead><tr><th>#</th><th>Date</th><th>Exercises</th></tr></thead><tbody>
      ${sessions.map((s, i) => html`<tr><td>${i + 1}</td><td>${dates[i]}</td><td>${(s.exercise_kinds || []).map((k) => KIND_WORDS[k] || k).join(", ")}${s.exercise_modes?.length ? html` <span class="muted">(${s.exercise_modes.map((m) => MODE_WORDS[m] || m).join(", ")})</span>` : ""}</td></tr>`)}
      </tbody></table>
      <div class="trends">${trends.map((t, i) => {
        const u = measureUnit(t.unit, t.measure);
        const label = t.trend_label || "too few sessions";
        return html`
      <article class="trend" data-trend="${t.measure}" aria-labelledby="pg-t${i}">
        <h3 id="pg-t${i}">${t.label}${u.unit && html` <span class="muted">(${u.unit})</span>`}</h3>
        <canvas id="pg-c${i}" aria-label="${t.label} per session, ${span}" data-dates="${dates.join(" | ")}"></canvas>
        <canvas id="pg-h${i}" class="help" aria-label="assistance per session for ${t.label}"></canvas>
        <div class="legend" aria-hidden="true"><span><span class="swatch" style="background:#1f5fa8"></span>measure</span>
          <span><span class="swatch" style="background:#d9480f"></span>stiffness scale</span>
          <span><span class="swatch" style="background:#1d7a3a"></span>time assisted</span></div>
        <p data-slope>Trend: <span class="badge ${LABEL_BADGE[label] ?? ""}" data-label="${label}">${label}</span>
          ${t.slope_per_session === null ? html`<span class="muted">(needs two sessions)</span>`
            : html`<span>${fmtSlope(t.slope_per_session, t.unit, t.measure)}</span>
              <span class="muted">${fmtInterval(t.slope_ci95_per_session, t.unit, t.measure)}</span>`}
          <span class="muted">over ${t.n} session${t.n === 1 ? "" : "s"}</span></p>
        <p class="muted" data-help>Assistance over the same sessions: stiffness scale ${fmtPctSlope(t.mean_k_scale_slope_per_session)},
          time assisted ${fmtPctSlope(t.assisted_share_slope_per_session)}</p>
        ${t.gain_with_more_help && html`<p class="warning" data-warning>Caution: this gain came with more help (the assistance rose over the same sessions).</p>`}
      </article>`;
      })}</div>`);
    trends.forEach((t, i) => {
      const u = measureUnit(t.unit, t.measure);
      const ys = sessions.map((s) => (s.values[t.measure] === undefined || s.values[t.measure] === null ? NaN : s.values[t.measure] * u.factor));
      const series = [{ x: xs, y: ys, color: "#1f5fa8", label: t.label, points: true }];
      if (t.slope_per_session !== null) {
        const have = xs.filter((_, k) => Number.isFinite(ys[k]));
        const mx = have.reduce((a, b) => a + b, 0) / have.length;
        const my = ys.filter(Number.isFinite).reduce((a, b) => a + b, 0) / have.length;
        const slope = t.slope_per_session * u.factor;
        series.push({ x: [xs[0], xs[xs.length - 1]], y: [my + slope * (xs[0] - mx), my + slope * (xs[xs.length - 1] - mx)], color: "#1f5fa8", dashed: true, label: "trend" });
      }
      // The value axis spans at least 20 % of the mean: a tiny change must not look like a big one.
      const finite = ys.filter(Number.isFinite);
      let lo = Math.min(...finite), hi = Math.max(...finite);
      const minSpan = 0.2 * Math.abs(finite.reduce((a, b) => a + b, 0) / finite.length) || 1;
      if (hi - lo < minSpan) { const mid = (hi + lo) / 2; lo = mid - minSpan / 2; hi = mid + minSpan / 2; }
      const xlim = [0.5, Math.max(1.5, xs.length + 0.5)];
      drawLinePlot(root.querySelector(`#pg-c${i}`), series, { xlabel: "session date (dashed: trend)", ylabel: u.unit || "no unit",
        xlim, ylim: [lo, hi], xTicks: ticks });
      drawLinePlot(root.querySelector(`#pg-h${i}`), [
        { x: xs, y: sessions.map((s) => (s.mean_k_scale === null ? NaN : s.mean_k_scale * 100)), color: "#d9480f", label: "stiffness scale", points: true },
        { x: xs, y: sessions.map((s) => (s.assisted_share === null ? NaN : s.assisted_share * 100)), color: "#1d7a3a", label: "assisted", points: true, dashed: true },
      ], { xlabel: "session date", ylabel: "help (%)", xlim, ylim: [0, 100], xTicks: ticks });
    });
  }

  for (const id of ["pg-kind", "pg-mode", "pg-short"]) $(id).addEventListener("change", load);
  await load();
}
