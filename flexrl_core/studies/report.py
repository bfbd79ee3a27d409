"""A study's report: one self-contained HTML file (plotly.js embedded, no network).

It draws what ``analysis.summarize`` computed and computes nothing itself: the figure as
the thesis draws it (mean return per evaluation with 95% CI bands, one panel per reward
component, dashed lines at stage switches), the summary table, each claim beside its
verdict, and the config, scale, versions and wall time.

Episodes count from 1, as on the dashboard: episode N is the policy after N training
episodes, so a stored 0-based evaluation index e is drawn and written as e + 1
(``verdicts.episode_number``), and a stage that starts at ``start_episode`` s (s episodes
trained before it) has its line at x = s, "after episode s".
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

from flexrl_core.config import ExperimentConfig
from flexrl_core.studies.analysis import relabel
from flexrl_core.studies.verdicts import episode_number, num

# ten distinct colours: the beyond-* studies (issue 15) draw nine or ten variants
COLORS = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e",
    "#8c564b", "#17becf", "#e377c2", "#7f7f7f", "#bcbd22",
]  # fmt: skip
VERDICT_COLORS = {
    "reproduced": "#1a7f37",
    "not reproduced": "#cf222e",
    "inconclusive": "#9a6700",
    "pending": "#57606a",
    "no claim": "#57606a",
    "not judged": "#8c959f",  # issue 41 §1: a scale that cannot judge the claim
}


def _rgba(hex_color: str, alpha: float) -> str:
    r, g, b = (int(hex_color[i : i + 2], 16) for i in (1, 3, 5))
    return f"rgba({r},{g},{b},{alpha})"


def add_band(
    fig: go.Figure,
    x: list[Any],
    curve: dict[str, Any],
    name: str,
    color: str,
    show: bool,
    **pos: Any,
) -> None:
    """A curve as a shaded band (``curve["low"]``..``["high"]``) under its mean line, in
    ``color``: the report's variants and the dashboard's ticked runs (``/api/curves.html``)."""
    fig.add_trace(
        go.Scatter(
            x=x + x[::-1],
            y=curve["high"] + curve["low"][::-1],
            fill="toself",
            mode="lines",
            fillcolor=_rgba(color, 0.18),
            line={"width": 0},
            hoverinfo="skip",
            showlegend=False,
            legendgroup=name,
        ),
        **pos,
    )
    fig.add_trace(
        go.Scatter(
            x=x,
            y=curve["mean"],
            mode="lines+markers",
            name=name,
            legendgroup=name,
            showlegend=show,
            line={"color": color, "width": 2},
            marker={"size": 4},
            hovertemplate=f"{html.escape(name)}<br>after episode %{{x}}<br>return %{{y:.1f}}"
            "<extra></extra>",
        ),
        **pos,
    )


def _switch_lines(
    fig: go.Figure, variants: list[dict[str, Any]], rows_cols: list[tuple[int, int]] | None
) -> None:
    """One dashed line per switch episode, labelled with every variant that switches there
    (one label each drew them over one another where variants share a switch: fig5-3,
    fig7-1); in the variant's colour, or grey where several share it. On the main curve
    each label sits below the previous one and one right of the middle reads leftwards, as
    in the dashboard's ``switchMarks`` (static/js/studies.js, which steps 0.09 of a smaller
    plot and puts the names after the episode): two switches 20 episodes apart wrote their
    labels over each other (the Reacher search's held-out report, switches 30 and 50)."""
    at: dict[int, list[int]] = {}
    for k, v in enumerate(variants):
        for sw in v.get("switches", []):
            at.setdefault(sw, []).append(k)
    xs = [x for v in variants for x in _episode_axis(v)]
    mid = (min(xs) + max(xs)) / 2 if xs else 0
    for row, (sw, ks) in enumerate(sorted(at.items())):
        color = COLORS[ks[0] % len(COLORS)] if len(ks) == 1 else "#666666"
        line = {"color": color, "dash": "dash", "width": 1.5}
        if rows_cols is None:
            # sw episodes trained before the new stage: the policy "after episode sw"
            fig.add_vline(x=sw, line=line)
            names = "; ".join(variants[k]["label"] for k in ks)  # labels hold commas
            fig.add_annotation(
                x=sw, xref="x", y=1 - 0.07 * row, yref="y domain", yanchor="top",
                xanchor="right" if sw > mid else "left", showarrow=False,
                text=f"{names}: stage switch after episode {sw}",
                font={"size": 10, "color": color}, bgcolor="rgba(255,255,255,0.8)",
            )  # fmt: skip
            continue
        # the narrow component panels say only where: a long label there widened the first
        # panel's axis to fit it (fig5-3's cart 1 panel ran from -300)
        for rc in rows_cols:
            kw: dict[str, Any] = {"row": rc[0], "col": rc[1]}
            if rc == (1, 1):  # label the line once
                kw.update(
                    annotation_text=f"switch {sw}",
                    annotation_position="top left",
                    annotation_font={"size": 10, "color": color},
                )
            fig.add_vline(x=sw, line=line, **kw)


def _episode_axis(v: dict[str, Any]) -> list[int]:
    """A variant's evaluations as the x-axis counts them: after e + 1 training episodes."""
    return [episode_number(e) for e in v["episodes"]]


def _last_episode(variants: list[dict[str, Any]]) -> int:
    return max((max(_episode_axis(v), default=0) for v in variants), default=0)


def learning_curve_figure(summary: dict[str, Any]) -> go.Figure:
    """Thesis Fig. 7 / 8 style: mean evaluation return per variant with 95% CI bands."""
    summary = relabel(summary)
    fig = go.Figure()
    variants = [v for v in summary["variants"] if v.get("evaluations")]
    for k, v in enumerate(variants):
        add_band(fig, _episode_axis(v), v["curve"], v["label"], COLORS[k % len(COLORS)], True)
    _switch_lines(fig, variants, None)
    fig.update_layout(
        title=f"{summary['figure']}: {summary['title']} (mean over seeds, 95% CI)",
        xaxis_title="training episodes completed",
        # whole episodes only: a smoke report of 4 episodes had ticks at 0.5 (issue 41 §17)
        xaxis={"tickformat": "d", **({"dtick": 1} if _last_episode(variants) <= 10 else {})},
        yaxis_title="evaluation return",
        template="plotly_white",
        height=460,
        legend={"orientation": "h", "y": -0.18},
        margin={"t": 60, "l": 60, "r": 20, "b": 40},
    )
    return fig


def component_figure(summary: dict[str, Any]) -> go.Figure | None:
    """One panel per reward component (cart 1, cart 2), every variant in each."""
    summary = relabel(summary)
    variants = [v for v in summary["variants"] if v.get("evaluations")]
    names: list[str] = []
    for v in variants:
        names += [c for c in v["components"] if c not in names]
    if len(names) < 2:
        return None
    fig = make_subplots(rows=1, cols=len(names), subplot_titles=names, shared_yaxes=True)
    for k, v in enumerate(variants):
        for c, comp in enumerate(names):
            if comp in v["component_curves"]:
                add_band(
                    fig,
                    _episode_axis(v),
                    v["component_curves"][comp],
                    v["label"],
                    COLORS[k % len(COLORS)],
                    c == 0,
                    row=1,
                    col=c + 1,
                )
    _switch_lines(fig, variants, [(1, c + 1) for c in range(len(names))])
    fig.update_layout(
        title="return per reward component (mean, 95% CI)",
        template="plotly_white",
        height=380,
        legend={"orientation": "h", "y": -0.22},
        margin={"t": 70, "l": 60, "r": 20, "b": 40},
    )
    fig.update_xaxes(title_text="training episodes completed")
    fig.update_yaxes(title_text="evaluation return", col=1)
    return fig


def _last_eval(v: dict[str, Any]) -> str:
    """The variant's last evaluation, counted from 1."""
    e = v.get("final_episode")
    return "—" if e is None else str(episode_number(e))


def _to_80(v: dict[str, Any]) -> str:
    """Training episodes done when the mean curve first reached the 80% threshold."""
    e = v.get("episodes_to_80")
    return "not reached" if e is None else str(episode_number(e))


def _ci(d: dict[str, float] | None) -> str:
    if not d:
        return "—"
    return f"{num(d['point'])} <small>[{num(d['low'])}, {num(d['high'])}]</small>"


def _ratio(d: dict[str, Any] | None) -> str:
    """issue 15's episodes_to_threshold_ratio; '≥' where the curve never got there."""
    if not d:
        return "—"
    return ("≥ " if d.get("censored") else "") + _ci(d)


def _ratio_caveat(summary: dict[str, Any]) -> str:
    """A warning where normal DDPG itself did not learn: its mean curve was at 80% of its
    final return at its first evaluation, so every variant's ratio against it is a ratio
    to one evaluation interval, not a measure of learning speed."""
    for v in summary.get("variants", []):
        r = v.get("episodes_to_threshold_ratio") or {}
        if v.get("name") == r.get("reference") and r.get("reference_learned") is False:
            return (
                f"Normal DDPG's mean curve was at 80% of its final return ({num(r['threshold'])}) "
                f"at its first evaluation, after {r['reference_episodes']:g} episodes: it did "
                "not learn in this run, so episodes_to_threshold_ratio measures no learning "
                "speed here; compare the final returns."
            )
    return ""


def _badge(verdict: str) -> str:
    color = VERDICT_COLORS.get(verdict, "#57606a")
    return f'<span class="badge" style="background:{color}">{html.escape(verdict)}</span>'


def _summary_table(summary: dict[str, Any]) -> str:
    head = (
        "<tr><th>variant</th><th>run</th><th>status</th><th>seeds</th><th>last eval</th>"
        "<th>final mean [95% CI]</th><th>final IQM [95% CI]</th><th>AUC [95% CI]</th>"
        "<th>episodes to 80%</th><th>÷ normal DDPG's [95% CI]</th>"
        "<th>drop at switch [95% CI]</th><th>recovery (episodes)</th>"
        "<th>verdict</th></tr>"
    )
    rows = []
    for v in summary["variants"]:
        sw = v.get("switch_effects") or []
        drop = "<br>".join(f"@{e['switch']}: {_ci(e['drop'])}" for e in sw) or "—"
        rec = (
            "<br>".join(
                str(e["recovery_episodes"]) if e["recovery_episodes"] is not None else "not in run"
                for e in sw
            )
            or "—"
        )
        status = (
            f"{v.get('run_status', '?')} ({v.get('episodes_done', 0)}/"
            f"{v.get('episodes_total', '?')})"
        )
        rows.append(
            "<tr>"
            f"<td>{html.escape(v['label'])}</td><td><code>{v.get('run_id') or '—'}</code></td>"
            f"<td>{html.escape(status)}</td><td>{v.get('seeds', '—')}</td>"
            f"<td>{_last_eval(v)}</td>"
            f"<td>{_ci(v.get('final_mean'))}</td><td>{_ci(v.get('final_iqm'))}</td>"
            f"<td>{_ci(v.get('auc'))}</td>"
            f"<td>{_to_80(v)}</td>"
            f"<td>{_ratio(v.get('episodes_to_threshold_ratio'))}</td>"
            f"<td>{drop}</td><td>{rec}</td><td>{_badge(v.get('verdict', ''))}</td>"
            "</tr>"
        )
    comps = []
    for v in summary["variants"]:
        for c, d in (v.get("final_components") or {}).items():
            comps.append(f"{html.escape(v['label'])} / {html.escape(c)}: {_ci(d)}")
    thr = summary.get("threshold_80")
    note = (
        f"<p class='note'>80% threshold: {num(thr)} (80% of the best variant's final mean). "
        "AUC: area under the mean-per-seed curve divided by the episode span (the mean "
        "return over training). Episodes count from 1: episode N is the policy after N "
        "training episodes, as on the dashboard. "
        f"{html.escape(_ratio_caveat(summary))}</p>"
        if thr is not None
        else ""
    )
    comp_line = (
        f"<p class='note'>final return per component: {'; '.join(comps)}</p>" if comps else ""
    )
    return f"<table>{head}{''.join(rows)}</table>{note}{comp_line}"


def _claims_table(summary: dict[str, Any]) -> str:
    if not summary["claims"]:
        return "<p>This study judges no claim.</p>"
    rows = []
    for c in summary["claims"]:
        prov = (
            f"<br><small>provisional: {html.escape(c['provisional'])}</small>"
            if c.get("provisional")
            else ""
        )
        rows.append(
            f"<tr><td>{html.escape(c['text'])}</td><td>{_badge(c['verdict'])}{prov}</td>"
            f"<td>{html.escape(c['evidence'])}</td></tr>"
        )
    return (
        "<table><tr><th>the thesis's claim</th><th>verdict</th><th>evidence (95% CIs)</th>"
        f"</tr>{''.join(rows)}</table>"
    )


def _evaluation_text(summary: dict[str, Any]) -> str:
    """How the variants were evaluated, from their configs: which policy (the deterministic
    one, or the behaviour policy with its exploration of the moment, as chapter 2's figures
    evaluate), from where (the task's own evaluation start, or randomised starts) and how
    often."""
    ways: dict[str, list[str]] = {}
    for name, data in summary.get("configs", {}).items():
        try:
            config = ExperimentConfig.model_validate(data)
        except ValueError:
            continue
        policy = (
            "the behaviour policy with the exploration of the moment (ε or σ)"
            if config.eval_policy == "behaviour"
            else "the deterministic policy"
        )
        start = config.task_spec().evaluation_kwargs.get("start")
        where = (
            f"{config.eval_starts} episodes from the task's {start} start"
            if start
            else f"{config.eval_starts} randomised starts"
        )
        ways.setdefault(f"{policy}, {where}, every {config.eval_interval} episodes", []).append(
            name
        )
    if not ways:
        return ""
    if len(ways) == 1:
        return f"Evaluation: {next(iter(ways))}."
    return "Evaluation: " + "; ".join(f"{', '.join(v)}: {k}" for k, v in ways.items()) + "."


def _reuse_text(summary: dict[str, Any]) -> str:
    """Which variants took a finished run of the same config from another study (the run
    store's reuse, ``runner.finished_twin``), so a reader knows their numbers were trained
    then, by the flexrl of that day."""
    reused = summary.get("reused") or {}
    if not reused:
        return ""
    parts = []
    for variant, r in reused.items():
        made = ""
        if r.get("created_at"):
            made = ", made " + time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(r["created_at"]))
        parts.append(f"{variant}: run {r.get('run')} of {r.get('study') or '—'}{made}")
    return (
        "Reused, not trained for this study (the same config, finished earlier in this data "
        "folder): " + "; ".join(parts) + "."
    )


def _config_section(summary: dict[str, Any]) -> str:
    defaults = ExperimentConfig().model_dump(mode="json")
    parts = []
    for name, cfg in summary["configs"].items():
        changed = {
            k: v for k, v in cfg.items() if k not in ("curriculum", "name") and v != defaults[k]
        }
        stages = cfg.get("curriculum") or []
        cur = (
            "; ".join(
                f"from episode {s['start_episode']}: states {', '.join(map(str, s['states']))}, "
                f"actions {', '.join(map(str, s['actions']))}"
                for s in stages
            )
            or "none (normal DDPG: everything from the start)"
        )
        items = ", ".join(f"{k}={v}" for k, v in changed.items()) or "Table 4 defaults"
        parts.append(
            f"<li><b>{html.escape(name)}</b>: {html.escape(items)}<br>"
            f"<small>curriculum: {html.escape(cur)}</small></li>"
        )
    full = html.escape(json.dumps(summary["configs"], indent=1))
    return (
        "<p>Fields that differ from the defaults (thesis Table 4):</p>"
        f"<ul>{''.join(parts)}</ul>"
        f"<details><summary>full configs (JSON)</summary><pre>{full}</pre></details>"
    )


def _cost_section(summary: dict[str, Any]) -> str:
    """What the study cost (issue 24 §5: ``summary["cost"]``, written by the runner) and in
    which matmul precision each variant trained."""
    precisions: dict[str, list[str]] = {}
    for name, cfg in summary.get("configs", {}).items():
        precisions.setdefault(str(cfg.get("precision", "fp32")), []).append(name)
    if len(precisions) == 1:
        (only,) = precisions
        precision = f"{only} in every variant"
    else:
        precision = "; ".join(f"{p}: {', '.join(names)}" for p, names in precisions.items())
    cost = summary.get("cost") or {}
    if not cost:
        return f'<p class="note">Matmul precision: {html.escape(precision)}.</p>'
    parts = [f"{cost.get('experiment_steps', 0):,} experiment-steps"]
    if cost.get("flops"):
        parts.append(f"{cost['flops'] / 1e12:,.0f} TFLOP of matmuls")
    parts.append(f"wall {_fmt_wall(cost.get('wall_s') or 0.0)}")
    if cost.get("cpu_s") is not None:
        parts.append(f"CPU {_fmt_wall(cost['cpu_s'])}")
    cpu = html.escape(str(cost.get("cpu", "?")))
    features = ", ".join(cost.get("cpu_features") or []) or "no AVX-512 or AMX"
    share = ""
    if cost.get("share_of_sgemm") is not None:
        share = (
            f" The training ran at {100 * cost['share_of_sgemm']:.0f}% of a float32 GEMM's "
            f"rate on this CPU ({cost.get('sgemm_gflops', 0):.0f} GFLOP/s)."
        )
    return (
        f"<p>{html.escape(', '.join(parts))}, on {cpu} ({html.escape(features)}).{share} "
        f"Matmul precision: {html.escape(precision)}.</p>"
        f'<p class="note">{html.escape(str(cost.get("note", "")))}</p>'
    )


def _fmt_wall(seconds: float) -> str:
    s = int(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;margin:24px auto;max-width:1200px;
color:#1f2328;padding:0 16px}
h1{font-size:1.5em;margin-bottom:4px} h2{font-size:1.15em;margin-top:28px;
border-bottom:1px solid #d0d7de;padding-bottom:4px}
table{border-collapse:collapse;width:100%;font-size:13px;margin:8px 0}
th,td{border:1px solid #d0d7de;padding:4px 6px;text-align:left;vertical-align:top}
th{background:#f6f8fa} small{color:#57606a} .note{font-size:12px;color:#57606a}
.badge{color:#fff;border-radius:10px;padding:1px 8px;font-size:12px;white-space:nowrap}
.meta{font-size:13px;color:#57606a} pre{font-size:11px;max-height:400px;overflow:auto;
background:#f6f8fa;padding:8px} code{font-size:12px}
"""


def render_report(summary: dict[str, Any]) -> str:
    """The report as one HTML string with plotly.js inlined."""
    summary = relabel(summary)
    figs = [learning_curve_figure(summary)]
    comp = component_figure(summary)
    if comp is not None:
        figs.append(comp)
    divs = "".join(
        f.to_html(include_plotlyjs=False, full_html=False, config={"displaylogo": False})
        for f in figs
    )
    versions = ", ".join(f"{k} {v}" for k, v in summary.get("versions", {}).items())
    backends = sorted({s.get("backend", "?") for s in summary.get("sessions", [])})
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(summary.get("summarized_at", 0)))
    if summary.get("resummarized"):  # analysis.resummarize: today's rules, the same seeds
        again = time.gmtime(summary["resummarized"].get("at", 0))
        when += time.strftime(", statistics recomputed %Y-%m-%d %H:%M UTC", again)
    title = html.escape(f"{summary['figure']} — {summary['title']}")
    status = html.escape(summary.get("status", ""))
    wall = _fmt_wall(summary.get("wall_s", 0.0))
    if summary.get("sessions_killed"):
        n = summary["sessions_killed"]
        wall += f" ({n} session{'s' if n > 1 else ''} killed, counted to the last stored work)"
    if summary.get("session_running_s") is not None:
        wall += f" + {_fmt_wall(summary['session_running_s'])} in the session still running"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>flexrl study {html.escape(summary["study_id"])}</title>
<style>{CSS}</style>
<script type="text/javascript">{get_plotlyjs()}</script>
</head><body>
<h1>{title}</h1>
<div class="meta">study <code>{html.escape(summary["study_id"])}</code> · scale
<b>{html.escape(summary["scale"])}</b> · status <b>{status}</b> · wall time
{wall} · ran {html.escape(", ".join(backends) or "—")} ·
written {when}</div>
<p>{html.escape(summary.get("comparison", ""))}.</p>
<p class="note">Scale: {html.escape(summary.get("scale_note", ""))}</p>
<h2>Learning curves</h2>
{divs}
<h2>Claims and verdicts</h2>
{_claims_table(summary)}
<h2>Summary</h2>
{_summary_table(summary)}
<h2>Method</h2>
<p class="note">{html.escape(summary.get("stats_method", ""))} Verdicts are decided by where
the 95% CIs lie (flexrl_core/studies/verdicts.py states each rule); "pending" while a run
the claim needs has not finished. {html.escape(_evaluation_text(summary))}
{html.escape(_reuse_text(summary))}</p>
<h2>Cost</h2>
{_cost_section(summary)}
<h2>Config</h2>
{_config_section(summary)}
<h2>Versions</h2>
<p class="note">{html.escape(versions)}</p>
</body></html>
"""


def _ci_text(d: dict[str, float] | None) -> str:
    return "—" if not d else f"{num(d['point'])} [{num(d['low'])}, {num(d['high'])}]"


def render_markdown(summary: dict[str, Any]) -> str:
    """The claims and the summary table as Markdown (for READMEs and notes)."""
    summary = relabel(summary)
    lines = [
        f"**{summary['figure']} — {summary['title']}** (study `{summary['study_id']}`, scale "
        f"{summary['scale']}, status {summary.get('status', '')})",
        "",
        "| claim | verdict | evidence (95% CIs) |",
        "| --- | --- | --- |",
    ]
    for c in summary["claims"]:
        verdict = c["verdict"] + (f" (provisional: {c['provisional']})" if c.get("provisional")
                                  else "")  # fmt: skip
        lines.append(f"| {c['text']} | {verdict} | {c['evidence']} |")
    lines += [
        "",
        "| variant | run | episodes done | last eval | final mean [95% CI] | final IQM [95% CI]"
        " | AUC [95% CI] | episodes to 80% | verdict |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for v in summary["variants"]:
        lines.append(
            f"| {v['label']} | `{v.get('run_id')}` | {v.get('episodes_done', 0)}/"
            f"{v.get('episodes_total', '?')} | {_last_eval(v)} | "
            f"{_ci_text(v.get('final_mean'))} | {_ci_text(v.get('final_iqm'))} | "
            f"{_ci_text(v.get('auc'))} | {_to_80(v)} | "
            f"{v.get('verdict', '')} |"
        )
    lines += _against_normal_markdown(summary)
    lines += [
        p for text in (_ratio_caveat(summary), _reuse_text(summary)) if text for p in ("", text)
    ]
    return "\n".join(lines) + "\n"


def _against_normal_markdown(summary: dict[str, Any]) -> list[str]:
    """Issue 15's table: each variant against normal and flexible DDPG (none if the study
    has no normal DDPG variant)."""
    rows = [v for v in summary["variants"] if v.get("episodes_to_threshold_ratio")]
    if not rows:
        return []
    out = [
        "",
        "| variant | episodes to 80% of normal's final | ÷ normal DDPG's [95% CI] | "
        "final − normal [95% CI] | final − flexible [95% CI] | drop at switch [95% CI] |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for v in rows:
        r = v["episodes_to_threshold_ratio"]
        diff = v.get("final_difference") or {}
        drops = "; ".join(f"@{e['switch']}: {_ci_text(e['drop'])}" for e in v["switch_effects"])
        reached = (
            f"{r['episodes']:g}" if not r["censored"] else f"not reached (≥ {r['episodes']:g})"
        )
        out.append(
            f"| {v['label']} | {reached} | {'≥ ' if r['censored'] else ''}{_ci_text(r)} | "
            f"{_ci_text(diff.get('normal'))} | {_ci_text(diff.get('flexible'))} | "
            f"{drops or '—'} |"
        )
    return out


def write_report(summary: dict[str, Any], path: str | Path) -> Path:
    """Write the report atomically; returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temp = path.with_name(f".{path.name}.partial")
    try:
        temp.write_text(render_report(summary), encoding="utf-8")
        temp.replace(path)
    except BaseException:
        temp.unlink(missing_ok=True)  # no partial file left beside a failed write
        raise
    return path
