"""flexrl: flexible curriculum learning for deep RL (flexible DDPG, Dorscheidt 2018).

The public API; everything else is importable from its module but may change::

    from flexrl_core import preset, train, load_agent

    result = train(preset("pendulum-quick"), data_dir="flexrl-data")
    agent = load_agent("flexrl-data", result.run_id)      # newest checkpoint
    actions = agent.act(states)                            # (E, N, S) -> (E, N, A)
"""

from flexrl_core.config import ExperimentConfig, load_config, parse_config
from flexrl_core.curriculum import Curriculum
from flexrl_core.presets import Preset, preset, presets
from flexrl_core.runs import load_agent, train
from flexrl_core.store import RunStore
from flexrl_core.tasks import make_task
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
