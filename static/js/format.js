// How numbers, durations, entries, fields and runs read on the page.

import { catalog, dash } from "./state.js";

export const PALETTE = ["#2563eb", "#dc2626", "#16a34a", "#9333ea", "#ea580c", "#0891b2", "#be185d", "#4d7c0f", "#7c3aed", "#b45309"];
export const COMPONENT_DASH = ["solid", "dot", "dash", "longdash", "dashdot"];
// (plotly's own "share chart" button uploads to Plotly Cloud: not offered, the page works
// offline)
export const PLOT_CONFIG = {
  responsive: true, displaylogo: false, modeBarButtonsToRemove: ["sendChartToCloud", "sendDataToCloud"],
};

// Every plot exports itself (issue 13 item 9): the camera button saves a PNG, the disk
// button an SVG, both drawn by the bundled plotly in the page (offline), named after the
// plot and the inspected run.
export function plotConfig(name) {
  const filename = () => `flexrl-${dash.current || "runs"}-${name}`;
  return {
    ...PLOT_CONFIG,
    toImageButtonOptions: { format: "png", filename: filename(), scale: 2 },
    modeBarButtonsToAdd: [{
      name: "download-svg",
      title: "Download plot as SVG",
      icon: window.Plotly && Plotly.Icons ? Plotly.Icons.disk : undefined,
      click: (gd) => Plotly.downloadImage(gd, { format: "svg", filename: filename() }),
    }],
  };
}

export function fmt(v, digits = 3) {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  if (Math.abs(v) >= 1000 || (Math.abs(v) < 1e-3 && v !== 0)) return v.toExponential(2);
  if (Math.abs(v) >= 100) return v.toFixed(1);
  return Number(v.toPrecision(digits)).toString();
}

export function fmtDuration(s) {
  if (s === null || s === undefined) return "";
  s = Math.round(s);
  const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = s % 60;
  const mm = String(m).padStart(h ? 2 : 1, "0"), ss = String(sec).padStart(2, "0");
  return h ? `${h}:${mm}:${ss}` : `${mm}:${ss}`;
}

function unitOf(task, name) {
  const t = catalog.tasks[task];
  return t ? t.units[name] || "" : "";
}

export function entryLabel(task, name) {
  const unit = unitOf(task, name);
  return unit ? `${name} [${unit}]` : name;
}

function fieldTitle(name) {
  const prop = catalog.schema && catalog.schema.properties[name];
  return prop ? prop.title : name;
}

export function locLabel(loc) {
  const parts = (loc || []).filter((p) => !["body", "config", "overrides", "query"].includes(p));
  if (!parts.length) return "config";
  if (parts[0] === "curriculum" && parts.length > 1) return `Curriculum stage ${parts[1]}`;
  return [fieldTitle(parts[0]), ...parts.slice(1)].join(" › ");
}

// A run keeps its colour: from the address (url.js) when it names one, else its default,
// derived from the runs alone (issue 21 §5): oldest first, each run takes the palette entry
// its id hashes to, moved on past the entries older runs took. The same runs give the same
// colours in every session, whatever was ticked first or which link opened the page; a
// new run leaves the older runs' colours as they are.
let defaults = { key: null, colors: {} };

function idHash(id) {
  let h = 0;
  for (const ch of id) h = (h * 31 + ch.charCodeAt(0)) >>> 0;
  return h;
}

function defaultColors() {
  const ids = dash.runs.map((r) => r.id).reverse(); // the API lists the newest first
  const key = ids.join(",");
  if (defaults.key !== key) {
    const colors = {}, count = new Map();
    for (const id of ids) {
      // the least used entry from the hashed one on: distinct while the palette lasts
      const start = idHash(id) % PALETTE.length;
      let best = start;
      for (let i = 1; i < PALETTE.length; i++) {
        const k = (start + i) % PALETTE.length;
        if ((count.get(k) || 0) < (count.get(best) || 0)) best = k;
      }
      count.set(best, (count.get(best) || 0) + 1);
      colors[id] = PALETTE[best];
    }
    defaults = { key, colors };
  }
  return defaults.colors;
}

export function colorOf(id) {
  return dash.colors[id] || defaultColors()[id] || PALETTE[idHash(id) % PALETTE.length];
}

// Episodes count from 1 on the page: episode N is the state after N episodes trained, as
// the thesis counts them (flexrl_app/labels.py, the same for checkpoint labels). The API
// gives 0-based indices.
export const episodeNumber = (index) => index + 1;

export function rgba(hex, alpha) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${(n >> 16) & 255}, ${(n >> 8) & 255}, ${n & 255}, ${alpha})`;
}

export function runById(id) {
  return dash.runs.find((r) => r.id === id);
}

export function runLabel(run) {
  return `${run.name} (${run.id})`;
}
