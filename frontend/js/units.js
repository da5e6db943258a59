// Degrees and millimetres exist only at this edge: inputs and labels. SI underneath.
export const degToRad = (d) => (d * Math.PI) / 180;
export const radToDeg = (r) => (r * 180) / Math.PI;
export const mmToM = (mm) => mm / 1000;
export const mToMm = (m) => m * 1000;

export function fmt(x, digits = 1, unit = "") {
  if (x === null || x === undefined || Number.isNaN(x)) return "—";
  const s = Number(x).toFixed(digits);
  return unit ? `${s} ${unit}` : s;
}

/** Parse a number input; returns NaN (never 0) for an empty or invalid field. */
export function readNumber(input) {
  const v = input.value.trim();
  if (v === "") return NaN;
  return Number(v);
}
