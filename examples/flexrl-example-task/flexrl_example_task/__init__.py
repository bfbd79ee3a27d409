"""``example/point2d``: a point mass on a plane, to be brought to the origin.

A worked example of a flexrl task of one's own (the README's "Your own task"). Two sub-tasks,
one per axis, so that a curriculum can open x first and y later::

    [[curriculum]]
    start_episode = 0
    states = ["x/*"]
    actions = ["x/force"]
    [[curriculum]]
    start_episode = 20
    states = ["*"]
    actions = ["*"]

Importing this module registers the task (``pyproject.toml`` names it as the entry point).
"""

from __future__ import annotations

from collections.abc import Sequence
from importlib import resources

import numpy as np

from flexrl_core.tasks.base import StepResult, TaskSpec, register
from flexrl_core.tasks.mujoco import MujocoBatch, MujocoTask

XML = resources.files(__package__).joinpath("point2d.xml").read_text()

SPEC = TaskSpec(
    name="example/point2d",
    description="example plugin: a point mass on a plane, brought to the origin (its own MJCF)",
    observation_names=("x/pos", "x/vel", "y/pos", "y/vel"),
    action_names=("x/force", "y/force"),
    action_low=(-1.0, -1.0),
    action_high=(1.0, 1.0),
    reward_components=("x", "y"),
    episode_steps=200,
    control_timestep=0.02,
    subtasks={"x": ("x/*",), "y": ("y/*",)},
    units={
        "x/pos": "m",
        "x/vel": "m/s",
        "y/pos": "m",
        "y/vel": "m/s",
        "x/force": "normalised",
        "y/force": "normalised",
    },
)


@register("example/point2d", SPEC)
class Point2D(MujocoTask):
    """Reward per axis: 0.5 x (1 - min(1, |position| / 0.3)), so 1 at the origin."""

    spec = SPEC

    def __init__(self, num_instances: int = 1, spec: TaskSpec | None = None) -> None:
        super().__init__(num_instances, spec)
        self._physics = MujocoBatch(XML, num_instances, n_substeps=2)

    def observation(self) -> np.ndarray:
        q, v = self._physics.qpos, self._physics.qvel
        return np.stack([q[:, 0], v[:, 0], q[:, 1], v[:, 1]], axis=1)

    def reset(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        self._check_rngs(rngs)
        for i, rng in enumerate(rngs):
            self._physics.set_state(i, rng.uniform(-0.3, 0.3, size=2), np.zeros(2))
        return self.observation()

    def step(self, actions: np.ndarray) -> StepResult:
        self._physics.step(np.clip(actions, -1.0, 1.0))
        q = self._physics.qpos
        parts = 0.5 * (1.0 - np.minimum(1.0, np.abs(q) / 0.3))  # (N, 2): x, y
        return StepResult(self.observation(), parts.sum(axis=1), parts)
