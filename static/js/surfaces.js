// Policy and value surfaces over two entries, a slider for every other entry
// (thesis §9-1, Figs. 5-1, 5-4).

import { api, describeDetail } from "./api.js";
import { checkpointOf, checkpoints } from "./checkpoints.js";
import { $, debounce, el } from "./dom.js";
import { entryLabel, fmt, PLOT_CONFIG, runById } from "./format.js";
import { catalog, dash } from "./state.js";

export const surface = { values: {}, controller: null, seq: 0, task: null, run: null };

export function setupSurfaceControls() {
  const run = runById(dash.current);
  if (!run || !catalog.tasks[run.task]) return;
  const spec = catalog.tasks[run.task].spec;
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
  const run = runById(dash.current);
  const box = $("#sf-sliders");
  box.replaceChildren();
  if (!run) return;
  const task = catalog.tasks[run.task];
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

export const requestSurface = debounce(async () => {
  const run = runById(dash.current);
  const tag = $("#sf-checkpoint").value;
  if (!run || !tag || dash.tab !== "surfaces") return;
  const spec = catalog.tasks[run.task].spec;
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

export function wireSurfaces() {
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
}
