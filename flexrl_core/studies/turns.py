"""How a study trains its variants: a turn of one variant at a time, in this process or in
a pool of worker processes (issue 24 §2: use both cores).

A *turn* trains one variant's run up to a target episode (the run's end, or ``chunk``
episodes further with ``flexrl study --chunk``) and leaves it ``interrupted`` if it stopped
before the end. Exact resume (issue 24 §1) makes a run trained in turns equal, to the last
bit, to one trained in one go, whichever process trains each turn.

:class:`ProcessBackend` keeps ``workers`` processes busy, each training one variant at a
time; a variant is never in two turns at once, and the free worker takes the variant that
has the fewest episodes done, so a study stopped early has its variants level. Each run is
trained exactly as it would be alone (same config, same seeds, same torch threads): a study
on two workers stores the same numbers as on one (``tests/test_study_workers.py``).

Measured on the Xeon @ 2.00GHz (AVX-512, no BF16) of 16 December 2026, fig7 smoke-sized
(``benchmarks/study_parallel.py``, ``docs/benchmarks/study_parallel.json``): two processes
of one thread each against one process of two threads; the faster is ``flexrl study``'s
default (``default_workers``).

Workers are spawned (a fresh interpreter: no torch state forked mid-use) and die with the
study process (``PR_SET_PDEATHSIG`` on Linux): a study killed with SIGKILL leaves no
orphan training on, and its runs, claimed by dead pids, are resumable.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Protocol

from flexrl_core.config import ExperimentConfig, parse_config
from flexrl_core.events import EpisodeEnd, Event, RunStarted
from flexrl_core.store import RunStore


class StopAfter:
    """A stop signal for :func:`flexrl_core.train`: set once ``target`` episodes are done
    (``seen`` is its ``on_event``)."""

    def __init__(self, target: int) -> None:
        self.target, self.done = target, 0

    def seen(self, event: Event) -> None:
        if isinstance(event, RunStarted):
            self.done = event.start_episode
        elif isinstance(event, EpisodeEnd):
            self.done = event.episode + 1

    def is_set(self) -> bool:
        return self.done >= self.target


@dataclass(frozen=True)
class TurnResult:
    variant: str
    status: str  # the run's status after the turn: finished, interrupted, failed, ...
    episodes: int
    finished: bool  # nothing left to train (done, failed or diverged)
    cpu_s: float  # CPU time of the process that trained the turn, during the turn


def episodes_done(data_dir: str | Path, run_id: str) -> int:
    with RunStore(data_dir) as store:
        return store.get_run(run_id).episodes_done


def train_turn(
    data_dir: str | Path,
    variant: str,
    config: ExperimentConfig,
    run_id: str,
    chunk: int | None,
    study_id: str,
) -> TurnResult:
    """Train ``variant``'s run ``chunk`` more episodes (``None``: to its end); a run paused
    before its end is left ``interrupted``, with a message that says what continues it."""
    from flexrl_core import train

    cpu = time.process_time()
    if chunk is None:
        result = train(config, data_dir=data_dir, run_id=run_id)
        return TurnResult(variant, result.status, result.episodes, True, time.process_time() - cpu)
    stop = StopAfter(min(episodes_done(data_dir, run_id) + chunk, config.episodes))
    result = train(config, data_dir=data_dir, run_id=run_id, stop=stop, on_event=stop.seen)
    finished = result.status != "cancelled" or result.episodes >= config.episodes
    if not finished:
        with RunStore(data_dir) as store:
            store.set_status(
                run_id,
                "interrupted",
                f"paused after {result.episodes} episodes by study {study_id}'s turns of "
                f"{chunk}; `flexrl study` continues it",
            )
    status = result.status if finished else "interrupted"
    return TurnResult(variant, status, result.episodes, finished, time.process_time() - cpu)


class TurnRunner(Protocol):
    """What a backend needs of the study runner (``runner.StudyRunner``)."""

    data_dir: Path
    study_id: str
    chunk: int | None
    log: Callable[[str], None]

    def variant_config(self, variant: str) -> ExperimentConfig: ...

    def run_id(self, variant: str) -> str: ...


def run_turns_here(runner: TurnRunner, todo: list[str]) -> float:
    """Every turn in this process, the variants in turn; returns the CPU time spent."""
    cpu = 0.0
    pending = list(todo)
    while pending:
        for variant in list(pending):
            turn = _turn(runner, variant)
            cpu += turn.cpu_s
            if turn.finished:
                pending.remove(variant)
    return cpu


def _turn(runner: TurnRunner, variant: str) -> TurnResult:
    run_id = runner.run_id(variant)
    config = runner.variant_config(variant)
    target = _target(runner, variant, config)
    runner.log(f"{runner.study_id}: training {variant} ({run_id}) to {target}")
    turn = train_turn(runner.data_dir, variant, config, run_id, runner.chunk, runner.study_id)
    if turn.finished:
        runner.log(_ended(runner, turn))
    return turn


def _ended(runner: TurnRunner, turn: TurnResult) -> str:
    return f"{runner.study_id}: {turn.variant} {turn.status} after {turn.episodes}"


def _done(runner: TurnRunner, variant: str) -> int:
    return episodes_done(runner.data_dir, runner.run_id(variant))


def _target(runner: TurnRunner, variant: str, config: ExperimentConfig) -> int:
    if runner.chunk is None:
        return config.episodes
    return min(_done(runner, variant) + runner.chunk, config.episodes)


# -- worker processes ---------------------------------------------------------------------
_PR_SET_PDEATHSIG = 1


def _worker_init(study_pid: int | None = None) -> None:
    """In each worker: die with the study process (Linux), so that a study killed with
    SIGKILL leaves no orphan training; elsewhere an orphan ends with its turn. A study
    killed while this worker started, before the death signal was armed, is caught by
    the parent check after it."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):  # no prctl: best effort only
            pass
        if study_pid is not None and os.getppid() != study_pid:
            os._exit(1)


def _worker_turn(
    data_dir: str, variant: str, config: dict[str, Any], run_id: str, chunk: int | None, sid: str
) -> TurnResult:
    return train_turn(data_dir, variant, parse_config(config), run_id, chunk, sid)


class ProcessBackend:
    """Train a study's variants in ``workers`` processes, one variant per process at a time
    (see the module docstring)."""

    name = "processes"

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self.cpu_s = 0.0  # the workers' CPU time, summed over their turns

    def __call__(self, runner: TurnRunner, todo: list[str]) -> None:
        n = min(self.workers, len(todo))
        if n <= 1:
            self.cpu_s += run_turns_here(runner, todo)
            return
        pending = set(todo)
        running: dict[Future[TurnResult], str] = {}
        pool = ProcessPoolExecutor(
            max_workers=n,
            mp_context=get_context("spawn"),
            initializer=_worker_init,
            initargs=(os.getpid(),),
        )
        try:
            while pending:
                idle = sorted(pending - set(running.values()))
                while idle and len(running) < n:
                    variant = min(idle, key=lambda v: _done(runner, v))
                    idle.remove(variant)
                    running[self._submit(pool, runner, variant)] = variant
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    variant = running.pop(future)
                    turn = future.result()  # a turn that raised raises here
                    self.cpu_s += turn.cpu_s
                    if turn.finished:
                        pending.discard(variant)
                        runner.log(_ended(runner, turn))
        except BaseException:
            # Ctrl-C reaches the workers too (one process group): each marks its run
            # interrupted; wait for them so that no run is left claimed by a live process.
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)

    def _submit(
        self, pool: ProcessPoolExecutor, runner: TurnRunner, variant: str
    ) -> Future[TurnResult]:
        config = runner.variant_config(variant)
        run_id = runner.run_id(variant)
        target = _target(runner, variant, config)
        runner.log(f"{runner.study_id}: training {variant} ({run_id}) to {target} in a worker")
        return pool.submit(
            _worker_turn,
            str(runner.data_dir),
            variant,
            config.model_dump(mode="json"),
            run_id,
            runner.chunk,
            runner.study_id,
        )


def usable_cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def default_workers(variants: int) -> int:
    """``flexrl study``'s default: one worker per core this process may use, at most one per
    variant (measured faster than one process with a thread per core; module docstring)."""
    return max(1, min(variants, usable_cores()))
