// The runs list: cards updated in place, polling, cancel, resume, delete, selection.

import { api, apiUpload, failureText } from "./api.js";
import { on } from "./bus.js";
import { checkpoints, refreshCheckpoints } from "./checkpoints.js";
import { closeStream, drawCurves, forgetCurves, syncStreams } from "./curves.js";
import { $, el } from "./dom.js";
import { colorOf, episodeNumber, fmt, fmtDuration, runById, runLabel } from "./format.js";
import { catalog, dash } from "./state.js";
import { showTab } from "./tabs.js";
import { annotationParts, matchesFilter, renderAnnotations, renderDiff } from "./runtable.js";
import { fromUrl, writeUrlState } from "./url.js";

// chapter 2's learners (config.algorithm), as the thesis names them
const CHAPTER_2 = { monte_carlo: "Monte Carlo control", sarsa: "SARSA", sarsa_lambda: "SARSA(λ)", q_learning: "Q-learning", dqn: "DQN", mlac: "MLAC" };

let lastAnswer = null; // when /api/runs last answered (the dead-server banner says it)
const runEls = new Map(); // run id -> elements of its card, updated in place (clicks survive)

function runCard(run) {
  const parts = {};
  parts.plot = el("input", { type: "checkbox", title: "overlay this run's curves", "aria-label": `plot ${run.name} (${run.id})` }); // by its name (issue 41 §17)
  parts.plot.addEventListener("click", (ev) => ev.stopPropagation());
  parts.plot.addEventListener("change", () => {
    if (parts.plot.checked) dash.plotted.add(run.id); else dash.plotted.delete(run.id);
    renderDiff();
    dash.plotChosen = true;
    writeUrlState();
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
  Object.assign(parts, annotationParts(run)); // tags, note and their editor (issue 41 §3)
  parts.cancel = act("Cancel", "", cancelRun);
  parts.resume = act("Resume", "", resumeRun);
  parts.del = act("Delete", "danger", deleteRun);
  // a card is focusable; Enter or Space inspects its run (issue 21 §5)
  const li = el("li", { class: "run", "data-run": run.id, tabindex: "0" },
    el("div", { class: "run-head" }, parts.plot, parts.name, parts.status),
    parts.meta,
    el("div", { class: "bar" }, parts.fill),
    parts.progress,
    parts.error,
    parts.tags,
    parts.note,
    el("div", { class: "run-actions" }, parts.cancel, parts.resume, parts.edit, parts.del),
    parts.form);
  li.addEventListener("click", () => selectRun(run.id));
  li.addEventListener("keydown", (ev) => {
    if (ev.target !== li || (ev.key !== "Enter" && ev.key !== " ")) return; // its own buttons keep their keys
    ev.preventDefault();
    selectRun(run.id);
  });
  return { li, parts };
}

export function renderRuns() {
  const list = $("#runs");
  const seen = new Set();
  dash.runs.forEach((run, i) => {
    seen.add(run.id);
    let card = runEls.get(run.id);
    if (!card) {
      card = runCard(run);
      runEls.set(run.id, card);
    }
    const { li, parts } = card;
    if (list.children[i] !== li) list.insertBefore(li, list.children[i] || null);
    li.style.setProperty("--run-color", colorOf(run.id));
    li.classList.toggle("current", run.id === dash.current);
    li.setAttribute("aria-current", String(run.id === dash.current));
    li.dataset.status = run.status;
    li.hidden = !matchesFilter(run);
    renderAnnotations(run, parts);
    parts.plot.checked = dash.plotted.has(run.id);
    // a study's run reads as its variant (issue 41 §12), the study in its title and meta
    const variant = run.study && run.name.startsWith(`${run.study}/`) ? run.name.slice(run.study.length + 1) : null;
    parts.name.textContent = variant || run.name;
    parts.name.title = variant ? `${runLabel(run)} · variant of study ${run.study}` : runLabel(run);
    parts.status.textContent = run.status;
    parts.status.className = `status ${run.status}`;
    const cfg = run.config;
    const learner = { td3: "TD3", sac: "SAC" }[cfg.algorithm] || "DDPG";
    // one learner per sub-task: decentralized DDPG, or TD3/SAC with their section's flag
    const split = cfg.algorithm === "decentralized" || Boolean((cfg[cfg.algorithm] || {}).decentralized);
    const algo = CHAPTER_2[cfg.algorithm] || (split ? `decentralized ${learner}` : run.stages.length > 1 ? `flexible ${learner}` : learner);
    const p = run.progress;
    const src = run.source; // an imported policy: its file and format, no training
    parts.fill.parentElement.hidden = Boolean(src);
    if (src) {
      const critic = { q: "Q-networks", v: "V(s)", none: "no critic" }[src.critic] || src.critic;
      parts.meta.textContent = `${run.id} · ${run.task} · ${src.algorithm} from ${src.library}`;
      parts.progress.textContent = `imported from ${src.source} (${src.format}, ${critic})`;
      parts.progress.title = `SHA-256 ${src.sha256}`;
    } else {
      parts.meta.textContent = `${run.id} · ${run.task} · ${algo}${cfg.critic !== "single" ? ` (${cfg.critic} critic)` : ""} · ${run.experiments} exp.${run.study ? ` · study ${run.study}` : ""}`;
    }
    parts.fill.style.width = `${Math.round(100 * p.fraction)}%`;
    let line = `episode ${p.episodes_done} / ${p.episodes}`;
    if (p.stages > 1) line += ` · stage ${p.stage} (stages 0–${p.stages - 1})`;
    if (p.eta_s !== null && run.status === "running") line += ` · ETA ${fmtDuration(p.eta_s)}`;
    const ev = run.latest_evaluation;
    if (ev) line += ` · last eval ${fmt(ev.mean)} (episode ${episodeNumber(ev.episode)})`;
    if (!src) parts.progress.textContent = line;
    parts.error.textContent = run.error ? run.error.split("\n")[0] : "";
    parts.error.hidden = !run.error;
    const active = run.status === "running" || run.status === "queued";
    const foreign = active && run.job === null && run.status === "running";
    const inStudy = active && run.job === null && run.status === "queued" && run.study;
    parts.cancel.hidden = !active;
    parts.cancel.disabled = foreign || Boolean(inStudy);
    parts.cancel.title = foreign ? `trained by another process (pid ${run.pid}); stop it there`
      : inStudy ? `waiting its turn in ${run.study}; stop the study instead`
      : "stop at the next episode boundary";
    parts.resume.hidden = !run.resumable;
    parts.resume.title = "continue from the newest checkpoint, bit for bit (its replay memory and generators are in it)";
    parts.del.disabled = run.status === "running";
  });
  for (const [id, card] of runEls) {
    if (!seen.has(id)) {
      card.li.remove();
      runEls.delete(id);
    }
  }
  $("#runs-empty").hidden = dash.runs.length > 0;
  renderCurrent();
  renderDiff();
}

function renderCurrent() {
  const run = runById(dash.current);
  $("#current-run").textContent = run ? `inspecting ${runLabel(run)} · ${run.task}` : "click a run to inspect it";
}

export async function pollRuns() {
  try {
    dash.runs = await api("/api/runs");
    const first = dash.firstPoll;
    if (first) {
      // what the address named and still exists; else the run that trains (issue 13
      // item 1: not the newest queued one, which has nothing to show yet)
      for (const id of [...dash.plotted]) if (!runById(id)) dash.plotted.delete(id);
      if (dash.current && !runById(dash.current)) dash.current = null;
      const start = defaultRun(dash.runs);
      if (start && !dash.plotted.size && !dash.plotChosen) dash.plotted.add(start.id);
      if (start && !dash.current) dash.current = dash.plotted.size ? [...dash.plotted][0] : start.id;
      if (dash.runs.length && dash.tab === "launch" && !fromUrl.tab) showTab("curves");
    }
    dash.firstPoll = false;
    for (const id of [...dash.plotted]) if (!runById(id)) dash.plotted.delete(id);
    if (dash.current && !runById(dash.current)) dash.current = null;
    writeUrlState();
    renderRuns();
    syncStreams();
    // a view named by the address draws once its run is known
    if (first && fromUrl.tab && fromUrl.tab !== "launch") showTab(fromUrl.tab);
    pollHealth(); // the job counts change with the runs
    $("#server-banner").hidden = true;
    lastAnswer = new Date();
  } catch (err) {
    $("#health").textContent = failureText(err);
    // no answer at all (issue 41 §13): a banner, not only the grey header text
    if (!err.status) {
      const since = lastAnswer ? `; its last answer came at ${lastAnswer.toLocaleTimeString()}` : "";
      $("#server-message").textContent = `(${err.message}${since}).`;
      $("#server-banner").hidden = false;
    }
  }
}

// The run a fresh page shows: one that trains (the newest of them), else the newest with
// something recorded, else the newest.
export function defaultRun(runs) {
  return runs.find((r) => r.status === "running")
    || runs.find((r) => r.progress.episodes_done > 0 || r.latest_evaluation)
    || runs[0];
}

async function pollHealth() {
  try {
    const h = await api("/api/health");
    const health = $("#health");
    // the whole data folder (issue 41 §17: its last name alone hid which one), its middle
    // elided when long; "runs in" (not "data"), so a folder named data never reads "data data"
    const dir = h.data_dir.length > 48 ? `${h.data_dir.slice(0, 16)}…${h.data_dir.slice(-30)}` : h.data_dir;
    health.textContent = `${h.running} training · ${h.queued} queued · up to ${h.max_jobs} at once · runs in ${dir}`;
    health.title = `data folder ${h.data_dir}`;
  } catch (err) {
    $("#health").textContent = failureText(err);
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
    dash.plotted.add(id);
  } catch (err) { alert(err.message); }
  await pollRuns();
}

async function deleteRun(id) {
  const run = runById(id);
  if (!confirm(`Delete run ${run ? runLabel(run) : id} with its metrics and checkpoints?`)) return;
  try { await api(`/api/runs/${id}`, { method: "DELETE" }); } catch (err) { alert(err.message); }
  dash.plotted.delete(id);
  closeStream(id);
  forgetCurves(id);
  await pollRuns();
  drawCurves();
}

function selectRun(id) {
  dash.current = id;
  if (!dash.plotted.size && !dash.plotChosen) dash.plotted.add(id);
  writeUrlState();
  renderRuns();
  syncStreams();
  drawCurves();
  checkpoints.list = [];
  if (dash.tab === "rollout" || dash.tab === "surfaces") refreshCheckpoints();
}

// The Runs panel's import form (issue 38 §3): the file's bytes to POST /api/imports.
export function wireImport() {
  const form = $("#import-form");
  const toggle = $("#import-toggle");
  toggle.addEventListener("click", () => {
    form.hidden = !form.hidden;
    toggle.setAttribute("aria-expanded", String(!form.hidden));
    if (form.hidden) return;
    const select = $("#import-task");
    if (!select.options.length) {
      for (const [name, t] of Object.entries(catalog.tasks)) {
        if (!t.spec.discrete) select.append(el("option", { value: name, text: name }));
      }
    }
  });
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const file = $("#import-file").files[0];
    const status = $("#import-status");
    if (!file) { status.textContent = "choose a policy file"; return; }
    const q = new URLSearchParams({ task: $("#import-task").value, filename: file.name });
    if ($("#import-name").value.trim()) q.set("name", $("#import-name").value.trim());
    status.textContent = `importing ${file.name}…`;
    try {
      const run = await apiUpload(`/api/imports?${q}`, file);
      status.textContent = `imported as run ${run.id}: inspect it in Rollout and Surfaces`;
      dash.current = run.id;
      await pollRuns();
      selectRun(run.id);
    } catch (err) {
      status.textContent = `refused: ${err.message}`;
    }
  });
}

on("runs-stale", () => pollRuns());
on("runs-filter", () => renderRuns());
on("curves-drawn", () => renderRuns());
