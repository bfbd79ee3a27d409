// The launch form: fields from the config schema, the curriculum editor as the thesis's
// tables, validation at the field, launching.

import { takesCurriculum, usesField } from "./algorithms.js";
import { api } from "./api.js";
import { $, debounce, el } from "./dom.js";
import { entryLabel, locLabel } from "./format.js";
import { pollRuns } from "./runs.js";
import { catalog, dash } from "./state.js";
import { showTab } from "./tabs.js";
import { writeUrlState } from "./url.js";

// Layout of the launch form. Which group a field goes in is presentation; the fields,
// types, bounds, defaults and descriptions come from the schema. A field not named here
// still appears, under "Other settings".
const MAIN_FIELDS = ["experiments", "episodes", "episode_steps", "seed", "device", "algorithm", "critic"];
const HYPER_FIELDS = [
  "batch_size", "actor_lr", "critic_lr", "gamma", "tau", "buffer_size", "ou_mu", "ou_sigma",
  "ou_theta", "warmup_episodes", "updates_per_step", "actor_hidden", "actor_layers",
  "critic_hidden", "critic_column_hidden", "critic_layers", "leaky_slope",
  // chapter 2's learners (tabular, DQN, MLAC): shown only for them (algorithms.js)
  "alpha", "trace_lambda", "epsilon", "exploration_decay", "target_update_steps",
  "discrete_actions", "rbf_per_dim", "rbf_width", "model_lr", "eval_policy",
  "eval_interval", "eval_starts",
];
// Edited elsewhere on the form, or decided by the server (it caps torch threads itself).
// noise_sigmas (a stage x group table, issue 15) rides along from a preset like action_columns.
const SPECIAL_FIELDS = ["name", "task", "curriculum", "action_columns", "torch_threads", "noise_sigmas"];

// The form's working state: the curriculum rows being edited and preset fields the
// form does not show.
const form = {
  stages: [], // {start_episode, states: [0/1], actions: [0/1]}
  extraConfig: {}, // e.g. action_columns
};

function propKind(prop) {
  const variants = prop.anyOf || [prop];
  const nullable = variants.some((v) => v.type === "null");
  const main = variants.find((v) => v.type !== "null") || {};
  if (main.enum || prop.enum) return { type: "enum", options: main.enum || prop.enum, nullable };
  return { type: main.type || "string", nullable, min: main.minimum ?? main.exclusiveMinimum, max: main.maximum ?? main.exclusiveMaximum };
}

function buildField(name, prop) {
  const kind = propKind(prop);
  let input;
  if (kind.type === "enum") {
    input = el("select", { "data-field": name });
    for (const o of kind.options) {
      if (name === "algorithm" && o === "imported") continue; // `flexrl import`'s: never trained
      input.append(el("option", { value: o, text: o }));
    }
  } else if (kind.type === "boolean") {
    input = el("input", { type: "checkbox", "data-field": name });
  } else if (kind.type === "integer" || kind.type === "number") {
    input = el("input", {
      type: "number", "data-field": name, step: kind.type === "integer" ? "1" : "any",
      min: kind.min, max: kind.max,
    });
  } else {
    input = el("input", { type: "text", "data-field": name });
  }
  input.dataset.kind = kind.type;
  if (kind.nullable) input.dataset.nullable = "1";
  const def = prop.default === null ? "none" : JSON.stringify(prop.default);
  const help = (prop.description || "").replace(/``/g, ""); // the docstrings' rst literals
  return el(
    "label", { class: "field", title: help },
    // the field's own name: what TOML files, `flexrl train --set` and the API use
    el("span", { class: "label" }, name, " ", el("span", { class: "default", text: `default ${def}` })),
    input,
    el("span", { class: "help", text: help, title: "click: the whole text", onclick: (ev) => { ev.preventDefault(); ev.currentTarget.classList.toggle("open"); } }),
    el("span", { class: "error", "data-error-for": name }),
  );
}

// A learner's own section (td3, sac: issue 39): its schema, or null for a plain field.
function sectionSchema(prop) {
  const ref = (prop.anyOf || [prop]).map((v) => v.$ref).find(Boolean);
  return ref ? catalog.schema.$defs[ref.split("/").pop()] : null;
}

export function buildForm() {
  const props = catalog.schema.properties;
  const groups = { main: $("#fields-main"), hyper: $("#fields-hyper"), other: $("#fields-other") };
  for (const [name, prop] of Object.entries(props)) {
    if (SPECIAL_FIELDS.includes(name)) continue;
    const section = sectionSchema(prop);
    if (section) { // its fields as section.field, shown for their learner only
      for (const [sub, p] of Object.entries(section.properties)) groups.hyper.append(buildField(`${name}.${sub}`, p));
      continue;
    }
    const group = MAIN_FIELDS.includes(name) ? "main" : HYPER_FIELDS.includes(name) ? "hyper" : "other";
    groups[group].append(buildField(name, prop));
  }
  // keep the main fields in the order above (the schema's order groups them otherwise)
  for (const name of MAIN_FIELDS) {
    const field = groups.main.querySelector(`[data-field="${name}"]`);
    if (field) groups.main.append(field.closest(".field"));
  }
  const taskSelect = $("#task");
  for (const name of Object.keys(catalog.tasks)) taskSelect.append(el("option", { value: name, text: name }));
  const presetSelect = $("#preset");
  presetSelect.append(el("option", { value: "", text: "— ExperimentConfig defaults (thesis Table 4) —" }));
  for (const p of catalog.presets) presetSelect.append(el("option", { value: p.name, text: p.name }));

  presetSelect.addEventListener("change", () => applyPreset(presetSelect.value));
  $("#reset").addEventListener("click", () => applyPreset(presetSelect.value));
  taskSelect.addEventListener("change", () => {
    form.extraConfig = {}; // e.g. action columns of another task's actions
    if (presetSelect.value) $("#preset-desc").textContent = `${presetSelect.value}, edited: task ${taskSelect.value}`;
    if ($("#run-name").value === presetSelect.value) $("#run-name").value = "";
    form.stages = fullStages(taskSelect.value);
    renderTaskInfo();
    renderCurriculum();
    validateSoon();
  });
  $("#use-curriculum").addEventListener("change", () => {
    if ($("#use-curriculum").checked && form.stages.length < 2) form.stages = twoStages($("#task").value);
    renderCurriculum();
    validateSoon();
  });
  $("#launch-form").addEventListener("input", (ev) => {
    if (ev.target.closest("#curriculum")) return; // handled by the table
    const changed = ev.target.dataset.field || "";
    if (changed === "algorithm" || changed.endsWith(".decentralized")) showAlgorithmFields();
    if (changed === "episode_steps") renderTaskInfo();
    validateSoon();
  });
  $("#launch-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    launch();
  });
  const start = catalog.presets.find((p) => p.name === "pendulum-quick") ? "pendulum-quick" : "";
  presetSelect.value = start;
  applyPreset(start);
}

function schemaDefaults() {
  const cfg = {};
  for (const [name, prop] of Object.entries(catalog.schema.properties)) cfg[name] = prop.default;
  return cfg;
}

function applyPreset(name) {
  const preset = catalog.presets.find((p) => p.name === name);
  const config = preset ? preset.config : schemaDefaults();
  $("#preset-desc").textContent = preset ? preset.description : "Every field at its default.";
  $("#task").value = config.task;
  $("#run-name").value = config.name || "";
  for (const input of document.querySelectorAll("#launch-form [data-field]")) {
    const field = input.dataset.field;
    if (SPECIAL_FIELDS.includes(field)) continue;
    const [head, sub] = field.split(".");
    const v = sub ? (config[head] || {})[sub] ?? sectionSchema(catalog.schema.properties[head]).properties[sub].default : config[field];
    if (input.type === "checkbox") input.checked = Boolean(v);
    else input.value = v === null || v === undefined ? "" : String(v);
  }
  form.extraConfig = config.action_columns ? { action_columns: config.action_columns } : {};
  if (config.noise_sigmas) form.extraConfig.noise_sigmas = config.noise_sigmas;
  form.stages = preset && config.curriculum ? preset.stages.map((s) => ({ ...s })) : fullStages(config.task);
  $("#use-curriculum").checked = Boolean(config.curriculum);
  showAlgorithmFields();
  renderTaskInfo();
  renderCurriculum();
  clearErrors();
}

// The fields the chosen algorithm reads, and the curriculum only for DDPG (issue 21 §4):
// a tabular learner's α, λ and ε, not DDPG's batch size, noise and networks.
function showAlgorithmFields() {
  const algo = document.querySelector('#launch-form [data-field="algorithm"]').value;
  for (const input of document.querySelectorAll("#launch-form .fields [data-field]")) {
    input.closest(".field").hidden = !usesField(algo, input.dataset.field);
  }
  const curriculum = takesCurriculum(algo);
  const tick = $("#use-curriculum");
  const split = decentralizedTicked();
  if ((!curriculum || split) && tick.checked) tick.checked = false;
  renderCurriculum();
  const heading = tick.closest("label").previousElementSibling;
  for (const node of [heading, tick.closest("label"), $("#curriculum")]) node.hidden = !curriculum;
  tick.closest("label").hidden = !curriculum || split;
  $("#launch-form").dataset.algorithm = algo;
  for (const span of document.querySelectorAll("#launch-form .learner-name")) span.textContent = learnerName();
  $("#hyper-source").textContent = `(defaults: ${SOURCES[algo] || "thesis Table 4"})`;
  // γ's own help speaks of the DDPG paper: for chapter 2's learners, the thesis's tables
  const gamma = document.querySelector('#launch-form [data-field="gamma"]');
  const help = gamma && gamma.closest(".field").querySelector(".help");
  if (help) {
    help.dataset.own = help.dataset.own || help.textContent;
    help.textContent = GAMMA_HELP[algo] || help.dataset.own;
  }
}

// Where each learner's defaults come from (issue 41 §10: a tabular run read "Table 4").
const SOURCES = {
  monte_carlo: "thesis Table A-1", sarsa: "thesis Table A-2", sarsa_lambda: "thesis Table A-3",
  q_learning: "thesis Tables A-2, A-3", dqn: "thesis Table A-4", mlac: "thesis Table A-5",
  td3: "thesis Table 4 for the shared fields, Fujimoto et al. 2018 for td3.*",
  sac: "thesis Table 4 for the shared fields, Haarnoja et al. 2018 for sac.*",
};
const GAMMA_HELP = {
  monte_carlo: "Discount (the maze presets: 0.95, thesis Tables A-1..A-3).",
  sarsa: "Discount (the maze presets: 0.95, thesis Tables A-1..A-3).",
  sarsa_lambda: "Discount (the maze presets: 0.95, thesis Tables A-1..A-3).",
  q_learning: "Discount (the maze presets: 0.95, thesis Tables A-1..A-3).",
};

// The learner a curriculum makes flexible, as the form names it (issue 39).
function learnerName() {
  const select = document.querySelector('#launch-form [data-field="algorithm"]');
  return { td3: "TD3", sac: "SAC" }[select ? select.value : ""] || "DDPG";
}

// One learner per sub-task (thesis §3-3): decentralized DDPG, or TD3/SAC with their
// section's flag ticked (issue 39 §3). It takes no curriculum.
function decentralizedTicked() {
  const algo = document.querySelector('#launch-form [data-field="algorithm"]')?.value;
  const flag = document.querySelector(`#launch-form [data-field="${algo}.decentralized"]`);
  return Boolean(flag && flag.checked && !flag.closest(".field").hidden);
}

function renderTaskInfo() {
  const task = catalog.tasks[$("#task").value];
  if (!task) return;
  const spec = task.spec;
  // the run's episode length: the form's (a preset's) episode_steps, else the task's own
  const typed = parseInt(document.querySelector('#launch-form [data-field="episode_steps"]')?.value, 10);
  const steps = Number.isFinite(typed) && typed > 0 ? typed : spec.episode_steps;
  const own = steps === spec.episode_steps ? "" : ` (the task's own: ${spec.episode_steps})`;
  const seconds = Number((steps * spec.control_timestep).toPrecision(4));
  const count = (n, word) => `${n} ${word}${n === 1 ? "" : "s"}`; // "1 action", not "1 actions"
  $("#task-desc").textContent = `${spec.description} · ${count(spec.observation_names.length, "state")}, ` +
    `${count(spec.action_names.length, "action")}, reward components: ${spec.reward_components.join(", ")} · ` +
    `${steps} steps of ${spec.control_timestep} s per episode (${seconds} s)${own}`;
  const field = document.querySelector('#launch-form [data-field="episode_steps"]');
  if (field) field.placeholder = `task's own (${spec.episode_steps})`;
}

function fullStages(taskName) {
  const spec = catalog.tasks[taskName].spec;
  return [{ start_episode: 0, states: spec.observation_names.map(() => 1), actions: spec.action_names.map(() => 1) }];
}

function twoStages(taskName) {
  // a starting point to edit: stage 0 observes and controls the first sub-task's entries
  // (as thesis Table 2 opens cart 1 first) where the task has sub-tasks, else everything;
  // stage 1 everything, from half-way
  const [full] = fullStages(taskName);
  const episodes = Number(document.querySelector('[data-field="episodes"]').value) || 100;
  const first = Object.values(catalog.tasks[taskName].subtask_masks)[0];
  const stage0 = first
    ? { start_episode: 0, states: [...first.states], actions: [...first.actions] }
    : { ...full, states: [...full.states], actions: [...full.actions] };
  return [stage0, { ...full, start_episode: Math.max(1, Math.floor(episodes / 2)) }];
}

function renderCurriculum() {
  const box = $("#curriculum");
  box.replaceChildren();
  const use = $("#use-curriculum").checked;
  if (!use) {
    const text = decentralizedTicked()
      ? `Decentralized ${learnerName()}: one learner per sub-task (thesis §3-3), each observing and controlling its own entries and learning from its own reward component; no curriculum.`
      : `Normal ${learnerName()}: one stage that observes every state and controls every action.`;
    box.append(el("p", { class: "hint", text }));
    return;
  }
  const taskName = $("#task").value;
  const spec = catalog.tasks[taskName].spec;
  const S = spec.observation_names.length, A = spec.action_names.length;
  const head1 = el("tr", {},
    el("th", { rowspan: 2, text: "Stage" }),
    // start_episode is the number of episodes trained before the stage: "after episode N"
    // in the page's numbering (episodes count from 1; the thesis's "switch episode at 50")
    el("th", { rowspan: 2, text: "starts after episode", title: "start_episode: the episodes trained before this stage; its marker on the curves is at this x" }),
    el("th", { colspan: S, class: "group", text: "States observed" }),
    el("th", { colspan: A, class: "group", text: "Actions controlled" }),
    el("th", { rowspan: 2 }));
  const head2 = el("tr", {});
  for (const n of [...spec.observation_names, ...spec.action_names]) {
    head2.append(el("th", { class: "entry", title: entryLabel(taskName, n), text: n }));
  }
  const body = el("tbody");
  form.stages.forEach((stage, k) => {
    const row = el("tr", { "data-stage": k },
      el("td", { class: "stage", text: `Stage ${k}` }),
      el("td", {}, el("input", {
        type: "number", min: 0, step: 1, value: stage.start_episode, disabled: k === 0,
        "aria-label": `stage ${k} start episode`,
        oninput: (ev) => { stage.start_episode = parseInt(ev.target.value, 10); validateSoon(); },
      })));
    const box01 = (list, i, name) => el("td", {}, el("input", {
      type: "checkbox", checked: list[i] === 1, title: `stage ${k}: ${name}`, "data-entry": name,
      "aria-label": `stage ${k} ${name}`,
      onchange: (ev) => { list[i] = ev.target.checked ? 1 : 0; validateSoon(); },
    }));
    spec.observation_names.forEach((n, i) => row.append(box01(stage.states, i, n)));
    spec.action_names.forEach((n, i) => row.append(box01(stage.actions, i, n)));
    row.append(el("td", {}, k === 0 ? null : el("button", {
      type: "button", class: "small", text: "remove", onclick: () => {
        form.stages.splice(k, 1); renderCurriculum(); validateSoon();
      },
    })));
    body.append(row);
    body.append(el("tr", { class: "row-error-row", hidden: true, "data-stage-error": k },
      el("td", { colspan: S + A + 3, class: "row-error" })));
  });
  const add = el("button", {
    type: "button", class: "small", text: "+ add stage", onclick: () => {
      const last = form.stages[form.stages.length - 1];
      form.stages.push({ start_episode: last.start_episode + 10, states: [...last.states], actions: [...last.actions] });
      renderCurriculum();
      validateSoon();
    },
  });
  box.append(el("table", {}, el("thead", {}, head1, head2), body), add);
}

function readForm() {
  const cfg = { task: $("#task").value, name: $("#run-name").value.trim() };
  for (const input of document.querySelectorAll("#launch-form .fields [data-field]")) {
    const name = input.dataset.field;
    if (input.closest(".field").hidden) continue; // not read by the algorithm: the server's default
    if (input.type === "checkbox") { cfg[name] = input.checked; continue; }
    const raw = input.value.trim();
    if (raw === "") {
      if (input.dataset.nullable) cfg[name] = null; // e.g. episode_steps: the task's own
      continue; // the server's default
    }
    if (input.dataset.kind === "integer" || input.dataset.kind === "number") {
      const n = Number(raw);
      cfg[name] = Number.isFinite(n) ? n : raw; // a bad number goes as typed: the server names it
    } else {
      cfg[name] = raw;
    }
  }
  cfg.curriculum = $("#use-curriculum").checked ? form.stages.map((s) => ({ ...s })) : null;
  for (const key of Object.keys(cfg)) { // td3.policy_delay -> td3: {policy_delay}
    const [head, sub] = key.split(".");
    if (!sub) continue;
    cfg[head] = { ...(cfg[head] || {}), [sub]: cfg[key] };
    delete cfg[key];
  }
  return { ...cfg, ...form.extraConfig };
}

function clearErrors() {
  for (const e of document.querySelectorAll("#launch-form [data-error-for]")) e.textContent = "";
  for (const e of document.querySelectorAll("#launch-form .invalid")) e.classList.remove("invalid");
  for (const e of document.querySelectorAll("#curriculum [data-stage-error]")) {
    e.hidden = true;
    e.querySelector("td").replaceChildren();
  }
  for (const e of document.querySelectorAll("#curriculum tr.invalid")) e.classList.remove("invalid");
  $("#form-errors").hidden = true;
  $("#form-errors").replaceChildren();
}

// The inputs of a stage's row a problem is about (issue 13 item 3): its start episode, the
// entries it names, or all its state / action boxes.
function stageInputs(k, loc, msg) {
  const row = document.querySelector(`#curriculum tr[data-stage="${k}"]`);
  if (!row) return [];
  const spec = catalog.tasks[$("#task").value].spec;
  const boxes = (names) => names.map((n) => row.querySelector(`input[data-entry="${CSS.escape(n)}"]`)).filter(Boolean);
  if (loc.includes("start_episode") || /start_episode|starts at episode/.test(msg)) return [row.querySelector("input[type=number]")];
  const words = new Set(msg.split(/[\s,;:'"()]+/));
  const named = [...spec.observation_names, ...spec.action_names].filter((n) => words.has(n));
  if (named.length) return boxes(named);
  if (loc.includes("actions") || /action/.test(msg)) return boxes(spec.action_names);
  if (loc.includes("states") || /observes no state|states/.test(msg)) return boxes(spec.observation_names);
  return [];
}

function showErrors(detail, scroll = false) {
  clearErrors();
  const loose = [];
  const list = Array.isArray(detail) ? detail : [{ loc: [], msg: String(detail) }];
  for (const err of list) {
    const loc = (err.loc || []).filter((p) => !["body", "config", "overrides"].includes(p));
    // a section's field (td3 › policy_delay) is its input td3.policy_delay
    const field = loc[0] in { td3: 1, sac: 1 } && typeof loc[1] === "string" ? `${loc[0]}.${loc[1]}` : loc[0];
    if (field === "curriculum" && typeof loc[1] === "number") {
      const row = document.querySelector(`#curriculum [data-stage-error="${loc[1]}"]`);
      if (row) {
        // every problem of the stage under its row, each input it is about marked
        row.hidden = false;
        const cell = row.querySelector("td");
        const text = err.msg + (loc.length > 2 ? ` (${loc.slice(2).join(" › ")})` : "");
        cell.append(el("div", { class: "stage-problem", text }));
        document.querySelector(`#curriculum tr[data-stage="${loc[1]}"]`).classList.add("invalid");
        for (const input of stageInputs(loc[1], loc, err.msg)) input.classList.add("invalid");
        continue;
      }
    }
    const slot = field && document.querySelector(`#launch-form [data-error-for="${field}"]`);
    if (slot) {
      slot.textContent = slot.textContent ? `${slot.textContent}; ${err.msg}` : err.msg;
      const input = document.querySelector(`#launch-form [data-field="${field}"]`);
      if (input) {
        input.classList.add("invalid");
        const details = input.closest("details");
        if (details) details.open = true; // a problem in a folded group is shown
      }
      continue;
    }
    loose.push(`${locLabel(err.loc)}: ${err.msg}`);
  }
  // the first marked field in view after a failed launch (issue 41 §11)
  const first = document.querySelector("#launch-form .invalid, #curriculum tr.invalid, #form-errors:not([hidden])");
  if (first && scroll) first.scrollIntoView({ block: "center", behavior: "instant" });
  if (loose.length) {
    const box = $("#form-errors");
    box.hidden = false;
    for (const line of loose) box.append(el("div", { text: line }));
  }
}

let validateSeq = 0;
const validateSoon = debounce(async () => {
  const seq = ++validateSeq;
  try {
    await api("/api/config/validate", { method: "POST", body: readForm() });
    if (seq === validateSeq) clearErrors();
  } catch (err) {
    if (seq === validateSeq && err.status === 422) showErrors(err.detail);
  }
}, 350);

async function launch() {
  const status = $("#launch-status");
  const button = $("#launch");
  button.disabled = true;
  status.textContent = "launching…";
  try {
    const run = await api("/api/runs", { method: "POST", body: { config: readForm() } });
    clearErrors();
    status.textContent = `launched run ${run.id}`;
    // the new run alone: not overlaid on whatever was ticked before (issue 21 §5)
    dash.plotted.clear();
    dash.plotted.add(run.id);
    dash.plotChosen = true;
    dash.current = run.id;
    writeUrlState();
    await pollRuns();
    showTab("curves");
  } catch (err) {
    status.textContent = err.status === 422 ? "fix the marked fields" : `not launched: ${err.message}`;
    if (err.status === 422) {
      // the run's 422 stops at the first failing check; the validator names them all
      let detail = err.detail;
      // (a config that validates failed a later check, e.g. its size: keep that answer)
      try {
        await api("/api/config/validate", { method: "POST", body: readForm() });
      } catch (v) {
        if (v.status === 422) detail = v.detail;
      }
      showErrors(detail, true); // a failed launch: its first problem in view
    }
  } finally {
    button.disabled = false;
  }
}
