// Learning curves, live over Server-Sent Events: points per run and kind, the streams
// that extend them, and the plots (thesis Figs. 7, 5-3).

import { evalText, hasActor, trainText } from "./algorithms.js";
import { api, apiText, saveBlob, withToken } from "./api.js";
import { emit, on } from "./bus.js";
import { checkpoints } from "./checkpoints.js";
import { $, el } from "./dom.js";
import { colorOf, COMPONENT_DASH, episodeNumber, plotConfig, rgba, runById, runLabel } from "./format.js";

const MARKER_DASH = ["dash", "dot", "dashdot", "longdash"];
import { catalog, dash } from "./state.js";
import { writeUrlState } from "./url.js";

const curveStore = {}; // run id -> {eval: Curve, train: Curve}
const streams = {}; // run id -> EventSource (or "opening")
const lastSeq = {}; // run id -> last stream seq seen

function curveOf(id, kind) {
  curveStore[id] = curveStore[id] || {};
  if (!curveStore[id][kind]) curveStore[id][kind] = { points: new Map(), loaded: false, loading: null, stage_starts: [], components: [] };
  return curveStore[id][kind];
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
      lastSeq[id] = Math.max(lastSeq[id] || 0, m.last_seq);
    } finally {
      curve.loading = null;
    }
    scheduleDraw();
  })();
  return curve.loading;
}

export function closeStream(id) {
  const source = streams[id];
  if (source && typeof source === "object") source.close();
  delete streams[id];
}

async function openStream(id) {
  streams[id] = "opening"; // placeholder against a second open while loading
  await Promise.all([loadCurve(id, "eval"), loadCurve(id, "train")]).catch(() => {});
  if (streams[id] !== "opening") return; // closed meanwhile
  const source = new EventSource(withToken(`/api/runs/${id}/stream?after=${lastSeq[id] || 0}`));
  streams[id] = source;
  source.onerror = () => {
    // a refused stream (run deleted, token wrong) is not retried by the browser: forget
    // it, so the next poll may open it again; otherwise the browser reconnects itself
    // with Last-Event-ID and gets exactly what it missed
    if (source.readyState === EventSource.CLOSED && streams[id] === source) delete streams[id];
  };
  const remember = (ev) => {
    if (ev.lastEventId) lastSeq[id] = Math.max(lastSeq[id] || 0, Number(ev.lastEventId));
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
  const kinds = catalog.kinds; // the library's event classes name the SSE events
  source.addEventListener(kinds.Evaluation, addPoint("eval"));
  source.addEventListener(kinds.EpisodeEnd, addPoint("train"));
  source.addEventListener(kinds.RunStarted, (ev) => {
    remember(ev);
    // a resumed run trains its later episodes again: drop what the store dropped
    if (JSON.parse(ev.data).data.start_episode > 0) { loadCurve(id, "eval"); loadCurve(id, "train"); }
  });
  for (const kind of [kinds.StatusChanged, kinds.StageSwitch, kinds.CheckpointSaved, kinds.RunEnded, kinds.RunResumed]) {
    source.addEventListener(kind, (ev) => {
      remember(ev);
      if (kind === kinds.CheckpointSaved && id === dash.current) checkpoints.stale = true;
      if (kind === kinds.StatusChanged || kind === kinds.RunEnded) emit("runs-stale");
    });
  }
  source.addEventListener(catalog.streamEnd, () => {
    closeStream(id);
    loadCurve(id, "eval");
    loadCurve(id, "train");
    emit("runs-stale");
  });
}

export function syncStreams() {
  for (const id of dash.plotted) {
    const run = runById(id);
    if (!run) continue;
    const active = run.status === "queued" || run.status === "running";
    if (active && !streams[id]) openStream(id);
    else if (!active && !streams[id]) {
      for (const kind of ["eval", "train"]) if (!curveOf(id, kind).loaded) loadCurve(id, kind);
    }
  }
  for (const id of Object.keys(streams)) if (!dash.plotted.has(id)) closeStream(id);
}

// The window's mean of the last w points, then (ema > 0) an exponential moving average
// with weight ema, debiased as TensorBoard's is so that the first points are not pulled to 0.
function smooth(values, w) {
  return emaOf(windowed(values, w), view.ema);
}

function emaOf(values, ema) {
  if (!(ema > 0)) return values;
  const out = [];
  let acc = 0, weight = 0;
  for (const v of values) {
    if (v === null || v === undefined) { out.push(null); continue; }
    acc = ema * acc + (1 - ema) * v;
    weight = ema * weight + (1 - ema);
    out.push(acc / weight);
  }
  return out;
}

function windowed(values, w) {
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
  requestAnimationFrame(() => { drawPending = false; drawCurves(); emit("curves-drawn"); });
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

let view = dash.curves; // x axis, log y, EMA weight and window (in the address)

// The x of a run's points: episodes trained, environment steps trained, or minutes of wall
// time since the run started (a resumed run's gap included).
function xOf(run, pts) {
  if (view.x === "steps") {
    const task = catalog.tasks[run.task];
    const steps = run.config.episode_steps || (task ? task.spec.episode_steps : 1);
    return pts.map((p) => episodeNumber(p.episode) * steps);
  }
  if (view.x === "wall") {
    const t0 = run.started_at || run.created_at;
    return pts.map((p) => (p.created_at ? (p.created_at - t0) / 60 : null));
  }
  return pts.map((p) => episodeNumber(p.episode));
}

// Where a stage that starts after `start` episodes sits on the x axis: its episode, its
// steps, or (wall time) the time of the first point recorded in it.
function stageX(run, start, pts, x) {
  if (view.x === "episode") return start;
  if (view.x === "steps") return xOf(run, [{ episode: start - 1 }])[0];
  const i = pts.findIndex((p) => episodeNumber(p.episode) >= start); // the end of the stage before
  return i < 0 ? null : x[i];
}

const X_TITLES = { episode: "training episodes completed", steps: "environment steps of training", wall: "wall time since the run started [min]" };

function readView() {
  view = dash.curves;
  view.x = $("#curve-x").value;
  view.log = $("#curve-log").checked;
  view.ema = Number($("#curve-ema").value);
  view.window = Number($("#curve-smooth").value);
  writeUrlState();
}

export function drawCurves() {
  if (!window.Plotly || dash.tab !== "curves") return;
  const kind = $("#curve-kind").value;
  const band = $("#curve-band").value;
  const w = Number($("#curve-smooth").value);
  $("#curve-smooth-out").textContent = w <= 1 ? "off" : `${w} points`;
  $("#curve-ema-out").textContent = view.ema > 0 ? view.ema.toFixed(2) : "off";
  const traces = [], compTraces = [], shapes = [], annotations = [], satTraces = [], calTraces = [];
  let total = 0, multiComponent = false, satTotal = 0, xmax = 0, actorRuns = 0, calTotal = 0, evals = 0;
  const ids = dash.runs.map((r) => r.id).filter((id) => dash.plotted.has(id)).reverse(); // oldest first
  ids.forEach((id, r) => {
    const run = runById(id);
    const curve = curveOf(id, kind);
    if (!curve.loaded && !curve.loading) loadCurve(id, kind);
    const pts = [...curve.points.values()].sort((a, b) => a.episode - b.episode);
    total += pts.length;
    const color = colorOf(id);
    const x = xOf(run, pts); // episodes (steps, minutes) trained when the point was taken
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
    // overlaid runs: each run's stage labels on a row of their own (issue 13 item 6), its
    // marker lines in its colour with a dash of its own, so that switches at one episode
    // stay readable
    (curve.stage_starts || []).slice(1).forEach((start, k) => {
      const s = stageX(run, start, pts, x);
      if (s === null) return;
      shapes.push({ type: "line", x0: s, x1: s, yref: "paper", y0: 0, y1: 1, line: { color, dash: MARKER_DASH[r % MARKER_DASH.length], width: 1.5 } });
      annotations.push({
        x: s, y: 1, yref: "paper", yanchor: "top", xanchor: "left", yshift: -2 - 15 * r, xshift: 2,
        text: ids.length > 1 ? `stage ${k + 1} · ${run.name}` : `stage ${k + 1}`,
        showarrow: false, font: { size: 11, color }, bgcolor: "rgba(255,255,255,0.8)",
      });
    });
    if (x.length) xmax = Math.max(xmax, x[x.length - 1]); // sorted by episode
    // the actor's saturation per training episode (issue 10); a run without a tanh
    // actor (tabular, DQN, MLAC) has none (issue 21 §4)
    if (!hasActor(run.config.algorithm)) return;
    actorRuns++;
    const train = curveOf(id, "train");
    if (!train.loaded && !train.loading) loadCurve(id, "train");
    const tpts = [...train.points.values()].filter((p) => p.saturated).sort((a, b) => a.episode - b.episode);
    const tx = xOf(run, tpts);
    if (tx.length) xmax = Math.max(xmax, tx[tx.length - 1]);
    satTraces.push(...curveTraces(tx, tpts.map((p) => p.saturated), { name: `${runLabel(run)} · saturated fraction`, color, band: "none", w, group: `${id}/sat`, hover: "saturated" }));
    satTraces.push(...curveTraces(tx, tpts.map((p) => p.preact_abs), { name: `${runLabel(run)} · mean |pre-tanh|`, color, band: "none", w, dash: "dot", group: `${id}/z`, hover: "mean |z|" }).map((t) => ({ ...t, yaxis: "y2" })));
    satTotal += tpts.length;
    // the critic's calibration at every evaluation (issue 21 §2): mean Q(s, π(s)) over the
    // mean discounted return on the evaluation's own episodes, and their Pearson r
    const ev = curveOf(id, "eval");
    if (!ev.loaded && !ev.loading) loadCurve(id, "eval");
    evals += ev.points.size;
    const cpts = [...ev.points.values()].filter((p) => p.q_ratio).sort((a, b) => a.episode - b.episode);
    const cx = xOf(run, cpts);
    if (cx.length) xmax = Math.max(xmax, cx[cx.length - 1]);
    calTraces.push(...curveTraces(cx, cpts.map((p) => p.q_ratio), { name: `${runLabel(run)} · mean Q / mean return`, color, band: "none", w: 1, group: `${id}/qratio`, hover: "Q / return" }));
    calTraces.push(...curveTraces(cx, cpts.map((p) => p.q_pearson), { name: `${runLabel(run)} · Pearson r`, color, band: "none", w: 1, dash: "dot", group: `${id}/qr`, hover: "r" }).map((t) => ({ ...t, yaxis: "y2" })));
    calTotal += cpts.length;
  });
  $("#curve-empty").hidden = ids.length > 0;
  const node = $("#curve");
  node.dataset.points = String(total);
  const what = kind === "eval" ? "evaluation return" : "training return";
  const bandText = band === "std" ? ", band ± std" : band === "minmax" ? ", band min–max" : "";
  // the smoothing is named in the title (issue 41 §5), so a saved plot says what it shows
  const smoothText = [w > 1 ? `window ${w}` : "", view.ema > 0 ? `EMA ${view.ema.toFixed(2)}` : ""].filter(Boolean).join(", ");
  const smoothed = smoothText ? `, smoothed: ${smoothText}` : "";
  // the plots one above the other share their x range and their left and right margins,
  // so episode N sits at the same pixel in each (issue 21 §5); the legends go below the
  // plots, so the curves take the panel's whole width (issue 41 §17: a legend in the right
  // margin left them 60 % of it)
  const margin = (t, b) => ({ l: 70, r: 70, t, b, autoexpand: true });
  const xaxis = (title) => ({
    ...(title ? { title: { text: title } } : {}), zeroline: false,
    ...(xmax > 0 ? { range: [0, xmax * 1.02], autorange: false } : { rangemode: "tozero" }),
  });
  const legend = { orientation: "h", x: 0, xanchor: "left", y: -0.2, yanchor: "top", font: { size: 11 } };
  const layout = (title, yTitle, notes = annotations) => ({
    title: { text: title, font: { size: 14 } },
    margin: margin(50, 50),
    xaxis: xaxis(X_TITLES[view.x]),
    yaxis: { title: { text: yTitle }, zeroline: false, type: view.log ? "log" : "linear" },
    legend,
    shapes, annotations: notes, hovermode: "closest",
  });
  // an empty chart says what it waits for (issue 13 item 1)
  const waiting = (text) => [...annotations, { x: 0.5, y: 0.5, xref: "paper", yref: "paper", text, showarrow: false, font: { size: 15, color: "#5f6b7a" } }];
  // what the return is, from each run's algorithm, eval_policy and task (issue 21 §4)
  const runs = ids.map(runById);
  const kinds = [...new Set(runs.map(kind === "eval" ? evalText : trainText))];
  const evalNote = kinds.length ? ` (${kinds.join("; ")})` : "";
  $("#curve-kind").options[0].textContent = `evaluation return${kinds.length && kind === "eval" ? evalNote : ""}`;
  // how the training episodes act, by learner: noise, ε-greedy, Gaussian (issue 41 §10)
  const trains = [...new Set(runs.map(trainText))];
  $("#curve-kind").options[1].textContent = `training return (${trains.length ? trains.join("; ") : "with exploration"})`;
  const empty = ids.length > 0 && total === 0;
  node.dataset.waiting = String(empty);
  const notes = empty ? waiting(kind === "eval" ? "waiting for the first evaluation" : "waiting for the first training episode") : annotations;
  Plotly.react(node, traces, layout(`${what}${evalNote}: mean over experiments${bandText}${smoothed}`, `${what} [Σ reward per episode]${view.log ? " (log; ≤ 0 not drawn)" : ""}`, notes), plotConfig(`curves-${kind}`));
  const compNode = $("#curve-components-plot");
  const showComps = $("#curve-components").checked && multiComponent;
  compNode.hidden = !showComps;
  if (showComps) {
    Plotly.react(compNode, compTraces, layout(`${what} per reward component (line style = component)`, `${what} of the component [Σ reward]`), plotConfig(`components-${kind}`));
  }
  const satNode = $("#curve-saturation");
  satNode.hidden = !actorRuns;
  satNode.dataset.points = String(satTotal);
  satNode.dataset.actorRuns = String(actorRuns);
  const none = runs.filter((run) => !hasActor(run.config.algorithm)).map((run) => run.config.algorithm);
  $("#curve-saturation-note").textContent = none.length
    ? `Actor saturation: not applicable to ${[...new Set(none)].join(", ")} (no tanh actor network).`
    : "";
  if (actorRuns) {
    const satLayout = {
      ...layout("", "saturated fraction", satTotal ? annotations : waiting("waiting for the first training episode")),
      yaxis: { title: { text: "saturated fraction" }, range: [0, 1.02], zeroline: false },
      yaxis2: { title: { text: "mean |pre-tanh z|" }, overlaying: "y", side: "right", rangemode: "tozero", zeroline: false, showgrid: false },
      title: { text: "actor saturation per training episode:<br>share of actions with |tanh z| > 0.99 (solid, left), mean |z| before the tanh (dotted, right)", font: { size: 13 } },
      margin: margin(60, 40),
      xaxis: xaxis(""),
      legend,
    };
    Plotly.react(satNode, satTraces, satLayout, plotConfig("saturation"));
  }
  const calNode = $("#curve-calibration");
  calNode.hidden = !actorRuns;
  calNode.dataset.points = String(calTotal);
  if (actorRuns) {
    // evaluations but no figure: every episode is shorter than the discount horizon
    const wait = evals ? "no state of these evaluations has the discount horizon (γ^H ≤ 5 %) ahead of it: episodes too short to judge the critic" : "waiting for the first evaluation";
    const calLayout = {
      ...layout("", "mean Q / mean return", calTotal ? annotations : waiting(wait)),
      yaxis: { title: { text: "mean Q / mean return" }, rangemode: "tozero", zeroline: false },
      yaxis2: { title: { text: "Pearson r" }, overlaying: "y", side: "right", range: [-1.05, 1.05], tickmode: "array", tickvals: [-1, -0.5, 0, 0.5, 1], zeroline: false, showgrid: false },
      shapes: [...shapes, { type: "line", xref: "paper", x0: 0, x1: 1, y0: 1, y1: 1, line: { color: "#5f6b7a", width: 1, dash: "dash" } }],
      title: { text: "critic calibration at each evaluation:<br>mean Q(s, π(s)) / mean discounted return (solid, left; 1 = calibrated, above = overestimates), Pearson r (dotted, right)", font: { size: 13 } },
      margin: margin(60, 40),
      xaxis: xaxis(""),
      legend,
    };
    Plotly.react(calNode, calTraces, calLayout, plotConfig("calibration"));
  }
}

// A deleted run: forget its points.
export function forgetCurves(id) {
  delete curveStore[id];
}

export function wireCurves() {
  // says so when a ticked run has no actor to saturate (issue 21 §4)
  $("#curve-saturation").after(el("p", { id: "curve-saturation-note", class: "hint" }));
  const c = dash.curves; // as the address asked (url.js), then as the controls move
  $("#curve-x").value = c.x;
  $("#curve-log").checked = c.log;
  $("#curve-ema").value = String(c.ema);
  $("#curve-smooth").value = String(c.window);
  for (const id of ["#curve-x", "#curve-log", "#curve-ema", "#curve-smooth"]) $(id).addEventListener("input", readView);
  for (const id of ["#curve-kind", "#curve-band", "#curve-smooth", "#curve-components", "#curve-x", "#curve-log", "#curve-ema"]) $(id).addEventListener("input", drawCurves);
  $("#curve-csv").addEventListener("click", downloadCsv);
}

// The inspected run's curve (the series shown) as CSV, from the API (issue 13 item 9).
async function downloadCsv() {
  const run = runById(dash.current) || runById([...dash.plotted][0]);
  const status = $("#curve-csv-status");
  if (!run) { status.textContent = "click a run first"; return; }
  const kind = $("#curve-kind").value;
  try {
    const text = await apiText(`/api/runs/${run.id}/metrics.csv?kind=${kind}`);
    saveBlob(new Blob([text], { type: "text/csv" }), `${run.id}-${kind}.csv`);
    status.textContent = `${run.id}-${kind}.csv: ${text.trim().split("\n").length - 1} rows`;
  } catch (err) {
    status.textContent = `no CSV: ${err.message}`;
  }
}

on("tab-shown", (name) => {
  if (name === "curves") drawCurves();
});
