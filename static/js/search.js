// Curriculum searches in the Studies tab (issue 22 §4): the searches of the data folder
// (/api/searches); for the chosen one, each searched parameter against the objective, one
// panel per parameter and one marker per trial, a trial ASHA stopped early drawn as a
// cross, the best trial as a star, a trial still training as an open circle at the
// objective it has reached so far (the API reads it from its run), one that ended
// otherwise (the budget, a divergence, an error) as a diamond; clicking a trial (in the
// plot or its row) opens its run in the Learning curves tab; the held-out comparison, an ordinary study, opens in the
// Studies tab's own study view (studies.js passes `showStudy`).
// Loaded by studies.js (a classic script) by dynamic import: the same module instances as
// main.js's, so `dash` and `showTab` are the page's own.

import { api, describeDetail, failureText, withToken } from "./api.js";
import { $, el } from "./dom.js";
import { fmt, plotConfig } from "./format.js";
import { dash } from "./state.js";
import { showTab } from "./tabs.js";
import { writeUrlState } from "./url.js";

const KINDS = [ // how a trial ended -> its marker (the legend names them)
  { key: "done", name: "ran to the end", symbol: "circle", color: "#2563eb", size: 10 },
  { key: "early", name: "stopped early (ASHA)", symbol: "x", color: "#dc2626", size: 10 },
  { key: "best", name: "best trial", symbol: "star", color: "#f59e0b", size: 18 },
  { key: "running", name: "not ended: objective so far", symbol: "circle-open", color: "#6b7280", size: 10 },
  { key: "other", name: "ended otherwise (budget, diverged, error)", symbol: "diamond", color: "#7c3aed", size: 10 },
];

let hooks = { showStudy: null };
let searches = [];
let shown = { id: null, key: null };

// A parameter's value as the axis shows it: numbers stay numbers, a choice (a string or a
// noise schedule's list) reads as its text, the way the search report writes it.
const valueText = (v) => (typeof v === "number" ? v : Array.isArray(v) || (v && typeof v === "object") ? JSON.stringify(v) : String(v));
// The searched parameters, as the search file's [space] declares them ({name, kind, args}).
const spaceOf = (s) => (Array.isArray(s.space) ? s.space : Object.entries(s.space || {}).map(([name, d]) => ({ name, ...d })));
const kindOf = (t, best) => (best && t.trial === best.trial ? "best" : t.stopped_early ? "early" : t.stopped ? "other" : t.objective == null ? "running" : "done");
// A trial's objective, or, while it trains, the one it has reached so far (the API reads it
// from its run's stored evaluations; ASHA compares it at each rung).
const scoreOf = (t) => (t.objective != null ? t.objective : t.objective_so_far);

export function wireSearches(section, { showStudy } = {}) {
  hooks = { showStudy };
  section.append(
    el("div", { id: "search-box", class: "search-box" },
      el("h3", { text: "Curriculum searches" }),
      // issue 41 §6: a search started here, as `flexrl search FILE --scale S --seed N`
      el("form", { id: "search-launch", class: "controls", novalidate: true },
        el("label", {}, "Run ", el("select", { id: "search-launch-name", "aria-label": "search to run" })),
        el("input", { id: "search-launch-file", type: "file", accept: ".toml,text/plain", hidden: true, "aria-label": "search TOML file" }),
        el("label", {}, "Scale ", el("select", { id: "search-launch-scale", "aria-label": "search scale" })),
        el("label", {}, "Seed ", el("input", { id: "search-launch-seed", type: "number", min: "0", step: "1", value: "0", style: "width:5em", "aria-label": "search seed" })),
        el("button", { id: "search-launch-go", type: "submit", class: "primary" }, "Launch search"),
        el("button", { id: "search-cancel", type: "button", class: "small", hidden: true }, "Cancel search"),
        el("span", { id: "search-launch-status", class: "hint", "aria-live": "polite" })),
      el("div", { class: "controls" },
        el("label", {}, "Search ", el("select", { id: "search-select", "aria-label": "curriculum search" })),
        el("button", { id: "search-heldout", type: "button", class: "small", hidden: true }, "Show the held-out comparison"),
        el("a", { id: "search-report-link", target: "_blank", rel: "noopener", class: "hint", hidden: true }, "held-out report page")),
      el("p", { id: "search-note", class: "hint", "aria-live": "polite" }),
      el("div", { id: "search-plot", class: "plot", hidden: true }),
      el("table", { id: "search-trials", class: "study-table", hidden: true })));
  $("#search-select").addEventListener("change", () => { shown = { id: null, key: null }; refreshSearches(); });
  wireLaunch();
  $("#search-heldout").addEventListener("click", (ev) => {
    const id = ev.currentTarget.dataset.study;
    if (id && hooks.showStudy) hooks.showStudy(id);
  });
}

const UPLOAD = "__upload__";
const SCALES = ["smoke", "medium", "horizon", "thesis"]; // an uploaded file's: the server checks
let builtins = [];

async function wireLaunch() {
  const name = $("#search-launch-name"), scale = $("#search-launch-scale"), file = $("#search-launch-file");
  const scales = () => {
    const b = builtins.find((x) => x.name === name.value);
    const keep = scale.value;
    const list = b ? b.scales : SCALES;
    scale.replaceChildren(...list.map((x) => el("option", { value: x, text: x })));
    scale.value = list.includes(keep) ? keep : list[0];
    file.hidden = name.value !== UPLOAD;
  };
  try {
    builtins = await api("/api/searches/builtin");
  } catch (err) {
    $("#search-launch-status").textContent = failureText(err);
  }
  name.replaceChildren(...builtins.map((b) => el("option", { value: b.name, text: `${b.name}: ${b.title}` })),
    el("option", { value: UPLOAD, text: "a search TOML file…" }));
  scales();
  name.addEventListener("change", scales);
  $("#search-launch").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const status = $("#search-launch-status");
    const body = { scale: scale.value, seed: Number($("#search-launch-seed").value || 0) };
    if (name.value === UPLOAD) {
      if (!file.files.length) { status.textContent = "choose a search TOML file"; return; }
      body.toml = await file.files[0].text();
    } else {
      body.name = name.value;
    }
    status.textContent = "launching…";
    try {
      const job = await api("/api/searches", { method: "POST", body });
      status.textContent = `launched search ${job.search_id} (${job.state}); its trials appear below as they train`;
      $("#search-select").dataset.want = job.search_id;
      shown = { id: null, key: null };
      await refreshSearches();
    } catch (err) {
      status.textContent = err.status === 422 || err.status === 409 ? describeDetail(err.detail) : failureText(err);
    }
  });
  $("#search-cancel").addEventListener("click", async () => {
    const id = $("#search-select").value;
    try {
      const job = await api(`/api/searches/${encodeURIComponent(id)}/cancel`, { method: "POST" });
      $("#search-launch-status").textContent = `search ${id}: ${job.state}; launching it again resumes it`;
      await refreshSearches();
    } catch (err) {
      $("#search-launch-status").textContent = failureText(err);
    }
  });
}

export async function refreshSearches() {
  const select = $("#search-select");
  const note = $("#search-note");
  if (!select) return;
  try {
    searches = await api("/api/searches");
    const chosen = select.value;
    const counts = (s) => (s.trials && s.status !== "finished" ? `, ${s.trials.ended}/${s.trials.total} trials ended` : "");
    select.replaceChildren(...searches.map((s) => el("option", { value: s.search_id, text: `${s.search_id} (${s.status}${counts(s)})` })));
    select.closest("label").hidden = !searches.length; // no empty dropdown (issue 41 §17)
    if (!searches.length) {
      note.textContent = "No curriculum search in this data folder yet: launch one above, or `flexrl search FILE.toml --scale smoke`.";
      $("#search-plot").hidden = $("#search-trials").hidden = $("#search-heldout").hidden = true;
      return;
    }
    const want = select.dataset.want; // a search just launched here: show it
    delete select.dataset.want;
    select.value = [want, chosen].find((id) => id && searches.some((s) => s.search_id === id)) || searches[0].search_id;
    const job = (searches.find((x) => x.search_id === select.value) || {}).job;
    $("#search-cancel").hidden = !job || !["starting", "running"].includes(job.state);
    if (job && job.error) $("#search-launch-status").textContent = `search ${job.search_id} failed: ${job.error}`;
    const s = await api(`/api/searches/${encodeURIComponent(select.value)}`);
    if (!s.space) { note.textContent = `search ${s.search_id}: ${s.status}, starting…`; return; } // no folder yet
    const key = JSON.stringify([s.status, s.phase, s.best, s.trials.map((t) => [t.run_id, t.objective, t.objective_so_far, t.episodes, t.run_status, t.stopped_early])]);
    if (shown.id === s.search_id && shown.key === key) return;
    shown = { id: s.search_id, key };
    draw(s);
  } catch (err) {
    note.textContent = failureText(err);
  }
}

function draw(s) {
  const best = s.best || null;
  const scored = s.trials.filter((t) => t.objective !== null && t.objective !== undefined);
  const training = s.trials.filter((t) => t.objective == null && t.objective_so_far != null);
  const early = s.trials.filter((t) => t.stopped_early).length;
  const parts = [`${s.title || s.name}: scale ${s.scale}, ${s.status}${s.phase && s.status !== "finished" ? ` (${s.phase})` : ""}`,
    `${s.trials.length} trials, ${scored.length} scored${training.length ? `, ${training.length} training (drawn at their objective so far)` : ""}, ${early} stopped early by ASHA`,
    `objective: ${s.objective}`];
  if (best) parts.push(`best: trial ${best.trial} (objective ${fmt(best.objective)})`);
  $("#search-note").textContent = parts.join(" · ");
  const held = s.heldout || {};
  const button = $("#search-heldout");
  button.hidden = !held.study_id;
  button.dataset.study = held.study_id || "";
  button.title = held.study_id ? `study ${held.study_id}: normal DDPG, flexible DDPG and the best schedule on held-out seeds ${(held.seeds || []).join(", ")}` : "";
  const link = $("#search-report-link");
  link.hidden = !held.report;
  if (held.study_id) link.href = withToken(`/api/studies/${encodeURIComponent(held.study_id)}/report`);
  drawPlot($("#search-plot"), s, [...scored, ...training], best);
  drawTable($("#search-trials"), s, best);
}

// One panel per searched parameter, all sharing the objective's axis (as the search
// report's trace figure): a trial is one marker in each panel.
function drawPlot(node, s, scored, best) {
  const dists = spaceOf(s);
  const names = dists.map((d) => d.name);
  node.hidden = !scored.length || !names.length;
  if (node.hidden || !window.Plotly) return;
  const gap = 0.04, w = (1 - gap * (names.length - 1)) / names.length;
  const layout = {
    template: "plotly_white", margin: { t: 60, l: 60, r: 20, b: 60 }, hovermode: "closest",
    title: { text: `${s.search_id}: each searched parameter against the objective (click a trial to open its run)`, font: { size: 13 } },
    legend: { orientation: "h", x: 0, y: -0.18, yanchor: "top" },
    annotations: [],
  };
  const traces = [];
  dists.forEach((d, i) => {
    const name = d.name;
    const ax = i ? String(i + 1) : "";
    const args = d.args || [];
    const axis = { domain: [i * (w + gap), i * (w + gap) + w], anchor: `y${ax}`, zeroline: false, automargin: true };
    if (d.kind === "choice") { // every choice on the axis, in the file's order
      Object.assign(axis, { type: "category", categoryorder: "array", categoryarray: args.map(valueText), range: [-0.5, args.length - 0.5] });
    } else if (args.length === 2) { // the whole range searched (randint: inclusive here)
      const [lo, hi] = args, pad = d.kind === "randint" ? 0.4 : 0.06 * (hi - lo); // a star at an end stays whole
      Object.assign(axis, { type: d.kind === "loguniform" ? "log" : "linear" });
      if (d.kind === "loguniform") axis.range = [Math.log10(lo), Math.log10(hi)];
      else axis.range = [lo - pad, hi + pad];
      if (d.kind === "randint" && hi - lo <= 12) axis.dtick = 1;
    }
    layout[`xaxis${ax}`] = axis;
    layout[`yaxis${ax}`] = i ? { anchor: `x${ax}`, matches: "y", showticklabels: false, zeroline: false } : { anchor: "x", title: { text: `objective (${s.objective})` }, zeroline: false };
    layout.annotations.push({ xref: `x${ax} domain`, yref: "paper", x: 0.5, y: 1.0, yanchor: "bottom", showarrow: false, text: `${name} <span style="color:#57606a">(${d.kind}${args.length === 2 && d.kind !== "choice" ? ` ${args.join("–")}` : ""})</span>`, font: { size: 12 } });
    for (const kind of KINDS) {
      const ts = scored.filter((t) => kindOf(t, best) === kind.key);
      if (!ts.length) continue;
      traces.push({
        type: "scatter", mode: "markers", name: kind.name, legendgroup: kind.key, showlegend: i === 0,
        xaxis: `x${ax}`, yaxis: `y${ax}`,
        x: ts.map((t) => valueText(t.params[name])), y: ts.map(scoreOf),
        customdata: ts.map((t) => [t.run_id, t.trial, t.episodes == null ? "?" : t.episodes]),
        marker: { symbol: kind.symbol, color: kind.color, size: kind.size, line: { width: kind.key === "best" ? 1 : 0, color: "#7c2d12" } },
        hovertemplate: `trial %{customdata[1]} (run %{customdata[0]})<br>${name}: %{x}<br>objective ${kind.key === "running" ? "so far, after %{customdata[2]} episodes, " : ""}%{y:.4g}<extra>${kind.name}</extra>`,
      });
    }
  });
  Plotly.react(node, traces, layout, plotConfig(`search-${s.search_id}`));
  if (!node.dataset.wired) { // once: react keeps the node's listeners
    node.dataset.wired = "1";
    node.on("plotly_click", (ev) => {
      const p = ev.points && ev.points[0];
      if (p && p.customdata && p.customdata[0]) openRun(p.customdata[0]);
    });
  }
}

function drawTable(table, s, best) {
  const names = spaceOf(s).map((d) => d.name);
  table.hidden = !s.trials.length;
  const STOPPED = { asha: "stopped early (ASHA)", budget: "stopped (budget spent)", error: "error", diverged: "diverged", failed: "failed" };
  const ended = (t) => STOPPED[t.stopped] || t.run_status || "–";
  table.replaceChildren(
    el("tr", {}, ...["trial", ...names, "objective", "episodes", "status", "run"].map((h) => el("th", { text: h }))),
    ...s.trials.map((t) => el("tr", { "data-trial": String(t.trial), class: kindOf(t, best) === "best" ? "search-best" : "" },
      el("td", { text: String(t.trial) + (kindOf(t, best) === "best" ? " ★" : "") }),
      ...names.map((n) => el("td", { text: t.params[n] === undefined ? "–" : String(typeof t.params[n] === "number" ? fmt(t.params[n]) : valueText(t.params[n])) })),
      el("td", { text: t.objective != null ? fmt(t.objective) : t.objective_so_far != null ? `${fmt(t.objective_so_far)} so far` : "–" }),
      el("td", { text: !t.run_id || t.episodes == null ? "–" : String(t.episodes) }),
      el("td", { text: ended(t) }),
      el("td", {}, t.run_id
        ? el("button", { type: "button", class: "small", "data-run": t.run_id, title: "open this trial's run in the Learning curves tab", onclick: () => openRun(t.run_id) }, t.run_id)
        : "–"))));
}

// A trial is an ordinary run: inspect it and overlay its curves, through its card in the
// runs list (the card's own checkbox and click, so runs.js keeps its bookkeeping), then
// show the Learning curves tab. A run the list has not polled yet: by the address, which
// url.js reads at load.
export function openRun(id) {
  const card = document.querySelector(`#runs li[data-run="${CSS.escape(id)}"]`);
  if (!card) {
    location.assign(`/?plot=${encodeURIComponent(id)}&run=${encodeURIComponent(id)}&tab=curves`);
    return;
  }
  const box = card.querySelector("input[type=checkbox]");
  if (box && !box.checked) box.click(); // ticks it: dash.plotted, the stream, the curves
  card.click(); // inspects it: dash.current
  if (dash.current !== id) { // the card's handler changed (should not happen): the address
    dash.current = id;
    writeUrlState();
  }
  showTab("curves");
  card.scrollIntoView({ block: "nearest" });
}
