// Tabs: plotly sizes a plot from its container, so each view draws when shown.

import { emit } from "./bus.js";
import { dash } from "./state.js";
import { writeUrlState } from "./url.js";

export function showTab(name) {
  dash.tab = name;
  writeUrlState();
  for (const b of document.querySelectorAll(".tabs [data-tab]")) {
    b.setAttribute("aria-selected", String(b.dataset.tab === name));
  }
  for (const s of document.querySelectorAll(".tab")) s.hidden = s.id !== `tab-${name}`;
  // plotly sizes a plot from its container: each view draws when shown ("tab-shown")
  emit("tab-shown", name);
  if (name === "rollout") for (const id of ["ro-states", "ro-actions", "ro-rewards"]) resizePlot(id);
  if (name === "surfaces") resizePlot("sf-plot");
}

function resizePlot(id) {
  const node = document.getElementById(id);
  if (node && node.data && window.Plotly) Plotly.Plots.resize(node);
}
