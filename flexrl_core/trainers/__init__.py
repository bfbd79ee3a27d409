"""Which loop trains which algorithm: the one dispatch from ``config.algorithm`` to a
trainer and to the agent a checkpoint loads into.

DDPG (normal, flexible, decentralized) trains in :class:`flexrl_core.training.Trainer`;
chapter 2's learners in the loops of this package (:mod:`.loop`). Every trainer offers the
run store the same hooks (``run``, ``episode``, ``curriculum``, ``config``, ``state_dict``,
``load_state_dict``), and every agent ``act`` / ``q_value`` on (E, N, dim) arrays and
``learners.load_state_dict``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import torch

from flexrl_core.agents.agent import Agent
from flexrl_core.agents.dqn import DQNAgent
from flexrl_core.agents.mlac import MLACAgent
from flexrl_core.agents.tabular import TabularAgent
from flexrl_core.config import TABULAR, ExperimentConfig
from flexrl_core.curriculum import Curriculum
from flexrl_core.events import Evaluation, Event
from flexrl_core.training import StopSignal, Trainer, TrainResult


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
    if config.algorithm in TABULAR:
        from flexrl_core.trainers.tabular import TabularTrainer

        return TabularTrainer(config)
    if config.algorithm == "dqn":
        from flexrl_core.trainers.dqn import DQNTrainer

        return DQNTrainer(config)
    if config.algorithm == "mlac":
        from flexrl_core.trainers.mlac import MLACTrainer

        return MLACTrainer(config)
    return Trainer(config)


def make_agent(config: ExperimentConfig, device: torch.device) -> Any:
    """A fresh agent of ``config.algorithm`` (a checkpoint's ``learners`` load into it)."""
    if config.algorithm in TABULAR:
        return TabularAgent(config)
    if config.algorithm == "dqn":
        return DQNAgent(config, device=device)
    if config.algorithm == "mlac":
        return MLACAgent(config)
    return Agent(config, device=device)


__all__ = ["RunnableTrainer", "make_agent", "make_trainer"]
