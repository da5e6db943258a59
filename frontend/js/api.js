// The service's REST API, as the service words its errors. SI units only here.

export class ApiError extends Error {
  constructor(status, message, detail) {
    super(message);
    this.status = status;
    this.detail = detail;
  }
}

// Field names of the service's requests in the words of the page (the value's unit is SI).
const FIELD_WORDS = {
  kx_n_per_m: "k_x", ky_n_per_m: "k_y", kxy_n_per_m: "k_xy", k_major_n_per_m: "major stiffness",
  k_minor_n_per_m: "minor stiffness", angle_rad: "major axis angle", q_rad: "reference pose",
  displacement_m: "predicted move", username: "user name", new_password: "new password",
  current_password: "current password",
};
const UNIT_WORDS = { m: "m", s: "s", rad: "rad", n: "N", n_per_m: "N/m", m_per_s: "m/s", hz: "Hz" };

/** A request field as words: "distance_m" → "distance (m)", "kx_n_per_m" → "k_x". */
function fieldWords(name) {
  if (FIELD_WORDS[name]) return FIELD_WORDS[name];
  const m = /^(.*?)_(n_per_m|m_per_s|rad|hz|m|s|n)$/.exec(name);
  return m ? `${m[1].replaceAll("_", " ")} (${UNIT_WORDS[m[2]]})` : name.replaceAll("_", " ");
}

/** Turn FastAPI's `detail` (a string, or pydantic's list of errors) into one readable message. */
export function describeDetail(detail) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail
      .map((e) => {
        const parts = (e.loc || []).filter((p) => p !== "body" && p !== "query" && typeof p === "string");
        const where = parts.length ? fieldWords(parts[parts.length - 1]) : "";
        const msg = String(e.msg || "").replace(/^Input should be /, "must be ").replace(/^Value error, /, "");
        return where ? `${where}: ${msg}` : msg;
      })
      .join("; ");
  }
  if (detail && typeof detail === "object" && detail.message) return detail.message;
  return JSON.stringify(detail);
}

let onUnauthorized = () => {};
export function setUnauthorizedHandler(fn) { onUnauthorized = fn; }

export async function api(method, path, body, { form = false, allow401 = false } = {}) {
  const init = { method, credentials: "same-origin", headers: { Accept: "application/json" } };
  if (body !== undefined) {
    if (form) {
      init.body = new URLSearchParams(body);
      init.headers["Content-Type"] = "application/x-www-form-urlencoded";
    } else {
      init.body = JSON.stringify(body);
      init.headers["Content-Type"] = "application/json";
    }
  }
  let res;
  try {
    res = await fetch(path, init);
  } catch {
    throw new ApiError(0, "The service cannot be reached. Check the connection.", null);
  }
  if (res.status === 401 && !allow401) {
    // The log-in has expired: go to the login page. The page that asked is abandoned (this
    // promise never settles), so it cannot draw over the login page afterwards.
    onUnauthorized();
    return new Promise(() => {});
  }
  const text = await res.text();
  let data = null;
  if (text) {
    try { data = JSON.parse(text); } catch { data = text; }
  }
  if (!res.ok) {
    const detail = data && typeof data === "object" && "detail" in data ? data.detail : data;
    throw new ApiError(res.status, describeDetail(detail) || `HTTP ${res.status}`, detail);
  }
  return data;
}

export const get = (p) => api("GET", p);
export const post = (p, b) => api("POST", p, b);
export const patch = (p, b) => api("PATCH", p, b);
export const put = (p, b) => api("PUT", p, b);
export const del = (p) => api("DELETE", p);
