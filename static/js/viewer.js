// The 3D viewer (viser), embedded through the dashboard's own port and token: the page
// and its websocket are proxied under /viewer (app/routes/viewer_proxy.py), so a remote
// browser reaches it wherever it reaches the dashboard. The iframe follows the run and
// checkpoint the dashboard inspects: they ride in the websocket URL viser's client is
// told to use (?websocket=), and the viewer's session for that tab loads them
// (app/viewer/follow.py). Each tab is its own viewer client with its own state.

import { api } from "./api.js";
import { on } from "./bus.js";
import { $, el } from "./dom.js";
import { dash, session } from "./state.js";

const FOLLOW_MS = 1000; // how often the shown tab checks whether the selection moved

// What the dashboard inspects: the current run and the surface (else rollout) checkpoint.
export function inspected() {
  const pick = (id) => { const s = document.getElementById(id); return s && s.value ? s.value : null; };
  return { run: dash.current || null, checkpoint: pick("sf-checkpoint") || pick("ro-checkpoint") };
}

// The iframe's address for a selection: viser's page, told which websocket to open.
export function viewerSrc({ run, checkpoint }) {
  const ws = new URL("/viewer/ws", location.href);
  ws.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  if (session.token) ws.searchParams.set("token", session.token);
  if (run) ws.searchParams.set("run", run);
  if (run && checkpoint) ws.searchParams.set("checkpoint", checkpoint);
  const page = new URLSearchParams();
  if (session.token) page.set("token", session.token);
  page.set("websocket", ws.href);
  return `/viewer/?${page}`;
}

let running = null; // null: not asked yet; false: the server runs no viewer
let follower = null;

export async function loadViewer() {
  const frame = $("#viewer-frame");
  const note = $("#viewer-note");
  try {
    if (running === null) running = Boolean((await api("/api/viewer")).url);
    if (!running) {
      note.textContent = "The 3D viewer is off (the server was started with --no-viewer, or it could not start: see the server's log).";
      frame.hidden = true;
      return;
    }
    showSelection();
    frame.hidden = false;
    if (!follower) follower = setInterval(() => { if (dash.tab === "viewer") showSelection(); }, FOLLOW_MS);
  } catch (err) {
    note.textContent = err.message;
  }
}

function showSelection() {
  const frame = $("#viewer-frame");
  const want = inspected();
  const src = viewerSrc(want);
  if (frame.dataset.src === src) return; // the same selection: keep the viewer's state
  frame.dataset.src = src;
  frame.dataset.run = want.run || "";
  frame.dataset.checkpoint = want.checkpoint || "";
  frame.src = src;
  const what = want.run ? `run ${want.run}${want.checkpoint ? `, ${want.checkpoint}` : ""}` : "no run chosen yet";
  $("#viewer-note").replaceChildren(
    `Replays and surfaces in MuJoCo (viser), showing the inspected ${what}. `,
    el("a", { href: src, target: "_blank", rel: "noopener", text: "Open it in its own tab" }), ".",
  );
}

on("tab-shown", (name) => {
  if (name === "viewer") loadViewer();
});
