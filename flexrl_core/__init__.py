"""flexrl: flexible curriculum learning for deep RL (flexible DDPG, Dorscheidt 2018).

The public API; everything else is importable from its module but may change::

    from flexrl_core import preset, train, load_agent

    result = train(preset("pendulum-quick"), data_dir="flexrl-data")
    agent = load_agent("flexrl-data", result.run_id)      # newest checkpoint
    actions = agent.act(states)                            # (E, N, S) -> (E, N, A)

Training and loading agents import torch: those names are loaded on first use, so that
``import flexrl_core`` (and with it every CLI command that only reads records) does not
pay for torch (about 2 s).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from flexrl_core.config import ExperimentConfig, load_config, parse_config
from flexrl_core.curriculum import Curriculum
from flexrl_core.presets import Preset, preset, presets
from flexrl_core.store import RunStore
from flexrl_core.tasks import make_task

_LAZY = {"load_agent": "flexrl_core.runs", "train": "flexrl_core.runs",
         "TrainResult": "flexrl_core.training"}  # fmt: skip

if TYPE_CHECKING:
    from flexrl_core.runs import load_agent, train
    from flexrl_core.training import TrainResult

__all__ = [
    "Curriculum",
    "ExperimentConfig",
    "Preset",
    "RunStore",
    "TrainResult",
    "load_agent",
    "load_config",
    "make_task",
    "parse_config",
    "preset",
    "presets",
    "train",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'flexrl_core' has no attribute {name!r}")
