// The API client: every request goes to /api (DESIGN), with the token when one is set.

import { $, el } from "./dom.js";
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

// A 401 or 403: the server wants a token (none given) or refused the one given, told
// apart in the banner; a server that cannot be reached makes fetch throw instead.
function checkAuth(res) {
  if (res.status !== 401 && res.status !== 403) return;
  const banner = $("#auth-banner");
  banner.classList.toggle("rejected", Boolean(session.token));
  if (session.token) {
    $("#auth-message").replaceChildren(
      el("strong", { text: "Token rejected" }), ` (HTTP ${res.status}): not this server's access token. Enter the one printed by `,
      el("code", { text: "flexrl serve" }), ", or the one in ", el("code", { text: "$FLEXRL_TOKEN" }), ".",
    );
  }
  banner.hidden = false;
}

// What a failed call says in the status line: a refused token, an error the server
// answered with, or no answer at all.
export function failureText(err) {
  if (err.status === 401 || err.status === 403) return session.token ? "token rejected" : "access token needed";
  if (err.status) return `server error ${err.status}: ${err.message}`;
  return `server unreachable: ${err.message}`;
}

export function withToken(path) {
  if (!session.token) return path;
  return path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(session.token);
}

// A text answer (e.g. text/csv), with the token in the header as for api().
export async function apiText(path) {
  const headers = session.token ? { Authorization: `Bearer ${session.token}` } : {};
  const res = await fetch(path, { headers });
  checkAuth(res);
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

// A file's bytes as the request body (an upload: POST /api/imports), with the token.
export async function apiUpload(path, file) {
  const headers = { "Content-Type": "application/octet-stream" };
  if (session.token) headers.Authorization = `Bearer ${session.token}`;
  const res = await fetch(path, { method: "POST", headers, body: file });
  checkAuth(res);
  let data = null;
  try { data = await res.json(); } catch { data = null; }
  if (!res.ok) throw new ApiError(res.status, (data && data.detail) || res.statusText);
  return data;
}

export async function api(path, { method = "GET", body, signal } = {}) {
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (session.token) headers.Authorization = `Bearer ${session.token}`;
  const res = await fetch(path, {
    method, headers, signal, body: body === undefined ? undefined : JSON.stringify(body),
  });
  checkAuth(res);
  let data = null;
  if (res.status !== 204) {
    try { data = await res.json(); } catch { data = null; }
  }
  if (!res.ok) throw new ApiError(res.status, (data && data.detail) || res.statusText);
  return data;
}
