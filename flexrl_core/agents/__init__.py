"""Agents: batched DDPG learners and the experiment-level agent over them."""

from flexrl_core.agents.agent import Agent, resolve_device
from flexrl_core.agents.ddpg import DDPGLearners, LearnerLayout, UpdateMetrics

__all__ = ["Agent", "DDPGLearners", "LearnerLayout", "UpdateMetrics", "resolve_device"]
