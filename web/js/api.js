// The REST API under /api/v1 with the bearer token; errors are ApiError with the server's {error, detail, field}.

const TOKEN_KEY = "phri.token";

export class ApiError extends Error {
  constructor(status, body) {
    super(body && body.detail ? body.detail : `HTTP ${status}`);
    this.status = status;
    this.error = body && body.error;
    this.field = body && body.field;
    this.errors = (body && body.errors) || [];
  }
}

export const auth = {
  // sessionStorage: closing the tab logs out (shared clinic computers).
  get token() { return sessionStorage.getItem(TOKEN_KEY); },
  set(token) { sessionStorage.setItem(TOKEN_KEY, token); },
  clear() { sessionStorage.removeItem(TOKEN_KEY); },
  onUnauthorized: null,
};

export function authHeaders() {
  const t = auth.token;
  return t ? { Authorization: `Bearer ${t}` } : {};
}

export async function api(path, { method = "GET", body, headers = {}, raw = false, signal } = {}) {
  const h = { ...authHeaders(), ...headers };
  let payload = body;
  if (body !== undefined && typeof body !== "string" && !(body instanceof FormData) && !(body instanceof Blob)) {
    h["Content-Type"] = "application/json";
    payload = JSON.stringify(body);
  }
  let r;
  try {
    r = await fetch(`/api/v1${path}`, { method, headers: h, body: payload, signal, cache: "no-store" });
  } catch (e) {
    if (e.name === "AbortError") throw e;
    throw new ApiError(0, { error: "network", detail: "The server does not answer. Check that it is running." });
  }
  if (r.status === 401 && auth.token && !path.startsWith("/auth/login")) {
    auth.clear();
    if (auth.onUnauthorized) auth.onUnauthorized();
  }
  if (!r.ok) {
    let b;
    try { b = await r.json(); } catch { b = { error: `http_${r.status}`, detail: r.statusText || `HTTP ${r.status}` }; }
    throw new ApiError(r.status, b);
  }
  if (raw) return r;
  if (r.status === 204) return null;
  return r.json();
}

// Reports and exports need the bearer token, so a plain link cannot fetch them: fetch, then save the blob.
export async function download(path, filename) {
  const r = await api(path, { raw: true });
  const blob = await r.blob();
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 30000);
}
