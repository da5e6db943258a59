// Entry point: a small hash router. Pages render into <main id="view">.

import { renderEditor } from "./editor.js";
import { renderMaps } from "./maps.js";

const view = document.getElementById("view");

const routes = [
  { path: /^#\/maps$/, title: "Maps", render: () => renderMaps(view) },
  { path: /^#\/calculator$/, title: "Calculator", render: () => {
      view.innerHTML = `<h1>Stiffness calculator</h1><div id="calc"></div>`;
      renderEditor(view.querySelector("#calc"));
    } },
];

function navigate() {
  const hash = location.hash || "#/calculator";
  const route = routes.find((r) => r.path.test(hash)) || routes[1];
  document.title = `${route.title} — Rehab stiffness`;
  route.render(hash.match(route.path));
  view.focus();
}

window.addEventListener("hashchange", navigate);
navigate();
