"""Agents, one file per algorithm (see :mod:`.base`): batched learners and the
experiment-level agent over them."""

from flexrl_core.agents.base import learner_seed, resolve_device
from flexrl_core.agents.ddpg import DDPGAgent, DDPGLearners, LearnerLayout, UpdateMetrics

__all__ = [
    "DDPGAgent",
    "DDPGLearners",
    "LearnerLayout",
    "UpdateMetrics",
    "learner_seed",
    "resolve_device",
]
