// The current run's checkpoints, shared by the rollout and surface views.

import { api } from "./api.js";
import { emit, on } from "./bus.js";
import { $, el } from "./dom.js";
import { runById } from "./format.js";
import { dash } from "./state.js";

// list: CheckpointOut[] of the current run; stale: a `checkpoint` event arrived since;
// others: [{run, list}] of the other runs on its task (issue 41 §4: compare and subtract
// across runs), whose options carry the value "RUN::TAG".
export const checkpoints = { list: [], stale: false, others: [] };
const OTHERS_MAX = 12; // runs on the same task offered, the newest first

// "RUN::TAG" -> {run, tag}; a plain tag is the current run's.
export function splitChoice(value) {
  const i = value.indexOf("::");
  return i < 0 ? { run: null, tag: value } : { run: value.slice(0, i), tag: value.slice(i + 2) };
}

// The other runs' checkpoints as option groups, one per run.
export function otherGroups(skip = () => false) {
  return checkpoints.others.map(({ run, list }) => el("optgroup", { label: `run ${run.name} (${run.id})` },
    ...list.filter((c) => !skip(c)).map((c) => el("option", { value: `${run.id}::${c.tag}`, text: `${run.name}: ${c.label}` }))));
}

async function loadOthers(run) {
  const same = dash.runs.filter((r) => r.id !== run.id && r.task === run.task && (r.progress.episodes_done > 0 || r.status === "imported")).slice(0, OTHERS_MAX);
  const lists = await Promise.all(same.map((r) => api(`/api/runs/${r.id}/checkpoints`).catch(() => [])));
  checkpoints.others = same.map((r, i) => ({ run: r, list: lists[i] })).filter((o) => o.list.length);
}

export async function refreshCheckpoints() {
  const run = runById(dash.current);
  const selects = [$("#ro-checkpoint"), $("#sf-checkpoint")];
  if (!run) {
    for (const s of selects) s.replaceChildren(el("option", { value: "", text: "click a run first" }));
    $("#sf-reference").replaceChildren(el("option", { value: "", text: "— nothing (the surface itself)" }));
    return;
  }
  let list;
  try { list = await api(`/api/runs/${run.id}/checkpoints`); } catch (err) { $("#ro-status").textContent = err.message; return; }
  checkpoints.list = list;
  checkpoints.stale = false;
  await loadOthers(run);
  for (const s of selects) {
    const keep = s.value;
    s.replaceChildren();
    if (!list.length) s.append(el("option", { value: "", text: "no checkpoint yet" }));
    for (const c of list) s.append(el("option", { value: c.tag, text: c.label }));
    const fallback = list.find((c) => c.tag === "latest") || list[list.length - 1];
    s.value = list.some((c) => c.tag === keep) ? keep : fallback ? fallback.tag : "";
  }
  // the difference surface's reference (issue 13 item 7): none, or another checkpoint;
  // by default none, and the end of stage 0 is listed first where there is one
  const ref = $("#sf-reference");
  const keepRef = ref.value;
  ref.replaceChildren(el("option", { value: "", text: "— nothing (the surface itself)" }));
  const order = [...list].sort((a, b) => (b.tag === "stage-0-end") - (a.tag === "stage-0-end"));
  for (const c of order) ref.append(el("option", { value: c.tag, text: c.label }));
  ref.append(...otherGroups()); // another run's checkpoint on the same task (issue 41 §4)
  ref.value = [...ref.options].some((o) => o.value === keepRef) ? keepRef : "";
  for (const s of [...selects, ref]) s.title = s.selectedOptions[0] ? s.selectedOptions[0].textContent : "";
  $("#ro-experiment").max = run.experiments - 1;
  $("#sf-experiment").max = run.experiments - 1;
  // new checkpoints arrive while a run trains: rebuild the controls only for another run,
  // never under a slider being dragged
  emit("checkpoints-loaded", run);
}

export function checkpointOf(tag) {
  return checkpoints.list.find((c) => c.tag === tag);
}

on("tab-shown", (name) => {
  if (name === "rollout") refreshCheckpoints();
});
