"""Every algorithm's trainer, one file each, and the one dispatch from
``config.algorithm`` to a trainer and to the agent a checkpoint loads into (the registry,
:mod:`.registry`).

- :mod:`.ddpg`: normal, flexible and decentralized DDPG (thesis Algorithm 3);
- :mod:`.dqn`, :mod:`.mlac`, :mod:`.tabular`: chapter 2's learners, over the shared
  episode loop of :mod:`.loop`.

All of them run their episodes through :func:`flexrl_core.training.drive_episodes` and offer
the run store the same hooks (``run``, ``episode``, ``curriculum``, ``config``,
``state_dict``, ``load_state_dict``); every agent offers ``act`` / ``q_value`` on (E, N,
dim) arrays and ``learners.load_state_dict``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import torch

from flexrl_core.config import ExperimentConfig
from flexrl_core.curriculum import Curriculum
from flexrl_core.events import Evaluation, Event
from flexrl_core.trainers.registry import algorithm, algorithm_names, register_algorithm
from flexrl_core.training import StopSignal, TrainResult


class RunnableTrainer(Protocol):
    """What :mod:`flexrl_core.runs` needs of a trainer."""

    config: ExperimentConfig
    curriculum: Curriculum
    episode: int
    agent: Any

    def run(
        self,
        emit: Callable[[Event], None],
        stop: StopSignal | None = None,
        after_episode: Callable[[Any, Evaluation | None], None] | None = None,
    ) -> TrainResult: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def make_trainer(config: ExperimentConfig) -> RunnableTrainer:
    """A fresh trainer of ``config.algorithm``."""
    trainer: RunnableTrainer = algorithm(config.algorithm).trainer(config)
    return trainer


def make_agent(config: ExperimentConfig, device: torch.device) -> Any:
    """A fresh agent of ``config.algorithm`` (a checkpoint's ``learners`` load into it)."""
    return algorithm(config.algorithm).agent(config, device)


# Each learner's module registers itself when imported (``registry.register_algorithm``).
from flexrl_core.trainers import ddpg as ddpg  # noqa: E402
from flexrl_core.trainers import dqn, imported, mlac, tabular  # noqa: E402, F401

__all__ = [
    "RunnableTrainer",
    "algorithm",
    "algorithm_names",
    "make_agent",
    "make_trainer",
    "register_algorithm",
]
