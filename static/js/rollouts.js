// Rollout plots of states, actions and rewards (thesis Figs. 4-1 to 4-8).

import { api, describeDetail } from "./api.js";
import { checkpointOf, checkpoints } from "./checkpoints.js";
import { $ } from "./dom.js";
import { COMPONENT_DASH, entryLabel, fmt, PALETTE, plotConfig, runById } from "./format.js";
import { catalog, dash } from "./state.js";

async function doRollout() {
  const run = runById(dash.current);
  const tag = $("#ro-checkpoint").value;
  const status = $("#ro-status");
  if (!run || !tag) { status.textContent = "choose a run with a checkpoint"; return; }
  const params = new URLSearchParams({ experiment: $("#ro-experiment").value || "0", seed: $("#ro-seed").value || "0" });
  status.textContent = "rolling out…";
  try {
    const r = await api(`/api/runs/${run.id}/checkpoints/${encodeURIComponent(tag)}/rollout?${params}`);
    drawRollout(r);
    const comps = r.reward_components.map((c, k) => `${c} ${fmt(r.component_returns[k])}`).join(", ");
    const label = checkpointOf(tag) ? checkpointOf(tag).label : tag;
    // a run evaluated with its behaviour policy (ε-greedy) is rolled out greedily here: say
    // so, or the two returns read as one (issue 41 §10)
    const greedy = run.config.eval_policy === "behaviour" ? " · this rollout is greedy; the curves' evaluation acts ε-greedy (its eval_policy)" : "";
    status.textContent = `return ${fmt(r.total_return)}${r.reward_components.length > 1 ? ` (${comps})` : ""} · stage ${r.stage} · ${label}${greedy}`;
  } catch (err) {
    status.textContent = err.status === 422 ? describeDetail(err.detail) : err.message;
  }
}

function panels(names, columns) {
  const rows = Math.ceil(names.length / columns);
  return { rows, columns, axis: (i) => (i === 0 ? "" : String(i + 1)) };
}

function drawRollout(r) {
  const S = r.observation_names.length;
  const columns = S > 4 ? 2 : 1;
  const grid = panels(r.observation_names, columns);
  const traces = [];
  const layout = {
    title: { text: `States over one evaluation episode (experiment ${r.experiment}, seed ${r.seed})`, font: { size: 14 } },
    grid: { rows: grid.rows, columns, pattern: "independent", ygap: 0.35, xgap: 0.16 },
    margin: { l: 60, r: 20, t: 50, b: 40 }, showlegend: false, height: Math.max(260, 120 * grid.rows + 70),
  };
  r.observation_names.forEach((name, i) => {
    const a = grid.axis(i);
    traces.push({ x: r.time, y: r.states.map((s) => s[i]), xaxis: `x${a}`, yaxis: `y${a}`, mode: "lines", name, line: { width: 1.5, color: PALETTE[i % PALETTE.length] }, hovertemplate: `t %{x:.2f} s<br>${name} %{y:.3f}<extra></extra>` });
    layout[`yaxis${a}`] = { title: { text: entryLabel(r.task, name), font: { size: 10 } } };
    layout[`xaxis${a}`] = { title: { text: i >= S - columns ? "time [s]" : "", font: { size: 11 } } };
  });
  const statesNode = $("#ro-states");
  statesNode.style.height = `${layout.height}px`;
  Plotly.react(statesNode, traces, layout, plotConfig("rollout-states"));

  // actions in the task's units (a motor's gear times the normalised action), the
  // normalised value beside it on hover (issue 13 item 4)
  const tAct = r.time.slice(0, -1);
  const scales = (catalog.tasks[r.task] && catalog.tasks[r.task].action_scales) || {};
  Plotly.react($("#ro-actions"), r.action_names.map((name, j) => {
    const [scale, unit] = scales[name] || [1, ""];
    return {
      x: tAct, y: r.actions.map((a) => a[j] * scale), customdata: r.actions.map((a) => a[j]),
      mode: "lines", name: unit ? `${name} [${unit}]` : name, line: { shape: "hv", width: 1.5 },
      hovertemplate: `t %{x:.2f} s<br>${name} %{y:.3f} ${unit}${scale !== 1 ? " (normalised %{customdata:.3f})" : ""}<extra></extra>`,
    };
  }), {
    title: { text: "Actions sent to the task, in the task's units", font: { size: 14 } },
    margin: { l: 60, r: 20, t: 50, b: 40 },
    xaxis: { title: { text: "time [s]" } }, yaxis: { title: { text: "action [task units]" } }, legend: { x: 1.02, y: 1 },
  }, plotConfig("rollout-actions"));

  const rewardTraces = r.reward_components.map((c, k) => ({ x: tAct, y: r.components.map((v) => v[k]), mode: "lines", name: `${c} (component)`, line: { width: 1.5, dash: COMPONENT_DASH[k % COMPONENT_DASH.length] } }));
  if (r.reward_components.length > 1) rewardTraces.push({ x: tAct, y: r.rewards, mode: "lines", name: "reward (sum)", line: { width: 2, color: "#111" } });
  Plotly.react($("#ro-rewards"), rewardTraces, {
    title: { text: "Reward per step, per component", font: { size: 14 } },
    margin: { l: 60, r: 20, t: 50, b: 40 },
    xaxis: { title: { text: "time [s]" } }, yaxis: { title: { text: "reward per step" } }, legend: { x: 1.02, y: 1 },
  }, plotConfig("rollout-rewards"));
}

export function wireRollout() {
  $("#ro-go").addEventListener("click", doRollout);
  $("#ro-checkpoint").addEventListener("change", () => { $("#sf-checkpoint").value = $("#ro-checkpoint").value; });
}
