"""Imported policies (``flexrl import``, issue 38 §3) in the algorithm registry: no
trainer, and an agent built from the checkpoint's whole state, whose networks' shapes
live there rather than in the config."""

from __future__ import annotations

from typing import Any, NoReturn

import torch

from flexrl_core.agents.imported import ImportedAgent
from flexrl_core.config import ExperimentConfig
from flexrl_core.trainers.registry import register_algorithm

NOT_TRAINABLE = (
    "algorithm 'imported' holds a policy trained elsewhere (`flexrl import FILE --task "
    "NAME`); it is inspected, never trained"
)


def _no_trainer(config: ExperimentConfig) -> NoReturn:
    raise ValueError(NOT_TRAINABLE)


def _no_fresh_agent(config: ExperimentConfig, device: torch.device) -> NoReturn:
    raise ValueError("an imported policy's agent is built from its checkpoint")


def _load(config: ExperimentConfig, state: dict[str, Any], device: torch.device) -> ImportedAgent:
    return ImportedAgent(config, state, device)


register_algorithm("imported", trainer=_no_trainer, agent=_no_fresh_agent, load=_load)
