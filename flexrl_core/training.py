"""The episode loop every algorithm's trainer runs through (:func:`drive_episodes`), and
what it hands back: :class:`TrainResult`, :class:`DivergedError`, :class:`StopSignal`.

The trainers themselves are in :mod:`flexrl_core.trainers`, one file per algorithm
(flexible DDPG, the thesis's Algorithm 3, in ``trainers/ddpg.py``). The loop emits typed
events (``flexrl_core.events``) and stops at the next episode boundary once ``stop`` is set.
It writes no files itself: where events go is the caller's business (the run store, the
CLI, the web dashboard).
"""

from __future__ import annotations

import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from flexrl_core.config import ExperimentConfig
from flexrl_core.events import (
    EpisodeEnd,
    Evaluation,
    Event,
    RunEnded,
    RunStarted,
)
from flexrl_core.faults import EnvironmentFaultError, environment_fault


class StopSignal(Protocol):
    def is_set(self) -> bool: ...


class DivergedError(RuntimeError):
    def __init__(self, episode: int, experiment: int, what: str) -> None:
        super().__init__(f"{what} became NaN/inf in episode {episode}, experiment {experiment}")
        self.episode, self.experiment = episode, experiment


@dataclass
class TrainResult:
    status: str
    episodes: int  # training episodes completed
    evaluations: list[Evaluation] = field(default_factory=list)
    episode_returns: list[list[float]] = field(default_factory=list)  # (episodes, E)
    agent: Any = None  # the trained experiment-level agent
    error: str = ""
    run_id: str | None = None  # the run in the store, when trained with data_dir

    def final_evaluation(self) -> Evaluation | None:
        return self.evaluations[-1] if self.evaluations else None


class EpisodeDriver(Protocol):
    """What :func:`drive_episodes` needs of a trainer (every one in
    :mod:`flexrl_core.trainers`)."""

    episode: int
    config: ExperimentConfig

    def eval_due(self, episode: int) -> bool: ...

    def evaluate_now(self, episode: int) -> Evaluation: ...


def drive_episodes(
    trainer: EpisodeDriver,
    agent: Any,
    started: RunStarted,
    play: Callable[[int], EpisodeEnd],
    emit: Callable[[Event], None],
    stop: StopSignal | None,
    after_episode: Callable[[Any, Evaluation | None], None] | None,
) -> TrainResult:
    """The one episode loop every learner runs through: ``play(episode)`` trains one
    episode and returns its :class:`EpisodeEnd`; this emits it, evaluates when due, counts,
    calls ``after_episode`` (the run store's checkpoint hook), honours ``stop`` between
    episodes, and ends the run with a :class:`RunEnded` (``diverged`` on a NaN, ``failed``
    and re-raised on any other error). A fault of the machine (a full disk, an I/O error:
    :mod:`flexrl_core.faults`) ends nothing: it is raised as :class:`EnvironmentFaultError`,
    and the caller leaves the run resumable."""
    result = TrainResult(status="finished", episodes=trainer.episode, agent=agent)
    emit(started)
    try:
        while trainer.episode < trainer.config.episodes:
            if stop is not None and stop.is_set():
                result.status = "cancelled"
                break
            ep = trainer.episode
            end = play(ep)
            emit(end)
            result.episode_returns.append(list(end.returns))
            evaluation = None
            if trainer.eval_due(ep):
                evaluation = trainer.evaluate_now(ep)
                result.evaluations.append(evaluation)
                emit(evaluation)
            trainer.episode = ep + 1
            result.episodes = trainer.episode
            if after_episode is not None:
                after_episode(trainer, evaluation)
    except DivergedError as exc:
        result.status, result.error = "diverged", str(exc)
        emit(RunEnded("diverged", trainer.episode, str(exc), exc.experiment))
        return result
    except Exception as exc:
        what = environment_fault(exc)
        if what is not None:  # the machine's fault, not the run's: it stays resumable
            raise EnvironmentFaultError(what, trainer.episode) from exc
        result.status = "failed"
        result.error = f"{type(exc).__name__}: {exc}"
        emit(RunEnded("failed", trainer.episode, result.error + "\n" + traceback.format_exc()))
        raise
    emit(RunEnded(result.status, trainer.episode))  # type: ignore[arg-type]
    return result
