// The workspace maps page: the paper's Figs. 2-5 for a chosen method and stiffness.

import { post } from "./api.js";
import { drawHeatMap } from "./draw.js";
import { html, setHtml } from "./html.js";
import { degToRad, radToDeg, readNumber } from "./units.js";

export function renderMaps(root) {
  setHtml(root, html`
  <h1>Workspace maps</h1>
  <section class="panel">
    <p class="muted">Joint stiffness divided by the Cartesian stiffness (N·m/rad per N/m) over the
      joint workspace, for a predicted move along X (Figs. 2–3 of the paper) and along Y (Figs. 4–5).
      Red hatching: too near the singularity. Light dots: not feasible for the motors or the guards.
      Blank: the predicted move leaves the workspace.</p>
    <form id="mp-form" class="row">
      <label for="mp-method">Method<select id="mp-method">
        <option value="paper">paper</option><option value="secant">secant</option><option value="hybrid">hybrid</option>
      </select></label>
      <label for="mp-kx">k_x <span class="unit">(N/m)</span><input id="mp-kx" type="number" value="1000" min="1"></label>
      <label for="mp-ky">k_y <span class="unit">(N/m)</span><input id="mp-ky" type="number" value="1000" min="1"></label>
      <label for="mp-d">predicted move <span class="unit">(mm)</span><input id="mp-d" type="number" value="30" min="1" max="200"></label>
      <label for="mp-step">grid step <span class="unit">(deg)</span><input id="mp-step" type="number" value="2" min="0.7" step="0.1"></label>
      <button type="submit" id="mp-go">Draw maps</button>
    </form>
    <p id="mp-msg" role="status"></p>
  </section>
  <div class="grid two" id="mp-figs"></div>`);
  const $ = (id) => root.querySelector(`#${id}`);
  const figs = [
    { axis: "x", joint: 1, fig: 2 }, { axis: "x", joint: 2, fig: 3 },
    { axis: "y", joint: 1, fig: 4 }, { axis: "y", joint: 2, fig: 5 },
  ];
  setHtml($("mp-figs"), html`${figs.map((f) => html`
    <section class="panel"><h2>Fig. ${f.fig}: k_θ${f.joint} / k_${f.axis}, move along ${f.axis.toUpperCase()}</h2>
    <canvas id="mp-fig${f.fig}" style="height:340px" role="img"></canvas>
    <p class="muted num" id="mp-range${f.fig}"></p></section>`)}`);

  async function draw(ev) {
    if (ev) ev.preventDefault();
    const msg = $("mp-msg");
    msg.className = ""; msg.textContent = "Computing…";
    const common = {
      method: $("mp-method").value, kx_n_per_m: readNumber($("mp-kx")), ky_n_per_m: readNumber($("mp-ky")),
      displacement_m: readNumber($("mp-d")) / 1000, step_rad: degToRad(readNumber($("mp-step"))),
    };
    try {
      const [mx, my] = await Promise.all([
        post("/api/stiffness/maps", { ...common, axis: "x" }),
        post("/api/stiffness/maps", { ...common, axis: "y" }),
      ]);
      for (const f of figs) {
        const m = f.axis === "x" ? mx : my;
        const grid = f.joint === 1 ? m.ratio_theta1_m2_per_rad : m.ratio_theta2_m2_per_rad;
        const { lo, hi } = drawHeatMap($(`mp-fig${f.fig}`), {
          grid, t1Deg: m.theta1_rad.map(radToDeg), t2Deg: m.theta2_rad.map(radToDeg),
          singular: m.singular, infeasible: m.infeasible,
          label: `Fig. ${f.fig}: k_theta${f.joint} / k_${f.axis} heat map`,
        });
        $(`mp-range${f.fig}`).textContent =
          `colour range ${lo.toPrecision(3)} … ${hi.toPrecision(3)} m²/rad (2nd–98th percentile)`;
      }
      msg.textContent = `Drawn: ${mx.theta1_rad.length} × ${mx.theta2_rad.length} poses per map.`;
    } catch (err) {
      msg.className = "error-text"; msg.textContent = err.message;
    }
  }
  $("mp-form").addEventListener("submit", draw);
  draw();
}
