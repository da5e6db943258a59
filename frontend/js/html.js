// Escape-by-default HTML: the one module that turns values into markup.
//
//   setHtml(node, html`<td>${patient.notes}</td>`)
//
// html`…` escapes every interpolated value (& < > " ') so it can only ever be text, in element
// content and in quoted attribute values alike. The exceptions are explicit: another html`…`
// fragment is inserted as markup, an array is inserted item by item (so `list.map((x) =>
// html`<li>${x}</li>`)` needs no join), and null, undefined and false insert nothing.
// setHtml is the only place that writes markup into the DOM (ESLint forbids `innerHTML =`
// elsewhere), and it accepts nothing but a fragment: a plain string is refused, not trusted.
// There is deliberately no "raw string" escape hatch: markup is written in html`…` literals.
// Server and user text belongs in element content and in quoted attribute values only; attribute
// names and URL schemes come from the literal markup.

const ENTITIES = { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" };

/** `value` as text that is safe in element content and in a quoted attribute value. */
export function escapeHtml(value) {
  return String(value).replace(/[&<>"']/g, (c) => ENTITIES[c]);
}

/** Markup built by html`…`: every value in it was escaped or was itself such a fragment. */
class HtmlFragment {
  #markup;
  constructor(markup) {
    this.#markup = markup;
    Object.freeze(this);
  }

  static markupOf(value) {
    return #markup in value ? value.#markup : null;
  }

  toString() {
    return this.#markup;
  }
}

function isFragment(value) {
  return value instanceof HtmlFragment && HtmlFragment.markupOf(value) !== null;
}

function interpolate(value) {
  if (value === null || value === undefined || value === false) return "";
  if (isFragment(value)) return HtmlFragment.markupOf(value);
  if (Array.isArray(value)) return value.map(interpolate).join("");
  return escapeHtml(value);
}

/** Tagged template: the literal parts are markup, every `${value}` is escaped (see above). */
export function html(strings, ...values) {
  let out = strings[0];
  for (let i = 0; i < values.length; i++) out += interpolate(values[i]) + strings[i + 1];
  return new HtmlFragment(out);
}

function markupOrThrow(fragment) {
  if (!isFragment(fragment)) {
    throw new TypeError("setHtml takes an html`…` fragment; use textContent for plain text");
  }
  return HtmlFragment.markupOf(fragment);
}

// What setHtmlIfChanged last wrote into each node (a node replaced by its parent is forgotten).
const written = new WeakMap();

/** Replace `node`'s children with `fragment` (an html`…` result; a string is refused). */
export function setHtml(node, fragment) {
  const markup = markupOrThrow(fragment);
  written.delete(node);
  node.innerHTML = markup;
}

/**
 * setHtml, unless `fragment` is what setHtmlIfChanged last wrote into `node`: a region redrawn
 * on every poll or frame keeps its elements (a button is not replaced under the pointer, an
 * alert is not announced again). Returns whether it wrote, i.e. whether the caller must wire
 * the new elements.
 */
export function setHtmlIfChanged(node, fragment) {
  const markup = markupOrThrow(fragment);
  if (written.get(node) === markup) return false;
  node.innerHTML = markup;
  written.set(node, markup);
  return true;
}
