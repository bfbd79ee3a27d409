// Policy and value surfaces over two entries, a slider for every other entry
// (thesis §9-1, Figs. 5-1, 5-4).
//
// Issue 13 item 4: the slider and axis ranges come from the checkpoint's own rollouts
// (/ranges) unless the task's defaults are chosen or a range is typed in; an angle the
// task declares as a cos/sin pair (spec.angles) is one slider, and one axis, that sets
// both; the actor's output reads in the task's units (the motor's gear) or normalised.
// Item 7: "Minus" subtracts a second checkpoint's surface (the API's `reference`).

import { api, describeDetail } from "./api.js";
import { on } from "./bus.js";
import { checkpointOf, refreshCheckpoints, splitChoice } from "./checkpoints.js";
import { $, el } from "./dom.js";
import { entryLabel, fmt, plotConfig, runById } from "./format.js";
import { catalog, dash } from "./state.js";

export const surface = {
  values: {}, // entry or angle name -> slider value (an angle in rad)
  custom: {}, // name -> [lo, hi] typed in by the user
  rollout: {}, // "run/tag/experiment" -> RangesOut.ranges
  controller: null, seq: 0, task: null, run: null,
};

function specOf(run) {
  return run && catalog.tasks[run.task] ? catalog.tasks[run.task].spec : null;
}

// The entries an axis may take: each declared angle just before its cos and sin.
function axisNames(spec, kind) {
  const out = [];
  for (const n of spec.observation_names) {
    const angle = Object.keys(spec.angles || {}).find((a) => spec.angles[a][0] === n);
    if (angle) out.push(angle);
    out.push(n);
  }
  return kind === "critic" ? [...out, ...spec.action_names] : out;
}

// The observation columns an axis sets: an angle sets its cos and sin.
function columnsOf(spec, name) {
  return (spec.angles || {})[name] ? [...spec.angles[name]] : [name];
}

function rolloutKey() {
  return `${dash.current}/${$("#sf-checkpoint").value}/${Number($("#sf-experiment").value) || 0}`;
}

// The range a slider or axis spans now: typed in > the checkpoint's rollouts > the task's.
export function rangeOf(name) {
  const run = runById(dash.current);
  if (surface.custom[name]) return surface.custom[name];
  if ((catalog.tasks[run.task].spec.angles || {})[name]) return [-Math.PI, Math.PI];
  const fromRollouts = $("#sf-ranges").value === "rollouts" ? surface.rollout[rolloutKey()] : null;
  if (fromRollouts && fromRollouts[name]) return fromRollouts[name];
  return catalog.tasks[run.task].entry_ranges[name];
}

async function loadRolloutRanges() {
  const run = runById(dash.current);
  const tag = $("#sf-checkpoint").value;
  const key = rolloutKey();
  const note = $("#sf-ranges-note");
  if (!run || !tag || $("#sf-ranges").value !== "rollouts") {
    note.textContent = $("#sf-ranges").value === "task" ? "the task's default ranges (±2 where unbounded)" : "";
    return;
  }
  if (!surface.rollout[key]) {
    note.textContent = "reading this checkpoint's rollouts…";
    try {
      const r = await api(`/api/runs/${run.id}/checkpoints/${encodeURIComponent(tag)}/ranges?experiment=${Number($("#sf-experiment").value) || 0}`);
      surface.rollout[key] = r.ranges;
      note.textContent = `ranges of ${r.steps} states visited from start seeds ${r.seeds.join(", ")}`;
    } catch (err) {
      note.textContent = `task defaults: no rollout ranges (${err.message})`;
      return;
    }
  }
  if (key === rolloutKey()) { renderSliders(); requestSurface(); }
}

export function setupSurfaceControls() {
  const run = runById(dash.current);
  const spec = specOf(run);
  if (!spec) return;
  const kind = $("#sf-kind").value;
  surface.run = run.id;
  if (surface.task !== run.task) {
    surface.task = run.task;
    surface.values = {};
    surface.custom = {};
  }
  const names = axisNames(spec, kind);
  const angles = Object.keys(spec.angles || {});
  const fill = (select, preferred) => {
    const keep = select.value;
    select.replaceChildren(...names.map((n) => el("option", { value: n, text: entryLabel(run.task, n) })));
    select.value = names.includes(keep) ? keep : preferred;
  };
  // default axes: the first angle (one axis for its cos and sin) and the next entry apart
  const x0 = angles[0] || names[0];
  const y0 = names.find((n) => n !== x0 && !columnsOf(spec, n).some((c) => columnsOf(spec, x0).includes(c))) || names[1];
  fill($("#sf-x"), x0);
  fill($("#sf-y"), y0);
  if ($("#sf-y").value === $("#sf-x").value) $("#sf-y").value = names.find((n) => n !== $("#sf-x").value);
  const out = $("#sf-output");
  const keep = out.value;
  if (kind === "actor") {
    out.replaceChildren(...spec.action_names.map((n) => el("option", { value: n, text: `π(s): ${n}` })));
    out.value = spec.action_names.includes(keep) ? keep : spec.action_names[0];
  } else {
    out.replaceChildren(
      el("option", { value: "policy", text: "Q(s, π(s)): a from the policy" }),
      el("option", { value: "chosen", text: "Q(s, a): a from the sliders" }));
    out.value = ["policy", "chosen"].includes(keep) ? keep : "policy";
  }
  $("#sf-units-row").hidden = kind !== "actor";
  renderSliders();
  loadRolloutRanges();
  requestSurface();
}

// A range shown as a button; clicked, two number inputs to type another into.
function rangeEditor(name, onChange) {
  const [lo, hi] = rangeOf(name);
  const box = el("span", { class: "range" });
  const show = el("button", {
    type: "button", class: "range-show", title: "set this range", "data-range-for": name,
    text: `${fmt(lo)} … ${fmt(hi)}${surface.custom[name] ? " (set)" : ""}`,
  });
  show.addEventListener("click", () => {
    const loIn = el("input", { type: "number", step: "any", value: fmt(lo, 4), "aria-label": `${name} low` });
    const hiIn = el("input", { type: "number", step: "any", value: fmt(hi, 4), "aria-label": `${name} high` });
    const error = el("span", { class: "error" });
    const apply = () => {
      const a = Number(loIn.value), b = Number(hiIn.value);
      if (!(Number.isFinite(a) && Number.isFinite(b) && a < b)) {
        error.textContent = "low < high, both numbers";
        loIn.classList.add("invalid"); hiIn.classList.add("invalid");
        return;
      }
      surface.custom[name] = [a, b];
      onChange();
    };
    const reset = el("button", { type: "button", class: "small", text: "auto", title: "back to the chosen source" });
    reset.addEventListener("click", () => { delete surface.custom[name]; onChange(); });
    const ok = el("button", { type: "button", class: "small", text: "set" });
    ok.addEventListener("click", apply);
    for (const input of [loIn, hiIn]) input.addEventListener("keydown", (ev) => { if (ev.key === "Enter") { ev.preventDefault(); apply(); } });
    box.replaceChildren(loIn, el("span", { text: "…" }), hiIn, ok, reset, error);
    loIn.focus();
  });
  box.append(show);
  return box;
}

function renderAxisRanges() {
  const run = runById(dash.current);
  const box = $("#sf-axis-ranges");
  if (!box) return;
  box.replaceChildren();
  if (!run) return;
  for (const [axis, id] of [["x", "#sf-x"], ["y", "#sf-y"]]) {
    const name = $(id).value;
    if (!name) continue;
    box.append(el("div", { class: "axis-range" }, el("span", { class: "name", text: `${axis} range` }),
      rangeEditor(name, () => { renderSliders(); requestSurface(); })));
  }
}

function renderSliders() {
  const run = runById(dash.current);
  const box = $("#sf-sliders");
  box.replaceChildren();
  renderAxisRanges();
  if (!run) return;
  const spec = specOf(run);
  const onAxes = new Set([...columnsOf(spec, $("#sf-x").value), ...columnsOf(spec, $("#sf-y").value)]);
  const ck = checkpointOf($("#sf-checkpoint").value);
  const stageRow = ck ? run.stages[ck.stage] : null;
  const isOpen = (n) => {
    if (!stageRow) return true;
    const si = spec.observation_names.indexOf(n);
    return (si >= 0 ? stageRow.states[si] : stageRow.actions[spec.action_names.indexOf(n)]) === 1;
  };
  // an angle whose cos and sin are both free is one slider; otherwise each entry its own
  const items = [];
  const angleOf = (n) => Object.keys(spec.angles || {}).find((a) => spec.angles[a].includes(n));
  for (const n of spec.observation_names) {
    if (onAxes.has(n)) continue;
    const a = angleOf(n);
    if (a && !spec.angles[a].some((c) => onAxes.has(c))) {
      if (spec.angles[a][0] === n) items.push({ name: a, angle: true, open: isOpen(n) });
      continue;
    }
    items.push({ name: n, open: isOpen(n) });
  }
  if ($("#sf-kind").value === "critic" && $("#sf-output").value === "chosen") {
    for (const n of spec.action_names) if (!onAxes.has(n)) items.push({ name: n, open: isOpen(n) });
  }
  for (const item of items) {
    const { name } = item;
    const [lo, hi] = rangeOf(name);
    const value = Math.min(hi, Math.max(lo, surface.values[name] ?? 0));
    surface.values[name] = value;
    const output = el("output", { text: fmt(value) });
    const input = el("input", {
      type: "range", min: lo, max: hi, step: (hi - lo) / 200, value, "aria-label": name,
      oninput: (ev) => {
        surface.values[name] = Number(ev.target.value);
        output.textContent = fmt(surface.values[name]);
        requestSurface();
      },
    });
    const label = item.angle
      ? `${name} [rad] · sets ${spec.angles[name].join(" and ")}`
      : entryLabel(run.task, name);
    box.append(el("div", { class: "slider", "data-entry": name },
      el("span", { class: item.open ? "name" : "name off", text: label + (item.open ? "" : " · not observed at this stage"), title: name }),
      input, output, rangeEditor(name, () => { renderSliders(); requestSurface(); })));
  }
  if (!items.length) box.append(el("p", { class: "hint", text: "Every entry is on an axis." }));
}

// Every state entry not on an axis, from the sliders (an angle as its cos and sin).
function fixedStates(spec, x, y) {
  const onAxes = new Set([...columnsOf(spec, x), ...columnsOf(spec, y)]);
  const fixed = {};
  for (const n of spec.observation_names) {
    if (onAxes.has(n)) continue;
    const a = Object.keys(spec.angles || {}).find((k) => spec.angles[k].includes(n));
    if (a && a in surface.values && !spec.angles[a].some((c) => onAxes.has(c))) {
      const theta = surface.values[a];
      fixed[n] = spec.angles[a][0] === n ? Math.cos(theta) : Math.sin(theta);
    } else {
      fixed[n] = surface.values[n] ?? 0;
    }
  }
  return fixed;
}

// Redraws during a drag (issue 21 §5: a debounce drew only once the slider stopped): the
// first change of a pause leaves at once (a leading edge: a lone slider move pays no wait);
// after it, a request leaves at most every THROTTLE_MS, and while one is in flight later
// changes wait and the newest of them goes when it returns (latest wins, nothing aborted
// midway).
const THROTTLE_MS = 30;
const flow = { timer: null, busy: false, queued: false, last: -Infinity };

export function requestSurface() {
  if (flow.busy) { flow.queued = true; return; }
  if (flow.timer) return;
  const wait = Math.max(0, flow.last + THROTTLE_MS - performance.now());
  flow.timer = setTimeout(async () => {
    flow.timer = null;
    flow.busy = true;
    flow.queued = false;
    flow.last = performance.now();
    try { await fetchSurface(); } finally {
      flow.busy = false;
      if (flow.queued) requestSurface();
    }
  }, wait);
}

async function fetchSurface() {
  const run = runById(dash.current);
  const tag = $("#sf-checkpoint").value;
  if (!run || !tag || dash.tab !== "surfaces") return;
  const spec = specOf(run);
  const kind = $("#sf-kind").value;
  const x = $("#sf-x").value, y = $("#sf-y").value;
  const body = {
    kind, x, y, experiment: Number($("#sf-experiment").value) || 0, grid: Number($("#sf-grid").value),
    fixed: fixedStates(spec, x, y), x_range: rangeOf(x), y_range: rangeOf(y),
  };
  const reference = splitChoice($("#sf-reference").value);
  if (reference.tag) body.reference = reference.tag;
  if (reference.tag && reference.run) body.reference_run = reference.run; // another run's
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
}

function drawSurface(s, run) {
  const view = $("#sf-view").value;
  // the actor's z is in the action's own units (spec.action_low/high): × z_scale (a
  // motor's gear) gives the task's physical units; normalised is the network's tanh
  // output in [-1, 1], the action's bounds mapped onto it
  let map = (v) => v, unit = "";
  if (s.kind === "actor") {
    const spec = catalog.tasks[run.task].spec;
    const i = spec.action_names.indexOf(s.z_name.replace(/^Δ /, ""));
    const [lo, hi] = [spec.action_low[i], spec.action_high[i]];
    if ($("#sf-units").value === "task") {
      map = (v) => v * s.z_scale;
      unit = s.z_unit;
    } else {
      map = s.reference ? (v) => (2 * v) / (hi - lo) : (v) => (2 * v - (hi + lo)) / (hi - lo);
      unit = "normalised";
    }
  }
  const z = s.z.map((row) => row.map((v) => (v === null ? null : map(v))));
  const zTitle = unit ? `${s.z_name} [${unit}]` : s.z_name;
  let [zmin, zmax] = s.kind === "actor" ? s.z_bounds.map((b) => (b === null ? null : map(b))) : [null, null]; // a fixed scale shows what a slider changes
  if (s.reference) { // a difference: symmetric about 0, scaled to what changed
    const m = Math.max(1e-9, ...z.flat().filter((v) => v !== null).map(Math.abs));
    [zmin, zmax] = [-m, m];
  }
  const axisTitle = (name) => ((catalog.tasks[run.task].spec.angles || {})[name] ? `${name} [rad]` : entryLabel(run.task, name));
  const common = { x: s.x_values, y: s.y_values, z, colorscale: "RdBu", reversescale: true, colorbar: { title: { text: zTitle, side: "right" } }, hovertemplate: `${s.x_name} %{x:.3f}<br>${s.y_name} %{y:.3f}<br>${s.z_name} %{z:.4g}${unit ? " " + unit : ""}<extra></extra>` };
  if (zmin !== null && zmax !== null) Object.assign(common, view === "surface" ? { cmin: zmin, cmax: zmax } : { zmin, zmax });
  const whose = s.reference_run ? `run ${s.reference_run}'s ` : ""; // another run's (issue 41 §4)
  const what = s.reference ? `${s.checkpoint} − ${whose}${s.reference} (stage ${s.stage} − stage ${s.reference_stage})` : `stage ${s.stage}`;
  const title = `${s.kind === "actor" ? "Actor" : "Critic"} ${s.z_name}${unit ? ` [${unit}]` : ""} · experiment ${s.experiment} · ${what}`;
  const layout = view === "surface"
    // 3D: the camera a step back and a margin, so that no axis title is cut at the edge
    // (issue 21 §5); uirevision keeps the user's own rotation across redraws
    ? { title: { text: title, font: { size: 14 } }, margin: { l: 20, r: 20, t: 40, b: 20 }, uirevision: "surface", scene: { camera: { eye: { x: 1.7, y: 1.7, z: 1.2 } }, xaxis: { title: { text: axisTitle(s.x_name) } }, yaxis: { title: { text: axisTitle(s.y_name) } }, zaxis: { title: { text: zTitle }, range: zmin !== null ? [zmin, zmax] : undefined } } }
    : { title: { text: title, font: { size: 14 } }, margin: { l: 70, r: 20, t: 40, b: 50 }, xaxis: { title: { text: axisTitle(s.x_name) } }, yaxis: { title: { text: axisTitle(s.y_name) } } };
  const node = $("#sf-plot");
  Plotly.react(node, [{ ...common, type: view === "surface" ? "surface" : "heatmap" }], layout, plotConfig(`surface-${s.kind}`));
  node.dataset.draws = String(Number(node.dataset.draws) + 1);
  node.dataset.reference = s.reference || "";
  node.dataset.unit = unit;
  let info = `${s.ms.toFixed(0)} ms on the server · checkpoint ${s.checkpoint}`;
  if (s.reference) info += ` minus ${whose}${s.reference}`;
  if (s.kind === "actor" && s.z_scale !== 1) info += ` · ${s.z_name} × ${fmt(s.z_scale)} ${s.z_unit} (the motor's gear)`;
  if (s.unobserved.length) info += ` · ${s.unobserved.join(" and ")} not observed at this stage: the surface is flat along it`;
  $("#sf-info").textContent = info;
}

export function wireSurfaces() {
  $("#sf-checkpoint").addEventListener("change", () => { renderSliders(); loadRolloutRanges(); requestSurface(); });
  $("#sf-reference").addEventListener("change", requestSurface);
  $("#sf-kind").addEventListener("change", setupSurfaceControls);
  $("#sf-ranges").addEventListener("change", () => { renderSliders(); loadRolloutRanges(); requestSurface(); });
  $("#sf-units").addEventListener("change", requestSurface);
  for (const id of ["#sf-x", "#sf-y"]) {
    $(id).addEventListener("change", () => {
      const spec = specOf(runById(dash.current));
      const clash = (a, b) => columnsOf(spec, a).some((c) => columnsOf(spec, b).includes(c));
      if (clash($("#sf-x").value, $("#sf-y").value)) {
        const other = id === "#sf-x" ? "#sf-y" : "#sf-x";
        const opts = [...$(other).options].map((o) => o.value);
        $(other).value = opts.find((n) => !clash(n, $(id).value));
      }
      renderSliders();
      requestSurface();
    });
  }
  $("#sf-output").addEventListener("change", () => { renderSliders(); requestSurface(); });
  $("#sf-view").addEventListener("change", requestSurface);
  $("#sf-experiment").addEventListener("input", () => { loadRolloutRanges(); requestSurface(); });
  $("#sf-grid").addEventListener("input", () => { $("#sf-grid-out").textContent = $("#sf-grid").value; requestSurface(); });
  $("#sf-zero").addEventListener("click", () => {
    for (const k of Object.keys(surface.values)) surface.values[k] = 0;
    renderSliders();
    requestSurface();
  });
}

on("checkpoints-loaded", (run) => {
  if (surface.run !== run.id) setupSurfaceControls();
});
on("tab-shown", (name) => {
  if (name === "surfaces") refreshCheckpoints().then(() => requestSurface());
});
