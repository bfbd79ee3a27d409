// Coupling index and critic calibration of the surfaces tab's checkpoint and experiment
// (issue 21): a heat map of actions x state groups (thesis Figs. 5-1, 5-4 as a number:
// does cart 2's force depend on cart 1's states?) and Q(s, π(s)) against the discounted
// Monte-Carlo return over the checkpoint's own rollouts, and the coupling index as a
// curve over the run's checkpoints (one line per action ← group cell: watch cart 2's
// force come to depend on cart 1's states, or not). Computed on request (the first one
// rolls the policy out), from …/{tag}/coupling, …/{tag}/calibration and /runs/{id}/coupling
// (each checkpoint computed once on the server, then cached).

import { api } from "./api.js";
import { $ } from "./dom.js";
import { episodeNumber, fmt, plotConfig } from "./format.js";
import { dash } from "./state.js";

let seq = 0;

// A column by its entries (issue 41 §14: "stage 0" read as a time): their common prefix
// as a pattern (cart1/*), else the first two and a count; the stage that opens them after.
function groupLabel(name, members) {
  const heads = [...new Set(members.map((m) => m.split("/")[0]))];
  const what = members.length === 1 ? members[0]
    : heads.length === 1 && members.every((m) => m.includes("/")) ? `${heads[0]}/*`
    : `${members.slice(0, 2).join(", ")}${members.length > 2 ? ` +${members.length - 2}` : ""}`;
  return /^stage \d+$/.test(name) ? `${what} (opened in ${name})` : what === name ? name : `${name}: ${what}`;
}

function drawCoupling(c) {
  const z = c.index;
  const text = z.map((row, a) => row.map((v) => (c.open_actions[a] ? v.toFixed(2) : "closed")));
  const groups = c.groups.map((g, i) => groupLabel(g, c.members[i]));
  const node = $("#cp-plot");
  Plotly.react(node, [{
    type: "heatmap", z, x: groups, y: c.action_names, text, texttemplate: "%{text}",
    zmin: 0, zmax: 1, colorscale: [[0, "#f7fbff"], [0.5, "#6baed6"], [1, "#08306b"]], colorbar: { title: { text: "share" } },
    customdata: c.members.map((m) => m.join(", ")),
    hovertemplate: "%{y} ← %{x}: %{z:.3f}<extra></extra>",
  }], {
    title: { text: `${c.network === "actor" ? "Actor" : "Critic"} coupling · experiment ${c.experiment} · stage ${c.stage}`, font: { size: 14 } },
    margin: { l: 110, r: 20, t: 40, b: 80 }, yaxis: { autorange: "reversed" },
  }, plotConfig(`coupling-${c.network}`));
  node.dataset.draws = String(Number(node.dataset.draws || 0) + 1);
}

function drawCalibration(k) {
  const q = k.points.map((p) => p[2]);
  const g = k.points.map((p) => p[3]);
  const all = [...q, ...g];
  const lo = all.length ? Math.min(...all) : 0;
  const hi = all.length ? Math.max(...all) : 1;
  const node = $("#cal-plot");
  const stats = k.states
    ? `r = ${k.pearson === null ? "—" : k.pearson.toFixed(2)} · mean Q / mean G = ${k.ratio === null ? "—" : fmt(k.ratio)} · mean(Q − G) = ${fmt(k.bias)}`
    : "nothing to compare";
  Plotly.react(node, [
    { type: "scattergl", mode: "markers", x: g, y: q, name: "states", marker: { size: 4, opacity: 0.5 },
      text: k.points.map((p) => `start ${p[0]}, t = ${p[1]}`), hovertemplate: "%{text}<br>G %{x:.3g} · Q %{y:.3g}<extra></extra>" },
    { type: "scatter", mode: "lines", x: [lo, hi], y: [lo, hi], name: "Q = G", line: { dash: "dot", color: "#888" } },
  ], {
    // the title left of plotly's toolbar, a line above the plot (issue 41 §17)
    title: { text: `Critic calibration (${k.tail}) · ${stats}`, font: { size: 13 }, x: 0, xanchor: "left", y: 0.98, yanchor: "top" },
    margin: { l: 60, r: 20, t: 60, b: 50 }, showlegend: false,
    // TD3's and SAC's twin critics: the smaller one, as their targets read them (issue 39)
    xaxis: { title: { text: "discounted Monte-Carlo return G" } }, yaxis: { title: { text: k.value === "V" ? "V(s)" : `${k.value || "Q"}(s, π(s))` } },
  }, plotConfig("calibration"));
  node.dataset.draws = String(Number(node.dataset.draws || 0) + 1);
}

function drawCurve(curve, shownTag) {
  const node = $("#cp-curve");
  const first = curve.coupling[0];
  if (!first) { Plotly.purge(node); return; }
  const x = curve.checkpoints.map((c) => episodeNumber(c.episode));
  const labels = curve.checkpoints.map((c) => c.label);
  const traces = [];
  first.action_names.forEach((action, a) => first.groups.forEach((name, g) => {
    const group = groupLabel(name, first.members[g]);
    traces.push({
      type: "scatter", mode: "lines+markers", x, name: `${action} ← ${group}`, text: labels,
      y: curve.coupling.map((k) => (k.open_actions[a] ? k.index[a][g] : null)),
      hovertemplate: `${action} ← ${group}: %{y:.3f}<br>%{text}<extra></extra>`,
    });
  }));
  const at = curve.checkpoints.findIndex((c) => c.tag === shownTag);
  const shapes = at < 0 ? [] : [{ type: "line", x0: x[at], x1: x[at], yref: "paper", y0: 0, y1: 1, line: { dash: "dot", color: "#888" } }];
  Plotly.react(node, traces, {
    title: { text: `${first.network === "actor" ? "Actor" : "Critic"} coupling over the run's checkpoints · experiment ${first.experiment} (dotted: the checkpoint above)`, font: { size: 14 } },
    margin: { l: 60, r: 20, t: 40, b: 50 }, shapes,
    // episodes are whole numbers: no 2.5 between checkpoints 2 and 3 of a short run
    xaxis: { title: { text: "episode" }, tickformat: "d", ...(Math.max(...x) - Math.min(...x) <= 10 ? { dtick: 1 } : {}) },
    yaxis: { title: { text: "share of the action's dependence" }, range: [0, 1.05] },
  }, plotConfig(`coupling-curve-${first.network}`));
  node.dataset.draws = String(Number(node.dataset.draws || 0) + 1);
  node.dataset.points = String(x.length);
}

async function compute() {
  const tag = $("#sf-checkpoint").value;
  if (!dash.current || !tag) { $("#cp-info").textContent = "choose a run and a checkpoint first"; return; }
  const experiment = Number($("#sf-experiment").value) || 0;
  const base = `/api/runs/${dash.current}/checkpoints/${encodeURIComponent(tag)}`;
  const cq = new URLSearchParams({ experiment, groups: $("#cp-groups").value, network: $("#cp-network").value });
  const kq = new URLSearchParams({ experiment, tail: $("#cp-tail").value });
  const mine = ++seq;
  $("#cp-info").textContent = "computing (the first request rolls the policy out)…";
  try {
    const c = await api(`${base}/coupling?${cq}`);
    const k = await api(`${base}/calibration?${kq}`);
    if (mine !== seq) return;
    drawCoupling(c);
    drawCalibration(k);
    const curve = await api(`/api/runs/${dash.current}/coupling?${cq}`);
    if (mine !== seq) return;
    drawCurve(curve, tag);
    let info = `${c.states} visited states of ${c.seeds.length} rollouts · coupling ${c.ms.toFixed(0)} ms, calibration ${k.ms.toFixed(0)} ms, curve over ${curve.checkpoints.length} checkpoints ${curve.ms.toFixed(0)} ms · ${c.method}`;
    if (k.note) info += ` · ${k.note}`;
    else if (k.tail === "drop") info += ` · calibration over states with ≥ ${k.horizon} steps left (γ^${k.horizon} ≤ ${k.tail_tol})`;
    $("#cp-info").textContent = info;
  } catch (err) {
    if (mine === seq) $("#cp-info").textContent = err.message;
  }
}

export function wireCoupling() {
  $("#cp-compute").addEventListener("click", compute);
  for (const id of ["#cp-groups", "#cp-network", "#cp-tail"]) $(id).addEventListener("change", () => { if (Number($("#cp-plot").dataset.draws || 0)) compute(); });
}
