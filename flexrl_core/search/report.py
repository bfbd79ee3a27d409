"""A search's report: one self-contained HTML file (plotly.js inlined, no network), and a
short Markdown summary. It draws what ``runner.summarize_search`` computed.

Two parts, kept apart on purpose (issue 22 §2): the **search trace** (every trial's
parameters, objective and whether ASHA stopped it early; the numbers that chose the
schedule, and so biased upwards), and the **held-out comparison** (the chosen schedule,
normal DDPG and the thesis's flexible DDPG on fresh seeds; the only numbers with verdicts).
"""

from __future__ import annotations

import html
import json
import time
from pathlib import Path
from typing import Any

import plotly.graph_objects as go
from plotly.offline import get_plotlyjs
from plotly.subplots import make_subplots

from flexrl_core.studies.report import CSS, learning_curve_figure
from flexrl_core.studies.verdicts import num

STOPPED_BY = {"asha": "ASHA", "budget": "budget", "error": "error",
              "diverged": "diverged", "failed": "failed"}  # fmt: skip
"""A trial's ``stopped`` as the report's "stopped by" column says it (Tune stopped it, or
it ended by itself before its last episode)."""


def _num(x: float | None) -> str:
    return "—" if x is None else num(x)


def _wall(summary: dict[str, Any]) -> str:
    """The search's wall time, and how many of its sessions were killed (each counted to
    the last work it stored, as a study's)."""
    text = f"{summary['wall_s'] / 60:.1f} min"
    if n := summary.get("sessions_killed"):
        text += f" ({n} session{'s' if n > 1 else ''} killed, counted to the last stored work)"
    return text


def _value_text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3g}"
    return json.dumps(value) if isinstance(value, (list, dict)) else str(value)


def _encoded(trials: list[dict[str, Any]], name: str) -> tuple[list[float], list[str] | None]:
    """A parameter as numbers (a choice as its index, with the choices as tick labels)."""
    values = [t["params"].get(name) for t in trials]
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return [float(v) for v in values], None
    labels: list[str] = []
    for v in values:
        if _value_text(v) not in labels:
            labels.append(_value_text(v))
    return [float(labels.index(_value_text(v))) for v in values], labels


def trace_figure(summary: dict[str, Any]) -> go.Figure | None:
    """Each parameter against the objective, one panel per parameter; a cross marks a trial
    ASHA stopped early, a circle one that ran to its end (or the budget stopped)."""
    trials = [t for t in summary["trials"] if t["objective"] is not None]
    names = [d["name"] for d in summary["space"]]
    if not trials or not names:
        return None
    fig = make_subplots(rows=1, cols=len(names), shared_yaxes=True, subplot_titles=names)
    for k, name in enumerate(names, start=1):
        xs, labels = _encoded(trials, name)
        for early in (False, True):
            idx = [i for i, t in enumerate(trials) if t["stopped_early"] == early]
            fig.add_trace(
                go.Scatter(
                    x=[xs[i] for i in idx],
                    y=[trials[i]["objective"] for i in idx],
                    mode="markers",
                    marker={
                        "symbol": "x" if early else "circle",
                        "size": 10,
                        "color": "#cf222e" if early else "#1f77b4",
                    },
                    name="stopped early (ASHA)" if early else "ran on",
                    legendgroup=str(early),
                    showlegend=k == 1,
                    text=[f"trial {trials[i]['trial']} · run {trials[i]['run_id']}" for i in idx],
                    hovertemplate="%{text}<br>%{x}: objective %{y:.3g}<extra></extra>",
                ),
                row=1,
                col=k,
            )
        if labels is not None:
            fig.update_xaxes(tickvals=list(range(len(labels))), ticktext=labels, row=1, col=k)
    fig.update_yaxes(title_text=f"objective ({summary['objective']})", row=1, col=1)
    # the title above the panels' own titles, not on them (issue 41 §17)
    fig.update_layout(
        height=390,
        margin={"t": 80, "b": 40},
        title={"text": "Search trace", "y": 0.98, "yanchor": "top"},
    )
    return fig


def parallel_figure(summary: dict[str, Any]) -> go.Figure | None:
    trials = [t for t in summary["trials"] if t["objective"] is not None]
    names = [d["name"] for d in summary["space"]]
    if len(trials) < 2:
        return None
    dims = []
    for name in names:
        xs, labels = _encoded(trials, name)
        dim: dict[str, Any] = {"label": name, "values": xs}
        if labels is not None:
            dim.update(tickvals=list(range(len(labels))), ticktext=labels)
        dims.append(dim)
    dims.append(
        {
            "label": "stopped early",
            "values": [float(t["stopped_early"]) for t in trials],
            "tickvals": [0, 1],
            "ticktext": ["no", "yes"],
        }
    )
    dims.append({"label": "objective", "values": [t["objective"] for t in trials]})
    objective = [t["objective"] for t in trials]
    fig = go.Figure(
        go.Parcoords(
            line={"color": objective, "colorscale": "Viridis", "showscale": True}, dimensions=dims
        )
    )
    fig.update_layout(
        height=370,
        margin={"t": 120, "l": 60, "r": 60},
        title={"text": "Parameters and objective", "y": 0.98, "yanchor": "top"},
    )
    return fig


def _trials_table(summary: dict[str, Any]) -> str:
    names = [d["name"] for d in summary["space"]]
    best = (summary.get("best") or {}).get("trial")
    head = "".join(f"<th>{html.escape(n)}</th>" for n in names)
    rows = []
    for t in summary["trials"]:
        cells = "".join(f"<td>{html.escape(_value_text(t['params'][n]))}</td>" for n in names)
        stopped = STOPPED_BY.get(t["stopped"] or "", "—")
        seeds = t["seeds"]
        mark = " <b>best</b>" if t["trial"] == best else ""
        rows.append(
            f"<tr><td>{t['trial']}{mark}</td><td><code>{html.escape(str(t['run_id']))}</code></td>"
            f"<td>{seeds[0]}–{seeds[-1]}</td>{cells}<td>{_num(t['objective'])}</td>"
            f"<td>{t['episodes']}</td><td>{'yes' if t['stopped_early'] else 'no'}</td>"
            f"<td>{stopped}</td><td>{html.escape(t['run_status'])}</td></tr>"
        )
    return (
        f"<table><tr><th>trial</th><th>run</th><th>seeds</th>{head}<th>objective</th>"
        "<th>episodes</th><th>stopped early</th><th>stopped by</th><th>run status</th></tr>"
        + "".join(rows)
        + "</table>"
    )


def _ci(d: dict[str, Any] | None) -> str:
    if not d:
        return "—"
    pre = "≥ " if d.get("censored") else ""
    return f"{pre}{num(d['point'])} [{num(d['low'])}, {num(d['high'])}]"


def _heldout_table(held: dict[str, Any]) -> str:
    rows = []
    for v in held["variants"]:
        diff = v.get("final_difference") or {}
        rows.append(
            f"<tr><td>{html.escape(v.get('label') or v['name'])}</td>"
            f"<td><code>{html.escape(str(v.get('run_id')))}</code></td>"
            f"<td>{_ci(v.get('final_mean'))}</td><td>{_ci(v.get('auc'))}</td>"
            f"<td>{_ci(v.get('episodes_to_threshold_ratio'))}</td>"
            f"<td>{_ci(diff.get('normal'))}</td><td>{_ci(diff.get('flexible'))}</td></tr>"
        )
    return (
        "<table><tr><th>variant</th><th>run</th><th>final return, mean [95% CI]</th>"
        "<th>AUC [95% CI]</th><th>episodes to 80% of normal's final ÷ normal's [95% CI]</th>"
        "<th>final − normal</th><th>final − flexible</th></tr>" + "".join(rows) + "</table>"
    )


def _claims(held: dict[str, Any]) -> str:
    rows = [
        f"<tr><td>{html.escape(c['text'])}</td><td><b>{html.escape(c['verdict'])}</b></td>"
        f"<td>{html.escape(str(c.get('evidence', '')))}</td></tr>"
        for c in held["claims"]
    ]
    goal = held["goal"]
    rows.append(
        "<tr><td>issue 22's goal: the best schedule needs ≤ 0.7× normal DDPG's episodes to 80% "
        "of normal's final return, the CI's upper end below 1.0</td>"
        f"<td><b>{html.escape(goal['verdict'])}</b></td><td>{html.escape(goal['why'])}</td></tr>"
    )
    return (
        "<table><tr><th>claim</th><th>verdict</th><th>evidence</th></tr>"
        + "".join(rows)
        + "</table>"
    )


def _span(seeds: list[int]) -> str:
    return f"{seeds[0]}–{seeds[-1]}" if seeds else "—"


def render_report(summary: dict[str, Any]) -> str:
    held = summary["heldout"]
    figs = [f for f in (trace_figure(summary), parallel_figure(summary)) if f is not None]
    trace_divs = "".join(
        f.to_html(include_plotlyjs=False, full_html=False, config={"displaylogo": False})
        for f in figs
    )
    curves = ""
    if held.get("summary", {}).get("variants"):
        curves = learning_curve_figure(held["summary"]).to_html(
            include_plotlyjs=False, full_html=False, config={"displaylogo": False}
        )
    best = summary.get("best") or {}
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(summary.get("summarized_at", 0)))
    versions = ", ".join(f"{k} {v}" for k, v in summary.get("versions", {}).items())
    asha = ", ".join(f"{k} {v}" for k, v in summary.get("asha", {}).items())
    budget = summary["budget"]
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>flexrl search {html.escape(summary["search_id"])}</title>
<style>{CSS}</style>
<script type="text/javascript">{get_plotlyjs()}</script>
</head><body>
<h1>Curriculum search — {html.escape(summary["title"])}</h1>
<div class="meta">search <code>{html.escape(summary["search_id"])}</code> · scale
<b>{html.escape(summary["scale"])}</b> · seed {summary["seed"]} · budget
{f"{budget:,} experiment-steps" if budget else "none (all trials)"} · status
<b>{html.escape(summary["status"])}</b> · wall time {html.escape(_wall(summary))} · written
{when}</div>
<p class="note">Scale: {html.escape(summary.get("scale_note") or "—")}</p>
<h2>1. Search trace (selection, not evidence)</h2>
<p class="note">Each trial is an ordinary run in the store ({len(summary["trials"])} sampled,
{summary["trial_experiment_steps"]:,} experiment-steps trained). Objective
<code>{html.escape(summary["objective"])}</code>: the area under the whole-task evaluation
curve per episode (evaluations before the last stage count 0). ASHA: {html.escape(asha)}.
These numbers chose the schedule and are biased upwards by that choice; no verdict uses them.</p>
{trace_divs}
{_trials_table(summary)}
<p>Best trial: <b>{best.get("trial")}</b> with {html.escape(_value_text(best.get("params")))}
(objective {_num(best.get("objective"))}).</p>
<h2>2. Held-out comparison (the evidence)</h2>
<p class="note">The best schedule, normal DDPG and the thesis's flexible DDPG, re-run as the
study <code>{html.escape(str(held.get("study_id")))}</code> on seeds {_span(held["seeds"])}
(the trials used seeds {_span(held["trial_seeds"])}; disjoint: <b>{
        "yes" if held["disjoint"] else "NO"
    }</b>). 95% t-intervals over seeds; the ratio's CI is a percentile bootstrap
(flexrl_core/studies/stats.py).</p>
{curves}
{_claims(held)}
{_heldout_table(held)}
<h2>Versions</h2>
<p class="note">{html.escape(versions)}</p>
</body></html>
"""


def write_report(summary: dict[str, Any], path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temp = path.with_name(f".{path.name}.partial")
    temp.write_text(render_report(summary), encoding="utf-8")
    temp.replace(path)
    return path


def render_markdown(summary: dict[str, Any]) -> str:
    held = summary["heldout"]
    names = [d["name"] for d in summary["space"]]
    lines = [
        f"# Curriculum search: {summary['title']}",
        "",
        f"Search `{summary['search_id']}`, scale **{summary['scale']}** "
        f"({summary.get('scale_note') or '—'}), seed {summary['seed']}, status "
        f"{summary['status']}, wall time {_wall(summary)}.",
        "",
        "## Search trace (selection, not evidence)",
        "",
        "| trial | " + " | ".join(names) + " | objective | episodes | stopped early |",
        "|---|" + "---|" * len(names) + "---|---|---|",
    ]
    for t in summary["trials"]:
        vals = " | ".join(_value_text(t["params"][n]) for n in names)
        lines.append(
            f"| {t['trial']} | {vals} | {_num(t['objective'])} | {t['episodes']} | "
            f"{'yes' if t['stopped_early'] else 'no'} |"
        )
    best = summary.get("best") or {}
    lines += [
        "",
        f"Best: trial {best.get('trial')}, {_value_text(best.get('params'))}.",
        "",
        "## Held-out comparison (the evidence)",
        "",
        f"Seeds {held['seeds']}, disjoint from the trials' ({len(held['trial_seeds'])} seeds): "
        f"{'yes' if held['disjoint'] else 'NO'}.",
        "",
        "| variant | final return [95% CI] | AUC [95% CI] | episodes-to-threshold ratio [95% CI] |",
        "|---|---|---|---|",
    ]
    for v in held["variants"]:
        lines.append(
            f"| {v.get('label') or v['name']} | {_ci(v.get('final_mean'))} | {_ci(v.get('auc'))} "
            f"| {_ci(v.get('episodes_to_threshold_ratio'))} |"
        )
    lines.append("")
    for c in held["claims"]:
        lines.append(f"- {c['text']}: **{c['verdict']}**")
    lines.append(
        f"- issue 22's goal (≤ 0.7, CI high < 1): **{held['goal']['verdict']}** — "
        f"{held['goal']['why']}"
    )
    return "\n".join(lines) + "\n"


def write_markdown(summary: dict[str, Any], path: str | Path) -> Path:
    path = Path(path)
    path.write_text(render_markdown(summary), encoding="utf-8")
    return path
