// Tabs: plotly sizes a plot from its container, so each view draws when shown.

import { refreshCheckpoints } from "./checkpoints.js";
import { drawCurves } from "./curves.js";
import { drawMazes } from "./maze.js";
import { dash } from "./state.js";
import { requestSurface } from "./surfaces.js";
import { writeUrlState } from "./url.js";
import { loadViewer } from "./viewer.js";

export function showTab(name) {
  dash.tab = name;
  writeUrlState();
  for (const b of document.querySelectorAll(".tabs [data-tab]")) {
    b.setAttribute("aria-selected", String(b.dataset.tab === name));
  }
  for (const s of document.querySelectorAll(".tab")) s.hidden = s.id !== `tab-${name}`;
  // plotly sizes a plot from its container: draw when visible
  if (name === "curves") drawCurves();
  if (name === "rollout") refreshCheckpoints();
  if (name === "surfaces") refreshCheckpoints().then(() => requestSurface());
  if (name === "viewer") loadViewer();
  if (name === "maze") drawMazes();
  if (name === "rollout") for (const id of ["ro-states", "ro-actions", "ro-rewards"]) resizePlot(id);
  if (name === "surfaces") resizePlot("sf-plot");
}

function resizePlot(id) {
  const node = document.getElementById(id);
  if (node && node.data && window.Plotly) Plotly.Plots.resize(node);
}
