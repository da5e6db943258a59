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
export const cmToM = (cm) => cm / 100;
export const mToCm = (m) => m * 100;
export const pctToShare = (p) => p / 100;
export const shareToPct = (s) => s * 100;

// Outcome measures arrive in the service's display units (UCUM codes); this page shows the
// therapist's units: mm for small distances, cm/s for speeds, degrees for angles.
const MEASURE_UNITS = {
  s: { unit: "s", factor: 1, digits: 2 },
  m: { unit: "mm", factor: 1000, digits: 1 },
  "m/s": { unit: "cm/s", factor: 100, digits: 1 },
  rad: { unit: "°", factor: 180 / Math.PI, digits: 1 },
  N: { unit: "N", factor: 1, digits: 2 },
  cm2: { unit: "cm²", factor: 1, digits: 1 },
  m2: { unit: "cm²", factor: 1e4, digits: 1 },
  "1": { unit: "", factor: 1, digits: 2 },
};

/**
 * How a measure in UCUM unit `ucum` is shown here: {unit, factor, digits}. `measure` (its
 * export name) refines dimensionless ones: shares as %, counts without decimals.
 */
export function measureUnit(ucum, measure = "") {
  if (ucum === "1" && measure.endsWith("_share")) return { unit: "%", factor: 100, digits: 0 };
  if (ucum === "1" && measure === "n_movements") return { unit: "count", factor: 1, digits: 0 };
  if (ucum === "1" && measure.startsWith("n_")) return { unit: "count", factor: 1, digits: 1 };
  return MEASURE_UNITS[ucum] || { unit: ucum || "", factor: 1, digits: 2 };
}

/** A measure's value (service units) as text with this page's unit. */
export function fmtMeasure(value, ucum, measure = "") {
  const u = measureUnit(ucum, measure);
  if (value === null || value === undefined || !Number.isFinite(value)) return "—";
  return fmt(value * u.factor, u.digits, u.unit);
}

/** A share 0..1 as a percentage text. */
export const fmtPct = (share, digits = 0) =>
  share === null || share === undefined || !Number.isFinite(share) ? "—" : `${(share * 100).toFixed(digits)} %`;
