// The maze's value function and greedy policy per checkpoint: a heat map of max_a Q(s, a)
// (lighter is higher, as in thesis Figs. 2-6, 2-9, 2-12) with the greedy move of every
// cell as a black arrow (Figs. 2-7, 2-10, 2-13). Drawn in 2D on canvases, one per
// checkpoint of the run, oldest first. Reads /api/runs/{id}/checkpoints/{tag}/maze only.

import { api } from "./api.js";
import { on } from "./bus.js";
import { $, el } from "./dom.js";
import { runById } from "./format.js";
import { dash } from "./state.js";

const CELL = 34; // px
// light = high (the thesis's figures); a dark-blue to yellow ramp
const RAMP = [[40, 30, 90], [40, 90, 140], [40, 150, 130], [120, 200, 80], [250, 230, 90]];
const ARROW = { left: [-1, 0], up: [0, -1], right: [1, 0], down: [0, 1] };

function colour(t) {
  const x = Math.min(Math.max(t, 0), 1) * (RAMP.length - 1);
  const i = Math.min(Math.floor(x), RAMP.length - 2);
  const f = x - i;
  const c = RAMP[i].map((v, k) => Math.round(v + f * (RAMP[i + 1][k] - v)));
  return `rgb(${c.join(",")})`;
}

// One checkpoint's table on a canvas; lo/hi: the colour scale shared by all panels.
export function drawMaze(canvas, m, lo, hi) {
  canvas.width = m.cols * CELL;
  canvas.height = m.rows * CELL;
  const g = canvas.getContext("2d");
  for (let r = 0; r < m.rows; r++) {
    for (let c = 0; c < m.cols; c++) {
      const x = c * CELL, y = r * CELL;
      const goal = r === m.goal[0] && c === m.goal[1]; // terminal: Q is 0 there, paint it green
      g.fillStyle = m.walls[r][c] ? "#222" : goal ? "#1fae4b" : colour((m.value[r][c] - lo) / (hi - lo || 1));
      g.fillRect(x, y, CELL, CELL);
      const move = m.policy[r][c];
      if (move !== null) arrow(g, x + CELL / 2, y + CELL / 2, ARROW[m.moves[move]]);
    }
  }
  for (const [[r, c], stroke] of [[m.start, "#1f5bd8"], [m.goal, "#1fae4b"]]) {
    g.strokeStyle = stroke;
    g.lineWidth = 4;
    g.strokeRect(c * CELL + 2, r * CELL + 2, CELL - 4, CELL - 4);
  }
}

function arrow(g, cx, cy, [dx, dy]) {
  const L = CELL * 0.32, H = CELL * 0.16;
  const tx = cx + dx * L, ty = cy + dy * L;
  g.strokeStyle = g.fillStyle = "#000";
  g.lineWidth = 2;
  g.beginPath();
  g.moveTo(cx - dx * L, cy - dy * L);
  g.lineTo(tx, ty);
  g.stroke();
  g.beginPath();
  g.moveTo(tx + dx * 2, ty + dy * 2);
  g.lineTo(tx - dx * H - dy * H, ty - dy * H - dx * H);
  g.lineTo(tx - dx * H + dy * H, ty - dy * H + dx * H);
  g.fill();
}

export async function drawMazes() {
  const box = $("#maze-panels");
  const note = $("#maze-note");
  const run = runById(dash.current);
  if (!run || run.task !== "maze") {
    box.replaceChildren();
    note.textContent = "Click a maze run (Monte Carlo, SARSA, SARSA(λ) or Q-learning) in the list.";
    return;
  }
  // refused, as the Surfaces tab refuses it, not clamped to the last one (issue 41 §9)
  const field = $("#maze-experiment");
  const experiment = Number(field.value);
  const bad = !Number.isInteger(experiment) || experiment < 0 || experiment >= run.experiments;
  field.classList.toggle("invalid", bad);
  if (bad) {
    box.replaceChildren();
    note.textContent = `experiment ${field.value}: run ${run.id} has experiments 0 to ${run.experiments - 1}`;
    return;
  }
  note.textContent = "loading…";
  try {
    const list = await api(`/api/runs/${run.id}/checkpoints`);
    const tables = await Promise.all(
      list.map((c) => api(`/api/runs/${run.id}/checkpoints/${c.tag}/maze?experiment=${experiment}`)
        .then((m) => ({ c, m }))),
    );
    const values = tables.flatMap(({ m }) => m.value.flatMap((row, r) => row.filter((v, c) => v !== null && !(r === m.goal[0] && c === m.goal[1]))));
    const lo = Math.min(...values), hi = Math.max(...values);
    box.replaceChildren(...tables.map(({ c, m }) => {
      const canvas = el("canvas", { class: "maze-canvas", "data-tag": c.tag });
      drawMaze(canvas, m, lo, hi);
      return el("figure", { class: "maze-panel" }, canvas, el("figcaption", { text: c.label }));
    }));
    note.textContent = tables.length
      ? `${run.name}: max Q per cell, colour from ${lo.toFixed(1)} (dark) to ${hi.toFixed(1)} (light); arrows: greedy move; blue: start, green: goal.`
      : "no checkpoint yet";
  } catch (err) {
    note.textContent = err.message;
  }
}

// drawn when its tab is shown (tabs.js emits "tab-shown")
document.addEventListener("DOMContentLoaded", () => {
  $("#maze-experiment")?.addEventListener("change", drawMazes);
});

on("tab-shown", (name) => {
  if (name === "maze") drawMazes();
});
