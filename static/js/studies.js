// The Studies tab (issue 21 §3): launch a built-in or TOML study at a scale, watch its
// progress per variant (episodes, ETA at the measured pace, the study engine's estimated
// cost), cancel and resume it, and read its report drawn here with the page's plotly from
// the live summary (/api/studies/{id}/summary: the statistics and verdicts `flexrl report`
// computes), the verdicts filling in as runs finish.
// A classic script (index.html loads it with `defer`); it takes the page's API client and
// formatting from the ES modules by dynamic import, so the token, the error texts and the
// plot settings are the page's own.
(() => {
  const POLL_MS = 2000; // progress of a running study
  const IDLE_MS = 15000; // the list, when nothing runs here
  const SUMMARY_MS = 5000; // at most this often while a study trains
  const SCALES = ["smoke", "medium", "horizon", "thesis"];
  const TOML = "__toml__";
  let m = null; // the page's modules: api.js, format.js, state.js
  let catalog = []; // built-in studies (/api/studies/builtin)
  let studies = []; // the data folder's studies (/api/studies)
  let shownSummary = { id: null, key: null, at: 0 };
  let timer = null;

  const $ = (id) => document.getElementById(id);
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

  async function modules() {
    if (!m) {
      const [api, format, state] = await Promise.all([
        import("/static/js/api.js"), import("/static/js/format.js"), import("/static/js/state.js"),
      ]);
      m = { ...api, ...format, session: state.session };
      m.session.token = m.session.token || sessionStorage.getItem("flexrl-token");
    }
    return m;
  }

  // A refused request in words: the fields named, as the API's 422 names them.
  function problem(err) {
    if (err.status === 401 || err.status === 403 || !err.status) return m.failureText(err);
    const d = err.detail;
    if (Array.isArray(d)) return d.map((e) => `${(e.loc || []).filter((p) => p !== "body").join(".")}: ${e.msg}`).join("; ");
    return String(d || err.message);
  }

  // -- markup -----------------------------------------------------------------------------
  function build(section) {
    const frame = $("study-frame");
    if (frame) frame.remove(); // drawn here instead (its legends overlapped in the frame)
    const form = el("form", { id: "study-launch", class: "study-launch", novalidate: true },
      el("h3", { text: "Run a study" }),
      el("div", { class: "controls" },
        el("label", {}, "Study ", el("select", { id: "study-launch-name", "aria-label": "study to run" })),
        el("label", {}, "Scale ", el("select", { id: "study-launch-scale", "aria-label": "scale" })),
        el("label", { title: "train the variants in turns of this many episodes (empty: one after another)" },
          "Turns of ", el("input", { id: "study-launch-chunk", type: "number", min: "1", step: "1", placeholder: "—", "aria-label": "chunk (episodes per turn)" }), " episodes"),
        el("button", { id: "study-launch-go", type: "submit", class: "primary" }, "Launch"),
        el("span", { id: "study-launch-status", class: "hint", "aria-live": "polite" })),
      el("div", { id: "study-launch-toml-box", hidden: true },
        el("textarea", { id: "study-launch-toml", rows: "10", spellcheck: "false", "aria-label": "TOML study definition",
          placeholder: 'name = "mine"\n[[variants]]\nname = "normal"\npreset = "pendulum-quick"\n...' }),
        el("label", { class: "hint" }, "or load a file: ", el("input", { id: "study-launch-file", type: "file", accept: ".toml,text/plain" }))),
      el("p", { id: "study-launch-about", class: "hint" }));
    section.prepend(form);
    section.append(
      el("div", { id: "study-progress", class: "study-progress", hidden: true },
        el("div", { class: "study-progress-head" },
          el("span", { id: "study-progress-text" }),
          el("button", { id: "study-cancel", type: "button", class: "danger small", hidden: true }, "Cancel"),
          el("button", { id: "study-resume", type: "button", class: "small", hidden: true }, "Resume"),
          el("a", { id: "study-report-link", target: "_blank", rel: "noopener", class: "hint" }, "report page")),
        el("table", { id: "study-variants", class: "study-table" })),
      el("h3", { text: "Verdicts on the thesis's claims", id: "study-verdicts-title", hidden: true }),
      el("table", { id: "study-verdicts", class: "study-table", hidden: true }),
      el("div", { id: "study-curves", class: "plot tall", hidden: true }),
      el("div", { id: "study-components", class: "plot", hidden: true }),
      el("table", { id: "study-summary", class: "study-table", hidden: true }),
      el("p", { id: "study-method", class: "hint" }));
    $("study-launch-name").addEventListener("change", fillScales);
    $("study-launch-file").addEventListener("change", async (ev) => {
      const file = ev.target.files[0];
      if (file) $("study-launch-toml").value = await file.text();
    });
    form.addEventListener("submit", (ev) => { ev.preventDefault(); launch(); });
    $("study-cancel").addEventListener("click", () => act("cancel"));
    $("study-resume").addEventListener("click", () => act("resume"));
  }

  function fillScales() {
    const name = $("study-launch-name").value;
    const scale = $("study-launch-scale");
    const chosen = scale.value;
    const study = catalog.find((s) => s.name === name);
    const scales = study ? Object.keys(study.scales) : SCALES;
    scale.replaceChildren(...scales.map((s) => el("option", { value: s, text: s })));
    scale.value = scales.includes(chosen) ? chosen : scales[0];
    $("study-launch-toml-box").hidden = name !== TOML;
    const info = study && study.scales[scale.value];
    $("study-launch-about").textContent = study
      ? `${study.figure} ${study.title}. Variants: ${study.variants.join(", ")}.` + (info ? ` ${info.note}` : "")
      : "A study in TOML, as `flexrl study FILE.toml` reads it: [[variants]] (preset + overrides), [[sweeps]], [[claims]], [scales.NAME].";
  }

  async function loadCatalog() {
    catalog = await m.api("/api/studies/builtin");
    const select = $("study-launch-name");
    select.replaceChildren(
      ...catalog.map((s) => el("option", { value: s.name, text: `${s.name} (${s.figure})` })),
      el("option", { value: TOML, text: "TOML study…" }));
    $("study-launch-scale").addEventListener("change", fillScales);
    fillScales();
  }

  // -- actions ----------------------------------------------------------------------------
  async function launch() {
    const status = $("study-launch-status");
    const name = $("study-launch-name").value;
    const chunk = $("study-launch-chunk").value.trim();
    const body = { scale: $("study-launch-scale").value };
    if (name === TOML) body.toml = $("study-launch-toml").value;
    else body.name = name;
    if (chunk) body.chunk = Number(chunk);
    status.classList.remove("error");
    status.textContent = "launching…";
    try {
      const p = await m.api("/api/studies", { method: "POST", body });
      status.textContent = `launched ${p.study_id}`;
      $("study-select").dataset.want = p.study_id;
      await refresh();
    } catch (err) {
      status.classList.add("error");
      status.textContent = problem(err);
    }
  }

  async function act(what) {
    const id = $("study-select").value;
    const status = $("study-progress-text");
    try {
      await m.api(`/api/studies/${encodeURIComponent(id)}/${what}`, { method: "POST" });
      await refresh();
    } catch (err) {
      status.textContent = `${what}: ${problem(err)}`;
    }
  }

  // -- refresh ----------------------------------------------------------------------------
  async function refresh() {
    clearTimeout(timer);
    const section = $("tab-studies");
    if (!section || section.hidden) return;
    await modules();
    const note = $("study-note");
    let running = false;
    try {
      if (!catalog.length) await loadCatalog();
      studies = await m.api("/api/studies");
      running = studies.some((s) => s.job || s.status === "running");
      const select = $("study-select");
      const chosen = select.dataset.want || select.value;
      delete select.dataset.want;
      select.replaceChildren(...studies.map((s) => el("option", { value: s.study_id, text: `${s.study_id} (${s.job || s.status})` })));
      select.closest("label").hidden = !studies.length; // no empty dropdown (issue 41 §17)
      if (!studies.length) {
        note.textContent = "No study in this data folder yet: run one above, or `flexrl study fig7 --scale smoke`.";
        $("study-progress").hidden = true;
      } else {
        select.value = studies.some((s) => s.study_id === chosen) ? chosen : studies[0].study_id;
        const study = studies.find((s) => s.study_id === select.value);
        note.textContent = `${study.figure || ""} ${study.title || ""}: scale ${study.scale}`;
        const p = await m.api(`/api/studies/${encodeURIComponent(study.study_id)}/progress`);
        drawProgress(p);
        await maybeSummary(p);
      }
    } catch (err) {
      note.textContent = problem(err);
    }
    if (search) await search.refreshSearches(); // the curriculum searches (issue 22 §4)
    timer = setTimeout(refresh, running ? POLL_MS : IDLE_MS);
  }

  function drawProgress(p) {
    $("study-progress").hidden = false;
    const active = Boolean(p.job);
    const parts = [`${p.job || p.status}: ${p.episodes_done}/${p.episodes} episodes`];
    if (p.estimating) parts.push("timing the networks for the estimate…");
    if (p.estimated_s != null) parts.push(`estimated ${m.fmtDuration(p.estimated_s)} here`);
    if (p.eta_s != null) parts.push(`ETA ${m.fmtDuration(p.eta_s)} (${p.eta_from === "measured pace" ? `measured pace, ×${m.fmt(p.pace, 2)} the estimate` : "from the estimate"})`);
    if (p.chunk) parts.push(`turns of ${p.chunk}`);
    if (p.job_error) parts.push(`error: ${p.job_error}`);
    $("study-progress-text").textContent = parts.join(" · ");
    $("study-progress").dataset.status = p.status;
    $("study-progress").dataset.job = p.job || "";
    $("study-cancel").hidden = !p.cancellable;
    $("study-cancel").disabled = p.job === "stopping";
    $("study-resume").hidden = !p.resumable;
    $("study-report-link").href = m.withToken(`/api/studies/${encodeURIComponent(p.study_id)}/report`);
    const head = el("tr", {}, ...["variant", "progress", "episodes", "status", "ETA", "estimated"].map((t) => el("th", { text: t })));
    const rows = p.variants.map((v) => el("tr", { "data-variant": v.name },
      el("td", { text: v.label }),
      el("td", {}, el("progress", { max: String(v.episodes), value: String(v.episodes_done), "aria-label": `${v.label} progress` })),
      el("td", { text: `${v.episodes_done}/${v.episodes}` }),
      el("td", {}, el("span", { class: `status ${v.run_status || "queued"}`, text: v.reused ? "reused" : (v.run_status || "not started") })),
      el("td", { text: v.eta_s == null || !active ? "–" : m.fmtDuration(v.eta_s) }),
      el("td", { text: v.estimated_s == null ? "–" : m.fmtDuration(v.estimated_s) })));
    $("study-variants").replaceChildren(head, ...rows);
  }

  async function maybeSummary(p) {
    const key = `${p.status}|${p.episodes_done}|${p.variants.map((v) => v.run_status).join(",")}`;
    const now = Date.now();
    const same = shownSummary.id === p.study_id;
    if (same && shownSummary.key === key) return;
    if (same && p.job && now - shownSummary.at < SUMMARY_MS) return;
    if (!p.variants.some((v) => v.run_id)) return; // nothing trained yet
    const summary = await m.api(`/api/studies/${encodeURIComponent(p.study_id)}/summary`);
    shownSummary = { id: p.study_id, key, at: now };
    drawSummary(summary, Object.fromEntries(p.variants.map((v) => [v.name, v.label])));
  }

  // -- the report, drawn here ---------------------------------------------------------------
  const ci = (d) => (d ? `${m.fmt(d.point)} [${m.fmt(d.low)}, ${m.fmt(d.high)}]` : "–");
  const badge = (verdict) => el("span", { class: `verdict ${String(verdict).replace(/\s+/g, "-")}`, text: verdict });

  function drawSummary(s, labels) {
    // a sweep member the summary names by its name: the label the progress gives it
    s = { ...s, variants: s.variants.map((v) => (v.label === v.name && labels[v.name] ? { ...v, label: labels[v.name] } : v)) };
    const claims = s.claims || [];
    $("study-verdicts-title").hidden = $("study-verdicts").hidden = !claims.length;
    $("study-verdicts").replaceChildren(
      el("tr", {}, el("th", { text: "claim (thesis)" }), el("th", { text: "verdict" }), el("th", { text: "evidence (95% CIs over seeds)" })),
      ...claims.map((c) => el("tr", { "data-claim": c.id }, el("td", { text: c.text }), el("td", {}, badge(c.verdict)), el("td", { text: c.evidence || "" }))));
    const variants = s.variants.filter((v) => v.evaluations);
    const colors = Object.fromEntries(s.variants.map((v, k) => [v.name, m.PALETTE[k % m.PALETTE.length]]));
    drawCurves($("study-curves"), variants, colors, s);
    drawComponents($("study-components"), variants, colors);
    const table = $("study-summary");
    table.hidden = !s.variants.length;
    table.replaceChildren(
      el("tr", {}, ...["variant", "run", "seeds", "last eval", "final mean [95% CI]", "final IQM [95% CI]", "AUC [95% CI]", "episodes to 80%", "verdict"].map((t) => el("th", { text: t }))),
      ...s.variants.map((v) => el("tr", {},
        el("td", {}, el("span", { class: "swatch", style: `background:${colors[v.name]}` }), v.label),
        el("td", {}, el("code", { text: v.run_id || "–" })),
        el("td", { text: v.seeds ?? "–" }),
        el("td", { text: v.final_episode != null ? String(m.episodeNumber(v.final_episode)) : "–" }),
        el("td", { text: ci(v.final_mean) }), el("td", { text: ci(v.final_iqm) }), el("td", { text: ci(v.auc) }),
        el("td", { text: v.episodes_to_80 != null ? String(m.episodeNumber(v.episodes_to_80)) : "–" }),
        el("td", {}, badge(v.verdict || "")))));
    $("study-method").textContent = s.stats_method || "";
  }

  // One dashed line per distinct switch episode, its label stacked below the previous
  // one's, naming the variants that switch there: labels never sit on top of each other
  // (the report's did, one per variant at the same episode).
  function switchMarks(variants, colors, xref = "x", yref = "y", labelled = true, short = false) {
    const at = new Map();
    for (const v of variants) for (const sw of v.switches || []) at.set(sw, [...(at.get(sw) || []), v]);
    const withSwitch = variants.filter((v) => (v.switches || []).length).length; // variants with a curriculum
    const shapes = [], annotations = [];
    const xs = variants.flatMap((v) => v.episodes.map(m.episodeNumber));
    const mid = (Math.min(...xs) + Math.max(...xs)) / 2; // a label right of the middle reads leftwards
    [...at.keys()].sort((a, b) => a - b).forEach((sw, k) => {
      const who = at.get(sw);
      const color = who.length === 1 ? colors[who[0].name] : "#57606a";
      shapes.push({ type: "line", xref, yref: `${yref} domain`, x0: sw, x1: sw, y0: 0, y1: 1, line: { color, dash: "dash", width: 1.5 } });
      if (!labelled) return;
      const names = who.length <= 3 ? `: ${who.map((v) => v.label).join("; ")}` : who.length === withSwitch ? ` (all ${who.length} curricula)` : ` (${who.length} variants)`;
      annotations.push({
        xref, yref: `${yref} domain`, x: sw, y: 1 - 0.09 * k, xanchor: sw > mid ? "right" : "left", yanchor: "top", showarrow: false,
        text: short ? `switch after ${sw}` : `stage switch after episode ${sw}${names}`, font: { size: 11, color }, bgcolor: "rgba(255,255,255,0.8)",
      });
    });
    return { shapes, annotations };
  }

  function bandTraces(v, curve, color, axes = {}, showlegend = true) {
    const x = v.episodes.map(m.episodeNumber);
    return [
      { x: [...x, ...x.slice().reverse()], y: [...curve.high, ...curve.low.slice().reverse()], fill: "toself", mode: "lines",
        line: { width: 0 }, fillcolor: m.rgba(color, 0.18), hoverinfo: "skip", showlegend: false, legendgroup: v.name, ...axes },
      { x, y: curve.mean, mode: "lines+markers", name: v.label, legendgroup: v.name, showlegend, line: { color, width: 2 }, marker: { size: 5 },
        hovertemplate: `${v.label}<br>after episode %{x}<br>return %{y:.1f}<extra></extra>`, ...axes },
    ];
  }

  // Below the axis title, one row per line as plotly wraps it: the names never overlap.
  const legend = (y) => ({ orientation: "h", x: 0, xanchor: "left", y, yanchor: "top", traceorder: "normal" });
  // The episodes' own range (a switch's label must not stretch it), whole episodes on a
  // short axis (plotly would tick 2.5).
  function episodeAxis(variants) {
    const xs = variants.flatMap((v) => [...v.episodes.map(m.episodeNumber), ...(v.switches || [])]);
    const lo = Math.min(...xs), hi = Math.max(...xs), pad = Math.max(0.2, 0.02 * (hi - lo));
    return { range: [lo - pad, hi + pad], ...(hi <= 12 ? { dtick: 1 } : {}) };
  }

  function drawCurves(node, variants, colors, s) {
    node.hidden = !variants.length;
    if (!variants.length || !window.Plotly) return;
    const traces = variants.flatMap((v) => bandTraces(v, v.curve, colors[v.name]));
    const { shapes, annotations } = switchMarks(variants, colors);
    Plotly.react(node, traces, {
      title: { text: `${s.figure ? `${s.figure}: ` : ""}${s.title} (mean over seeds, 95% CI)`, font: { size: 14 } },
      xaxis: { title: { text: "training episodes completed" }, zeroline: false, ...episodeAxis(variants) },
      yaxis: { title: { text: "evaluation return" }, zeroline: false },
      legend: legend(-0.2), shapes, annotations, template: "plotly_white",
      margin: { t: 50, l: 60, r: 20, b: 100 },
    }, m.plotConfig(`study-${s.study_id}`));
  }

  function drawComponents(node, variants, colors) {
    const names = [];
    for (const v of variants) for (const c of v.components || []) if (!names.includes(c)) names.push(c);
    node.hidden = names.length < 2;
    if (names.length < 2 || !window.Plotly) return;
    const traces = [], shapes = [], annotations = [];
    const layout = { template: "plotly_white", legend: legend(-0.3), margin: { t: 60, l: 60, r: 20, b: 110 },
      title: { text: "return per reward component (mean over seeds, 95% CI)", font: { size: 14 } } };
    names.forEach((c, i) => {
      const ax = i ? String(i + 1) : "";
      const gap = 0.06, w = (1 - gap * (names.length - 1)) / names.length;
      layout[`xaxis${ax}`] = { domain: [i * (w + gap), i * (w + gap) + w], title: { text: "training episodes completed" }, anchor: `y${ax}`, ...episodeAxis(variants) };
      layout[`yaxis${ax}`] = i ? { anchor: `x${ax}`, matches: "y" } : { anchor: "x", title: { text: "evaluation return" } };
      annotations.push({ xref: `x${ax} domain`, yref: "paper", x: 0.5, y: 1.02, yanchor: "bottom", showarrow: false, text: c, font: { size: 13 } });
      for (const v of variants) {
        if (v.component_curves && v.component_curves[c]) traces.push(...bandTraces(v, v.component_curves[c], colors[v.name], { xaxis: `x${ax}`, yaxis: `y${ax}` }, i === 0));
      }
      const marks = switchMarks(variants, colors, `x${ax}`, `y${ax}`, i === 0, true); // named in the curves above
      shapes.push(...marks.shapes);
      annotations.push(...marks.annotations);
    });
    Plotly.react(node, traces, { ...layout, shapes, annotations }, m.plotConfig("study-components"));
  }

  // -- curriculum searches (issue 22 §4): search.js draws them below the study view; a
  // search's held-out comparison, an ordinary study, opens in this view ------------------
  let search = null; // search.js, once loaded
  function showStudy(id) {
    $("study-select").dataset.want = id;
    shownSummary = { id: null, key: null, at: 0 };
    refresh().then(() => $("study-select").scrollIntoView({ block: "start", behavior: "smooth" }));
  }
  async function loadSearch(section) {
    search = await import("/static/js/search.js");
    search.wireSearches(section, { showStudy });
    if (!section.hidden) await search.refreshSearches();
  }

  document.addEventListener("DOMContentLoaded", () => {
    const section = $("tab-studies");
    const select = $("study-select");
    if (!section || !select) return;
    build(section);
    loadSearch(section);
    select.addEventListener("change", () => { shownSummary = { id: null, key: null, at: 0 }; refresh(); });
    // Refresh whenever the tab becomes visible, however it was shown: a click, or the
    // address (`?tab=studies`) on a reload or a shared link.
    new MutationObserver(() => {
      if (!section.hidden) {
        refresh();
        for (const id of ["study-curves", "study-components", "search-plot"]) {
          const node = $(id);
          if (node.data && window.Plotly) Plotly.Plots.resize(node);
        }
      }
    }).observe(section, { attributes: true, attributeFilter: ["hidden"] });
    if (!section.hidden) refresh();
  });
})();
