"""The algorithm registry: which trainer trains, and which agent loads, each
``config.algorithm``. A learner is one module that calls :func:`register_algorithm` when
imported (as the tasks register themselves); :mod:`flexrl_core.trainers` imports them all.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from flexrl_core.config import ExperimentConfig


@dataclass(frozen=True)
class Algorithm:
    name: str
    trainer: Callable[[ExperimentConfig], Any]  # config -> a RunnableTrainer
    agent: Callable[[ExperimentConfig, torch.device], Any]  # what a checkpoint loads into
    # an agent built from a checkpoint's whole state, where its shapes live there and not
    # in the config (an imported policy); None: ``agent`` then ``learners.load_state_dict``
    load: Callable[[ExperimentConfig, dict[str, Any], torch.device], Any] | None = None


_ALGORITHMS: dict[str, Algorithm] = {}


def register_algorithm(
    *names: str,
    trainer: Callable[[ExperimentConfig], Any],
    agent: Callable[[ExperimentConfig, torch.device], Any],
    load: Callable[[ExperimentConfig, dict[str, Any], torch.device], Any] | None = None,
) -> None:
    """Register ``trainer`` and ``agent`` factories for each of ``names``."""
    for name in names:
        if name in _ALGORITHMS:
            raise ValueError(f"algorithm {name!r} is registered twice")
        _ALGORITHMS[name] = Algorithm(name, trainer, agent, load)


def algorithm(name: str) -> Algorithm:
    try:
        return _ALGORITHMS[name]
    except KeyError:
        known = ", ".join(sorted(_ALGORITHMS))
        raise ValueError(f"unknown algorithm {name!r}; registered: {known}") from None


def algorithm_names() -> list[str]:
    return sorted(_ALGORITHMS)
