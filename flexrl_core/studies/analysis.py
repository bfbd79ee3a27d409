"""A study's numbers: its runs' evaluations from the store, through ``stats.py``, into
one JSON-ready summary (curves with CIs, the summary table, switch effects, verdicts).

``summarize`` reads the store and nothing else; ``summarize_curves`` is the pure part.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from flexrl_core.config import parse_config
from flexrl_core.store import RunStore, UnknownRunError
from flexrl_core.studies import stats
from flexrl_core.studies.verdicts import CurveData, judge, variant_verdict

THRESHOLD = 0.8  # episodes to reach 80% of the best variant's final return (issue 9)
REFERENCE = "normal"  # issue 15: ratios and differences against normal DDPG's variant
COMPARED = ("normal", "flexible")  # final-return differences against these variants

STATS_METHOD = (
    "95% percentile-bootstrap CIs (scipy.stats.bootstrap, 5000 resamples, seeded) over "
    "seeds: per evaluation for the curves; for the final return's mean and IQM "
    "(interquartile mean) a stratified bootstrap as in rliable (Agarwal et al. 2021); "
    "differences between variants resample each variant's seeds independently. Final "
    "return: the last evaluation (mean over the evaluation starts) of each seed. "
    "episodes_to_threshold_ratio (issue 15): training episodes the variant's mean curve "
    "needs to reach 80% of normal DDPG's final mean return, divided by normal DDPG's own, "
    "counting only evaluations in the variant's last stage (the whole task; the episodes "
    "count from the run's start); its CI resamples both variants' seeds independently "
    "and recomputes the threshold; a curve that never reaches it counts the run's "
    "episodes (the ratio is then a lower bound, marked censored)."
)


def load_curves(store: RunStore, run_id: str) -> CurveData:
    """A run's evaluations as arrays (seeds, points) and (seeds, points, components)."""
    run = store.get_run(run_id)
    config = parse_config(run.config)
    names = list(config.task_spec().reward_components)
    rows = store.metrics(run_id, "eval")
    episodes = sorted({r.episode for r in rows})
    E = run.experiments
    index = {ep: k for k, ep in enumerate(episodes)}
    returns = np.full((E, len(episodes)), np.nan)
    comps = np.full((E, len(episodes), len(names)), np.nan)
    for r in rows:
        returns[r.experiment, index[r.episode]] = r.value
        comps[r.experiment, index[r.episode]] = r.components
    complete = ~np.isnan(returns).any(axis=0)  # an evaluation being written: drop it
    switches = [s.start_episode for s in config.build_curriculum().stages[1:]]
    return CurveData(
        np.asarray(episodes)[complete],
        returns[:, complete],
        comps[:, complete],
        names,
        switches,
        run.status == "finished",
    )


def _open_session_s(record: dict[str, Any]) -> float | None:
    """Seconds since the open session began, while the study says it is running (its
    ``wall_s`` counts closed sessions only)."""
    sessions = record.get("sessions") or []
    if record.get("status") != "running" or not sessions or "ended_at" in sessions[-1]:
        return None
    started_at: float = sessions[-1]["started_at"]
    return time.time() - started_at


_SWITCH_IN_LABEL = re.compile(r"\bswitch(?:es)? \d+(?:(?:, | and )\d+)*")
_SWEPT_NAME = re.compile(r"(.+)-switch=\d+")  # spec.Study.all_variants' member names


def _scaled_switches(summary: dict[str, Any], name: str) -> list[int]:
    """The stage switches of a variant's config as it ran (after the scale)."""
    configs = summary.get("configs")
    cfg = (configs.get(name) if isinstance(configs, dict) else None) or {}
    stages = cfg.get("curriculum") or []
    return [int(s.get("start_episode", 0)) for s in stages[1:]]


def relabel(summary: dict[str, Any]) -> dict[str, Any]:
    """A copy whose variant labels name the switch episodes of the scaled configs.

    A sweep names and labels its members from the swept value ("flexible-switch=50",
    "switch 50"), but a scale's ``switch_factor`` moves the switch (50 -> 40 at 0.8); the
    legend must say where the run switched. Labels without a switch, and variants without
    a config, are kept. ``summarize`` applies it; the report applies it again to summaries
    written before it did (it changes nothing twice)."""
    variants = []
    for v in summary.get("variants", []):
        switches = _scaled_switches(summary, v["name"])
        label = v.get("label") or v["name"]
        at = ", ".join(map(str, switches))
        word = "switch" if len(switches) == 1 else "switches"
        member = _SWEPT_NAME.fullmatch(label)  # a sweep member named, not labelled
        if switches and member:
            label = f"{member.group(1)}, {word} {at}"
        elif switches and _SWITCH_IN_LABEL.search(label):
            label = _SWITCH_IN_LABEL.sub(f"{word} {at}", label)
        variants.append({**v, "label": label})
    return {**summary, "variants": variants}


def _curve(x: np.ndarray) -> dict[str, list[float]]:
    m, lo, hi = stats.curve_ci(x)
    return {"mean": m.tolist(), "low": lo.tolist(), "high": hi.tolist()}


def summarize_curves(
    record: dict[str, Any], curves: dict[str, CurveData], runs: dict[str, dict[str, Any]]
) -> dict[str, Any]:
    """The summary of a study from its variants' curves (pure: no files)."""
    definition = record["definition"]
    labels = {v["name"]: v.get("label") or v["name"] for v in definition["variants"]}
    for v in record["configs"]:
        labels.setdefault(v, v)
    finals = {v: float(c.final.mean()) for v, c in curves.items() if c.returns.size}
    best = max(finals.values()) if finals else None
    threshold = THRESHOLD * best if best is not None else None
    claims = []
    for claim in definition.get("claims", []):
        claims.append({**claim, **judge(claim, curves)})
    variants = []
    for name in record["configs"]:
        c = curves.get(name)
        about = [x for x in claims if name in (x["a"], x.get("b"))]
        entry: dict[str, Any] = {
            "name": name,
            "label": labels.get(name, name),
            "run_id": record["runs"].get(name),
            **runs.get(name, {}),
            "switches": c.switches if c else [],
            "components": c.component_names if c else [],
            "verdicts": {x["id"]: x["verdict"] for x in about},
            "verdict": variant_verdict([x["verdict"] for x in about]),
        }
        if c is None or c.returns.size == 0:
            entry["evaluations"] = 0
            variants.append(entry)
            continue
        S = c.returns.shape[0]
        a = stats.auc(c.returns, c.episodes)
        entry.update(
            evaluations=len(c.episodes),
            seeds=S,
            episodes=c.episodes.tolist(),
            curve=_curve(c.returns),
            component_curves={
                n: _curve(c.components[:, :, k]) for k, n in enumerate(c.component_names)
            },
            final_episode=int(c.episodes[-1]),
            final_per_seed=c.final.tolist(),
            final_mean=stats.interval_estimate(c.final, stats.mean).to_dict(),
            final_iqm=stats.interval_estimate(c.final, stats.iqm).to_dict(),
            final_components={
                n: stats.interval_estimate(c.components[:, -1, k], stats.mean).to_dict()
                for k, n in enumerate(c.component_names)
            },
            auc=stats.interval_estimate(a, stats.mean).to_dict(),
            episodes_to_80=(
                stats.episodes_to_threshold(c.returns.mean(axis=0), c.episodes, threshold)
                if threshold is not None
                else None
            ),
            switch_effects=[
                {
                    "switch": e.episode,
                    "before_episode": e.before_episode,
                    "after_episode": e.after_episode,
                    "drop": e.drop.to_dict(),
                    "recovery_episodes": e.recovery_episodes,
                }
                for sw in c.switches
                if (e := stats.switch_effect(c.returns, c.episodes, sw)) is not None
            ],
        )
        entry.update(_against_references(name, c, curves, runs))
        variants.append(entry)
    return relabel(
        {
            "study_id": record["study_id"],
            "name": record["name"],
            "title": record.get("title", record["name"]),
            "figure": record.get("figure", ""),
            "comparison": definition.get("comparison", ""),
            "scale": record["scale"],
            "scale_note": record.get("scale_spec", {}).get("note", ""),
            "status": record.get("status", ""),
            "wall_s": record.get("wall_s", 0.0),
            "session_running_s": _open_session_s(record),
            "sessions": record.get("sessions", []),
            "reused": record.get("reused", {}),
            "created_at": record.get("created_at"),
            "summarized_at": time.time(),
            "stats_method": STATS_METHOD,
            "threshold_80": threshold,
            "variants": variants,
            "claims": claims,
            "configs": record["configs"],
        }
    )


def _against_references(
    name: str, c: CurveData, curves: dict[str, CurveData], runs: dict[str, dict[str, Any]]
) -> dict[str, Any]:
    """Issue 15's comparisons of one variant: ``episodes_to_threshold_ratio`` against
    normal DDPG (the variant named ``REFERENCE``), and final-return differences against
    normal and the thesis's flexible DDPG, each with its 95% CI."""
    out: dict[str, Any] = {}
    ref = curves.get(REFERENCE)
    if ref is not None and ref.returns.size:
        r = stats.episodes_to_threshold_ratio(
            c.returns,
            c.episodes,
            ref.returns,  # the reference itself: the same array, ratio exactly 1
            ref.episodes,
            fraction=THRESHOLD,
            censor=runs.get(name, {}).get("episodes_total"),
            reference_censor=runs.get(REFERENCE, {}).get("episodes_total"),
            from_episode=int(c.switches[-1]) if len(c.switches) else 0,  # the whole task
        )
        out["episodes_to_threshold_ratio"] = {
            **r.ratio.to_dict(),
            "reference": REFERENCE,
            "threshold": r.threshold,
            "episodes": r.episodes,
            "reference_episodes": r.reference_episodes,
            "censored": r.censored,
            # False: normal DDPG was at 80% of its final return at its first evaluation
            # (it did not learn), so the ratio says nothing about learning speed
            "reference_learned": bool(r.reference_episodes > float(ref.episodes[0]) + 1.0),
        }
    out["final_difference"] = {
        other: stats.difference_ci(c.final, curves[other].final).to_dict()
        for other in COMPARED
        if other != name and other in curves and curves[other].returns.size
    }
    return out


def summarize(data_dir: str | Path, record: dict[str, Any]) -> dict[str, Any]:
    """Read the study's runs from the store in ``data_dir`` and summarize them."""
    from flexrl_core.studies.runner import versions

    curves: dict[str, CurveData] = {}
    runs: dict[str, dict[str, Any]] = {}
    with RunStore(data_dir) as store:
        for variant, run_id in record.get("runs", {}).items():
            try:
                run = store.get_run(run_id)
            except UnknownRunError:
                runs[variant] = {"run_status": "missing"}
                continue
            runs[variant] = {
                "run_status": run.status,
                "episodes_done": run.episodes_done,
                "episodes_total": run.episodes,
            }
            curves[variant] = load_curves(store, run_id)
    summary = summarize_curves(record, curves, runs)
    summary["versions"] = versions()
    return summary
