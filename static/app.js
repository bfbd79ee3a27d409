"use strict";
// flexrl dashboard. Talks only to /api (DESIGN). Config fields, their defaults and
// descriptions come from /api/config/schema, task entries and units from /api/tasks,
// curriculum tables from /api/presets and /api/runs: nothing here re-declares them.

// -- state ---------------------------------------------------------------------------------
const state = {
  token: null,
  schema: null, // ExperimentConfig JSON schema
  tasks: {}, // name -> TaskOut
  presets: [], // PresetOut[]
  stages: [], // curriculum editor rows: {start_episode, states: [0/1], actions: [0/1]}
  extraConfig: {}, // preset fields the form does not show (action_columns)
  runs: [], // RunOut[] of the last poll
  plotted: new Set(), // run ids overlaid in the curves
  current: null, // run id inspected (rollout, surfaces)
  curves: {}, // run id -> {eval: Curve, train: Curve}
  streams: {}, // run id -> EventSource
  lastSeq: {}, // run id -> last stream seq seen
  colors: {},
  checkpoints: [], // CheckpointOut[] of the current run
  tab: null,
  firstPoll: true,
};

// Layout of the launch form. Which group a field goes in is presentation; the fields,
// types, bounds, defaults and descriptions come from the schema. A field not named here
// still appears, under "Other settings".
const MAIN_FIELDS = ["experiments", "episodes", "episode_steps", "seed", "device", "algorithm", "critic"];
const HYPER_FIELDS = [
  "batch_size", "actor_lr", "critic_lr", "gamma", "tau", "buffer_size", "ou_mu", "ou_sigma",
  "ou_theta", "warmup_episodes", "updates_per_step", "actor_hidden", "actor_layers",
  "critic_hidden", "critic_column_hidden", "critic_layers", "leaky_slope", "eval_interval",
  "eval_starts",
];
// Edited elsewhere on the form, or decided by the server (it caps torch threads itself).
const SPECIAL_FIELDS = ["name", "task", "curriculum", "action_columns", "torch_threads"];
const PALETTE = ["#2563eb", "#dc2626", "#16a34a", "#9333ea", "#ea580c", "#0891b2", "#be185d", "#4d7c0f", "#7c3aed", "#b45309"];
const COMPONENT_DASH = ["solid", "dot", "dash", "longdash", "dashdot"];
const PLOT_CONFIG = { responsive: true, displaylogo: false };

const $ = (sel) => document.querySelector(sel);
const el = (tag, attrs = {}, ...children) => {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else if (v !== undefined && v !== null && v !== false) node.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children) if (c !== null && c !== undefined) node.append(c);
  return node;
};

// -- the API ---------------------------------------------------------------------------------
class ApiError extends Error {
  constructor(status, detail) {
    super(describeDetail(detail));
    this.status = status;
    this.detail = detail;
  }
}

function describeDetail(detail) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) return detail.map((e) => `${locLabel(e.loc)}: ${e.msg}`).join("; ");
  return String(detail);
}

function withToken(path) {
  if (!state.token) return path;
  return path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(state.token);
}

async function api(path, { method = "GET", body, signal } = {}) {
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (state.token) headers.Authorization = `Bearer ${state.token}`;
  const res = await fetch(path, {
    method, headers, signal, body: body === undefined ? undefined : JSON.stringify(body),
  });
  if (res.status === 401) $("#auth-banner").hidden = false;
  let data = null;
  if (res.status !== 204) {
    try { data = await res.json(); } catch { data = null; }
  }
  if (!res.ok) throw new ApiError(res.status, (data && data.detail) || res.statusText);
  return data;
}

// -- formatting --------------------------------------------------------------------------------
function fmt(v, digits = 3) {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  if (Math.abs(v) >= 1000 || (Math.abs(v) < 1e-3 && v !== 0)) return v.toExponential(2);
  if (Math.abs(v) >= 100) return v.toFixed(1);
  return Number(v.toPrecision(digits)).toString();
}

function fmtDuration(s) {
  if (s === null || s === undefined) return "";
  s = Math.round(s);
  const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = s % 60;
  const mm = String(m).padStart(h ? 2 : 1, "0"), ss = String(sec).padStart(2, "0");
  return h ? `${h}:${mm}:${ss}` : `${mm}:${ss}`;
}

function unitOf(task, name) {
  const t = state.tasks[task];
  return t ? t.units[name] || "" : "";
}

function entryLabel(task, name) {
  const unit = unitOf(task, name);
  return unit ? `${name} [${unit}]` : name;
}

function fieldTitle(name) {
  const prop = state.schema && state.schema.properties[name];
  return prop ? prop.title : name;
}

function locLabel(loc) {
  const parts = (loc || []).filter((p) => !["body", "config", "overrides", "query"].includes(p));
  if (!parts.length) return "config";
  if (parts[0] === "curriculum" && parts.length > 1) return `Curriculum stage ${parts[1]}`;
  return [fieldTitle(parts[0]), ...parts.slice(1)].join(" › ");
}

function colorOf(id) {
  if (!(id in state.colors)) state.colors[id] = PALETTE[Object.keys(state.colors).length % PALETTE.length];
  return state.colors[id];
}

function rgba(hex, alpha) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${(n >> 16) & 255}, ${(n >> 8) & 255}, ${n & 255}, ${alpha})`;
}

function runById(id) {
  return state.runs.find((r) => r.id === id);
}

function runLabel(run) {
  return `${run.name} (${run.id})`;
}

function debounce(fn, ms) {
  let timer = null;
  return (...args) => {
    clearTimeout(timer);
    timer = setTimeout(() => fn(...args), ms);
  };
}

// -- tabs -------------------------------------------------------------------------------------
function showTab(name) {
  state.tab = name;
  for (const b of document.querySelectorAll(".tabs [data-tab]")) {
    b.setAttribute("aria-selected", String(b.dataset.tab === name));
  }
  for (const s of document.querySelectorAll(".tab")) s.hidden = s.id !== `tab-${name}`;
  // plotly sizes a plot from its container: draw when visible
  if (name === "curves") drawCurves();
  if (name === "rollout") refreshCheckpoints();
  if (name === "surfaces") refreshCheckpoints().then(() => requestSurface());
  if (name === "viewer") loadViewer();
  if (name === "rollout") for (const id of ["ro-states", "ro-actions", "ro-rewards"]) resizePlot(id);
  if (name === "surfaces") resizePlot("sf-plot");
}

function resizePlot(id) {
  const node = document.getElementById(id);
  if (node && node.data && window.Plotly) Plotly.Plots.resize(node);
}

// -- launch form ------------------------------------------------------------------------------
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
    for (const o of kind.options) input.append(el("option", { value: o, text: o }));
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
    el("span", { class: "help", text: help }),
    el("span", { class: "error", "data-error-for": name }),
  );
}

function buildForm() {
  const props = state.schema.properties;
  const groups = { main: $("#fields-main"), hyper: $("#fields-hyper"), other: $("#fields-other") };
  for (const [name, prop] of Object.entries(props)) {
    if (SPECIAL_FIELDS.includes(name)) continue;
    const group = MAIN_FIELDS.includes(name) ? "main" : HYPER_FIELDS.includes(name) ? "hyper" : "other";
    groups[group].append(buildField(name, prop));
  }
  // keep the main fields in the order above (the schema's order groups them otherwise)
  for (const name of MAIN_FIELDS) {
    const field = groups.main.querySelector(`[data-field="${name}"]`);
    if (field) groups.main.append(field.closest(".field"));
  }
  const taskSelect = $("#task");
  for (const name of Object.keys(state.tasks)) taskSelect.append(el("option", { value: name, text: name }));
  const presetSelect = $("#preset");
  presetSelect.append(el("option", { value: "", text: "— ExperimentConfig defaults (thesis Table 4) —" }));
  for (const p of state.presets) presetSelect.append(el("option", { value: p.name, text: p.name }));

  presetSelect.addEventListener("change", () => applyPreset(presetSelect.value));
  $("#reset").addEventListener("click", () => applyPreset(presetSelect.value));
  taskSelect.addEventListener("change", () => {
    state.extraConfig = {}; // e.g. action columns of another task's actions
    if (presetSelect.value) $("#preset-desc").textContent = `${presetSelect.value}, edited: task ${taskSelect.value}`;
    if ($("#run-name").value === presetSelect.value) $("#run-name").value = "";
    state.stages = fullStages(taskSelect.value);
    renderTaskInfo();
    renderCurriculum();
    validateSoon();
  });
  $("#use-curriculum").addEventListener("change", () => {
    if ($("#use-curriculum").checked && state.stages.length < 2) state.stages = twoStages($("#task").value);
    renderCurriculum();
    validateSoon();
  });
  $("#launch-form").addEventListener("input", (ev) => {
    if (ev.target.closest("#curriculum")) return; // handled by the table
    validateSoon();
  });
  $("#launch-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    launch();
  });
  const start = state.presets.find((p) => p.name === "pendulum-quick") ? "pendulum-quick" : "";
  presetSelect.value = start;
  applyPreset(start);
}

function schemaDefaults() {
  const cfg = {};
  for (const [name, prop] of Object.entries(state.schema.properties)) cfg[name] = prop.default;
  return cfg;
}

function applyPreset(name) {
  const preset = state.presets.find((p) => p.name === name);
  const config = preset ? preset.config : schemaDefaults();
  $("#preset-desc").textContent = preset ? preset.description : "Every field at its default.";
  $("#task").value = config.task;
  $("#run-name").value = config.name || "";
  for (const input of document.querySelectorAll("#launch-form [data-field]")) {
    const field = input.dataset.field;
    if (SPECIAL_FIELDS.includes(field)) continue;
    const v = config[field];
    if (input.type === "checkbox") input.checked = Boolean(v);
    else input.value = v === null || v === undefined ? "" : String(v);
  }
  state.extraConfig = config.action_columns ? { action_columns: config.action_columns } : {};
  state.stages = preset && config.curriculum ? preset.stages.map((s) => ({ ...s })) : fullStages(config.task);
  $("#use-curriculum").checked = Boolean(config.curriculum);
  renderTaskInfo();
  renderCurriculum();
  clearErrors();
}

function renderTaskInfo() {
  const task = state.tasks[$("#task").value];
  if (!task) return;
  const spec = task.spec;
  $("#task-desc").textContent = `${spec.description} · ${spec.observation_names.length} states, ` +
    `${spec.action_names.length} actions, reward components: ${spec.reward_components.join(", ")} · ` +
    `${spec.episode_steps} steps of ${spec.control_timestep} s per episode`;
  const steps = document.querySelector('[data-field="episode_steps"]');
  if (steps) steps.placeholder = `task's own (${spec.episode_steps})`;
}

function fullStages(taskName) {
  const spec = state.tasks[taskName].spec;
  return [{ start_episode: 0, states: spec.observation_names.map(() => 1), actions: spec.action_names.map(() => 1) }];
}

function twoStages(taskName) {
  // a starting point to edit: stage 0 observes and controls the first sub-task's entries
  // (as thesis Table 2 opens cart 1 first) where the task has sub-tasks, else everything;
  // stage 1 everything, from half-way
  const [full] = fullStages(taskName);
  const episodes = Number(document.querySelector('[data-field="episodes"]').value) || 100;
  const first = Object.values(state.tasks[taskName].subtask_masks)[0];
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
    box.append(el("p", { class: "hint", text: "Normal DDPG: one stage that observes every state and controls every action." }));
    return;
  }
  const taskName = $("#task").value;
  const spec = state.tasks[taskName].spec;
  const S = spec.observation_names.length, A = spec.action_names.length;
  const head1 = el("tr", {},
    el("th", { rowspan: 2, text: "Stage" }),
    el("th", { rowspan: 2, text: "starts at episode" }),
    el("th", { colspan: S, class: "group", text: "States observed" }),
    el("th", { colspan: A, class: "group", text: "Actions controlled" }),
    el("th", { rowspan: 2 }));
  const head2 = el("tr", {});
  for (const n of [...spec.observation_names, ...spec.action_names]) {
    head2.append(el("th", { class: "entry", title: entryLabel(taskName, n), text: n }));
  }
  const body = el("tbody");
  state.stages.forEach((stage, k) => {
    const row = el("tr", { "data-stage": k },
      el("td", { class: "stage", text: `Stage ${k}` }),
      el("td", {}, el("input", {
        type: "number", min: 0, step: 1, value: stage.start_episode, disabled: k === 0,
        "aria-label": `stage ${k} start episode`,
        oninput: (ev) => { stage.start_episode = parseInt(ev.target.value, 10); validateSoon(); },
      })));
    const box01 = (list, i, name) => el("td", {}, el("input", {
      type: "checkbox", checked: list[i] === 1, title: `stage ${k}: ${name}`,
      "aria-label": `stage ${k} ${name}`,
      onchange: (ev) => { list[i] = ev.target.checked ? 1 : 0; validateSoon(); },
    }));
    spec.observation_names.forEach((n, i) => row.append(box01(stage.states, i, n)));
    spec.action_names.forEach((n, i) => row.append(box01(stage.actions, i, n)));
    row.append(el("td", {}, k === 0 ? null : el("button", {
      type: "button", class: "small", text: "remove", onclick: () => {
        state.stages.splice(k, 1); renderCurriculum(); validateSoon();
      },
    })));
    body.append(row);
    body.append(el("tr", { class: "row-error-row", hidden: true, "data-stage-error": k },
      el("td", { colspan: S + A + 3, class: "row-error" })));
  });
  const add = el("button", {
    type: "button", class: "small", text: "+ add stage", onclick: () => {
      const last = state.stages[state.stages.length - 1];
      state.stages.push({ start_episode: last.start_episode + 10, states: [...last.states], actions: [...last.actions] });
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
  cfg.curriculum = $("#use-curriculum").checked ? state.stages.map((s) => ({ ...s })) : null;
  return { ...cfg, ...state.extraConfig };
}

function clearErrors() {
  for (const e of document.querySelectorAll("#launch-form [data-error-for]")) e.textContent = "";
  for (const e of document.querySelectorAll("#launch-form .invalid")) e.classList.remove("invalid");
  for (const e of document.querySelectorAll("#curriculum [data-stage-error]")) e.hidden = true;
  $("#form-errors").hidden = true;
  $("#form-errors").replaceChildren();
}

function showErrors(detail) {
  clearErrors();
  const loose = [];
  const list = Array.isArray(detail) ? detail : [{ loc: [], msg: String(detail) }];
  for (const err of list) {
    const loc = (err.loc || []).filter((p) => !["body", "config", "overrides"].includes(p));
    const field = loc[0];
    if (field === "curriculum" && typeof loc[1] === "number") {
      const row = document.querySelector(`#curriculum [data-stage-error="${loc[1]}"]`);
      if (row) {
        row.hidden = false;
        row.querySelector("td").textContent = err.msg + (loc.length > 2 ? ` (${loc.slice(2).join(" › ")})` : "");
        continue;
      }
    }
    const slot = field && document.querySelector(`#launch-form [data-error-for="${field}"]`);
    if (slot) {
      slot.textContent = slot.textContent ? `${slot.textContent}; ${err.msg}` : err.msg;
      const input = document.querySelector(`#launch-form [data-field="${field}"]`);
      if (input) input.classList.add("invalid");
      continue;
    }
    loose.push(`${locLabel(err.loc)}: ${err.msg}`);
  }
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
    state.plotted.add(run.id);
    state.current = run.id;
    await pollRuns();
    showTab("curves");
  } catch (err) {
    status.textContent = err.status === 422 ? "fix the marked fields" : `not launched: ${err.message}`;
    if (err.status === 422) showErrors(err.detail);
  } finally {
    button.disabled = false;
  }
}

// -- runs list ----------------------------------------------------------------------------------
const runEls = new Map(); // run id -> elements of its card, updated in place (clicks survive)

function runCard(run) {
  const parts = {};
  parts.plot = el("input", { type: "checkbox", title: "overlay this run's curves", "aria-label": `plot ${run.id}` });
  parts.plot.addEventListener("click", (ev) => ev.stopPropagation());
  parts.plot.addEventListener("change", () => {
    if (parts.plot.checked) state.plotted.add(run.id); else state.plotted.delete(run.id);
    syncStreams();
    drawCurves();
  });
  parts.name = el("span", { class: "run-name" });
  parts.status = el("span", { class: "status" });
  parts.meta = el("div", { class: "run-meta" });
  parts.fill = el("div");
  parts.progress = el("div", { class: "run-meta" });
  parts.error = el("div", { class: "run-error" });
  const act = (label, cls, fn) => {
    const b = el("button", { type: "button", class: `small ${cls}`, text: label });
    b.addEventListener("click", (ev) => { ev.stopPropagation(); fn(run.id, b); });
    return b;
  };
  parts.cancel = act("Cancel", "", cancelRun);
  parts.resume = act("Resume", "", resumeRun);
  parts.del = act("Delete", "danger", deleteRun);
  const li = el("li", { class: "run", "data-run": run.id },
    el("div", { class: "run-head" }, parts.plot, parts.name, parts.status),
    parts.meta,
    el("div", { class: "bar" }, parts.fill),
    parts.progress,
    parts.error,
    el("div", { class: "run-actions" }, parts.cancel, parts.resume, parts.del));
  li.addEventListener("click", () => selectRun(run.id));
  return { li, parts };
}

function renderRuns() {
  const list = $("#runs");
  const seen = new Set();
  state.runs.forEach((run, i) => {
    seen.add(run.id);
    let card = runEls.get(run.id);
    if (!card) {
      card = runCard(run);
      runEls.set(run.id, card);
    }
    const { li, parts } = card;
    if (list.children[i] !== li) list.insertBefore(li, list.children[i] || null);
    li.style.setProperty("--run-color", colorOf(run.id));
    li.classList.toggle("current", run.id === state.current);
    li.dataset.status = run.status;
    parts.plot.checked = state.plotted.has(run.id);
    parts.name.textContent = run.name;
    parts.name.title = runLabel(run);
    parts.status.textContent = run.status;
    parts.status.className = `status ${run.status}`;
    const cfg = run.config;
    const algo = cfg.algorithm === "decentralized" ? "decentralized DDPG" : run.stages.length > 1 ? "flexible DDPG" : "DDPG";
    parts.meta.textContent = `${run.id} · ${run.task} · ${algo}${cfg.critic !== "single" ? ` (${cfg.critic} critic)` : ""} · ${run.experiments} exp.`;
    const p = run.progress;
    parts.fill.style.width = `${Math.round(100 * p.fraction)}%`;
    let line = `episode ${p.episodes_done} / ${p.episodes}`;
    if (p.stages > 1) line += ` · stage ${p.stage} (stages 0–${p.stages - 1})`;
    if (p.eta_s !== null && run.status === "running") line += ` · ETA ${fmtDuration(p.eta_s)}`;
    const ev = run.latest_evaluation;
    if (ev) line += ` · last eval ${fmt(ev.mean)} (ep ${ev.episode + 1})`;
    parts.progress.textContent = line;
    parts.error.textContent = run.error ? run.error.split("\n")[0] : "";
    parts.error.hidden = !run.error;
    const active = run.status === "running" || run.status === "queued";
    const foreign = active && run.job === null && run.status === "running";
    parts.cancel.hidden = !active;
    parts.cancel.disabled = foreign;
    parts.cancel.title = foreign ? `trained by another process (pid ${run.pid}); stop it there` : "stop at the next episode boundary";
    parts.resume.hidden = !run.resumable;
    parts.resume.title = "continue from the newest checkpoint (the replay memory starts empty, as at a stage switch)";
    parts.del.disabled = run.status === "running";
  });
  for (const [id, card] of runEls) {
    if (!seen.has(id)) {
      card.li.remove();
      runEls.delete(id);
    }
  }
  $("#runs-empty").hidden = state.runs.length > 0;
  renderCurrent();
}

function renderCurrent() {
  const run = runById(state.current);
  $("#current-run").textContent = run ? `inspecting ${runLabel(run)} · ${run.task}` : "click a run to inspect it";
}

async function pollRuns() {
  try {
    state.runs = await api("/api/runs");
    if (state.firstPoll && state.runs.length && !state.plotted.size) {
      state.plotted.add(state.runs[0].id); // the newest, so the curves tab is not empty
      if (!state.current) state.current = state.runs[0].id;
    }
    if (state.firstPoll && state.runs.length && state.tab === "launch") showTab("curves");
    state.firstPoll = false;
    for (const id of [...state.plotted]) if (!runById(id)) state.plotted.delete(id);
    if (state.current && !runById(state.current)) state.current = null;
    renderRuns();
    syncStreams();
    pollHealth(); // the job counts change with the runs
  } catch (err) {
    $("#health").textContent = `server unreachable: ${err.message}`;
  }
}

async function pollHealth() {
  try {
    const h = await api("/api/health");
    const health = $("#health");
    health.textContent = `${h.running} training · ${h.queued} queued · up to ${h.max_jobs} at once · data ${h.data_dir.split("/").pop()}`;
    health.title = `data folder ${h.data_dir}`;
  } catch (err) {
    $("#health").textContent = `server unreachable: ${err.message}`;
  }
}

async function cancelRun(id, button) {
  button.disabled = true;
  try { await api(`/api/runs/${id}/cancel`, { method: "POST" }); } catch (err) { alert(err.message); }
  await pollRuns();
}

async function resumeRun(id, button) {
  button.disabled = true;
  try {
    await api(`/api/runs/${id}/resume`, { method: "POST" });
    state.plotted.add(id);
  } catch (err) { alert(err.message); }
  await pollRuns();
}

async function deleteRun(id) {
  const run = runById(id);
  if (!confirm(`Delete run ${run ? runLabel(run) : id} with its metrics and checkpoints?`)) return;
  try { await api(`/api/runs/${id}`, { method: "DELETE" }); } catch (err) { alert(err.message); }
  state.plotted.delete(id);
  closeStream(id);
  delete state.curves[id];
  await pollRuns();
  drawCurves();
}

function selectRun(id) {
  state.current = id;
  if (!state.plotted.size) state.plotted.add(id);
  renderRuns();
  syncStreams();
  drawCurves();
  state.checkpoints = [];
  if (state.tab === "rollout" || state.tab === "surfaces") refreshCheckpoints();
}

// -- learning curves ----------------------------------------------------------------------------
function curveOf(id, kind) {
  state.curves[id] = state.curves[id] || {};
  if (!state.curves[id][kind]) state.curves[id][kind] = { points: new Map(), loaded: false, loading: null, stage_starts: [], components: [] };
  return state.curves[id][kind];
}

async function loadCurve(id, kind) {
  const curve = curveOf(id, kind);
  if (curve.loading) return curve.loading;
  curve.loading = (async () => {
    try {
      const m = await api(`/api/runs/${id}/metrics?kind=${kind}`);
      curve.points = new Map(m.points.map((p) => [p.episode, p]));
      curve.stage_starts = m.stage_starts;
      curve.components = m.reward_components;
      curve.loaded = true;
      state.lastSeq[id] = Math.max(state.lastSeq[id] || 0, m.last_seq);
    } finally {
      curve.loading = null;
    }
    scheduleDraw();
  })();
  return curve.loading;
}

function closeStream(id) {
  const source = state.streams[id];
  if (source && typeof source === "object") source.close();
  delete state.streams[id];
}

async function openStream(id) {
  state.streams[id] = "opening"; // placeholder against a second open while loading
  await Promise.all([loadCurve(id, "eval"), loadCurve(id, "train")]).catch(() => {});
  if (state.streams[id] !== "opening") return; // closed meanwhile
  const source = new EventSource(withToken(`/api/runs/${id}/stream?after=${state.lastSeq[id] || 0}`));
  state.streams[id] = source;
  source.onerror = () => {
    // a refused stream (run deleted, token wrong) is not retried by the browser: forget
    // it, so the next poll may open it again; otherwise the browser reconnects itself
    // with Last-Event-ID and gets exactly what it missed
    if (source.readyState === EventSource.CLOSED && state.streams[id] === source) delete state.streams[id];
  };
  const remember = (ev) => {
    if (ev.lastEventId) state.lastSeq[id] = Math.max(state.lastSeq[id] || 0, Number(ev.lastEventId));
  };
  const addPoint = (kind) => (ev) => {
    remember(ev);
    const msg = JSON.parse(ev.data);
    curveOf(id, kind).points.set(msg.point.episode, msg.point);
    // keep the run's card as current as its curve (the list itself is polled)
    const run = runById(id);
    if (run && kind === "train" && msg.point.episode + 1 > run.episodes_done) {
      run.episodes_done = run.progress.episodes_done = msg.point.episode + 1;
      run.progress.fraction = run.episodes_done / run.episodes;
    }
    if (run && kind === "eval") run.latest_evaluation = { episode: msg.point.episode, mean: msg.point.value.mean };
    scheduleDraw();
  };
  source.addEventListener("evaluation", addPoint("eval"));
  source.addEventListener("episode", addPoint("train"));
  source.addEventListener("started", (ev) => {
    remember(ev);
    // a resumed run trains its later episodes again: drop what the store dropped
    if (JSON.parse(ev.data).data.start_episode > 0) { loadCurve(id, "eval"); loadCurve(id, "train"); }
  });
  for (const kind of ["status", "stage", "checkpoint", "ended", "resumed"]) {
    source.addEventListener(kind, (ev) => {
      remember(ev);
      if (kind === "checkpoint" && id === state.current) state.checkpointsStale = true;
      if (kind === "status" || kind === "ended") pollRuns();
    });
  }
  source.addEventListener("end", () => {
    closeStream(id);
    loadCurve(id, "eval");
    loadCurve(id, "train");
    pollRuns();
  });
}

function syncStreams() {
  for (const id of state.plotted) {
    const run = runById(id);
    if (!run) continue;
    const active = run.status === "queued" || run.status === "running";
    if (active && !state.streams[id]) openStream(id);
    else if (!active && !state.streams[id]) {
      for (const kind of ["eval", "train"]) if (!curveOf(id, kind).loaded) loadCurve(id, kind);
    }
  }
  for (const id of Object.keys(state.streams)) if (!state.plotted.has(id)) closeStream(id);
}

function smooth(values, w) {
  if (w <= 1) return values;
  const out = [];
  for (let i = 0; i < values.length; i++) {
    let sum = 0, n = 0;
    for (let j = Math.max(0, i - w + 1); j <= i; j++) {
      if (values[j] !== null && values[j] !== undefined) { sum += values[j]; n++; }
    }
    out.push(n ? sum / n : null);
  }
  return out;
}

let drawPending = false;
function scheduleDraw() {
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => { drawPending = false; drawCurves(); renderRuns(); });
}

function bandOf(stats, band) {
  if (band === "std") return stats.map((s) => (s.mean === null ? [null, null] : [s.mean - s.std, s.mean + s.std]));
  return stats.map((s) => [s.min, s.max]);
}

function curveTraces(x, stats, { name, color, band, w, dash = "solid", group, hover }) {
  const traces = [];
  if (band !== "none") {
    const b = bandOf(stats, band);
    traces.push({ x, y: smooth(b.map((v) => v[0]), w), mode: "lines", line: { width: 0, color }, hoverinfo: "skip", showlegend: false, legendgroup: group });
    traces.push({ x, y: smooth(b.map((v) => v[1]), w), mode: "lines", line: { width: 0, color }, fill: "tonexty", fillcolor: rgba(color, 0.15), hoverinfo: "skip", showlegend: false, legendgroup: group });
  }
  traces.push({
    x, y: smooth(stats.map((s) => s.mean), w), name, legendgroup: group,
    mode: x.length < 40 ? "lines+markers" : "lines", marker: { size: 5 },
    line: { color, width: 2, dash },
    hovertemplate: `episode %{x}<br>${hover} %{y:.2f}<extra>${name}</extra>`,
  });
  return traces;
}

function drawCurves() {
  if (!window.Plotly || state.tab !== "curves") return;
  const kind = $("#curve-kind").value;
  const band = $("#curve-band").value;
  const w = Number($("#curve-smooth").value);
  $("#curve-smooth-out").textContent = w <= 1 ? "off" : `${w} points`;
  const traces = [], compTraces = [], shapes = [], annotations = [];
  let total = 0, multiComponent = false;
  const ids = state.runs.map((r) => r.id).filter((id) => state.plotted.has(id)).reverse(); // oldest first
  for (const id of ids) {
    const run = runById(id);
    const curve = curveOf(id, kind);
    if (!curve.loaded && !curve.loading) loadCurve(id, kind);
    const pts = [...curve.points.values()].sort((a, b) => a.episode - b.episode);
    total += pts.length;
    const color = colorOf(id);
    const x = pts.map((p) => p.episode + 1); // episodes trained when the point was taken
    traces.push(...curveTraces(x, pts.map((p) => p.value), { name: runLabel(run), color, band, w, group: id, hover: "return" }));
    const comps = curve.components || [];
    if (comps.length > 1) {
      multiComponent = true;
      comps.forEach((c, k) => {
        compTraces.push(...curveTraces(x, pts.map((p) => p.components[k]), {
          name: `${runLabel(run)} · ${c}`, color, band, w, dash: COMPONENT_DASH[k % COMPONENT_DASH.length], group: `${id}/${c}`, hover: `${c} return`,
        }));
      });
    }
    (curve.stage_starts || []).slice(1).forEach((s, k) => {
      shapes.push({ type: "line", x0: s, x1: s, yref: "paper", y0: 0, y1: 1, line: { color, dash: "dash", width: 1.5 } });
      annotations.push({ x: s, y: 1, yref: "paper", yanchor: "bottom", text: `stage ${k + 1}`, showarrow: false, font: { size: 11, color } });
    });
  }
  $("#curve-empty").hidden = ids.length > 0;
  const node = $("#curve");
  node.dataset.points = String(total);
  const what = kind === "eval" ? "evaluation return" : "training return";
  const bandText = band === "std" ? ", band ± std" : band === "minmax" ? ", band min–max" : "";
  const layout = (title, yTitle) => ({
    title: { text: title, font: { size: 14 } },
    margin: { l: 70, r: 20, t: 50, b: 50 },
    xaxis: { title: { text: "training episodes completed" }, rangemode: "tozero", zeroline: false },
    yaxis: { title: { text: yTitle }, zeroline: false },
    legend: { orientation: "h", y: -0.2 },
    shapes, annotations, hovermode: "closest",
  });
  const evalNote = kind === "eval" ? " (deterministic policy, mean over randomised starts)" : " (with exploration noise)";
  Plotly.react(node, traces, layout(`${what}${evalNote}: mean over experiments${bandText}`, `${what} [Σ reward per episode]`), PLOT_CONFIG);
  const compNode = $("#curve-components-plot");
  const showComps = $("#curve-components").checked && multiComponent;
  compNode.hidden = !showComps;
  if (showComps) {
    Plotly.react(compNode, compTraces, layout(`${what} per reward component (line style = component)`, `${what} of the component [Σ reward]`), PLOT_CONFIG);
  }
}

// -- checkpoints (rollout and surfaces) ------------------------------------------------------------
async function refreshCheckpoints() {
  const run = runById(state.current);
  const selects = [$("#ro-checkpoint"), $("#sf-checkpoint")];
  if (!run) {
    for (const s of selects) s.replaceChildren(el("option", { value: "", text: "click a run first" }));
    return;
  }
  let list;
  try { list = await api(`/api/runs/${run.id}/checkpoints`); } catch (err) { $("#ro-status").textContent = err.message; return; }
  state.checkpoints = list;
  state.checkpointsStale = false;
  for (const s of selects) {
    const keep = s.value;
    s.replaceChildren();
    if (!list.length) s.append(el("option", { value: "", text: "no checkpoint yet" }));
    for (const c of list) s.append(el("option", { value: c.tag, text: c.label }));
    const fallback = list.find((c) => c.tag === "latest") || list[list.length - 1];
    s.value = list.some((c) => c.tag === keep) ? keep : fallback ? fallback.tag : "";
  }
  $("#ro-experiment").max = run.experiments - 1;
  $("#sf-experiment").max = run.experiments - 1;
  // new checkpoints arrive while a run trains: rebuild the controls only for another run,
  // never under a slider being dragged
  if (surface.run !== run.id) setupSurfaceControls();
}

function checkpointOf(tag) {
  return state.checkpoints.find((c) => c.tag === tag);
}

// -- rollout --------------------------------------------------------------------------------------
async function doRollout() {
  const run = runById(state.current);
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
    status.textContent = `return ${fmt(r.total_return)}${r.reward_components.length > 1 ? ` (${comps})` : ""} · stage ${r.stage} · ${label}`;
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
  Plotly.react(statesNode, traces, layout, PLOT_CONFIG);

  const tAct = r.time.slice(0, -1);
  Plotly.react($("#ro-actions"), r.action_names.map((name, j) => ({
    x: tAct, y: r.actions.map((a) => a[j]), mode: "lines", name: entryLabel(r.task, name), line: { shape: "hv", width: 1.5 },
  })), {
    title: { text: "Actions sent to the task", font: { size: 14 } },
    margin: { l: 60, r: 20, t: 50, b: 40 },
    xaxis: { title: { text: "time [s]" } }, yaxis: { title: { text: "action" } }, legend: { orientation: "h", y: -0.25 },
  }, PLOT_CONFIG);

  const rewardTraces = r.reward_components.map((c, k) => ({ x: tAct, y: r.components.map((v) => v[k]), mode: "lines", name: `${c} (component)`, line: { width: 1.5, dash: COMPONENT_DASH[k % COMPONENT_DASH.length] } }));
  if (r.reward_components.length > 1) rewardTraces.push({ x: tAct, y: r.rewards, mode: "lines", name: "reward (sum)", line: { width: 2, color: "#111" } });
  Plotly.react($("#ro-rewards"), rewardTraces, {
    title: { text: "Reward per step, per component", font: { size: 14 } },
    margin: { l: 60, r: 20, t: 50, b: 40 },
    xaxis: { title: { text: "time [s]" } }, yaxis: { title: { text: "reward per step" } }, legend: { orientation: "h", y: -0.25 },
  }, PLOT_CONFIG);
}

// -- surfaces -------------------------------------------------------------------------------------
const surface = { values: {}, controller: null, seq: 0, task: null, run: null };

function setupSurfaceControls() {
  const run = runById(state.current);
  if (!run || !state.tasks[run.task]) return;
  const spec = state.tasks[run.task].spec;
  const kind = $("#sf-kind").value;
  surface.run = run.id;
  if (surface.task !== run.task) {
    surface.task = run.task;
    surface.values = {};
  }
  const axisNames = kind === "critic" ? [...spec.observation_names, ...spec.action_names] : [...spec.observation_names];
  const fill = (select, names, preferred) => {
    const keep = select.value;
    select.replaceChildren(...names.map((n) => el("option", { value: n, text: entryLabel(run.task, n) })));
    select.value = names.includes(keep) ? keep : preferred;
  };
  fill($("#sf-x"), axisNames, axisNames[0]);
  fill($("#sf-y"), axisNames, axisNames[1] || axisNames[0]);
  if ($("#sf-y").value === $("#sf-x").value) $("#sf-y").value = axisNames.find((n) => n !== $("#sf-x").value);
  const out = $("#sf-output");
  const keep = out.value;
  if (kind === "actor") {
    out.replaceChildren(...spec.action_names.map((n) => el("option", { value: n, text: `π(s): ${entryLabel(run.task, n)}` })));
    out.value = spec.action_names.includes(keep) ? keep : spec.action_names[0];
  } else {
    out.replaceChildren(
      el("option", { value: "policy", text: "Q(s, π(s)): actions from the policy" }),
      el("option", { value: "chosen", text: "Q(s, a): actions from the sliders" }));
    out.value = ["policy", "chosen"].includes(keep) ? keep : "policy";
  }
  renderSliders();
  requestSurface();
}

function renderSliders() {
  const run = runById(state.current);
  const box = $("#sf-sliders");
  box.replaceChildren();
  if (!run) return;
  const task = state.tasks[run.task];
  const spec = task.spec;
  const axes = [$("#sf-x").value, $("#sf-y").value];
  const ck = checkpointOf($("#sf-checkpoint").value);
  const stageRow = ck ? run.stages[ck.stage] : null;
  const names = spec.observation_names.filter((n) => !axes.includes(n));
  if ($("#sf-kind").value === "critic" && $("#sf-output").value === "chosen") {
    names.push(...spec.action_names.filter((n) => !axes.includes(n)));
  }
  for (const name of names) {
    const [lo, hi] = task.entry_ranges[name];
    const value = Math.min(hi, Math.max(lo, surface.values[name] ?? 0));
    surface.values[name] = value;
    const si = spec.observation_names.indexOf(name);
    const ai = spec.action_names.indexOf(name);
    const open = stageRow ? (si >= 0 ? stageRow.states[si] : stageRow.actions[ai]) === 1 : true;
    const output = el("output", { text: fmt(value) });
    const input = el("input", {
      type: "range", min: lo, max: hi, step: (hi - lo) / 200, value, "aria-label": name,
      oninput: (ev) => {
        surface.values[name] = Number(ev.target.value);
        output.textContent = fmt(surface.values[name]);
        requestSurface();
      },
    });
    box.append(el("div", { class: "slider" },
      el("span", { class: open ? "name" : "name off", text: entryLabel(run.task, name) + (open ? "" : " · not observed at this stage"), title: name }),
      input, output));
  }
  if (!names.length) box.append(el("p", { class: "hint", text: "Every entry is on an axis." }));
}

const requestSurface = debounce(async () => {
  const run = runById(state.current);
  const tag = $("#sf-checkpoint").value;
  if (!run || !tag || state.tab !== "surfaces") return;
  const spec = state.tasks[run.task].spec;
  const kind = $("#sf-kind").value;
  const x = $("#sf-x").value, y = $("#sf-y").value;
  const body = {
    kind, x, y, experiment: Number($("#sf-experiment").value) || 0, grid: Number($("#sf-grid").value),
    fixed: Object.fromEntries(spec.observation_names.filter((n) => n !== x && n !== y).map((n) => [n, surface.values[n] ?? 0])),
  };
  if (kind === "actor") body.action = $("#sf-output").value;
  else if ($("#sf-output").value === "chosen") {
    body.held_actions = spec.action_names.filter((n) => n !== x && n !== y);
    body.fixed_actions = Object.fromEntries(body.held_actions.map((n) => [n, surface.values[n] ?? 0]));
  }
  // latest request wins: abort the one in flight, ignore any answer but the newest
  if (surface.controller) surface.controller.abort();
  const controller = new AbortController();
  surface.controller = controller;
  const seq = ++surface.seq;
  try {
    const s = await api(`/api/runs/${run.id}/checkpoints/${encodeURIComponent(tag)}/surface`, { method: "POST", body, signal: controller.signal });
    if (seq === surface.seq) drawSurface(s, run);
  } catch (err) {
    if (err.name === "AbortError" || seq !== surface.seq) return;
    $("#sf-info").textContent = err.status === 422 ? describeDetail(err.detail) : err.message;
  }
}, 60);

function drawSurface(s, run) {
  const view = $("#sf-view").value;
  const zTitle = s.kind === "actor" ? entryLabel(run.task, s.z_name) : s.z_name;
  const [zmin, zmax] = s.kind === "actor" ? s.z_bounds : [null, null]; // a fixed scale shows what a slider changes
  const common = { x: s.x_values, y: s.y_values, z: s.z, colorscale: "RdBu", reversescale: true, colorbar: { title: { text: zTitle } }, hovertemplate: `${s.x_name} %{x:.3f}<br>${s.y_name} %{y:.3f}<br>${s.z_name} %{z:.3f}<extra></extra>` };
  if (zmin !== null && zmax !== null) Object.assign(common, view === "surface" ? { cmin: zmin, cmax: zmax } : { zmin, zmax });
  const title = `${s.kind === "actor" ? "Actor" : "Critic"} ${s.z_name} · experiment ${s.experiment} · stage ${s.stage}`;
  const layout = view === "surface"
    ? { title: { text: title, font: { size: 14 } }, margin: { l: 0, r: 0, t: 40, b: 0 }, scene: { xaxis: { title: { text: entryLabel(run.task, s.x_name) } }, yaxis: { title: { text: entryLabel(run.task, s.y_name) } }, zaxis: { title: { text: zTitle }, range: zmin !== null ? [zmin, zmax] : undefined } } }
    : { title: { text: title, font: { size: 14 } }, margin: { l: 70, r: 20, t: 40, b: 50 }, xaxis: { title: { text: entryLabel(run.task, s.x_name) } }, yaxis: { title: { text: entryLabel(run.task, s.y_name) } } };
  const node = $("#sf-plot");
  Plotly.react(node, [{ ...common, type: view === "surface" ? "surface" : "heatmap" }], layout, PLOT_CONFIG);
  node.dataset.draws = String(Number(node.dataset.draws) + 1);
  let info = `${s.ms.toFixed(0)} ms on the server · checkpoint ${s.checkpoint}`;
  if (s.unobserved.length) info += ` · ${s.unobserved.join(" and ")} not observed at this stage: the surface is flat along it`;
  $("#sf-info").textContent = info;
}

// -- 3D viewer --------------------------------------------------------------------------------------
async function loadViewer() {
  const frame = $("#viewer-frame");
  const note = $("#viewer-note");
  try {
    const { url } = await api("/api/viewer");
    if (!url) {
      note.textContent = "The 3D viewer is off (the server was started with --no-viewer, or it could not start: see the server's log).";
      frame.hidden = true;
      return;
    }
    note.replaceChildren("Replays and surfaces in MuJoCo (viser). ", el("a", { href: url, target: "_blank", rel: "noopener", text: `Open ${url} in its own tab` }), ".");
    if (frame.getAttribute("src") !== url) frame.src = url;
    frame.hidden = false;
  } catch (err) {
    note.textContent = err.message;
  }
}

// -- start ---------------------------------------------------------------------------------------
async function init() {
  const params = new URLSearchParams(location.search);
  if (params.get("token")) {
    sessionStorage.setItem("flexrl-token", params.get("token"));
    history.replaceState(null, "", location.pathname); // keep the token out of the address bar
  }
  state.token = sessionStorage.getItem("flexrl-token");
  $("#auth-save").addEventListener("click", () => {
    state.token = $("#auth-token").value.trim();
    sessionStorage.setItem("flexrl-token", state.token);
    location.reload();
  });
  for (const b of document.querySelectorAll(".tabs [data-tab]")) b.addEventListener("click", () => showTab(b.dataset.tab));
  $("#new-run").addEventListener("click", () => showTab("launch"));
  for (const id of ["#curve-kind", "#curve-band", "#curve-smooth", "#curve-components"]) $(id).addEventListener("input", drawCurves);
  $("#ro-go").addEventListener("click", doRollout);
  $("#ro-checkpoint").addEventListener("change", () => { $("#sf-checkpoint").value = $("#ro-checkpoint").value; });
  $("#sf-checkpoint").addEventListener("change", () => { renderSliders(); requestSurface(); });
  $("#sf-kind").addEventListener("change", setupSurfaceControls);
  for (const id of ["#sf-x", "#sf-y"]) {
    $(id).addEventListener("change", () => {
      if ($("#sf-x").value === $("#sf-y").value) {
        const other = id === "#sf-x" ? "#sf-y" : "#sf-x";
        const opts = [...$(other).options].map((o) => o.value);
        $(other).value = opts.find((n) => n !== $(id).value);
      }
      renderSliders();
      requestSurface();
    });
  }
  $("#sf-output").addEventListener("change", () => { renderSliders(); requestSurface(); });
  $("#sf-view").addEventListener("change", requestSurface);
  $("#sf-experiment").addEventListener("input", requestSurface);
  $("#sf-grid").addEventListener("input", () => { $("#sf-grid-out").textContent = $("#sf-grid").value; requestSurface(); });
  $("#sf-zero").addEventListener("click", () => {
    for (const k of Object.keys(surface.values)) surface.values[k] = 0;
    renderSliders();
    requestSurface();
  });
  showTab("launch");
  try {
    const [schema, tasks, presets] = await Promise.all([api("/api/config/schema"), api("/api/tasks"), api("/api/presets")]);
    state.schema = schema;
    state.tasks = Object.fromEntries(tasks.map((t) => [t.spec.name, t]));
    state.presets = presets;
    buildForm();
  } catch (err) {
    $("#launch-status").textContent = `could not load the form: ${err.message}`;
  }
  await pollRuns();
  setInterval(pollRuns, 1500);
  setInterval(() => { if (state.checkpointsStale && (state.tab === "rollout" || state.tab === "surfaces")) refreshCheckpoints(); }, 3000);
}

document.addEventListener("DOMContentLoaded", init);
