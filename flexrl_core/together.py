"""Train several runs as one batched learner set (issue 24 §2).

:func:`train_together` is :func:`flexrl_core.train` for runs whose networks and update
schedules are equal (:func:`flexrl_core.agents.shared.batch_key`), such as most variants of
the ``beyond-*`` studies: every run keeps its own tasks, replay memory, noise, curriculum,
rewards, evaluation, run record and checkpoints, while their learners are rows of one
network, so each step's action and each update is one batched computation for all of them
(:mod:`flexrl_core.agents.shared`). Each run trains in a thread of its own (its episode
loop is the same code as alone, ``trainers/ddpg.py``); the calling thread computes.

A run trained here stores the numbers it stores alone with the same seeds
(``tests/test_batched.py``), and its checkpoints have a run's own layout: it resumes alone
or in another group, and a run checkpointed alone resumes here.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.agents.shared import LaneAborted, LearnerRows, agents_sharing
from flexrl_core.config import ExperimentConfig
from flexrl_core.events import Evaluation, Event
from flexrl_core.resources import check_group_fits
from flexrl_core.runs import train_with
from flexrl_core.store import RunStore
from flexrl_core.trainers import RunnableTrainer
from flexrl_core.trainers.ddpg import DDPGTrainer
from flexrl_core.training import StopSignal, TrainResult


class _RowsTrainer(DDPGTrainer):
    """A run's trainer on its rows of a shared learner set: it meets the group before its
    first episode, so that all start alike (same episode, all exact or none)."""

    def __init__(self, config: ExperimentConfig, agent: DDPGAgent, rows: LearnerRows) -> None:
        super().__init__(config, agent)
        self.rows = rows

    def run(
        self,
        emit: Callable[[Event], None],
        stop: StopSignal | None = None,
        after_episode: Callable[[Any, Evaluation | None], None] | None = None,
    ) -> TrainResult:
        self.rows.start(self.episode, self.resumes_exactly)
        return super().run(emit, stop, after_episode)


def train_together(
    configs: Sequence[ExperimentConfig | None],
    *,
    data_dir: str | Path | None = None,
    run_ids: Sequence[str | None] | None = None,
    names: Sequence[str | None] | None = None,
    study: str | None = None,
    stops: Sequence[StopSignal | None] | None = None,
    on_events: Sequence[Callable[[Event], None] | None] | None = None,
    checkpoint_every: int = 1,
    keep_resume: int = 1,
    memory_budget: int | None = None,
) -> list[TrainResult]:
    """Train the runs of ``configs`` (or of ``run_ids``, stored in ``data_dir``) together,
    as :func:`flexrl_core.train` trains one; the per-run arguments are lists in the same
    order. Returns each run's :class:`TrainResult`.

    A run that ends (finished, diverged, failed) leaves the group and the others go on.
    The runs must start at the same episode (all fresh, or all resumed from the same
    episode). Ctrl-C stops all of them, each left ``interrupted`` and resumable. If a run
    fails, the others train to their end first; then its error is raised. Runs that would
    not fit the memory together are refused before anything is allocated or stored
    (:class:`~flexrl_core.resources.GroupTooLargeError`)."""
    n = len(configs)
    run_ids = list(run_ids) if run_ids is not None else [None] * n
    names = list(names) if names is not None else [None] * n
    stops = list(stops) if stops is not None else [None] * n
    on_events = list(on_events) if on_events is not None else [None] * n
    for what, seq in (("run_ids", run_ids), ("names", names), ("stops", stops)):
        if len(seq) != n:
            raise ValueError(f"train_together(): {what} has {len(seq)} entries for {n} runs")
    if len(on_events) != n:
        raise ValueError(f"train_together(): on_events has {len(on_events)} entries for {n} runs")
    resolved = _configs(configs, run_ids, data_dir)
    check_group_fits(resolved, memory_budget)  # before anything is allocated or stored
    agents, lockstep = agents_sharing(resolved)
    trainers = [
        _RowsTrainer(c, agent, agent.learners)  # type: ignore[arg-type]
        for c, agent in zip(resolved, agents, strict=True)
    ]
    results: list[TrainResult | None] = [None] * n
    errors: list[BaseException | None] = [None] * n

    def lane(i: int) -> None:
        def build(config: ExperimentConfig) -> RunnableTrainer:
            if config != resolved[i]:
                raise ValueError(f"run {i}: the config differs from the one its learners have")
            return trainers[i]

        try:
            result = train_with(
                build,
                resolved[i],
                data_dir=data_dir,
                on_event=on_events[i],
                stop=stops[i],
                run_id=run_ids[i],
                name=names[i],
                study=study,
                checkpoint_every=checkpoint_every,
                keep_resume=keep_resume,
                memory_budget=memory_budget,
            )
            # the run's own agent with its rows as they are now (the group computes
            # nothing until this run has left, so they are its final weights)
            result.agent = _own_agent(trainers[i])
            results[i] = result
        except BaseException as exc:  # recorded; raised in the calling thread at the end
            errors[i] = exc
        finally:
            lockstep.leave(i)

    threads = [
        threading.Thread(target=lane, args=(i,), name=f"flexrl-run-{i}", daemon=True)
        for i in range(n)
    ]
    for t in threads:
        t.start()
    try:
        lockstep.serve()
    except BaseException as exc:  # Ctrl-C, or a shared computation that failed
        lockstep.abort(exc)
        for t in threads:
            t.join()
        raise
    for t in threads:
        t.join()
    for error in errors:
        if error is not None and not isinstance(error, LaneAborted):
            raise error
    done: list[TrainResult] = []
    for i, r in enumerate(results):
        if r is None:
            raise RuntimeError(f"run {i} of the group ended without a result")
        done.append(r)
    return done


def _own_agent(trainer: DDPGTrainer) -> DDPGAgent:
    """A standalone agent of ``trainer``'s run: its learners' rows copied out of the
    shared set, its stage set, as ``train`` hands back a run's agent."""
    shared = trainer.agent
    agent = DDPGAgent(trainer.config, device=shared.device)
    agent.learners.load_state_dict(shared.learners.state_dict())
    agent.set_stage(shared.stage)
    return agent


def _configs(
    configs: Sequence[ExperimentConfig | None],
    run_ids: Sequence[str | None],
    data_dir: str | Path | None,
) -> list[ExperimentConfig]:
    """Each run's config: the given one, or its stored run's."""
    out = []
    for i, (config, run_id) in enumerate(zip(configs, run_ids, strict=True)):
        if config is not None:
            out.append(config)
            continue
        if run_id is None or data_dir is None:
            raise TypeError(f"train_together(): run {i} needs a config, or a run_id and data_dir")
        with RunStore(data_dir) as store:
            out.append(store.get_run(run_id).experiment_config())
    return out


__all__ = ["train_together"]
