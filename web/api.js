// REST calls to the cabletrack service, with the optional bearer token.

const TOKEN_KEY = "cabletrack.token";

export function getToken() {
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(token) {
  if (token) sessionStorage.setItem(TOKEN_KEY, token);
  else sessionStorage.removeItem(TOKEN_KEY);
}

export class ApiError extends Error {
  constructor(status, detail) {
    super(describe(detail) || `HTTP ${status}`);
    this.status = status;
    this.detail = detail;
  }

  // {field name: message} from a 422 body in FastAPI's format (loc ends with the field name).
  get fieldErrors() {
    const out = {};
    if (Array.isArray(this.detail)) {
      for (const item of this.detail) {
        const name = item.loc?.[item.loc.length - 1];
        if (name !== undefined) out[name] = out[name] ? `${out[name]}; ${item.msg}` : item.msg;
      }
    }
    return out;
  }
}

// One human-readable line from a FastAPI "detail": a string or a list of field errors.
export function describe(detail) {
  if (detail == null) return "";
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail.map((d) => `${(d.loc || []).slice(1).join(".") || "request"}: ${d.msg}`).join("; ");
  }
  return JSON.stringify(detail);
}

// body: a plain object (sent as JSON), a Blob/File (sent raw, as POST /api/detect wants) or undefined.
export async function api(method, path, body) {
  const headers = {};
  const token = getToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  let payload;
  if (body instanceof Blob) {
    payload = body;
    headers["Content-Type"] = body.type || "application/octet-stream";
  } else if (body !== undefined) {
    payload = JSON.stringify(body);
    headers["Content-Type"] = "application/json";
  }
  const response = await fetch(`/api${path}`, { method, headers, body: payload, cache: "no-store" });
  if (response.status === 204) return null;
  const isJson = (response.headers.get("content-type") || "").includes("json");
  const data = isJson ? await response.json() : await response.text();
  if (!response.ok) throw new ApiError(response.status, isJson ? data.detail : data);
  return data;
}
