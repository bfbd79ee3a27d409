"""How a study trains its variants: a turn of one variant at a time, in this process or in
a pool of worker processes (issue 24 §2: use both cores).

A *turn* trains one variant's run up to a target episode (the run's end, or ``chunk``
episodes further with ``flexrl study --chunk``) and leaves it ``interrupted`` if it stopped
before the end. Exact resume (issue 24 §1) makes a run trained in turns equal, to the last
bit, to one trained in one go, whichever process trains each turn.

:class:`ProcessBackend` keeps ``workers`` processes busy, each training one variant at a
time; a variant is never in two turns at once, and the free worker takes the variant that
has the fewest episodes done, so a study stopped early has its variants level. Where the
variants outnumber the workers it trains in turns even without ``chunk``
(:func:`turn_length`: a tenth of what a run has left): in whole runs, three variants on two workers
took twice one run's time, the last alone beside an idle core; in turns, 1.5 times. Each run is
trained exactly as it would be alone (same config, same seeds, same torch threads): a study
on two workers stores the same numbers as on one (``tests/test_study_workers.py``).

Measured on the Xeon @ 2.00GHz (AVX-512, no BF16) of 16 December 2026, fig7 smoke-sized
(``benchmarks/study_parallel.py``, ``docs/benchmarks/study_parallel.json``): two processes
of one thread each against one process of two threads; the faster is ``flexrl study``'s
default (``default_workers``).

With ``flexrl study --batch`` the unit of a turn is a group of variants that can share one
learner set (:func:`plan_units`; :mod:`flexrl_core.together`), trained together in one
process; each run still stores what it stores alone (``tests/test_batched.py``).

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
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Protocol

from flexrl_core.config import ExperimentConfig, parse_config
from flexrl_core.events import EpisodeEnd, Event, RunStarted
from flexrl_core.progress import fmt_duration
from flexrl_core.store import RunStore
from flexrl_core.training import TrainResult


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
    stop = _stop(data_dir, run_id, config, chunk)
    on_event = stop.seen if stop is not None else None
    result = train(config, data_dir=data_dir, run_id=run_id, stop=stop, on_event=on_event)
    turn = _turn_ended(data_dir, variant, run_id, config, result, chunk, study_id)
    return TurnResult(*turn[:4], time.process_time() - cpu)


def train_unit_turn(
    data_dir: str | Path,
    variants: Sequence[str],
    configs: Sequence[ExperimentConfig],
    run_ids: Sequence[str],
    chunk: int | None,
    study_id: str,
) -> list[TurnResult]:
    """A turn of several variants trained together as one batched learner set
    (:func:`flexrl_core.together.train_together`, ``flexrl study --batch``); each run stores
    what it stores alone. Runs that cannot start together (one resumes exactly, another
    not) train alone in this turn instead, each from its latest checkpoint."""
    from flexrl_core.agents.shared import LockstepStartError
    from flexrl_core.together import train_together

    if len(variants) == 1:
        return [train_turn(data_dir, variants[0], configs[0], run_ids[0], chunk, study_id)]
    cpu = time.process_time()
    stops = [_stop(data_dir, r, c, chunk) for r, c in zip(run_ids, configs, strict=True)]
    try:
        results = train_together(
            list(configs),
            data_dir=data_dir,
            run_ids=list(run_ids),
            stops=stops,
            on_events=[s.seen if s is not None else None for s in stops],
        )
    except LockstepStartError:  # any other error of the group is a bug: raised
        return [
            train_turn(data_dir, v, c, r, chunk, study_id)
            for v, c, r in zip(variants, configs, run_ids, strict=True)
        ]
    share = (time.process_time() - cpu) / len(variants)  # one process trained them all
    return [
        TurnResult(*_turn_ended(data_dir, v, r, c, result, chunk, study_id)[:4], share)
        for v, c, r, result in zip(variants, configs, run_ids, results, strict=True)
    ]


def _stop(
    data_dir: str | Path, run_id: str, config: ExperimentConfig, chunk: int | None
) -> StopAfter | None:
    if chunk is None:
        return None
    return StopAfter(min(episodes_done(data_dir, run_id) + chunk, config.episodes))


def _turn_ended(
    data_dir: str | Path,
    variant: str,
    run_id: str,
    config: ExperimentConfig,
    result: TrainResult,
    chunk: int | None,
    study_id: str,
) -> tuple[str, str, int, bool]:
    """(variant, status, episodes, finished) of a turn; a run paused before its end is
    left ``interrupted`` with a message that says what continues it."""
    if chunk is None:
        return variant, result.status, result.episodes, True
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
    return variant, status, result.episodes, finished


class TurnRunner(Protocol):
    """What a backend needs of the study runner (``runner.StudyRunner``)."""

    data_dir: Path
    study_id: str
    chunk: int | None
    batch: bool
    log: Callable[[str], None]

    def variant_config(self, variant: str) -> ExperimentConfig: ...

    def run_id(self, variant: str) -> str: ...

    def turn_done(self, cpu_s: float) -> None: ...


Unit = list[str]  # variants trained in one turn together (one, unless the study batches)


def plan_units(runner: TurnRunner, todo: list[str], workers: int = 1) -> list[Unit]:
    """The variants of ``todo`` as units of training. Without ``runner.batch``, one variant
    each. With it, DDPG variants of equal :func:`~flexrl_core.agents.shared.batch_key`
    that have trained equally far share a unit (one batched learner set), and a unit is cut
    into pieces of at most a worker's share of the variants (``ceil(len(todo) /
    workers)``): a unit of 7 variants beside 3 single ones would leave one of two workers
    idle for most of the turn (measured: 0.8x the unbatched study at 5 seeds)."""
    if not runner.batch or not todo:
        return [[v] for v in todo]
    from flexrl_core.agents.shared import batch_key

    groups: dict[tuple[Any, ...], Unit] = {}
    for v in todo:
        config = runner.variant_config(v)
        batchable = config.algorithm in ("ddpg", "decentralized")
        key = (batch_key(config), _done(runner, v)) if batchable else (v,)
        groups.setdefault(key, []).append(v)
    share = -(-len(todo) // max(1, workers))  # ceil
    units = []
    for unit in groups.values():
        pieces = -(-len(unit) // share)
        size = -(-len(unit) // pieces)  # pieces of equal size, the last maybe smaller
        units += [unit[k : k + size] for k in range(0, len(unit), size)]
    return units


def run_turns_here(runner: TurnRunner, todo: list[str]) -> float:
    """Every turn in this process, the units in turn; returns the CPU time spent."""
    cpu = 0.0
    pending = plan_units(runner, todo)
    while pending:
        for unit in list(pending):
            for turn in _turn(runner, unit):
                cpu += turn.cpu_s
                runner.turn_done(turn.cpu_s)
                if turn.finished:
                    unit.remove(turn.variant)
            if not unit:
                pending.remove(unit)
    return cpu


def _turn(runner: TurnRunner, unit: Unit) -> list[TurnResult]:
    runner.log(f"{runner.study_id}: training {_unit_label(runner, unit, runner.chunk)}")
    turns = train_unit_turn(
        runner.data_dir,
        unit,
        [runner.variant_config(v) for v in unit],
        [runner.run_id(v) for v in unit],
        runner.chunk,
        runner.study_id,
    )
    for turn in turns:
        if turn.finished:
            runner.log(_ended(runner, turn))
    return turns


def _unit_label(runner: TurnRunner, unit: Unit, chunk: int | None) -> str:
    """``flexible (ab12cd34) to 40``, or ``a (..), b (..) to 40 together``."""
    runs = ", ".join(f"{v} ({runner.run_id(v)})" for v in unit)
    target = min(_target(runner, v, runner.variant_config(v), chunk) for v in unit)
    return f"{runs} to {target}" + (" together" if len(unit) > 1 else "")


def _ended(runner: TurnRunner, turn: TurnResult) -> str:
    return f"{runner.study_id}: {turn.variant} {turn.status} after {turn.episodes}"


def _done(runner: TurnRunner, variant: str) -> int:
    return episodes_done(runner.data_dir, runner.run_id(variant))


def _target(runner: TurnRunner, variant: str, config: ExperimentConfig, chunk: int | None) -> int:
    if chunk is None:
        return config.episodes
    return min(_done(runner, variant) + chunk, config.episodes)


TURNS_PER_RUN = 10
"""With more units than workers, a run trains in turns of a tenth of what it has left
(:func:`turn_length`)."""


def turn_length(runner: TurnRunner, units: Sequence[Unit], workers: int) -> int | None:
    """The episodes of a turn on ``workers`` processes: the study's ``chunk`` if it set one;
    else, when its units outnumber the workers, a tenth of the most episodes a unit's run has
    left (at least 1); else ``None``, each run to its end in one turn.

    Whole runs leave cores idle when the units do not share out evenly: three variants on
    two workers train two at once, then the third alone, 2x one run's time instead of 1.5x.
    In turns the free worker takes the variant with the fewest episodes done, so every
    worker trains until the study's last turn, and its variants stay level. Turns are
    exact resumes: the numbers are those of one go (``tests/test_study_workers.py``)."""
    if runner.chunk is not None or len(units) <= workers:
        return runner.chunk
    left = max(runner.variant_config(v).episodes - _done(runner, v) for u in units for v in u)
    return max(1, -(-left // TURNS_PER_RUN))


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
    data_dir: str,
    variants: list[str],
    configs: list[dict[str, Any]],
    run_ids: list[str],
    chunk: int | None,
    sid: str,
) -> list[TurnResult]:
    parsed = [parse_config(c) for c in configs]
    return train_unit_turn(data_dir, variants, parsed, run_ids, chunk, sid)


PROGRESS_EVERY_S = 600.0
"""How often a study on workers logs where its training variants stand (a turn of a run at
the thesis's horizon lasts hours, and its workers print nothing)."""


class Progress:
    """Where each variant in training stands, with its rate since its turn began in this
    session and the time its run still needs at that rate (from the store, every run's
    truth; read only when a line is due). ``share``: the part of the time a variant trains
    (in turns, units among fewer workers: workers / units), which stretches that time."""

    def __init__(self, runner: TurnRunner, share: float = 1.0) -> None:
        self.runner = runner
        self.share = share
        self.since: dict[str, tuple[float, int]] = {}  # variant -> (monotonic, episodes)

    def started(self, unit: Unit) -> None:
        for v in unit:
            self.since[v] = (time.monotonic(), _done(self.runner, v))

    def line(self, training: Sequence[str]) -> str:
        parts = []
        for v in training:
            done, total = _done(self.runner, v), self.runner.variant_config(v).episodes
            t0, d0 = self.since[v]
            part = f"{v} {done}/{total}"
            if done > d0:
                rate = (done - d0) / (time.monotonic() - t0) * 60
                left = fmt_duration((total - done) / rate * 60 / self.share)
                part += f" ({rate:.{1 if rate < 10 else 0}f} episodes/min, {left} to go)"
            parts.append(part)
        return f"{self.runner.study_id}: " + ", ".join(parts)


class ProcessBackend:
    """Train a study's variants in ``workers`` processes, one variant per process at a time
    (see the module docstring). Every ``progress_every`` seconds it logs where the variants
    in training stand (:class:`Progress`)."""

    name = "processes"

    def __init__(
        self, workers: int, progress_every: float | None = None, balance: bool = True
    ) -> None:
        """``balance``: with more units than workers and no ``chunk``, train in turns
        (:func:`turn_length`); ``False``: each run to its end in one turn."""
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        progress_every = PROGRESS_EVERY_S if progress_every is None else progress_every
        if not progress_every > 0:
            raise ValueError(f"progress_every must be > 0 seconds, got {progress_every}")
        self.workers = workers
        self.progress_every = progress_every
        self.balance = balance
        self.cpu_s = 0.0  # the workers' CPU time, summed over their turns

    def __call__(self, runner: TurnRunner, todo: list[str]) -> None:
        units = plan_units(runner, todo, self.workers)
        n = min(self.workers, len(units))
        if n <= 1:
            self.cpu_s += run_turns_here(runner, todo)
            return
        chunk = turn_length(runner, units, n) if self.balance else runner.chunk
        if chunk != runner.chunk:
            runner.log(
                f"{runner.study_id}: {len(units)} to train on {n} workers: in turns of "
                f"{chunk} episode{'s' * (chunk != 1)}, so that no worker idles while "
                "another trains the last"
            )
        pending = {i: u for i, u in enumerate(units)}
        running: dict[Future[list[TurnResult]], int] = {}
        pool = ProcessPoolExecutor(
            max_workers=n,
            mp_context=get_context("spawn"),
            initializer=_worker_init,
            initargs=(os.getpid(),),
        )
        # in turns, each unit trains n / len(units) of the time: its time to go is longer
        progress = Progress(runner, n / len(units) if chunk is not None else 1.0)
        due = time.monotonic() + self.progress_every
        try:
            while pending:
                idle = sorted(set(pending) - set(running.values()))
                while idle and len(running) < n:
                    i = min(idle, key=lambda k: min(_done(runner, v) for v in pending[k]))
                    idle.remove(i)
                    running[self._submit(pool, runner, pending[i], chunk)] = i
                    progress.started(pending[i])
                done, _ = wait(
                    running, timeout=max(0.0, due - time.monotonic()), return_when=FIRST_COMPLETED
                )
                if time.monotonic() >= due:
                    runner.log(progress.line([v for i in running.values() for v in pending[i]]))
                    due = time.monotonic() + self.progress_every
                for future in done:
                    i = running.pop(future)
                    for turn in future.result():  # a turn that raised raises here
                        self.cpu_s += turn.cpu_s
                        runner.turn_done(turn.cpu_s)
                        if turn.finished:
                            pending[i].remove(turn.variant)
                            runner.log(_ended(runner, turn))
                    if not pending[i]:
                        del pending[i]
        except BaseException:
            # Ctrl-C reaches the workers too (one process group): each marks its run
            # interrupted; wait for them so that no run is left claimed by a live process.
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)

    def _submit(
        self, pool: ProcessPoolExecutor, runner: TurnRunner, unit: Unit, chunk: int | None
    ) -> Future[list[TurnResult]]:
        label = _unit_label(runner, unit, chunk)
        runner.log(f"{runner.study_id}: training {label} in a worker")
        return pool.submit(
            _worker_turn,
            str(runner.data_dir),
            list(unit),
            [runner.variant_config(v).model_dump(mode="json") for v in unit],
            [runner.run_id(v) for v in unit],
            chunk,
            runner.study_id,
        )


def usable_cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def default_workers(variants: int, threads: int | None = 1) -> int:
    """``flexrl study``'s default: as many workers as the cores this process may use hold
    runs of ``threads`` torch threads, at most one per variant (one thread each measured
    faster than one process with a thread per core; module docstring)."""
    return max(1, min(variants, usable_cores() // (threads or 1)))
