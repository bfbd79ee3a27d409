// What each learner (config.algorithm) reads and has, so the page shows only what applies
// (issue 21 §4): the launch form's fields, the curves' titles, the actor's saturation
// chart, the surfaces. The fields each algorithm reads are the trainers' and agents'
// (flexrl_core/trainers/, flexrl_core/agents/; config.py's docstrings say the same);
// a field named in no list here is read by every algorithm and always shown.

import { on } from "./bus.js";
import { $, el } from "./dom.js";
import { runById } from "./format.js";
import { catalog, dash } from "./state.js";
import { showTab } from "./tabs.js";

export const TABULAR = ["monte_carlo", "sarsa", "sarsa_lambda", "q_learning"];

// DDPG and decentralized DDPG: the networks, the replay memory, the OU noise, the methods
// beyond the thesis (issue 15).
const DDPG = [
  "device", "precision", "critic", "batch_size", "actor_lr", "critic_lr", "gamma", "tau",
  "buffer_size", "ou_mu", "ou_sigma", "ou_theta", "warmup_episodes", "updates_per_step",
  "actor_hidden", "actor_layers", "critic_hidden", "critic_column_hidden", "critic_layers",
  "actor_preact_penalty", "leaky_slope", "exploration_decay", "target_update_steps",
  "noise_schedule", "noise_decay_episodes", "teacher", "replay_at_switch",
  "replay_old_fraction", "critic_freeze_earlier", "distill_weight", "distill_decay_episodes",
];
const TABULAR_TD = ["gamma", "alpha", "epsilon", "exploration_decay", "eval_policy"];
// issue 39: TD3 (OU with θ = 1 is its Gaussian exploration) and SAC (explores by its own
// policy: no OU noise, no σ schedule); each also reads its own section (td3.*, sac.*)
const NOISE = ["ou_mu", "ou_sigma", "ou_theta", "noise_schedule", "noise_decay_episodes"];
const TD3 = DDPG.filter((f) => f !== "critic_freeze_earlier");
const SAC = TD3.filter((f) => !NOISE.includes(f));
const USES = {
  ddpg: DDPG,
  decentralized: DDPG,
  td3: TD3,
  sac: SAC,
  // Q-network (critic_hidden x critic_layers), Adam at critic_lr, replay, ε-greedy
  dqn: [
    "device", "batch_size", "buffer_size", "updates_per_step", "gamma", "tau", "target_update_steps",
    "critic_hidden", "critic_layers", "leaky_slope", "critic_lr", "epsilon", "exploration_decay",
    "discrete_actions", "eval_policy",
  ],
  // step sizes α: actor_lr, critic_lr, model_lr; Gaussian exploration σ: ou_sigma
  mlac: [
    "actor_lr", "critic_lr", "model_lr", "gamma", "trace_lambda", "rbf_per_dim", "rbf_width",
    "ou_sigma", "exploration_decay", "eval_policy",
  ],
  monte_carlo: ["gamma", "epsilon", "exploration_decay", "eval_policy"], // averages returns: no α
  sarsa: TABULAR_TD,
  q_learning: TABULAR_TD,
  sarsa_lambda: [...TABULAR_TD, "trace_lambda"],
};
const SPECIFIC = new Set(Object.values(USES).flat());

// Whether the algorithm reads a config field; a learner's section field (td3.policy_delay)
// only its own learner.
export function usesField(algorithm, name) {
  if (name.includes(".")) return name.split(".")[0] === algorithm;
  return !SPECIFIC.has(name) || (USES[algorithm] || DDPG).includes(name);
}

// DDPG, TD3 and SAC take a curriculum and have a tanh actor (SAC: tanh of its mean);
// decentralized DDPG has the actor but takes no curriculum.
export const FLEXIBLE = ["ddpg", "td3", "sac"];
export const takesCurriculum = (algorithm) => FLEXIBLE.includes(algorithm);
export const hasActor = (algorithm) => FLEXIBLE.includes(algorithm) || algorithm === "decentralized";
export const isTabular = (algorithm) => TABULAR.includes(algorithm);

// Where the evaluation episodes start: the task's evaluation start when its spec has one
// (the maze's start square, the pendulum at rest), else randomised starts.
function startsText(task, n) {
  const spec = catalog.tasks[task] ? catalog.tasks[task].spec : null;
  const start = spec && spec.evaluation_kwargs ? spec.evaluation_kwargs.start : null;
  const episodes = `${n} episode${n === 1 ? "" : "s"}`;
  if (start === "fixed") return `mean over ${episodes} from the ${task === "maze" ? "start square" : "fixed start"}`;
  if (start === "rest") return `mean over ${episodes} from rest`;
  return `mean over ${n} randomised starts`;
}

// What a run's evaluation return is: which policy, from where.
export function evalText(run) {
  const cfg = run.config;
  const algo = cfg.algorithm;
  let policy;
  if (hasActor(algo)) policy = "deterministic policy";
  else if (algo === "mlac") policy = cfg.eval_policy === "behaviour" ? "Gaussian exploration at the current σ" : "deterministic policy";
  else policy = cfg.eval_policy === "behaviour" ? "ε-greedy policy at the current ε" : "greedy policy";
  return `${algo}: ${policy}, ${startsText(run.task, cfg.eval_starts)}`;
}

// What a run's training return is acted with.
export function trainText(run) {
  const algo = run.config.algorithm;
  if (algo === "sac") return "sac: sampling its own policy";
  if (hasActor(algo)) return `${algo}: with exploration noise`;
  if (algo === "mlac") return "mlac: with Gaussian exploration";
  return `${algo}: ε-greedy`;
}

// The surfaces tab draws networks over continuous states: a tabular run has none. It
// says so and points at the Maze tab, which draws the run's Q-table (issue 21 §4).
function surfacesApply() {
  const tab = $("#tab-surfaces");
  const run = runById(dash.current);
  const tabular = Boolean(run && isTabular(run.config.algorithm));
  let note = $("#sf-not-available");
  if (!note && tabular) {
    note = el("p", { id: "sf-not-available", class: "hint" }, el("span"), " ",
      el("button", { type: "button", class: "small", text: "Open the Maze tab", onclick: () => showTab("maze") }));
    tab.prepend(note);
  }
  if (!note) return;
  note.firstChild.textContent = tabular
    ? `Policy and value surfaces are not available for tabular runs (${run.config.algorithm} on ${run.task}): ` +
      "the Maze tab shows their Q-values and greedy policy."
    : "";
  note.hidden = !tabular;
  for (const child of tab.children) {
    if (child === note) continue;
    if (tabular && !child.hidden) { child.hidden = true; child.dataset.naHidden = "1"; }
    if (!tabular && child.dataset.naHidden) { child.hidden = false; delete child.dataset.naHidden; }
  }
  tab.dataset.notAvailable = String(tabular);
}

on("tab-shown", (name) => { if (name === "surfaces") surfacesApply(); });
on("checkpoints-loaded", () => { if (dash.tab === "surfaces") surfacesApply(); });
