"""Run a study: one ordinary run per variant in the run store, resumable, then its summary
and report.

A study lives in ``<data>/studies/<study_id>/``: ``study.json`` (what it is, its runs,
status, wall time; written atomically), ``summary.json`` (statistics and verdicts) and
``report.html``. Its runs are ordinary runs, named ``<study_id>/<variant>``. Running the
same study again (same definition and scale, hence the same id) skips finished runs,
resumes interrupted or cancelled ones from their newest checkpoint, and starts the rest.

A variant whose config (all but its name, device and torch threads) equals a finished run's
in the same data folder reuses that run instead of training it again: a config and its
seeds fix the numbers (runs are deterministic on one device; fig8's normal DDPG and
beyond-reacher's, trained a session apart, agree to the last bit). ``study.json`` records
each reused run under ``reused``; ``reuse=False`` (``flexrl study --no-reuse``) trains
every variant itself.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flexrl_core.config import ExperimentConfig
from flexrl_core.store import STARTABLE, RunStore, UnknownRunError
from flexrl_core.studies.analysis import killed_sessions, summarize
from flexrl_core.studies.builtin import builtin_studies
from flexrl_core.studies.records import (
    BROKEN,
    DONE,
    REPORT_FILE,
    STUDY_FILE,
    SUMMARY_FILE,
    create_tagged_run,
    finished_twin,
    read_study_record,
    runtime_config,
    studies_dir,
    write_json_atomic,
)
from flexrl_core.studies.report import write_report
from flexrl_core.studies.spec import Study, StudyError, expand, study_id
from flexrl_core.studies.turns import ProcessBackend, StopAfter, run_turns_here, usable_cores

__all__ = ["StopAfter", "StudyOutcome", "StudyRunner", "run_study"]


@dataclass
class StudyOutcome:
    study_id: str
    status: str  # finished, failed (a run failed or diverged), interrupted
    runs: dict[str, str]  # variant -> run id
    folder: Path
    report: Path | None = None
    summary: dict[str, Any] = field(default_factory=dict)


def refresh_definition(record: dict[str, Any], study: Study) -> dict[str, Any]:
    """The same id means the same configs: the texts and claims of ``study`` (today's
    definition) replace the stored ones, so a report judges today's claims."""
    record.update(
        title=study.title,
        figure=study.figure,
        scale_spec=study.scale(record["scale"]).__dict__,
        definition=study.to_dict(),
    )
    return record


def current_definition(record: dict[str, Any]) -> dict[str, Any]:
    """``record`` with a built-in study's current texts and claims where its configs are
    unchanged (the id still matches); otherwise as stored."""
    study = builtin_studies().get(record.get("name", ""))
    if study is None:
        return record
    try:
        configs = expand(study, record["scale"])
    except StudyError:
        return record
    if study_id(study, record["scale"], configs) != record.get("study_id"):
        return record
    return refresh_definition(dict(record), study)


class StudyRunner:
    """Runs one study into one data folder (see the module docstring)."""

    def __init__(
        self,
        study: Study,
        scale: str,
        data_dir: str | Path,
        *,
        device: str | None = None,
        torch_threads: int | None = None,
        log: Callable[[str], None] | None = None,
        reuse: bool = True,
        chunk: int | None = None,
        batch: bool = False,
    ) -> None:
        if chunk is not None and chunk < 1:
            raise StudyError(f"chunk must be >= 1 episode, got {chunk}")
        self.study, self.scale = study, scale
        self.reuse = reuse
        self.chunk = chunk
        self.batch = batch  # variants of equal network and schedule as one learner set
        self.data_dir = Path(data_dir)
        self.configs = expand(study, scale)
        self.study_id = study_id(study, scale, self.configs)
        self.folder = studies_dir(self.data_dir) / self.study_id
        self.device, self.threads = device, torch_threads
        self.log = log or (lambda msg: None)
        self.record = self._load_or_create()

    # -- study.json -----------------------------------------------------------------------
    def _load_or_create(self) -> dict[str, Any]:
        path = self.folder / STUDY_FILE
        if path.exists():
            record = read_study_record(self.data_dir, self.study_id)
            record.setdefault("runs", {})
            return refresh_definition(record, self.study)
        now = time.time()
        return {
            "study_id": self.study_id,
            "name": self.study.name,
            "title": self.study.title,
            "figure": self.study.figure,
            "scale": self.scale,
            "scale_spec": self.study.scale(self.scale).__dict__,
            "definition": self.study.to_dict(),
            "configs": {k: c.model_dump(mode="json") for k, c in self.configs.items()},
            "runs": {},
            "status": "queued",
            "created_at": now,
            "updated_at": now,
            "wall_s": 0.0,
            "sessions": [],
        }

    def save(self) -> None:
        self.record["updated_at"] = time.time()
        write_json_atomic(self.folder / STUDY_FILE, self.record)

    # -- planning -------------------------------------------------------------------------
    def plan(self, store: RunStore) -> dict[str, str]:
        """variant -> what happens to it: ``start``, ``resume``, ``skip`` (finished),
        ``broken`` (failed/diverged: kept, not retried; delete the run to retry it) or
        ``busy`` (another process runs it). A run deleted from the store starts anew."""
        out = {}
        for variant in self.configs:
            run_id = self.record["runs"].get(variant)
            if run_id is None:
                out[variant] = "start"
                continue
            try:
                status = store.get_run(run_id).status
            except UnknownRunError:  # deleted (e.g. in the dashboard): train it anew
                del self.record["runs"][variant]
                self.record.get("reused", {}).pop(variant, None)
                out[variant] = "start"
                continue
            if status == DONE:
                out[variant] = "skip"
            elif status in BROKEN:
                out[variant] = "broken"
            elif status in STARTABLE:
                out[variant] = "resume" if status != "queued" else "start"
            else:
                out[variant] = "busy"
        return out

    def ensure_runs(self, store: RunStore) -> dict[str, str]:
        """Create (queued, in study.json before any training) every run not yet made, or
        take a finished run of the same config (see the module docstring). Without
        reuse, variants an earlier session reused get runs of their own."""
        if not self.reuse:
            for variant in self.record.pop("reused", {}):
                self.record["runs"].pop(variant, None)
        for variant, config in self.configs.items():
            if variant not in self.record["runs"]:
                twin = finished_twin(store, config) if self.reuse else None
                if twin is not None:
                    self.record["runs"][variant] = twin.id
                    self.record.setdefault("reused", {})[variant] = {
                        "run": twin.id,
                        "name": twin.name,
                        "study": twin.study,
                        "created_at": twin.created_at,
                        "device": twin.config.get("device"),
                        "torch_threads": twin.config.get("torch_threads"),
                    }
                    self.log(
                        f"{self.study_id}: {variant} reuses finished run {twin.id} ({twin.name})"
                    )
                    self.save()
                    continue
                cfg = runtime_config(config, self.device, self.threads)
                name = f"{self.study_id}/{variant}"
                self.record["runs"][variant] = create_tagged_run(store, cfg, name, self.study_id)
                self.save()
        return dict(self.record["runs"])

    # -- running --------------------------------------------------------------------------
    def run(self, backend: Callable[[StudyRunner, list[str]], None] | None = None) -> StudyOutcome:
        """Train every variant that needs it (in-process, or through ``backend``, e.g. the
        Ray one), then write the summary and the report."""
        started = time.time()
        self._cpu_started = time.process_time()
        session = {"started_at": started, "backend": "in-process", "pid": os.getpid()}
        if backend is not None:
            session["backend"] = getattr(backend, "name", "custom")
        self._backend = backend
        with RunStore(self.data_dir) as store:
            plan = self.plan(store)
            busy = [v for v, p in plan.items() if p == "busy"]
            if busy:
                ids = ", ".join(self.record["runs"][v] for v in busy)
                raise StudyError(
                    f"study {self.study_id}: run(s) {ids} are being trained by another "
                    "process; wait for it or stop it first"
                )
            self.ensure_runs(store)
            plan = self.plan(store)  # reused runs are finished: skipped
        todo = [v for v, p in plan.items() if p in ("start", "resume")]
        for v, p in plan.items():
            self.log(f"{self.study_id}: {v} ({self.record['runs'][v]}): {p}")
        self.record["status"] = "running"
        self.record["sessions"].append(session)
        self.save()
        try:
            if backend is None:
                self._run_in_process(todo)
            else:
                backend(self, todo)
        except BaseException:
            self._close_session(started, "interrupted")
            raise
        with RunStore(self.data_dir) as store:
            statuses = {v: store.get_run(r).status for v, r in self.record["runs"].items()}
        if all(s == DONE for s in statuses.values()):
            status = "finished"
        elif any(s in BROKEN for s in statuses.values()):
            status = "failed"
        else:
            status = "interrupted"
        self._close_session(started, status)
        return self.finish()

    def _close_session(self, started: float, status: str) -> None:
        self.record["wall_s"] = self.record.get("wall_s", 0.0) + (time.time() - started)
        cpu: float | None = None
        if self.record["sessions"][-1].get("backend") == "in-process":
            cpu = time.process_time() - self._cpu_started  # this process trained every run
        elif isinstance(self._backend, ProcessBackend):  # its workers trained the runs
            cpu = self._backend.cpu_s + time.process_time() - self._cpu_started
        if cpu is not None:
            self.record["cpu_s"] = self.record.get("cpu_s", 0.0) + cpu
            self.record["sessions"][-1]["cpu_s"] = cpu
        self.record["sessions"][-1]["ended_at"] = time.time()
        self.record["status"] = status
        self.save()

    def _run_in_process(self, todo: list[str]) -> None:
        run_turns_here(self, todo)

    def turn_done(self, cpu_s: float) -> None:
        """A turn ended: the session's CPU time so far and its last sign of life go into
        ``study.json``, so that a session killed later (the end of a working session) still
        counts in the study's cost (``analysis.killed_sessions``)."""
        session = self.record["sessions"][-1]
        session["cpu_s_so_far"] = session.get("cpu_s_so_far", 0.0) + cpu_s
        session["last_turn_at"] = time.time()
        self.save()

    def variant_config(self, variant: str) -> ExperimentConfig:
        """``variant``'s config as it trains here (this study's device and torch threads)."""
        return runtime_config(self.configs[variant], self.device, self.threads)

    def run_id(self, variant: str) -> str:
        run_id: str = self.record["runs"][variant]
        return run_id

    def finish(self) -> StudyOutcome:
        """Summary and report from what the store holds now (any time, also mid-study)."""
        killed = killed_sessions(self.data_dir, self.record)  # read once, used twice
        summary = summarize(self.data_dir, self.record, killed)
        summary["cost"] = study_cost(self.data_dir, self.record, killed)
        write_json_atomic(self.folder / SUMMARY_FILE, summary)
        report = write_report(summary, self.folder / REPORT_FILE)
        return StudyOutcome(
            self.study_id,
            self.record["status"],
            dict(self.record["runs"]),
            self.folder,
            report,
            summary,
        )


def study_cost(
    data_dir: str | Path, record: dict[str, Any], killed: list[dict[str, Any]] | None = None
) -> dict[str, Any]:
    """What the study has cost so far (issue 24 §5): experiment-steps trained, their matmul
    FLOPs (counted on one update of each variant's networks), wall and CPU time, and the
    share of this machine's large-SGEMM rate (measured now) that the CPU time ran at."""
    from flexrl_core.cost import experiment_steps, sgemm_gflops, shape_key, step_flops
    from flexrl_core.resources import cpu_flags, cpu_model

    steps = flops = 0
    per_step: dict[str, int] = {}
    with RunStore(data_dir) as store:
        for variant, run_id in record.get("runs", {}).items():
            if variant in record.get("reused", {}):
                continue  # trained (and paid for) by another study
            try:
                done = store.get_run(run_id).episodes_done
            except UnknownRunError:
                continue
            config = ExperimentConfig.model_validate(record["configs"][variant])
            steps += experiment_steps(config, done) if done else 0
            key = shape_key(config)
            if key not in per_step:
                per_step[key] = step_flops(config)
            flops += done * config.episode_length() * per_step[key]
    cpu_s = record.get("cpu_s")
    killed = killed_sessions(data_dir, record) if killed is None else killed
    unknown = sum(k["cpu_s"] is None for k in killed)  # killed before turns were recorded
    if cpu_s is not None:
        cpu_s += sum(k["cpu_s"] or 0.0 for k in killed)
    ceiling = sgemm_gflops()
    share = flops / cpu_s / (ceiling * 1e9) if cpu_s and not unknown else None
    return {
        "experiment_steps": steps,
        "flops": flops,
        "wall_s": record.get("wall_s", 0.0) + sum(k["wall_s"] for k in killed),
        "cpu_s": cpu_s,
        "sessions_killed": len(killed),
        "sessions_cpu_unknown": unknown,
        "sgemm_gflops": ceiling,
        "share_of_sgemm": share,
        "cpu": cpu_model(),
        "cpu_features": sorted(f for f in cpu_flags() if f.startswith(("avx512", "amx"))),
        "note": "FLOPs: the matmuls of one update and one acting step of each variant's "
        "networks, counted by a dispatch recorder, times its training steps (warm-ups "
        "and evaluations not: they act only). Experiment-steps count warm-ups. The share: "
        "FLOPs / CPU time of the training process (in-process studies; Ray workers' CPU "
        "time is not collected) against a 1024² float32 GEMM timed now with the same "
        "threads; none where a session ended killed before its turns recorded their CPU "
        "time (cpu_s then counts the others only). A killed session's wall time runs to "
        "its last recorded turn, else its runs' last stored event. Estimates of other "
        "scales: `flexrl studies NAME --estimate`.",
    }


def run_study(
    study: Study,
    scale: str,
    data_dir: str | Path,
    *,
    ray: str | None = None,
    device: str | None = None,
    torch_threads: int | None = None,
    log: Callable[[str], None] | None = None,
    reuse: bool = True,
    chunk: int | None = None,
    workers: int = 1,
    batch: bool = False,
    balance: bool = True,
) -> StudyOutcome:
    """Run (or resume) ``study`` at ``scale`` in ``data_dir``; ``ray`` is ``None`` (on this
    machine), ``"auto"`` (a local Ray, or the cluster ``RAY_ADDRESS`` names) or an address.
    ``chunk``: train the variants in turns of that many episodes. ``workers`` > 1: in that
    many processes (``turns.ProcessBackend``), each with ``torch_threads`` threads (default:
    the cores shared out among the workers); with more variants than workers and no
    ``chunk``, in turns of a tenth of a run (``turns.turn_length``) unless ``balance`` is
    false. ``batch``: variants whose networks and
    schedules are equal train together as one batched learner set, each storing what it
    stores alone (``turns.plan_units``; issue 24 §2)."""
    if batch and ray is not None:
        raise StudyError("batch applies to studies on this machine; Ray runs each trial alone")
    if chunk is not None and ray is not None:
        raise StudyError("chunk applies to studies on this machine; Ray runs its trials at once")
    if workers < 1:
        raise StudyError(f"workers must be >= 1, got {workers}")
    if workers > 1 and ray is not None:
        raise StudyError("workers apply to studies on this machine; Ray places its own trials")
    if workers > 1 and torch_threads is None:
        torch_threads = max(1, usable_cores() // workers)
    runner = StudyRunner(
        study,
        scale,
        data_dir,
        device=device,
        torch_threads=torch_threads,
        log=log,
        reuse=reuse,
        chunk=chunk,
        batch=batch,
    )
    backend: Callable[[StudyRunner, list[str]], None] | None = None
    if workers > 1:
        backend = ProcessBackend(workers, balance=balance)
    elif ray is not None:
        from flexrl_core.studies.ray_backend import RayBackend

        backend = RayBackend(ray)
    return runner.run(backend)
