// Runs compared as W&B users compare them (issue 41 §3): a filter over the runs list
// (name, task, algorithm, status, tag, id; `status:finished tag:baseline` narrows by
// field), each run's tags and note (stored in the run store: PATCH /api/runs/{id}), the
// config fields in which the ticked runs differ, and the ticked runs' curves exported at
// once (/api/curves.csv, /api/curves.html).

import { api, apiText, saveBlob } from "./api.js";
import { emit } from "./bus.js";
import { $, el } from "./dom.js";
import { runById, runLabel } from "./format.js";
import { dash } from "./state.js";

const FIELDS = { status: (r) => r.status, task: (r) => r.task, algo: (r) => r.config.algorithm, tag: (r) => r.tags || [], name: (r) => r.name, id: (r) => r.id };

// Whether a run passes the sidebar's filter: every word must match; `key:value` a field.
export function matchesFilter(run) {
  const words = ($("#runs-filter")?.value || "").toLowerCase().split(/\s+/).filter(Boolean);
  return words.every((w) => {
    const [key, value] = w.includes(":") ? w.split(/:(.*)/s) : [null, w];
    const pick = key && FIELDS[key];
    if (pick) return [].concat(pick(run)).some((v) => String(v).toLowerCase().includes(value));
    return Object.values(FIELDS).some((f) => [].concat(f(run)).some((v) => String(v).toLowerCase().includes(w)));
  });
}

// The tags and the note under a run's card, and the editor that changes them.
export function annotationParts(run) {
  const tags = el("div", { class: "run-tags" });
  const note = el("div", { class: "run-note" });
  const edit = el("button", { type: "button", class: "small", text: "Tags & note", title: "label this run; stored in the run store, kept by export" });
  const form = el("form", { class: "run-annotate", hidden: true });
  const tagsIn = el("input", { type: "text", placeholder: "tags, comma-separated", "aria-label": "tags" });
  const noteIn = el("textarea", { rows: 2, placeholder: "note", "aria-label": "note" });
  const status = el("span", { class: "hint" });
  form.append(tagsIn, noteIn, el("button", { type: "submit", class: "small primary", text: "Save" }), status);
  for (const node of [edit, form, tagsIn, noteIn]) node.addEventListener("click", (ev) => ev.stopPropagation());
  form.addEventListener("keydown", (ev) => ev.stopPropagation());
  edit.addEventListener("click", () => {
    const r = runById(run.id) || run;
    tagsIn.value = (r.tags || []).join(", ");
    noteIn.value = r.note || "";
    form.hidden = !form.hidden;
  });
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    ev.stopPropagation();
    const body = { tags: tagsIn.value.split(",").map((t) => t.trim()).filter(Boolean), note: noteIn.value };
    try {
      const updated = await api(`/api/runs/${run.id}`, { method: "PATCH", body });
      const i = dash.runs.findIndex((r) => r.id === run.id);
      if (i >= 0) dash.runs[i] = updated;
      form.hidden = true;
      status.textContent = "";
      emit("runs-stale");
    } catch (err) {
      status.textContent = err.message;
    }
  });
  return { tags, note, edit, form };
}

export function renderAnnotations(run, parts) {
  parts.tags.replaceChildren(...(run.tags || []).map((t) => el("span", { class: "tag", text: t })));
  parts.tags.hidden = !(run.tags || []).length;
  parts.note.textContent = run.note ? run.note.split("\n")[0] : "";
  parts.note.title = run.note || "";
  parts.note.hidden = !run.note;
}

// Config fields as flat "path = value" pairs: a learner's section as td3.policy_delay, a
// curriculum as one value.
function flat(config) {
  const text = (x) => (typeof x === "string" ? x : JSON.stringify(x));
  const out = {};
  for (const [k, v] of Object.entries(config)) {
    if (v && typeof v === "object" && !Array.isArray(v)) for (const [s, x] of Object.entries(v)) out[`${k}.${s}`] = text(x);
    else out[k] = text(v);
  }
  return out;
}

// The ticked runs, a row each, with the fields in which they differ (name aside).
export function renderDiff() {
  const box = $("#curve-diff");
  if (!box) return;
  const runs = dash.runs.filter((r) => dash.plotted.has(r.id)).reverse();
  if (runs.length < 2) { box.hidden = true; return; }
  const flats = runs.map((r) => ({ ...flat(r.config), tags: (r.tags || []).join(", ") }));
  const keys = [...new Set(flats.flatMap(Object.keys))].filter((k) => k !== "name" && new Set(flats.map((f) => f[k] ?? "—")).size > 1);
  box.hidden = false;
  const head = el("tr", {}, el("th", { text: "run" }), ...keys.map((k) => el("th", { text: k })));
  const rows = runs.map((r, i) => el("tr", { "data-run": r.id }, el("td", { text: runLabel(r) }), ...keys.map((k) => el("td", { text: flats[i][k] ?? "—" }))));
  $("#curve-diff-table").replaceChildren(head, ...rows);
  $("#curve-diff-title").textContent = keys.length
    ? `The ${runs.length} ticked runs differ in ${keys.length} field${keys.length === 1 ? "" : "s"}:`
    : `The ${runs.length} ticked runs have the same config.`;
}

// Every ticked run's curves at once, as CSV or as a self-contained HTML file.
async function exportTicked(format) {
  const status = $("#curve-csv-status");
  const ids = dash.runs.filter((r) => dash.plotted.has(r.id)).map((r) => r.id);
  if (!ids.length) { status.textContent = "tick runs first"; return; }
  const kind = $("#curve-kind").value;
  const q = new URLSearchParams(ids.map((id) => ["run", id]));
  q.set("kind", kind);
  try {
    const text = await apiText(`/api/curves.${format}?${q}`);
    const type = format === "csv" ? "text/csv" : "text/html";
    saveBlob(new Blob([text], { type }), `curves-${kind}.${format}`);
    status.textContent = `curves-${kind}.${format}: ${ids.length} runs`;
  } catch (err) {
    status.textContent = `no export: ${err.message}`;
  }
}

export function wireRunTable() {
  $("#runs-filter").addEventListener("input", () => emit("runs-filter"));
  $("#curve-csv-all").addEventListener("click", () => exportTicked("csv"));
  $("#curve-html-all").addEventListener("click", () => exportTicked("html"));
}
