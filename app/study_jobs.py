"""Studies launched from the dashboard (issue 21 §3): one study at a time, trained by a
child process that a background thread of the server starts and watches.

Why a child process and not a thread: a study trains for hours, and CPU-heavy training
threads starve the API of the GIL (DESIGN pitfalls); and ``run_study`` takes no stop
signal, while a child stops the way ``flexrl study`` does on Ctrl-C: SIGINT raises
KeyboardInterrupt in the child, the run training then is marked ``interrupted`` with its
``latest`` checkpoint (written every episode) as the exact resume point (issue 24), and the
study's record ``interrupted``. Resume runs the same study again: finished runs are skipped,
interrupted ones continue bit for bit (``flexrl_core.studies.runner``).

The child is ``python -m flexrl_app.study_jobs SPEC.json``: the spec (which study, scale,
chunk, torch threads) and the estimate of its cost live in ``<data>/study-jobs/``, so a
study uploaded as TOML can be resumed after the server restarted. Before it trains, the child
times the study's networks (``flexrl_core.cost.calibrate``, as ``flexrl studies
--estimate`` does) into the spec: the estimated seconds per variant, which the progress
scales by the pace measured since (:func:`study_progress`).
"""

from __future__ import annotations

import _thread
import json
import logging
import os
import sys
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flexrl_app.child_jobs import (
    EXIT_INTERRUPTED,
    ChildJob,
    ChildJobs,
    StudyConflictError,
    child_env,
)
from flexrl_core.config import ExperimentConfig
from flexrl_core.resources import check_fits, check_precision
from flexrl_core.store import RunStore, UnknownRunError
from flexrl_core.studies.builtin import builtin_studies, builtin_study
from flexrl_core.studies.records import BROKEN, DONE, write_json_atomic
from flexrl_core.studies.spec import (
    Study,
    StudyError,
    expand,
    scale_catalog,
    study_from_dict,
    study_id,
)

log = logging.getLogger("flexrl.studies")

JOBS_DIR = "study-jobs"
EXIT_STUDY_ERROR = 2
NOT_STARTED = "study {sid} stopped before this run started; resuming the study starts it"


# -- what to run --------------------------------------------------------------------------
@dataclass(frozen=True)
class StudySource:
    """Where a study's definition comes from: a built-in's name, TOML text, or the
    definition a ``study.json`` stored (a CLI-run TOML study, resumed here)."""

    kind: str  # "builtin", "toml" or "definition"
    text: str  # the name, the TOML text, or the definition as JSON

    def load(self) -> Study:
        if self.kind == "builtin":
            return builtin_study(self.text)
        if self.kind == "toml":
            try:
                data = tomllib.loads(self.text)
            except tomllib.TOMLDecodeError as exc:
                raise StudyError(f"the study is not valid TOML: {exc}") from None
            return study_from_dict(data, "the TOML study")
        return study_from_dict(json.loads(self.text), "the stored definition")


@dataclass
class Plan:
    """A study resolved and expanded at one scale: what a launch would train."""

    source: StudySource
    study: Study
    scale: str
    configs: dict[str, ExperimentConfig]
    study_id: str


def plan_study(source: StudySource, scale: str) -> Plan:
    """Resolve and expand; :class:`StudyError` names what is wrong."""
    study = source.load()
    study.scale(scale)  # an unknown scale, or one the study does not define
    configs = expand(study, scale)
    return Plan(source, study, scale, configs, study_id(study, scale, configs))


def check_runnable(configs: dict[str, ExperimentConfig], budget: int) -> None:
    """Refuse a study any of whose runs could not train here, before it starts: the
    variants train one after another, so each must fit the server's memory budget alone
    (``flexrl_core.resources``, as for a run). Raises TooLargeError or PrecisionError,
    the message prefixed with the variant."""
    for name, config in configs.items():
        try:
            check_precision(config)
            check_fits(config, budget)
        except ValueError as exc:
            exc.args = (f"variant {name!r}: {exc}",)
            raise


# -- the estimate -------------------------------------------------------------------------
def estimate(configs: dict[str, ExperimentConfig]) -> dict[str, Any]:
    """Each variant's estimated seconds and experiment-steps, from one calibration per
    distinct network shape timed now (``flexrl_core.cost``, as ``flexrl studies
    --estimate``)."""
    from flexrl_core.cost import calibrate, estimate_seconds, experiment_steps, shape_key

    calibrations: dict[str, dict[str, Any]] = {}
    variants: dict[str, dict[str, Any]] = {}
    for name, config in configs.items():
        key = shape_key(config)
        if key not in calibrations:
            calibrations[key] = calibrate(config).to_dict()
        variants[name] = {
            "shape": key,
            "estimated_s": estimate_seconds(config, _calibration(calibrations[key])),
            "experiment_steps": experiment_steps(config),
        }
    return {"calibrations": calibrations, "variants": variants, "at": time.time()}


def _calibration(d: dict[str, Any]) -> Any:
    from flexrl_core.cost import Calibration

    return Calibration(**d)


def estimated_seconds(
    config: ExperimentConfig, est: dict[str, Any] | None, variant: str, episodes: int
) -> float | None:
    """The estimate of ``variant``'s first ``episodes`` episodes, or None without one."""
    from flexrl_core.cost import estimate_seconds

    if not est or variant not in est.get("variants", {}):
        return None
    cal = est["calibrations"][est["variants"][variant]["shape"]]
    return estimate_seconds(config, _calibration(cal), episodes)


# -- the job ------------------------------------------------------------------------------
@dataclass
class StudyJob(ChildJob):
    plan: Plan
    chunk: int | None
    estimate: dict[str, Any] | None = None
    pace: float | None = None  # measured seconds / estimated seconds, latest seen

    @property
    def study_id(self) -> str:
        return self.plan.study_id

    @property
    def key(self) -> str:
        return self.plan.study_id


class StudyJobs(ChildJobs[StudyJob]):
    """The dashboard's study job: at most one at a time (see the module docstring)."""

    what = "study"

    def __init__(
        self, data_dir: str | Path, torch_threads: int, memory_budget: int, ray: str | None = None
    ) -> None:
        super().__init__()
        self.data_dir = Path(data_dir)
        self.ray = ray  # a Ray cluster's address (flexrl serve --ray), or None
        self.folder = self.data_dir / JOBS_DIR
        self.torch_threads = torch_threads
        self.memory_budget = memory_budget

    def spec(self, sid: str) -> dict[str, Any] | None:
        """What this server stored when it launched the study (source, chunk, estimate)."""
        try:
            data: dict[str, Any] = json.loads((self.folder / f"{sid}.json").read_text())
            return data
        except (OSError, json.JSONDecodeError):
            return None

    def launch(self, plan: Plan, chunk: int | None) -> StudyJob:
        """Start (or continue) ``plan`` in the background; StudyConflictError if a study is
        running here already, or its runs are trained by another process."""
        if chunk is not None and chunk < 1:
            raise StudyError(f"chunk must be >= 1 episode, got {chunk}")
        check_runnable(plan.configs, self.memory_budget)
        self._check_not_busy(plan.study_id)
        return self._start(StudyJob(plan, chunk), self._work)

    def _check_not_busy(self, sid: str) -> None:
        from flexrl_core.studies.records import read_study_record

        try:
            record = read_study_record(self.data_dir, sid)
        except StudyError:
            return  # a new study
        with RunStore(self.data_dir) as store:
            for variant, run_id in record.get("runs", {}).items():
                try:
                    run = store.get_run(run_id)
                except UnknownRunError:
                    continue
                if run.status == "running" and run.pid != os.getpid():
                    raise StudyConflictError(
                        f"study {sid}: its run {run_id} ({variant}) is being trained by another "
                        f"process (pid {run.pid} on {run.host}); stop it there first"
                    )

    # -- the thread -----------------------------------------------------------------------
    def _work(self, job: StudyJob) -> None:
        sid = job.study_id
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            spec_path = self.folder / f"{sid}.json"
            old = self.spec(sid) or {}
            job.estimate = old.get("estimate")  # else the child times it first
            spec = {
                "source": {"kind": job.plan.source.kind, "text": job.plan.source.text},
                "scale": job.plan.scale,
                "chunk": job.chunk,
                "torch_threads": self.torch_threads,
                "data_dir": str(self.data_dir),
                "estimate": job.estimate,
                "ray": self.ray,
            }
            write_json_atomic(spec_path, spec)
            log_path = self.folder / f"{sid}.log"
            cmd = [sys.executable, "-m", "flexrl_app.study_jobs", str(spec_path)]
            if self._run_child(job, cmd, child_env(self.torch_threads), log_path):
                self._park_queued(sid)
        except Exception as exc:  # the job dies, never the server
            log.exception("study %s failed to start", sid)
            job.error = f"{type(exc).__name__}: {exc}"
        finally:
            self._ended(job)

    def _park_queued(self, sid: str) -> None:
        """A stopped study's runs that never started are ``queued`` in the store: mark them
        ``interrupted``, or the next server's job manager adopts them as stranded runs
        (issue 12.5) and trains them outside the study and its turns."""
        from flexrl_core.studies.records import read_study_record

        try:
            runs = read_study_record(self.data_dir, sid).get("runs", {})
        except StudyError:
            return
        with RunStore(self.data_dir) as store:
            for run_id in runs.values():
                try:
                    if store.get_run(run_id).status == "queued":
                        store.set_status(run_id, "interrupted", NOT_STARTED.format(sid=sid))
                except UnknownRunError:
                    continue


# -- progress -----------------------------------------------------------------------------
def _pace(run: Any, seen: Any, config: ExperimentConfig, est: Any, variant: str) -> float | None:
    """Measured seconds over estimated seconds for the episodes trained since the run
    (re)started, or None before one is done."""
    if seen.started_at is None or seen.last_episode_at is None:
        return None
    if seen.last_episode < seen.start_episode:
        return None
    until = estimated_seconds(config, est, variant, seen.last_episode + 1)
    since = estimated_seconds(config, est, variant, seen.start_episode)
    if until is None or since is None or until <= since:
        return None
    return float(max(1e-6, seen.last_episode_at - seen.started_at) / (until - since))


def _labels(definition: dict[str, Any]) -> dict[str, str]:
    """Variant name -> legend label, sweeps expanded, from a stored definition."""
    try:
        study = StudySource("definition", json.dumps(definition)).load()
    except (StudyError, TypeError, KeyError):
        return {}
    return {v.name: v.label or v.name for v in study.all_variants()}


def study_progress(
    record: dict[str, Any] | None,
    job: StudyJob | None,
    store: RunStore,
    tracker: Any,
    spec: dict[str, Any] | None,
) -> dict[str, Any]:
    """Episodes done of each variant, its estimated cost, and ETAs from the measured pace
    (``tracker``: the job manager's :class:`~flexrl_app.jobs.ProgressTracker`)."""
    if record is not None:
        configs = {k: ExperimentConfig.model_validate(c) for k, c in record["configs"].items()}
        labels = _labels(record.get("definition", {}))
    elif job is not None:
        configs = job.plan.configs
        labels = {v.name: v.label or v.name for v in job.plan.study.all_variants()}
    else:
        raise ValueError("a study needs a record or a job")
    est = (spec or {}).get("estimate") or (job.estimate if job is not None else None)
    runs = (record or {}).get("runs", {})
    rows, paces = [], []
    steps = {k: v.get("experiment_steps") for k, v in (est or {}).get("variants", {}).items()}
    for name, config in configs.items():
        row: dict[str, Any] = {
            "name": name,
            "label": labels.get(name, name),
            "run_id": runs.get(name),
            "run_status": None,
            "episodes_done": 0,
            "episodes": config.episodes,
            "estimated_s": estimated_seconds(config, est, name, config.episodes),
            "experiment_steps": steps.get(name),
            "eta_s": None,
            "reused": name in (record or {}).get("reused", {}),
        }
        rows.append(row)
        if row["run_id"] is None:
            continue
        try:
            run = store.get_run(row["run_id"])
        except UnknownRunError:
            row["run_status"] = "missing"
            continue
        row.update(run_status=run.status, episodes_done=run.episodes_done)
        if run.status == "running":
            pace = _pace(run, tracker.update(run.id), config, est, name)
            if pace is not None:
                paces.append(pace)
            row["eta_s"] = tracker.eta_s(run)
    pace = paces[0] if paces else (job.pace if job is not None else None)
    if job is not None and paces:
        job.pace = pace
    total_eta = 0.0
    for row, config in zip(rows, configs.values(), strict=True):
        if row["run_status"] in (DONE, *BROKEN, "missing"):
            row["eta_s"] = 0.0 if row["run_status"] == DONE else None
            continue
        if row["eta_s"] is None and row["estimated_s"] is not None:
            done = estimated_seconds(config, est, row["name"], row["episodes_done"]) or 0.0
            row["eta_s"] = (row["estimated_s"] - done) * (pace or 1.0)
        total_eta += row["eta_s"] or 0.0
    active = job is not None and job.state != "ended"
    status = (record or {}).get("status", "queued")
    estimated = [r["estimated_s"] for r in rows]
    return {
        "study_id": (record or {}).get("study_id") or (job.study_id if job else None),
        "status": status,
        "job": job.state if active and job is not None else None,
        "estimating": active and est is None,  # the child times the networks first
        "job_error": job.error if job is not None and not active else None,
        # a finished study one of whose runs was deleted since has a variant to train again
        "resumable": not active
        and record is not None
        and status != "running"
        and (status != "finished" or any(r["run_status"] != DONE for r in rows)),
        "cancellable": active,
        "scale": (record or {}).get("scale") or (job.plan.scale if job else None),
        "chunk": job.chunk if job is not None else (spec or {}).get("chunk"),
        "episodes_done": sum(r["episodes_done"] for r in rows),
        "episodes": sum(r["episodes"] for r in rows),
        "estimated_s": None if None in estimated else sum(x or 0.0 for x in estimated),
        "pace": pace,
        "eta_s": total_eta if active else None,
        "eta_from": "measured pace" if pace is not None else "estimate",
        "variants": rows,
    }


def builtin_catalog() -> list[dict[str, Any]]:
    """The built-in studies and the scales each defines, for the launch form."""
    out = []
    for s in builtin_studies().values():
        scales = {scale: info for scale, (_, info) in scale_catalog(s).items()}
        variants = [v.name for v in s.all_variants()]
        out.append(
            {"name": s.name, "figure": s.figure, "title": s.title, "variants": variants,
             "scales": scales}
        )  # fmt: skip
    return out


# -- the child ----------------------------------------------------------------------------
def _watch_parent(parent: int) -> None:
    """Stop as on Ctrl-C when the server that started us is gone (its study resumable)."""
    while True:
        time.sleep(1.0)
        if os.getppid() != parent:
            _thread.interrupt_main()
            return


def main(argv: list[str]) -> int:
    """``python -m flexrl_app.study_jobs SPEC.json``: run the study the spec names."""
    import torch

    from flexrl_core.studies.runner import run_study

    spec = json.loads(Path(argv[0]).read_text())
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
    torch.set_num_threads(spec["torch_threads"])

    def say(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    try:
        study = StudySource(**spec["source"]).load()
        if spec.get("estimate") is None:  # here, not in the server: it costs CPU time
            spec["estimate"] = estimate(expand(study, spec["scale"]))
            write_json_atomic(Path(argv[0]), spec)
        outcome = run_study(
            study=study,
            scale=spec["scale"],
            data_dir=spec["data_dir"],
            chunk=spec["chunk"],
            torch_threads=spec["torch_threads"],
            ray=spec.get("ray"),
            log=say,
        )
    except StudyError as exc:
        say(f"study: error: {exc}")
        return EXIT_STUDY_ERROR
    except KeyboardInterrupt:
        say("study: interrupted; resume continues it")
        return EXIT_INTERRUPTED
    say(f"study {outcome.study_id}: {outcome.status}")
    return 0 if outcome.status == "finished" else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
