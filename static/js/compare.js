// Rollout comparison (issue 13.8): two checkpoints of the inspected run from the same
// start, their states and actions overlaid (thesis Figs. 4-1 to 4-8 side by side), and
// each rollout as a filmstrip of snapshots (every 10 steps, thinned to 30; thesis Figs. 9-17), rendered
// by MuJoCo offscreen on the server (GET /api/runs/{id}/compare, …/filmstrip.png).
// Builds its own panel at the end of the Rollout tab (main.js calls wireCompare once).

import { api, describeDetail } from "./api.js";
import { checkpoints, otherGroups, splitChoice } from "./checkpoints.js";
import { $, el } from "./dom.js";
import { entryLabel, fmt, PALETTE, PLOT_CONFIG, runById } from "./format.js";
import { dash, session } from "./state.js";

const STYLE = { a: { dash: "dot", width: 2, opacity: 0.9 }, b: { dash: "solid", width: 1.6, opacity: 1 } };
const urls = []; // object URLs of the shown filmstrips, revoked when replaced

function build() {
  const tab = $("#tab-rollout");
  if (!tab || $("#cmp")) return;
  const select = (id) => el("select", { id });
  tab.append(el("section", { id: "cmp", class: "compare" },
    el("h3", { text: "Compare two checkpoints from one start" }),
    el("p", { class: "hint", text: "The same experiment and start seed (above) under two checkpoints, each at its own stage: dotted A, solid B. Below, each rollout as snapshots every 10 steps (MuJoCo's offscreen rendering of the recorded poses)." }),
    el("div", { class: "controls" },
      el("label", {}, "A ", select("cmp-a")),
      el("label", {}, "B ", select("cmp-b")),
      el("label", {}, "Snapshot every ", el("input", { id: "cmp-every", type: "number", min: "1", max: "1000", step: "1", value: "10" })),
      el("button", { id: "cmp-go", type: "button", class: "primary", text: "Compare", onclick: doCompare }),
      el("span", { id: "cmp-status", class: "muted", "aria-live": "polite" })),
    el("div", { id: "cmp-states", class: "plot tall" }),
    el("div", { id: "cmp-actions", class: "plot" }),
    el("div", { id: "cmp-rewards", class: "plot" }),
    el("div", { id: "cmp-strips", class: "filmstrips" })));
}

// The selects follow the inspected run's checkpoints (A: end of stage 0, B: the newest).
function syncOptions() {
  const list = checkpoints.list || [];
  const key = list.map((c) => c.tag).join(",") + "|" + checkpoints.others.map((o) => `${o.run.id}:${o.list.length}`).join(",");
  const a = $("#cmp-a"), b = $("#cmp-b");
  if (!a || a.dataset.key === `${dash.current}:${key}`) return;
  a.dataset.key = `${dash.current}:${key}`;
  for (const [s, fallback] of [[a, list.find((c) => c.tag === "stage-0-end") || list[0]], [b, list.find((c) => c.tag === "latest") || list[list.length - 1]]]) {
    const keep = s.value;
    s.replaceChildren(...list.map((c) => el("option", { value: c.tag, text: c.label })));
    if (!list.length) s.append(el("option", { value: "", text: "no checkpoint yet" }));
    if (s === b) s.append(...otherGroups()); // B from another run on the task (issue 41 §4)
    s.value = [...s.options].some((o) => o.value === keep) ? keep : fallback ? fallback.tag : "";
  }
}

async function doCompare() {
  const run = runById(dash.current);
  const status = $("#cmp-status");
  const a = $("#cmp-a").value;
  const { run: bRun, tag: b } = splitChoice($("#cmp-b").value);
  if (!run || !a || !b) { status.textContent = "choose a run with two checkpoints"; return; }
  const experiment = $("#ro-experiment").value || "0", seed = $("#ro-seed").value || "0";
  const params = new URLSearchParams({ a, b, experiment, seed });
  if (bRun) params.set("b_run", bRun);
  status.textContent = "rolling out both…";
  try {
    const r = await api(`/api/runs/${run.id}/compare?${params}`);
    draw(r);
    const label = (tag) => { const c = checkpoints.list.find((x) => x.tag === tag); return c ? c.label : tag; };
    status.textContent = `A ${label(a)}: return ${fmt(r.a.total_return)} · B ${label(b)}: return ${fmt(r.b.total_return)}` + (r.start_gap > 1e-6 ? ` · the starts differ by up to ${fmt(r.start_gap)}` : " · same start");
    const every = $("#cmp-every").value || "10";
    // another run's B has no row in this run's filmstrip: A's alone, and B says whose it is
    if (bRun) status.textContent += ` (B is run ${bRun}'s; the snapshots show A)`;
    await strips(run.id, bRun ? [["A", a]] : [["A", a], ["B", b]], { experiment, seed, every });
  } catch (err) {
    status.textContent = err.status === 422 ? describeDetail(err.detail) : err.message;
  }
}

function draw(r) {
  const names = r.b.observation_names;
  const columns = names.length > 4 ? 2 : 1;
  const rows = Math.ceil(names.length / columns);
  const axis = (i) => (i === 0 ? "" : String(i + 1));
  const traces = [];
  const layout = {
    title: { text: `States from one start: A (dotted) vs B (solid), experiment ${r.b.experiment}, seed ${r.b.seed}`, font: { size: 14 } },
    grid: { rows, columns, pattern: "independent", ygap: 0.35, xgap: 0.16 },
    margin: { l: 60, r: 20, t: 50, b: 40 }, showlegend: false, height: Math.max(260, 120 * rows + 70),
  };
  names.forEach((name, i) => {
    const ax = axis(i);
    for (const which of ["a", "b"]) {
      const ro = r[which];
      const k = ro.observation_names.indexOf(name);
      if (k < 0) continue;
      traces.push({ x: ro.time, y: ro.states.map((s) => s[k]), xaxis: `x${ax}`, yaxis: `y${ax}`, mode: "lines", name: `${which.toUpperCase()} ${name}`,
        line: { color: PALETTE[i % PALETTE.length], dash: STYLE[which].dash, width: STYLE[which].width }, opacity: STYLE[which].opacity,
        hovertemplate: `${which.toUpperCase()} t %{x:.2f} s<br>${name} %{y:.3f}<extra></extra>` });
    }
    layout[`yaxis${ax}`] = { title: { text: entryLabel(r.b.task, name), font: { size: 10 } } };
    layout[`xaxis${ax}`] = { title: { text: i >= names.length - columns ? "time [s]" : "", font: { size: 11 } } };
  });
  const node = $("#cmp-states");
  node.style.height = `${layout.height}px`;
  Plotly.react(node, traces, layout, PLOT_CONFIG);

  const lines = (key, label) => ["a", "b"].flatMap((which) => {
    const ro = r[which];
    const t = ro.time.slice(0, -1);
    const series = key === "actions" ? ro.action_names.map((n, j) => [entryLabel(ro.task, n), ro.actions.map((v) => v[j])]) : [["reward", ro.rewards]];
    return series.map(([name, y], j) => ({ x: t, y, mode: "lines", name: `${which.toUpperCase()} ${name}`, line: { shape: key === "actions" ? "hv" : "linear", color: PALETTE[j % PALETTE.length], dash: STYLE[which].dash, width: STYLE[which].width }, legendgroup: label }));
  });
  const common = { margin: { l: 60, r: 20, t: 50, b: 40 }, xaxis: { title: { text: "time [s]" } }, legend: { orientation: "h", y: -0.25 } };
  Plotly.react($("#cmp-actions"), lines("actions", "actions"), { ...common, title: { text: "Actions sent to the task: A (dotted) vs B (solid)", font: { size: 14 } }, yaxis: { title: { text: "action" } } }, PLOT_CONFIG);
  Plotly.react($("#cmp-rewards"), lines("rewards", "rewards"), { ...common, title: { text: "Reward per step: A (dotted) vs B (solid)", font: { size: 14 } }, yaxis: { title: { text: "reward per step" } } }, PLOT_CONFIG);
}

// One image: A's snapshots in the top row, B's below, through one camera.
async function strips(runId, which, params) {
  const box = $("#cmp-strips");
  for (const u of urls.splice(0)) URL.revokeObjectURL(u);
  const caption = el("figcaption", { text: `snapshots every ${params.every} steps…` });
  const figure = el("figure", { class: "filmstrip", style: "margin:0.5em 0" }, caption);
  box.replaceChildren(figure);
  const headers = session.token ? { Authorization: `Bearer ${session.token}` } : {};
  const q = new URLSearchParams(params);
  for (const [, tag] of which) q.append("tag", tag);
  const res = await fetch(`/api/runs/${runId}/filmstrip.png?${q}`, { headers });
  if (!res.ok) {
    let detail = res.statusText;
    try { detail = describeDetail((await res.json()).detail); } catch { /* not JSON */ }
    caption.textContent = `no filmstrip: ${detail}`;
    return;
  }
  const url = URL.createObjectURL(await res.blob());
  urls.push(url);
  const steps = (res.headers.get("X-Filmstrip-Steps") || "").split(",").filter(Boolean);
  const [frameWidth, frameHeight] = (res.headers.get("X-Filmstrip-Frame") || "200x120").split("x").map(Number);
  const names = which.map(([name, tag]) => `${name} (${name === "A" ? "upper" : "lower"} frame): ${tag}`).join(" · ");
  caption.textContent = `${spacing(steps.map(Number), params.every)}, steps ${steps[0]}–${steps[steps.length - 1]} (MuJoCo offscreen rendering, one camera) · ${names} · click a snapshot to enlarge it`;
  figure.append(grid(url, steps, which.length, frameWidth, frameHeight, box));
}

// The strip as a grid of snapshots (issue 41 §8), all on one screen: a cell per snapshot,
// A's frame over B's, each cut from the one image (background-position), scaled so that
// every row of cells fits the window's height (never above the rendered size). A click
// on a cell shows its frames at full size above the grid.
function grid(url, steps, rows, frameWidth, frameHeight, box) {
  const pitchX = frameWidth + 2, pitchY = frameHeight + 4; // the strip's white lines (app/filmstrip.py)
  const stripW = steps.length * pitchX - 2, stripH = rows * pitchY - 4;
  const width = box.clientWidth || 1000, room = Math.max(240, window.innerHeight * 0.8);
  const gap = 6, label = 14;
  let columns = 1, scale = 1;
  for (columns = 1; columns <= steps.length; columns++) {
    scale = Math.min(1, (width - gap * (columns - 1)) / columns / frameWidth);
    const cellH = rows * frameHeight * scale + label + gap;
    if (Math.ceil(steps.length / columns) * cellH <= room) break;
  }
  columns = Math.min(columns, steps.length);
  const frame = (k, r, s) => el("div", { class: "strip-frame", style:
    `width:${Math.round(frameWidth * s)}px;height:${Math.round(frameHeight * s)}px;` +
    `background:url(${url}) no-repeat;background-size:${stripW * s}px ${stripH * s}px;` +
    `background-position:-${k * pitchX * s}px -${r * pitchY * s}px` });
  const zoom = el("div", { class: "strip-zoom", "aria-live": "polite" });
  const cells = steps.map((step, k) => {
    const cell = el("button", { type: "button", class: "strip-cell", "data-step": step, title: `step ${step}: enlarge`,
      style: `display:flex;flex-direction:column;gap:1px;padding:0;border:0;background:none;cursor:zoom-in` },
      ...Array.from({ length: rows }, (_, r) => frame(k, r, scale)),
      el("span", { text: `step ${step}`, style: "font-size:11px;color:#555;text-align:left" }));
    cell.addEventListener("click", () => {
      const open = zoom.dataset.step === String(step);
      zoom.dataset.step = open ? "" : String(step);
      zoom.replaceChildren(...(open ? [] : [el("div", { text: `step ${step} at full size (click it again to close)`, style: "font-size:12px" }),
        ...Array.from({ length: rows }, (_, r) => frame(k, r, 1))]));
    });
    return cell;
  });
  const cellsBox = el("div", { class: "strip-grid", "data-steps": steps.join(","), "data-columns": columns,
    role: "list", "aria-label": `${steps.length} snapshots`,
    style: `display:grid;grid-template-columns:repeat(${columns}, max-content);gap:${gap}px` }, ...cells);
  return el("div", {}, zoom, cellsBox);
}

// "Snapshots every N steps" only when they are: the server thins long episodes to 30.
function spacing(steps, asked) {
  const gaps = steps.slice(1).map((s, i) => s - steps[i]);
  if (!gaps.length) return "One snapshot";
  if (gaps.every((g) => g === gaps[0])) {
    const every = gaps[0] === 1 ? "at every step" : `every ${gaps[0]} steps`;
    return `Snapshots ${every}${gaps[0] !== Number(asked) ? ` (${asked} asked; thinned to ${steps.length})` : ""}`;
  }
  const mean = Math.round((steps[steps.length - 1] - steps[0]) / gaps.length);
  return `${steps.length} snapshots, about every ${mean} steps (${asked} asked; thinned to ${steps.length})`;
}

// The hook main.js calls once: the panel, and its checkpoint lists kept in step.
export function wireCompare() {
  build();
  setInterval(() => { if (dash.tab === "rollout") syncOptions(); }, 1000);
}
