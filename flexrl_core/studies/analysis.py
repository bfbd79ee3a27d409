"""A study's numbers: its runs' evaluations from the store, through ``stats.py``, into
one JSON-ready summary (curves with CIs, the summary table, switch effects, verdicts).

``summarize`` reads the store and nothing else; ``summarize_curves`` is the pure part.
Each summary carries the ``stats_version`` that made it and every seed's evaluations
(``per_seed``), so ``resummarize`` can rebuild it by a later version's rules without the
store (``resummarize.py`` rewrites committed summaries with it).
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from flexrl_core.config import parse_config
from flexrl_core.store import RunStore, StoreError, UnknownRunError
from flexrl_core.studies import stats
from flexrl_core.studies.records import versions
from flexrl_core.studies.spec import coupling_key
from flexrl_core.studies.verdicts import CurveData, judge, variant_verdict

THRESHOLD = 0.8  # episodes to reach 80% of the best variant's final return (issue 9)
REFERENCE = "normal"  # issue 15: ratios and differences against normal DDPG's variant
COMPARED = ("normal", "flexible")  # final-return differences against these variants

STATS_METHOD = (
    f"Stats version {stats.STATS_VERSION}. 95% t-intervals over seeds, which keep their "
    "coverage at 5 seeds (a percentile bootstrap covered 83% there): Student's t for a "
    "variant's mean (final return, AUC, a reward component, the drop at a switch as a "
    "paired difference, and each evaluation of the curve bands, pointwise); Welch's t, "
    "with Welch-Satterthwaite degrees of freedom, for the difference between two variants' "
    "means (final_difference, and the greater / similar / faster verdicts); the "
    "Tukey-McLaughlin trimmed-mean t-interval for the IQM (interquartile mean). Final "
    "return: the last evaluation (mean over the evaluation starts) of each seed. AUC: the "
    "area under each seed's curve over the episode span. episodes_to_threshold_ratio "
    "(issue 15): training episodes the variant's mean curve needs to reach 80% of normal "
    "DDPG's final mean return, divided by normal DDPG's own, counting only evaluations in "
    "the variant's last stage (the whole task; the episodes count from the run's start); "
    "having no t-form it keeps a 95% percentile bootstrap (scipy.stats.bootstrap, 5000 "
    "resamples, seeded) that resamples both variants' seeds independently and recomputes "
    "the threshold, whose coverage at 5 seeds is not established (a rough range; no verdict "
    "uses it); a curve that never reaches it counts the run's episodes (the ratio is then a "
    "lower bound, marked censored). Episodes count from 1: episode N is the policy after N "
    "training episodes."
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


def killed_sessions(data_dir: str | Path, record: dict[str, Any]) -> list[dict[str, Any]]:
    """The sessions that ended without closing (the study process was killed, as at the
    end of a working session), each with its wall time up to its last sign of life: the
    last turn it recorded (``last_turn_at``), else its runs' last stored event before the
    next session began; and its CPU time where its turns recorded it (``cpu_s_so_far``)."""
    sessions = record.get("sessions") or []
    running = _open_session_s(record) is not None
    out = []
    event_times: list[float] | None = None  # every run's event times, read once if needed
    for k, session in enumerate(sessions):
        if "ended_at" in session or (running and k == len(sessions) - 1):
            continue
        start = float(session["started_at"])
        until = float(sessions[k + 1]["started_at"]) if k + 1 < len(sessions) else time.time()
        end = session.get("last_turn_at")
        if end is None:
            if event_times is None:
                event_times = _event_times(data_dir, record)
            end = max([start, *(t for t in event_times if start <= t < until)])
        out.append({"wall_s": float(end) - start, "cpu_s": session.get("cpu_s_so_far")})
    return out


def _event_times(data_dir: str | Path, record: dict[str, Any]) -> list[float]:
    times: list[float] = []
    with RunStore(data_dir) as store:
        for run_id in record.get("runs", {}).values():
            try:
                times += [e.created_at for e in store.events_after(run_id)]
            except UnknownRunError:
                continue
    return times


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
        claims.append({**claim, **judge(claim, curves, record.get("scale"))})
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
            # every seed's evaluations: what ``resummarize`` recomputes today's statistics
            # from when a rule changes (STATS_VERSION), without the run store
            per_seed={
                "finished": c.finished,
                "returns": c.returns.tolist(),  # (seeds, points)
                "components": {  # name -> (seeds, points)
                    n: c.components[:, :, k].tolist() for k, n in enumerate(c.component_names)
                },
                # coupling_key -> (seeds,) at the last checkpoint (couples_more claims)
                "coupling": {k: v.tolist() for k, v in c.coupling.items()},
            },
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
            "stats_version": stats.STATS_VERSION,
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
            "reference_learned": r.reference_learned(ref.episodes),
        }
    out["final_difference"] = {
        other: stats.difference_ci(c.final, curves[other].final).to_dict()
        for other in COMPARED
        if other != name and other in curves and curves[other].returns.size
    }
    return out


class NotRegenerableError(ValueError):
    """A summary without the per-seed data today's statistics need (``resummarize``)."""


_JUDGED = ("verdict", "provisional", "evidence", "numbers")  # what ``judge`` adds to a claim


def resummarize(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary ``summarize`` would write today from the same evaluations, rebuilt from
    the summary's own per-seed data (each variant's ``per_seed``), without the run store:
    every interval and verdict by today's rules (``stats.STATS_VERSION``).

    What came from the store and the study record (labels, claims' definitions, configs,
    runs and their status, sessions, ``summarized_at``, and any key ``summarize_curves``
    does not write, as ``versions`` and the runner's ``cost``) is kept as written;
    ``resummarized`` says when the statistics were recomputed and from which version. A
    summary written before ``per_seed`` was stored (stats version 1) raises
    :class:`NotRegenerableError`: its curve bands, AUC, component and switch-drop intervals
    need every seed's curve, and it holds only their means."""
    missing = [
        v["name"] for v in summary["variants"] if v.get("evaluations") and "per_seed" not in v
    ]
    if missing:
        raise NotRegenerableError(
            f"{summary.get('study_id')}: no per-seed curves for {', '.join(missing)} (stats "
            f"version {summary.get('stats_version', 1)}); re-summarize it from its run store "
            "with `flexrl report`"
        )
    record = {
        "study_id": summary["study_id"],
        "name": summary["name"],
        "title": summary["title"],
        "figure": summary["figure"],
        "scale": summary["scale"],
        "scale_spec": {"note": summary.get("scale_note", "")},
        "status": summary.get("status", ""),
        "wall_s": summary.get("wall_s", 0.0),
        "sessions": summary.get("sessions", []),
        "reused": summary.get("reused", {}),
        "created_at": summary.get("created_at"),
        "definition": {
            "comparison": summary.get("comparison", ""),
            "variants": [{"name": v["name"], "label": v["label"]} for v in summary["variants"]],
            "claims": [{k: x for k, x in c.items() if k not in _JUDGED} for c in summary["claims"]],
        },
        "configs": summary["configs"],
        "runs": {v["name"]: v["run_id"] for v in summary["variants"] if v.get("run_id")},
    }
    run_keys = ("run_status", "episodes_done", "episodes_total")
    runs = {v["name"]: {k: v[k] for k in run_keys if k in v} for v in summary["variants"]}
    curves = {v["name"]: _stored_curves(v) for v in summary["variants"]}
    out = summarize_curves(record, curves, runs)
    for key, value in summary.items():  # what the store gave: versions, the runner's cost
        if key not in out or key in ("summarized_at", "session_running_s"):
            out[key] = value
    out["resummarized"] = {
        "at": time.time(),
        "from_stats_version": summary.get("stats_version", 1),
    }
    return out


def _stored_curves(variant: dict[str, Any]) -> CurveData:
    """A variant's ``CurveData`` from what its summary entry stores."""
    names = list(variant.get("components", []))
    switches = list(variant.get("switches", []))
    per_seed = variant.get("per_seed")
    if not variant.get("evaluations") or per_seed is None:  # no evaluations: nothing to judge
        none, comps0 = np.zeros((0, 0)), np.zeros((0, 0, len(names)))
        return CurveData(np.zeros(0, dtype=int), none, comps0, names, switches, False)
    returns = np.asarray(per_seed["returns"], dtype=float)  # (seeds, points)
    comps = [np.asarray(per_seed["components"][n], dtype=float) for n in names]
    return CurveData(
        np.asarray(variant["episodes"]),
        returns,
        np.stack(comps, axis=2) if comps else np.zeros((*returns.shape, 0)),
        names,
        switches,
        bool(per_seed["finished"]),
        {k: np.asarray(v, dtype=float) for k, v in per_seed.get("coupling", {}).items()},
    )


_COUPLING_CACHE: dict[tuple[str, str, str, str], dict[str, np.ndarray]] = {}


def _coupling_cached(
    data_dir: str | Path, run_id: str, claims: list[dict[str, Any]]
) -> dict[str, np.ndarray]:
    """:func:`coupling_at_last_checkpoint`, once per checkpoint file: the dashboard's live
    summary and every turn's report call ``summarize`` again, and a rollout per experiment
    costs seconds."""
    with RunStore(data_dir) as store:
        try:
            sha = store.checkpoint(run_id, None).sha256
        except StoreError:
            return {}
    key = (str(data_dir), run_id, sha, repr(sorted(coupling_key(x) for x in claims)))
    if key not in _COUPLING_CACHE:
        _COUPLING_CACHE[key] = coupling_at_last_checkpoint(data_dir, run_id, claims)
    return _COUPLING_CACHE[key]


def coupling_at_last_checkpoint(
    data_dir: str | Path, run_id: str, claims: list[dict[str, Any]], starts: int = 3
) -> dict[str, np.ndarray]:
    """``coupling_key`` -> each experiment's cell of the coupling index
    (``diagnostics.coupling_index``, the task's sub-tasks as columns, row-normalised) at
    the run's newest checkpoint, over the states its deterministic rollouts from seeds
    0 .. ``starts``-1 visit: the ``couples_more`` claims' numbers. Empty without a
    checkpoint. Loads torch (a lazy import, pointing down)."""
    from flexrl_core.diagnostics import coupling_index, visit
    from flexrl_core.runs import load_agent
    from flexrl_core.store import StoreError

    try:
        agent = load_agent(data_dir, run_id)
    except (StoreError, FileNotFoundError):
        return {}
    out: dict[str, np.ndarray] = {}
    views: dict[int, Any] = {}  # one-experiment agents, built once (inspection.Views)
    visits = [visit(agent, e, range(starts), views=views) for e in range(agent.E)]
    for claim in claims:
        cells = []
        for e, v in enumerate(visits):
            c = coupling_index(
                agent, e, v.states.reshape(-1, v.states.shape[-1]), "subtasks",
                claim["network"], views=views,
            )  # fmt: skip
            cells.append(
                c.matrix[c.action_names.index(claim["action"]), c.groups.index(claim["group"])]
            )
        out[coupling_key(claim)] = np.asarray(cells, dtype=float)
    return out


def summarize(
    data_dir: str | Path,
    record: dict[str, Any],
    killed: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Read the study's runs from the store in ``data_dir`` and summarize them;
    ``killed``: :func:`killed_sessions`, when the caller has them already."""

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
    claims = record.get("definition", {}).get("claims", [])
    for variant, c in curves.items():  # the couples_more claims that name the variant
        mine = [x for x in claims if x["kind"] == "couples_more" and variant in (x["a"], x["b"])]
        if mine and c.finished:  # measured once its run ended (pending before, as judged)
            c.coupling = _coupling_cached(data_dir, record["runs"][variant], mine)
    summary = summarize_curves(record, curves, runs)
    summary["versions"] = versions()
    # the closed sessions' wall time, and the killed ones' up to their last sign of life
    killed = killed_sessions(data_dir, record) if killed is None else killed
    summary["wall_s"] += sum(k["wall_s"] for k in killed)
    summary["sessions_killed"] = len(killed)
    return summary
