// The 3D viewer (viser), embedded.

import { api } from "./api.js";
import { $, el } from "./dom.js";

export async function loadViewer() {
  const frame = $("#viewer-frame");
  const note = $("#viewer-note");
  try {
    const { url } = await api("/api/viewer");
    if (!url) {
      note.textContent = "The 3D viewer is off (the server was started with --no-viewer, or it could not start: see the server's log).";
      frame.hidden = true;
      return;
    }
    note.replaceChildren("Replays and surfaces in MuJoCo (viser). ", el("a", { href: url, target: "_blank", rel: "noopener", text: `Open ${url} in its own tab` }), ".");
    if (frame.getAttribute("src") !== url) frame.src = url;
    frame.hidden = false;
  } catch (err) {
    note.textContent = err.message;
  }
}
