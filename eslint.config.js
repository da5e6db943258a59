// ESLint for the dashboard (frontend/js: plain ES modules in the browser, no build step).
// Run by ./scripts/test (so by CI); installed by scripts/_bootstrap_js.sh from package.json.

import js from "@eslint/js";
import globals from "globals";

// Markup reaches the DOM only through html.js: html`…` escapes every value, setHtml writes it.
const MARKUP_SINKS = [
  {
    selector: "AssignmentExpression > MemberExpression.left[property.name=/^(innerHTML|outerHTML|srcdoc)$/]",
    message: "Write markup with setHtml(node, html`…`) from html.js (it escapes every value), or use textContent.",
  },
  {
    selector: "AssignmentExpression > MemberExpression.left[computed=true][property.value=/^(innerHTML|outerHTML|srcdoc)$/]",
    message: "Write markup with setHtml(node, html`…`) from html.js (it escapes every value), or use textContent.",
  },
  {
    selector: "CallExpression > MemberExpression.callee[property.name=/^(insertAdjacentHTML|createContextualFragment|parseFromString|setHTMLUnsafe)$/]",
    message: "Write markup with setHtml(node, html`…`) from html.js (it escapes every value).",
  },
  {
    selector: "CallExpression > MemberExpression.callee[object.name='document'][property.name=/^write(ln)?$/]",
    message: "document.write bypasses escaping: use setHtml(node, html`…`) from html.js.",
  },
  {
    // A plain template literal that holds markup is a forgotten html tag: inside html`…` it
    // would be escaped into visible text, and outside it invites an innerHTML.
    selector: "TemplateLiteral:not(TaggedTemplateExpression > .quasi) > TemplateElement[value.raw=/<[a-zA-Z\\/!]/]",
    message: "Markup belongs in an html`…` template (html.js), not in a plain template string.",
  },
  {
    selector: "Literal[value=/<[a-zA-Z\\/!]/]",
    message: "Markup belongs in an html`…` template (html.js), not in a string.",
  },
];

export default [
  {
    ignores: ["node_modules/**", ".venv/**", "artifacts/**", "data/**"],
  },
  js.configs.recommended,
  {
    files: ["frontend/js/**/*.js"],
    languageOptions: {
      ecmaVersion: 2024,
      sourceType: "module",
      globals: { ...globals.browser },
    },
    linterOptions: { reportUnusedDisableDirectives: "error" },
    rules: {
      "no-undef": "error",
      "no-unused-vars": ["error", { args: "after-used", caughtErrors: "all" }],
      "no-implicit-globals": "error",
      "no-shadow-restricted-names": "error",
      "no-var": "error",
      "prefer-const": ["error", { destructuring: "all" }],
      eqeqeq: ["error", "always", { null: "ignore" }],
      "no-eval": "error",
      "no-implied-eval": "error",
      "no-new-func": "error",
      "no-script-url": "error",
      "no-restricted-syntax": ["error", ...MARKUP_SINKS],
    },
  },
  {
    // The one module allowed to write markup: it writes only what html`…` built.
    files: ["frontend/js/html.js"],
    rules: {
      "no-restricted-syntax": ["error", ...MARKUP_SINKS.filter((s) => !s.selector.includes("innerHTML"))],
    },
  },
  {
    // Scripts the 3D view's proxy adds to viser's page (backend/viewer/page_scripts.py): plain
    // browser scripts, no markup (they build nodes and set textContent).
    files: ["backend/viewer/**/*.js"],
    languageOptions: { ecmaVersion: 2024, sourceType: "script", globals: { ...globals.browser } },
    rules: {
      "no-undef": "error",
      "no-var": "error",
      eqeqeq: ["error", "always", { null: "ignore" }],
      "no-eval": "error",
      "no-restricted-syntax": ["error", ...MARKUP_SINKS],
    },
  },
  {
    files: ["eslint.config.js"],
    languageOptions: { sourceType: "module", globals: { ...globals.node } },
  },
];
