// What the user looks at, kept in the address bar (issue 13 item 1): the ticked runs, the
// inspected run, the tab and each run's colour survive a reload, and a copied link opens
// the same view. ?plot=ID,ID&run=ID&tab=NAME&colors=ID:RRGGBB,ID:RRGGBB (history
// .replaceState: no history entry per click). The token is never written here. An empty
// ?plot= says "nothing ticked" (issue 21 §5: an unticked run came back ticked on reload).

import { dash } from "./state.js";

const TABS = ["launch", "curves", "rollout", "surfaces", "maze", "viewer", "studies"];
const ID = /^[A-Za-z0-9_-]{1,64}$/;

// What the address asked for at load; `tab` null when it named none.
export const fromUrl = { plotted: [], current: null, tab: null, colors: {} };

export function readUrlState() {
  const p = new URLSearchParams(location.search);
  fromUrl.plotted = (p.get("plot") || "").split(",").filter((id) => ID.test(id));
  if (p.has("plot")) dash.plotChosen = true;
  fromUrl.current = ID.test(p.get("run") || "") ? p.get("run") : null;
  fromUrl.tab = TABS.includes(p.get("tab")) ? p.get("tab") : null;
  for (const pair of (p.get("colors") || "").split(",")) {
    const [id, hex] = pair.split(":");
    if (ID.test(id || "") && /^[0-9a-fA-F]{6}$/.test(hex || "")) fromUrl.colors[id] = `#${hex.toLowerCase()}`;
  }
  // the curves' view (issue 41 §5): x axis, log y, EMA weight, window
  if (["steps", "wall"].includes(p.get("x"))) dash.curves.x = p.get("x");
  dash.curves.log = p.get("log") === "1";
  const ema = Number(p.get("ema"));
  if (ema > 0 && ema < 1) dash.curves.ema = Math.round(ema * 100) / 100;
  const win = Number(p.get("win"));
  if (Number.isInteger(win) && win > 1 && win <= 25) dash.curves.window = win;
  for (const id of fromUrl.plotted) dash.plotted.add(id);
  if (fromUrl.current) dash.current = fromUrl.current;
  Object.assign(dash.colors, fromUrl.colors);
}

let pending = false;
export function writeUrlState() {
  if (pending) return;
  pending = true;
  queueMicrotask(() => {
    pending = false;
    const p = new URLSearchParams();
    const known = (id) => !dash.runs.length || dash.runs.some((r) => r.id === id);
    const plotted = [...dash.plotted].filter(known);
    if (plotted.length) p.set("plot", plotted.join(","));
    else if (dash.plotChosen) p.set("plot", ""); // unticked on purpose: keep it so
    if (dash.current) p.set("run", dash.current);
    if (dash.tab) p.set("tab", dash.tab);
    // colours of the runs shown: ticked, inspected
    const shown = new Set([...plotted, dash.current].filter(Boolean));
    const colors = [...shown].filter((id) => dash.colors[id]).map((id) => `${id}:${dash.colors[id].slice(1)}`);
    if (colors.length) p.set("colors", colors.join(","));
    const c = dash.curves;
    if (c.x !== "episode") p.set("x", c.x);
    if (c.log) p.set("log", "1");
    if (c.ema > 0) p.set("ema", String(c.ema));
    if (c.window > 1) p.set("win", String(c.window));
    const query = p.toString().replace(/%2C/g, ",").replace(/%3A/g, ":");
    const url = location.pathname + (query ? `?${query}` : "") + location.hash;
    if (url !== location.pathname + location.search + location.hash) history.replaceState(null, "", url);
  });
}
