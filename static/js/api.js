// The API client: every request goes to /api (DESIGN), with the token when one is set.

import { $ } from "./dom.js";
import { locLabel } from "./format.js";
import { session } from "./state.js";

class ApiError extends Error {
  constructor(status, detail) {
    super(describeDetail(detail));
    this.status = status;
    this.detail = detail;
  }
}

export function describeDetail(detail) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) return detail.map((e) => `${locLabel(e.loc)}: ${e.msg}`).join("; ");
  return String(detail);
}

export function withToken(path) {
  if (!session.token) return path;
  return path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(session.token);
}

// A text answer (e.g. text/csv), with the token in the header as for api().
export async function apiText(path) {
  const headers = session.token ? { Authorization: `Bearer ${session.token}` } : {};
  const res = await fetch(path, { headers });
  if (res.status === 401) $("#auth-banner").hidden = false;
  const text = await res.text();
  if (!res.ok) {
    let detail = text;
    try { detail = JSON.parse(text).detail; } catch { /* not JSON */ }
    throw new ApiError(res.status, detail || res.statusText);
  }
  return text;
}

export function saveBlob(blob, filename) {
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

export async function api(path, { method = "GET", body, signal } = {}) {
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (session.token) headers.Authorization = `Bearer ${session.token}`;
  const res = await fetch(path, {
    method, headers, signal, body: body === undefined ? undefined : JSON.stringify(body),
  });
  if (res.status === 401) $("#auth-banner").hidden = false;
  let data = null;
  if (res.status !== 204) {
    try { data = await res.json(); } catch { data = null; }
  }
  if (!res.ok) throw new ApiError(res.status, (data && data.detail) || res.statusText);
  return data;
}
