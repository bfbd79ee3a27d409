// The 3D viewer (viser), embedded through the dashboard's own port and token: the page
// and its websocket are proxied under /viewer (app/routes/viewer_proxy.py), so a remote
// browser reaches it wherever it reaches the dashboard. The iframe follows the run and
// checkpoint the dashboard inspects: the first selection rides in the websocket URL
// viser's client is told to use (?websocket=), with this page's key (?tab=); later ones
// go to POST /api/viewer/follow, which updates that running viewer session in place
// (app/viewer/follow.py), so its compare mode, playback position, ghosts and camera stay
// (issue 21.5). The iframe is loaded once. Each page is its own viewer client.

import { api } from "./api.js";
import { on } from "./bus.js";
import { $, el } from "./dom.js";
import { dash, session } from "./state.js";

const FOLLOW_MS = 1000; // how often the shown tab checks whether the selection moved
// This page's key for its iframe's viewer session (a reload is a new page, a new key).
export const viewerTab = Array.from(crypto.getRandomValues(new Uint8Array(9)), (b) => b.toString(16).padStart(2, "0")).join("");

// What the dashboard inspects: the current run and the surface (else rollout) checkpoint.
export function inspected() {
  const pick = (id) => { const s = document.getElementById(id); return s && s.value ? s.value : null; };
  return { run: dash.current || null, checkpoint: pick("sf-checkpoint") || pick("ro-checkpoint") };
}

// The iframe's address for a selection: viser's page, told which websocket to open;
// `tab`: with this page's key (the iframe), or without (a tab of its own).
export function viewerSrc({ run, checkpoint }, tab = true) {
  const ws = new URL("/viewer/ws", location.href);
  ws.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  if (session.token) ws.searchParams.set("token", session.token);
  if (tab) ws.searchParams.set("tab", viewerTab);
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
  if ((want.run || "") === frame.dataset.run && (want.checkpoint || "") === frame.dataset.checkpoint) return;
  if (frame.dataset.src && !want.run) return; // nothing chosen now: keep what is shown
  frame.dataset.run = want.run || "";
  frame.dataset.checkpoint = want.checkpoint || "";
  if (!frame.dataset.src) {
    // the first time: load the viewer, its first selection in the websocket URL
    frame.dataset.src = viewerSrc(want);
    frame.src = frame.dataset.src;
  } else {
    // the viewer runs: its session updates the scene in place (no reload); a session not
    // connected yet is shown it when it connects
    api("/api/viewer/follow", {
      method: "POST", body: { tab: viewerTab, run: want.run, checkpoint: want.checkpoint },
    }).then((r) => {
      frame.dataset.follows = String(Number(frame.dataset.follows || 0) + 1);
      frame.dataset.followed = String(r.followed); // false: shown when the iframe connects
    })
      .catch((err) => { $("#viewer-note").textContent = `The viewer did not follow: ${err.message}`; });
  }
  const what = want.run ? `run ${want.run}${want.checkpoint ? `, ${want.checkpoint}` : ""}` : "no run chosen yet";
  $("#viewer-note").replaceChildren(
    `Replays and surfaces in MuJoCo (viser), showing the inspected ${what}. `,
    el("a", { href: viewerSrc(want, false), target: "_blank", rel: "noopener", text: "Open it in its own tab" }), ".",
  );
}

on("tab-shown", (name) => {
  if (name === "viewer") loadViewer();
});
