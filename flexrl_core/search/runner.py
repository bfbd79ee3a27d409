"""Run a curriculum search: its trials on Ray Tune (ASHA, a budget in experiment-steps),
then the best schedule on held-out seeds against normal and flexible DDPG, as a study.

A search lives in ``<data>/searches/<search_id>/``: ``search.json`` (what it is: the
sampled points, every trial's seeds, the held-out seeds, status, wall time; written
atomically), ``trials.json`` (each trial's run and how it ended, kept by the driver's
callback), ``ray/`` (Tune's experiment), ``summary.json`` and ``report.html``. The
held-out comparison is an ordinary study in ``<data>/studies/`` (its own report too).

No selection bias (issue 22 §2): the trials pick the schedule; the verdicts and
``episodes_to_threshold_ratio`` with its 95% CI come only from the held-out re-runs, on
seeds after every trial's (``spec.heldout_seed``), which the summary checks are disjoint.

Running the same command again resumes: Tune restores its experiment, and each unfinished
trial goes on from its newest checkpoint, Tune's own or, where Tune's is missing (a driver
SIGKILLed before Tune synced it), the driver's store's resume point, which every trial's
checkpoints are copied into (``trial.stored_resume_points``); a finished trial phase is not
run again, and the study runner resumes the held-out study. Three edges, each seen: a Tune
state left unreadable by a kill mid-write is kept aside and the unfinished trials go on
under a new Tune experiment; a trial's run created just before a kill is taken up by its
name, not made twice; and a trial phase that Ctrl-C cut short (Tune's ``fit()`` then
returns quietly) is not taken for over: the phase ends only when every trial ended or the
budget is spent.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flexrl_core.search.listing import trial_rows
from flexrl_core.search.records import (
    REPORT_FILE,
    SEARCH_FILE,
    SUMMARY_FILE,
    ended,
    read_trials,
    searches_dir,
)
from flexrl_core.search.report import render_markdown, write_markdown, write_report
from flexrl_core.search.spec import (
    Search,
    SearchError,
    heldout_seed,
    heldout_study,
    sample_points,
    search_id,
    seeds_per_trial,
    trial_config,
    trial_seeds,
    trials_of,
    validate,
)
from flexrl_core.search.trial import (
    make_callback,
    make_scheduler,
    make_stopper,
    search_trial,
    spent_steps,
    stored_resume_points,
    tune_state_readable,
)
from flexrl_core.store import RunStore
from flexrl_core.studies import ray_backend
from flexrl_core.studies.analysis import killed_sessions, resummarize
from flexrl_core.studies.records import versions, write_json_atomic
from flexrl_core.studies.resummarize import rewrite_with
from flexrl_core.studies.runner import StudyRunner
from flexrl_core.studies.turns import ProcessBackend, default_workers

GOAL_RATIO = 0.7  # issue 22 §3: <= 0.7x normal DDPG's episodes, the CI's upper end < 1.0


@dataclass
class SearchOutcome:
    search_id: str
    status: str
    folder: Path
    summary: dict[str, Any] = field(default_factory=dict)
    report: Path | None = None


def connect_ray(address: str) -> None:
    """:func:`flexrl_core.studies.ray_backend.connect_ray`, with a clear error when Ray
    Tune is not installed."""
    try:
        import ray  # noqa: F401
    except ImportError:
        raise SearchError("flexrl search needs Ray Tune: pip install 'flexrl[ray]'") from None
    ray_backend.connect_ray(address)


def heldout_backend(
    address: str, in_process: bool, variants: int, threads: int | None = 1
) -> ray_backend.RayBackend | ProcessBackend | None:
    """What trains the held-out study. On this machine (``auto`` without ``RAY_ADDRESS``),
    worker processes rather than Ray trials, as many as the cores hold runs of ``threads``
    torch threads (at most one per variant): Ray runs its trials at once, so three runs on
    two cores trained two, then one beside an idle core (2x a run's time); workers that
    the variants outnumber train in turns and keep every core busy to the end (1.5x). On a
    cluster, Ray's trials."""
    if in_process:
        return None
    if address == "auto" and not os.environ.get("RAY_ADDRESS"):
        return ProcessBackend(default_workers(variants, threads))
    return ray_backend.RayBackend(address)


class SearchRunner:
    """One search at one scale and seed in one data folder (the module docstring)."""

    def __init__(
        self,
        search: Search,
        scale: str,
        data_dir: str | Path,
        *,
        seed: int = 0,
        budget: int | None = None,
        torch_threads: int | None = 1,
        log: Callable[[str], None] | None = None,
    ) -> None:
        if seed < 0:
            raise SearchError(f"--seed must be >= 0, got {seed}")
        if budget is not None and budget < 1:
            raise SearchError(f"--budget must be >= 1 experiment-step, got {budget}")
        validate(search, scale)
        self.search, self.scale, self.seed, self.budget = search, scale, seed, budget
        self.data_dir = Path(data_dir)
        self.threads = torch_threads
        self.log = log or (lambda msg: None)
        self.search_id = search_id(search, scale, seed, budget)
        self.folder = searches_dir(self.data_dir) / self.search_id
        n = trials_of(search, scale)
        self.points = sample_points(search, n, seed)
        self.seeds = trial_seeds(search, scale, seed)
        self.configs = []
        for i, (point, s) in enumerate(zip(self.points, self.seeds, strict=True)):
            config = trial_config(search, scale, point, s)
            updates: dict[str, Any] = {"name": f"{self.search_id}/trial-{i}"}
            if torch_threads is not None:
                updates["torch_threads"] = torch_threads
            self.configs.append(config.with_overrides(**updates).model_dump(mode="json"))
        self.heldout_first = heldout_seed(search, scale, seed)
        self.record = self._load_or_create()

    def _load_or_create(self) -> dict[str, Any]:
        path = self.folder / SEARCH_FILE
        if path.exists():
            import json

            record: dict[str, Any] = json.loads(path.read_text())
            return record
        per = seeds_per_trial(self.search, self.scale)
        scale = self.search.scale(self.scale)
        return {
            "search_id": self.search_id,
            "name": self.search.name,
            "title": self.search.title,
            "scale": self.scale,
            "scale_spec": {k: v for k, v in scale.__dict__.items()},
            "seed": self.seed,
            "budget": self.budget,
            "objective": self.search.objective,
            "definition": self.search.to_dict(),
            "points": self.points,
            "trial_seeds": [list(range(s, s + per)) for s in self.seeds],
            "heldout_seeds": list(
                range(self.heldout_first, self.heldout_first + (scale.heldout_seeds or per))
            ),
            "status": "queued",
            "phase": "trials",
            "created_at": time.time(),
            "wall_s": 0.0,
            "sessions": [],
        }

    def save(self) -> None:
        self.record["updated_at"] = time.time()
        write_json_atomic(self.folder / SEARCH_FILE, self.record)

    # -- the trials -----------------------------------------------------------------------
    def latest_switch(self) -> int:
        """The latest stage switch the search space can draw (0 when none is searched)."""
        latest = 0
        for d in self.search.space:
            if d.name.startswith("switch"):
                latest = max(latest, int(max(d.corners())))
        return latest

    def default_grace_period(self) -> int:
        """The first ASHA rung that lets every trial reach the whole task first: the latest
        possible switch plus one evaluation interval, at most the run's episodes."""
        first = trial_config(self.search, self.scale, self.points[0], 0)
        return min(self.latest_switch() + first.eval_interval, first.episodes)

    def asha(self) -> dict[str, Any]:
        """ASHA's settings: the TOML's, else :meth:`default_grace_period`, so no trial is
        stopped for still being in a stage its draw put later."""
        episodes = trial_config(self.search, self.scale, self.points[0], 0).episodes
        grace = int(self.search.asha.get("grace_period", self.default_grace_period()))
        return {
            "grace_period": max(1, min(grace, episodes)),
            "reduction_factor": float(self.search.asha.get("reduction_factor", 2)),
            "max_t": episodes,
        }

    def early_rung_warning(self) -> str | None:
        """What is wrong with a first ASHA rung before a trial drawn the latest switch has
        evaluated the whole task, or None. The objective counts 0 before the last stage, so
        such trials meet the rung at 0 and which of them go on depends on the order the
        trials arrive in: seen in the Reacher search at the horizon, rung 20 and switches up
        to 50 (docs/beyond/search-reacher-horizon.md)."""
        latest, grace = self.latest_switch(), self.asha()["grace_period"]
        enough = self.default_grace_period()
        if latest == 0 or grace >= enough:
            return None
        return (
            f"{self.search_id}: ASHA's first rung (grace_period {grace}) comes before a trial "
            f"drawn the latest switch ({latest}) has evaluated the whole task; "
            f"such trials score 0 there and go on or stop by the order they arrive in. A "
            f"grace_period of at least {enough} (the default) avoids it"
        )

    def run_trials(self, address: str, max_concurrent: int | None = None) -> None:
        """The trials on Ray Tune (``max_concurrent``: at most that many at once; default:
        as many as the cluster's CPUs hold, one per torch thread)."""
        from ray import tune

        connect_ray(address)
        storage = (self.folder / "ray").resolve()
        experiment = storage / self.search_id
        restore = tune.Tuner.can_restore(str(experiment))
        if restore and not tune_state_readable(experiment):
            aside = experiment.with_name(f"{experiment.name}.unreadable-{int(time.time())}")
            experiment.rename(aside)
            self.log(
                f"{self.search_id}: Tune's experiment state is unreadable (its driver was "
                f"killed while writing it), kept as {aside}; the unfinished trials go on from "
                "the store's checkpoints in a new Tune experiment (ASHA's rungs start empty)"
            )
            restore = False
        pending = [] if restore else self.unended_trials()  # a new experiment runs these
        if not restore and not pending:
            return
        trainable = tune.with_resources(
            tune.with_parameters(
                search_trial,
                configs=self.configs,
                kind=self.search.objective,
                resume=stored_resume_points(self.data_dir, self.folder),
            ),
            ray_backend.resources(
                trial_config(self.search, self.scale, self.points[0], 0).with_overrides(
                    torch_threads=self.threads
                )
            ),
        )
        if restore:
            self.log(f"{self.search_id}: resuming the Tune experiment in {experiment}")
            tuner = tune.Tuner.restore(
                str(experiment), trainable, resume_unfinished=True, resume_errored=True
            )
        else:
            asha = self.asha()
            self.record["asha"] = asha
            self.save()
            tuner = tune.Tuner(
                trainable,
                param_space={"trial": tune.grid_search(pending)},
                tune_config=tune.TuneConfig(
                    scheduler=make_scheduler(**asha),
                    max_concurrent_trials=max_concurrent,
                    trial_name_creator=lambda t: f"trial-{t.config['trial']}",
                    trial_dirname_creator=lambda t: f"trial-{t.config['trial']}",
                ),
                run_config=tune.RunConfig(
                    name=self.search_id,
                    storage_path=str(storage),
                    stop=make_stopper(self.budget, self.folder),
                    failure_config=tune.FailureConfig(max_failures=2),
                    checkpoint_config=tune.CheckpointConfig(num_to_keep=2),
                    callbacks=[
                        make_callback(
                            self.data_dir, self.folder, self.search_id, self.configs, self.budget
                        )
                    ],
                    verbose=0,
                ),
            )
        tuner.fit()

    def trials_complete(self) -> bool:
        """Whether the trial phase is over: every trial ended, or the budget is spent (the
        trials it never started then never run)."""
        if not self.unended_trials():
            return True
        return self.budget is not None and sum(spent_steps(self.folder).values()) >= self.budget

    def unended_trials(self) -> list[int]:
        """The trials still to train: all of them at first; after a driver died, those the
        trials file does not record as over (``trial.ended``)."""
        recorded = read_trials(self.folder)
        with RunStore(self.data_dir) as store:
            return [
                i
                for i in range(len(self.configs))
                if (entry := recorded.get(str(i))) is None
                or not ended(entry, store.get_run(entry["run_id"]).status)
            ]

    def trials(self) -> list[dict[str, Any]]:
        """Every sampled trial with its run, objective and how it ended (read now;
        ``listing.trial_rows``, which a running search's view shows too)."""
        return trial_rows(self.data_dir, self.folder, self.record)

    # -- the whole search -----------------------------------------------------------------
    def run(self, address: str = "auto", heldout_in_process: bool = False) -> SearchOutcome:
        """The trials, then the held-out study: on a cluster (``address``, or
        ``RAY_ADDRESS``) as Ray trials; on this machine in worker processes, one per core,
        in turns so that no core idles while the third run trains alone
        (``studies.turns.turn_length``); with ``heldout_in_process``, one run after another
        in this process."""
        started = time.time()
        self.record["status"] = "running"
        self.record["sessions"].append({"started_at": started, "ray": address, "pid": os.getpid()})
        self.save()
        try:
            if self.record.get("phase") == "heldout" and not self.trials_complete():
                # a trial phase cut short by Ctrl-C, recorded as over before this check existed
                self.log(f"{self.search_id}: its trials had not all ended; they go on")
                self.record["phase"] = "trials"
            if self.record.get("phase") == "trials":
                self.log(f"{self.search_id}: {len(self.configs)} trials on Ray Tune ({address})")
                if warning := self.early_rung_warning():
                    self.log(warning)
                self.run_trials(address)
                if not self.trials_complete():
                    # Tune ends fit() quietly on SIGINT, its trials stopped mid-run
                    raise KeyboardInterrupt(f"search {self.search_id}: trials interrupted")
                self.record["phase"] = "heldout"
                self.save()
            trials = self.trials()
            best = pick_best(trials)
            if best is None:
                raise SearchError(f"search {self.search_id}: no trial reported an objective")
            self.record["best"] = {k: best[k] for k in ("trial", "params", "objective")}
            self.log(f"{self.search_id}: best trial {best['trial']}: {best['params']}")
            study = heldout_study(self.search, self.scale, best["params"], self.heldout_first)
            runner = StudyRunner(
                study, self.scale, self.data_dir, torch_threads=self.threads, log=self.log
            )
            self.record["heldout_study"] = runner.study_id
            self.save()

            backend = heldout_backend(
                address, heldout_in_process, len(study.variants), self.threads
            )
            heldout = runner.run(backend)
            self.record["phase"] = "done"
            status = "finished" if heldout.status == "finished" else heldout.status
        except BaseException:
            self._close(started, "interrupted")
            raise
        self._close(started, status)
        return self.finish(heldout.summary, str(heldout.report) if heldout.report else None)

    def _close(self, started: float, status: str) -> None:
        self.record["wall_s"] = self.record.get("wall_s", 0.0) + time.time() - started
        self.record["sessions"][-1]["ended_at"] = time.time()
        self.record["status"] = status
        self.save()

    def finish(self, heldout: dict[str, Any], heldout_report: str | None) -> SearchOutcome:
        trials = self.trials()
        summary = summarize_search(self.record, trials, heldout, heldout_report)
        # a driver killed mid-session (as at the end of a working session) never closed
        # its session: counted, as a study's, to the last event its trials or its held-out
        # runs stored before the next session began
        runs = [t["run_id"] for t in trials if t["run_id"]]
        runs += [v["run_id"] for v in heldout.get("variants", []) if v.get("run_id")]
        sessions = {"status": self.record["status"], "sessions": self.record["sessions"]}
        killed = killed_sessions(self.data_dir, {**sessions, "runs": dict(enumerate(runs))})
        summary["wall_s"] += sum(k["wall_s"] for k in killed)
        summary["sessions_killed"] = len(killed)
        write_json_atomic(self.folder / SUMMARY_FILE, summary)
        report = write_report(summary, self.folder / REPORT_FILE)
        write_markdown(summary, self.folder / "summary.md")
        return SearchOutcome(self.search_id, self.record["status"], self.folder, summary, report)


def pick_best(trials: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The trial with the highest objective among those that ran to the end; where none did
    (a small budget), among all that reported one."""
    scored = [t for t in trials if t["objective"] is not None]
    finished = [t for t in scored if t["run_status"] == "finished"]
    pool = finished or scored
    return max(pool, key=lambda t: (t["objective"], -t["trial"])) if pool else None


def goal_verdict(ratio: dict[str, Any] | None) -> dict[str, Any]:
    """Issue 22 §3's goal on the held-out ``episodes_to_threshold_ratio`` of the best
    schedule against normal DDPG: a point at or below 0.7 with the CI's upper end below 1."""
    if not ratio:
        return {"verdict": "pending", "why": "the held-out runs have no evaluations yet"}
    if not ratio.get("reference_learned", True):
        return {
            "verdict": "inconclusive",
            "why": "normal DDPG did not learn on the held-out seeds at this scale (it was at "
            "80% of its final return at its first evaluation): the ratio measures no learning",
        }
    if ratio.get("censored"):
        return {"verdict": "not reached", "why": "the best schedule's mean curve never reached "
                "80% of normal DDPG's final return (the ratio is a lower bound)"}  # fmt: skip
    point, high = ratio["point"], ratio["high"]
    if point <= GOAL_RATIO and high < 1.0:
        return {"verdict": "reached", "why": f"ratio {point:.2f} <= {GOAL_RATIO}, CI high "
                f"{high:.2f} < 1"}  # fmt: skip
    return {
        "verdict": "not reached",
        "why": f"ratio {point:.2f} (CI high {high:.2f}); the goal is <= {GOAL_RATIO} with the "
        "CI's upper end below 1.0",
    }


_HELDOUT_KEYS = (
    "name",
    "label",
    "run_id",
    "run_status",
    "seeds",
    "final_mean",
    "auc",
    "episodes_to_threshold_ratio",
    "final_difference",
    "verdicts",
)


def summarize_search(
    record: dict[str, Any],
    trials: list[dict[str, Any]],
    heldout: dict[str, Any],
    heldout_report: str | None,
) -> dict[str, Any]:
    """The search's summary: the trace of its trials, and, apart from it, the held-out
    comparison's numbers (which alone carry verdicts)."""
    trial_seeds = {s for t in trials for s in t["seeds"]}
    held = set(record["heldout_seeds"])
    return {
        "search_id": record["search_id"],
        "name": record["name"],
        "title": record["title"],
        "scale": record["scale"],
        "scale_note": record["scale_spec"].get("note", ""),
        "seed": record["seed"],
        "budget": record["budget"],
        "objective": record["objective"],
        "asha": record.get("asha", {}),
        "status": record["status"],
        "wall_s": record["wall_s"],
        "sessions": record["sessions"],
        "space": record["definition"]["space"],
        "trials": trials,
        "trial_experiment_steps": sum(int(t["experiment_steps"] or 0) for t in trials),
        "best": record.get("best"),
        "heldout": {
            "study_id": record.get("heldout_study"),
            "report": heldout_report,
            "seeds": sorted(held),
            "trial_seeds": sorted(trial_seeds),
            "disjoint": not (held & trial_seeds),
            **_heldout_numbers(heldout),
        },
        "stats_version": heldout.get("stats_version"),  # of the held-out statistics
        "versions": versions(),
        "summarized_at": time.time(),
    }


def _heldout_numbers(heldout: dict[str, Any]) -> dict[str, Any]:
    """What a search's summary takes from its held-out study's summary."""
    by_name = {v["name"]: v for v in heldout.get("variants", [])}
    best = by_name.get("best", {})
    return {
        "variants": [{k: v.get(k) for k in _HELDOUT_KEYS} for v in by_name.values()],
        "claims": heldout.get("claims", []),
        "goal": goal_verdict(best.get("episodes_to_threshold_ratio")),
        "cost": heldout.get("cost"),
        "summary": heldout,
    }


def is_search_summary(data: object) -> bool:
    """A search's summary (``summarize_search``): its trials and its held-out study."""
    return isinstance(data, dict) and "search_id" in data and "heldout" in data


def resummarize_search(summary: dict[str, Any]) -> dict[str, Any]:
    """A search's summary brought to today's statistics without its store: its held-out
    study's summary re-judged from its own per-seed curves (``studies.analysis
    .resummarize``, which raises ``NotRegenerableError`` where they are missing), and what
    the search takes from it derived again. The trials' trace carries no verdict and is
    kept as it was."""
    heldout = resummarize(summary["heldout"]["summary"])
    out = {**summary, "heldout": {**summary["heldout"], **_heldout_numbers(heldout)}}
    out["stats_version"] = heldout.get("stats_version")
    out["resummarized"] = {"at": time.time(), "from_stats_version": summary.get("stats_version")}
    return out


def rewrite_search(path: str | Path) -> list[Path]:
    """Rewrite a committed search summary by :func:`resummarize_search`, with its ``.md``
    and ``.html`` siblings where they exist (``studies.resummarize.rewrite_with``: a
    ``.md`` with words added by hand is kept); the files written."""
    return rewrite_with(path, resummarize_search, render_markdown, write_report)


def run_search(
    search: Search,
    scale: str,
    data_dir: str | Path,
    *,
    seed: int = 0,
    ray: str = "auto",
    budget: int | None = None,
    torch_threads: int | None = 1,
    log: Callable[[str], None] | None = None,
) -> SearchOutcome:
    """Run (or resume) ``search`` at ``scale`` with ``seed`` in ``data_dir``."""
    runner = SearchRunner(
        search, scale, data_dir, seed=seed, budget=budget, torch_threads=torch_threads, log=log
    )
    return runner.run(ray)
