"""The job manager: training runs in background threads of the dashboard server.

A job is one stored run trained by ``flexrl_core.train(run_id=...)`` into the same run
store the CLI uses, so the CLI and the dashboard see each other's runs. At most
``max_jobs`` train at once; the rest wait in a FIFO queue, with status ``queued`` in the
store. Cancel sets the job's stop event, which the training loop checks at every episode
boundary; the run keeps every episode and checkpoint it recorded (status ``cancelled``).
Shutdown stops every job the same way and marks the runs ``interrupted`` (resumable);
runs left ``running`` by a crashed server are marked ``interrupted`` when the store opens.

Restart (issue 12.5): a run the store still has as ``queued`` when a server starts was left
so by a server that crashed (a clean shutdown marks its queued runs ``interrupted``), or is
waiting in the queue of another live server on the same folder. :meth:`JobManager.adopt_queued`
queues every such run here, oldest first: it trains as if never stopped. Should two servers
adopt one run, the store's claim (``RunStore.start_run``) lets exactly one of them train it.
A run of a study or a search is not the server's to adopt or resume: its study creates all
its runs ``queued`` up front and trains them in turns, in its own process, across sessions
(a server started on a folder where a study waits would otherwise train the study's runs
itself, hours of work nobody asked it for, and leave the study finding them busy).

Memory (issue 12.1): every job's estimated memory (``flexrl_core.resources``) counts
against one budget for the whole server. A run larger than the budget alone is refused
when it is submitted (the API answers 422); a run that fits alone but not beside the jobs
running now waits in the queue until enough of them end, rather than overcommitting.

Nothing here feeds the web side directly: training writes the store, the API and the
live streams read it (DESIGN: "have the stream poll the store").

:class:`ProgressTracker` reads the event log incrementally for every run (ours or the
CLI's alike) to tell how fast a run goes and when it will end.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from flexrl_app.schemas import JobState
from flexrl_core.config import ExperimentConfig
from flexrl_core.events import EpisodeEnd, RunStarted
from flexrl_core.resources import TooLargeError, check_fits, default_budget
from flexrl_core.runs import train
from flexrl_core.store import (
    STARTABLE,
    CheckpointError,
    RunRecord,
    RunStore,
    StoreError,
    UnknownRunError,
)

log = logging.getLogger("flexrl.jobs")

SHUTDOWN_MESSAGE = (
    "the dashboard server stopped while this run trained; resume continues from the "
    "latest checkpoint"
)
NEVER_STARTED_MESSAGE = "the dashboard server stopped before this run started; resume starts it"


class JobConflictError(Exception):
    """The request does not fit the run's state (HTTP 409); the message says why."""


@dataclass
class Job:
    run_id: str
    stop: threading.Event = field(default_factory=threading.Event)
    state: JobState = "queued"
    memory: int = 0  # estimated bytes (flexrl_core.resources), counted while it runs
    thread: threading.Thread | None = None
    shutting_down: bool = False  # stopped by shutdown, not by a user: mark it interrupted


class JobManager:
    """Queue and threads for training jobs over one data folder (see the module doc)."""

    def __init__(
        self,
        data_dir: str | Path,
        max_jobs: int = 1,
        torch_threads: int = 1,
        memory_budget: int | None = None,
    ) -> None:
        if max_jobs < 1:
            raise ValueError(f"max_jobs must be >= 1, got {max_jobs}")
        self.data_dir = Path(data_dir)
        self.max_jobs = max_jobs
        self.memory_budget = default_budget() if memory_budget is None else memory_budget
        """Bytes all running jobs together may use (default: half the memory available
        when the server started)."""
        self.torch_threads = torch_threads
        self.store = RunStore(self.data_dir)  # opening it reaps runs of crashed processes
        self.progress = ProgressTracker(self.store)
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._jobs: dict[str, Job] = {}
        self._queue: deque[str] = deque()
        self._closed = False

    # -- what the API asks ----------------------------------------------------------------
    def state(self, run_id: str) -> JobState | None:
        with self._lock:
            job = self._jobs.get(run_id)
            return job.state if job else None

    def counts(self) -> tuple[int, int]:
        """(running, queued) jobs."""
        with self._lock:
            running = sum(j.state == "running" for j in self._jobs.values())
            return running, len(self._jobs) - running

    def check_fits(self, config: ExperimentConfig) -> int:
        """The run's estimated bytes; :class:`TooLargeError` if it exceeds the server's
        budget even alone."""
        return check_fits(config, self.memory_budget).total

    def submit(self, run_id: str) -> None:
        """Queue a stored ``queued`` run; it starts when a slot and enough of the memory
        budget are free. :class:`TooLargeError` if it could never fit."""
        if self._closed:  # before the store is read: shutdown closes it
            raise JobConflictError("the server is shutting down")
        memory = self.check_fits(self.store.get_run(run_id).experiment_config())
        with self._lock:
            if self._closed:
                raise JobConflictError("the server is shutting down")
            if run_id in self._jobs:
                raise JobConflictError(f"run {run_id} is already {self._jobs[run_id].state} here")
            self._jobs[run_id] = Job(run_id, memory=memory)
            self._queue.append(run_id)
            self._dispatch()

    def adopt_queued(self) -> list[str]:
        """Queue every run the store has as ``queued`` that is not ours yet, oldest first
        (at server start: runs stranded by a crash), except a study's or a search's; their
        ids."""
        adopted = []
        for run in reversed(self.store.list_runs("queued")):  # list_runs: newest first
            if run.study is not None:
                continue  # waiting its turn in a study or search, which trains it
            try:
                self.submit(run.id)
            except JobConflictError:  # ours already, or shutting down
                continue
            except TooLargeError as exc:  # a budget smaller than the one that queued it
                self._set_status_quietly(run.id, "failed", str(exc))
                continue
            adopted.append(run.id)
        if adopted:
            log.info("picked up %d queued run(s) left by an earlier server", len(adopted))
        return adopted

    def resume(self, run: RunRecord) -> None:
        """Queue an interrupted or cancelled run (or a stranded queued one) to continue from
        its newest good checkpoint."""
        if self.state(run.id) is not None:
            raise JobConflictError(f"run {run.id} is already {self.state(run.id)} here")
        if run.study is not None:
            raise JobConflictError(
                f"run {run.id} belongs to {run.study}; resume that study or search (its "
                "Resume button, or the same `flexrl study`/`flexrl search` command again), "
                "which trains its runs in turns"
            )
        if run.status == "running":
            raise JobConflictError(
                f"run {run.id} is being trained by another process (pid {run.pid} on "
                f"{run.host}); stop it there first"
            )
        if run.status not in STARTABLE:
            raise JobConflictError(
                f"run {run.id} is {run.status}; only {', '.join(STARTABLE)} runs can be resumed"
            )
        self.check_fits(run.experiment_config())  # before it is marked queued
        if run.status != "queued":
            self.store.set_status(run.id, "queued")  # the CLI's `flexrl runs` shows it too
        self.submit(run.id)

    def cancel(self, run: RunRecord) -> str:
        """Stop a running job at its next episode boundary ("stopping"), or drop a queued
        one ("dequeued")."""
        with self._lock:
            job = self._jobs.get(run.id)
            if job is not None and job.state == "running":
                job.stop.set()
                return "stopping"
            if job is not None:
                self._queue.remove(run.id)
                del self._jobs[run.id]
                self._changed.notify_all()
        if job is None and run.status == "queued" and run.study is not None:
            # its study trains it when its turn comes, cancelled or not: the study is what
            # stops (a cancel here would not last)
            raise JobConflictError(
                f"run {run.id} is waiting its turn in {run.study}, which trains it; stop "
                "the study instead (its Cancel on the Studies page, or Ctrl-C where "
                "`flexrl study` or `flexrl search` runs)"
            )
        if job is not None or run.status == "queued":  # ours, or stranded by a crash
            self.store.set_status(run.id, "cancelled", "cancelled before it started")
            return "dequeued"
        if run.status == "running":
            raise JobConflictError(
                f"run {run.id} is being trained by another process (pid {run.pid} on "
                f"{run.host}); stop it there (Ctrl-C keeps it resumable)"
            )
        raise JobConflictError(f"run {run.id} is {run.status}; there is nothing to cancel")

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until no job is queued or running; False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._lock:
            while self._jobs:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._changed.wait(left)
        return True

    def shutdown(self, timeout: float = 60.0) -> None:
        """Stop every job at its next episode boundary and mark it ``interrupted``; queued
        runs are marked ``interrupted`` too, so a later ``resume`` picks them up."""
        with self._lock:
            self._closed = True
            queued = [self._jobs.pop(r) for r in self._queue]
            self._queue.clear()
            running = list(self._jobs.values())
            for job in running:
                job.shutting_down = True
                job.stop.set()
        for job in queued:
            self._set_status_quietly(job.run_id, "interrupted", NEVER_STARTED_MESSAGE)
        deadline = time.monotonic() + timeout
        for job in running:
            if job.thread is not None:
                job.thread.join(max(0.0, deadline - time.monotonic()))
                if job.thread.is_alive():
                    # A daemon thread dies with the process; the run stays `running` with
                    # this pid, and the next store to open marks it interrupted.
                    log.warning("run %s did not stop within %.0f s", job.run_id, timeout)
        self.store.close()

    # -- threads --------------------------------------------------------------------------
    def _dispatch(self) -> None:
        """Start queued jobs, first come first served, while slots and memory are free
        (caller holds the lock). A job always starts when nothing runs: it fits alone."""
        active = [j for j in self._jobs.values() if j.state == "running"]
        running, used = len(active), sum(j.memory for j in active)
        while self._queue and running < self.max_jobs and not self._closed:
            job = self._jobs[self._queue[0]]
            if running and used + job.memory > self.memory_budget:
                break  # wait for memory rather than overcommit (or overtake)
            self._queue.popleft()
            used += job.memory
            job.state = "running"
            job.thread = threading.Thread(
                target=self._work, args=(job,), name=f"flexrl-job-{job.run_id}", daemon=True
            )
            job.thread.start()
            running += 1
        self._changed.notify_all()

    def _work(self, job: Job) -> None:
        try:
            run = self.store.get_run(job.run_id)
            # The server's thread cap, whatever the run asked for: torch's setting is
            # process-wide, and the API and viewer share this process.
            config = run.experiment_config().with_overrides(torch_threads=self.torch_threads)
            if not job.stop.is_set():
                train(config, data_dir=self.data_dir, run_id=job.run_id, stop=job.stop)
            elif not job.shutting_down:  # cancelled between dispatch and the first episode
                self._set_status_quietly(job.run_id, "cancelled", "cancelled before it started")
        except UnknownRunError:
            log.info("run %s was deleted before it started", job.run_id)
        except CheckpointError as exc:  # no checkpoint to go on from: left as it was
            log.warning("run %s not resumed: %s", job.run_id, exc)
            self._set_status_quietly(job.run_id, "interrupted", str(exc))
        except Exception as exc:  # the job dies, never the server
            log.exception("run %s failed", job.run_id)
            self._mark_failed(job.run_id, exc)
        finally:
            if job.shutting_down:
                self._mark_interrupted(job.run_id)
            with self._lock:
                self._jobs.pop(job.run_id, None)
                self._dispatch()

    def _mark_failed(self, run_id: str, exc: Exception) -> None:
        """A run that failed before training started (e.g. CUDA asked for and gone) is
        still ``queued``: say why. One that started has its status from the loop."""
        try:
            run = self.store.get_run(run_id)
        except StoreError:
            return
        if run.status == "queued":
            self._set_status_quietly(run_id, "failed", f"{type(exc).__name__}: {exc}")

    def _mark_interrupted(self, run_id: str) -> None:
        try:
            run = self.store.get_run(run_id)
        except StoreError:
            return
        if run.status in ("cancelled", "queued", "running"):
            self._set_status_quietly(run_id, "interrupted", SHUTDOWN_MESSAGE)

    def _set_status_quietly(self, run_id: str, status: str, error: str) -> None:
        try:
            self.store.set_status(run_id, status, error)  # type: ignore[arg-type]
        except StoreError as exc:  # e.g. deleted meanwhile; shutdown must go on
            log.warning("could not mark run %s %s: %s", run_id, status, exc)


# -- progress -----------------------------------------------------------------------------
@dataclass
class _Seen:
    seq: int = 0
    started_at: float | None = None  # wall time of the newest `started` event
    start_episode: int = 0
    last_episode_at: float | None = None
    last_episode: int = -1


class ProgressTracker:
    """What each run's event log says about its pace, read incrementally (only events
    after the last one seen), so listing runs stays cheap however long they train."""

    def __init__(self, store: RunStore) -> None:
        self.store = store
        self._seen: dict[str, _Seen] = {}
        self._lock = threading.Lock()

    def update(self, run_id: str) -> _Seen:
        with self._lock:
            seen = self._seen.setdefault(run_id, _Seen())
            for ev in self.store.events_after(run_id, seen.seq):
                seen.seq = ev.seq
                if ev.kind == RunStarted.kind:
                    seen.started_at = ev.created_at
                    seen.start_episode = int(ev.data.get("start_episode", 0))
                    seen.last_episode_at, seen.last_episode = None, -1
                elif ev.kind == EpisodeEnd.kind:
                    seen.last_episode_at = ev.created_at
                    seen.last_episode = int(ev.data.get("episode", -1))
            return _Seen(**vars(seen))

    def last_seq(self, run_id: str) -> int:
        return self.update(run_id).seq

    def eta_s(self, run: RunRecord, now: float | None = None) -> float | None:
        """Seconds left at the pace since the run (re)started; None unless it is running
        and has finished an episode since."""
        if run.status != "running":
            return None
        seen = self.update(run.id)
        if seen.started_at is None or seen.last_episode_at is None:
            return None
        done = seen.last_episode + 1 - seen.start_episode
        if done <= 0:
            return None
        per_episode = (seen.last_episode_at - seen.started_at) / done
        left = per_episode * (run.episodes - seen.last_episode - 1)
        now = time.time() if now is None else now
        return max(0.0, left - (now - seen.last_episode_at))

    def forget(self, run_id: str) -> None:
        with self._lock:
            self._seen.pop(run_id, None)
