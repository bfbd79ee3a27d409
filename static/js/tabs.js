// Tabs: plotly sizes a plot from its container, so each view draws when shown. The tab
// bar is an ARIA tablist (issue 21 §5): each tab controls its panel, the selected tab is
// the one in the Tab order, Left/Right (Home/End) move between tabs and show them.

import { emit } from "./bus.js";
import { dash } from "./state.js";
import { writeUrlState } from "./url.js";

const tabButtons = () => [...document.querySelectorAll(".tabs [data-tab]")];

export function wireTabs() {
  const buttons = tabButtons();
  for (const b of buttons) {
    b.id = `tab-button-${b.dataset.tab}`;
    b.setAttribute("aria-controls", `tab-${b.dataset.tab}`);
    const panel = document.getElementById(`tab-${b.dataset.tab}`);
    if (panel) panel.setAttribute("aria-labelledby", b.id);
    b.addEventListener("click", () => showTab(b.dataset.tab));
    b.addEventListener("keydown", (ev) => {
      const i = buttons.indexOf(b), n = buttons.length;
      const next = { ArrowRight: (i + 1) % n, ArrowLeft: (i - 1 + n) % n, Home: 0, End: n - 1 }[ev.key];
      if (next === undefined) return;
      ev.preventDefault();
      showTab(buttons[next].dataset.tab);
      buttons[next].focus();
    });
  }
}

export function showTab(name) {
  dash.tab = name;
  writeUrlState();
  for (const b of tabButtons()) {
    const selected = b.dataset.tab === name;
    b.setAttribute("aria-selected", String(selected));
    b.tabIndex = selected ? 0 : -1;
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
