"""dm_control's own reacher (``suite.reacher.easy``), unchanged, behind flexrl's task contract.

A reference task, not one of the thesis's: it isolates whether a learning problem on the
flexible Reacher (``reacher.py``) lies in that task or in the agent (issue 10). Each
instance is a real ``dm_control.rl.control.Environment`` built by ``suite.reacher.easy``:
its MJCF (links 0.12 m and 0.1 m, gear 0.05, damping 0.01, 0.02 s step), its start
distribution (``randomize_limited_and_rotational_joints``, target radius U[0.05, 0.20] m),
its sparse reward (1 while the finger touches the 5 cm target, else 0) and its 1000-step
(20 s) episodes. Only the plumbing is ours: the observation is dm_control's ``position``,
``to_target`` and ``velocity`` concatenated, and each reset seeds dm_control's
``RandomState`` from the instance's ``numpy.random.Generator``.

The stepping goes through dm_control's wrappers, so it is several times slower than the
MuJoCo tasks here; ``qpos`` holds the arm only (the target is a model constant in
dm_control, so a replay from ``qpos`` alone does not put the target in place). No
curriculum changes this MDP (``set_stage`` is the base no-op).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from flexrl_core.tasks.base import StepResult, Task, TaskSpec, register
from flexrl_core.tasks.mujoco import body_positions, flatten_mjcf

_SPEC = TaskSpec(
    name="dmc_reacher_easy",
    description="dm_control's own reacher-easy (suite.reacher.easy), a reference for issue 10",
    observation_names=(
        "shoulder/angle",
        "wrist/angle",
        "finger/to_target_x",
        "finger/to_target_y",
        "shoulder/ang_vel",
        "wrist/ang_vel",
    ),
    action_names=("shoulder/torque", "wrist/torque"),
    action_low=(-1.0, -1.0),
    action_high=(1.0, 1.0),
    reward_components=("target",),
    episode_steps=1000,  # dm_control: 20 s time limit at a 0.02 s control step
    control_timestep=0.02,
    # the shoulder is unlimited (its angle winds up) and the wrist's ±160° limit is soft;
    # the finger is within 0.22 m of the centre and the target within 0.20 m, so each
    # offset is within ±0.42 m
    observation_low=(-np.inf, -np.inf, -0.42, -0.42, -np.inf, -np.inf),
    observation_high=(np.inf, np.inf, 0.42, 0.42, np.inf, np.inf),
    units={
        "shoulder/angle": "rad",
        "wrist/angle": "rad",
        "finger/to_target_x": "m",
        "finger/to_target_y": "m",
        "shoulder/ang_vel": "rad/s",
        "wrist/ang_vel": "rad/s",
        "shoulder/torque": "normalised",  # × dm_control's gear 0.05 N·m
        "wrist/torque": "normalised",
    },
)


@register("dmc_reacher_easy", _SPEC)
class DmcReacher(Task):
    """``num_instances`` dm_control reacher-easy environments."""

    spec = _SPEC

    def __init__(self, num_instances: int = 1, spec: TaskSpec | None = None) -> None:
        super().__init__(num_instances, spec)
        from dm_control.suite import reacher  # lazily, see cartpole._dm_control_cartpole

        # no time limit inside dm_control: episodes end where the trainer stops stepping
        # (``spec.episode_steps`` = dm_control's 1000 unless a config overrides it), and a
        # dm_control environment would otherwise restart itself on the step after its last
        self._envs = [reacher.easy(time_limit=float("inf")) for _ in range(num_instances)]
        model, assets = reacher.get_model_and_assets()
        self._xml = flatten_mjcf(model, assets)
        self._needs_reset = True

    @staticmethod
    def _observation(timestep: Any) -> np.ndarray:
        o = timestep.observation
        return np.concatenate([o["position"], o["to_target"], o["velocity"]])

    def reset(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        self._check_rngs(rngs)
        obs = []
        for env, rng in zip(self._envs, rngs, strict=True):
            # dm_control draws the start from its task's RandomState: seed it from ours
            env.task._random = np.random.RandomState(int(rng.integers(2**31 - 1)))
            obs.append(self._observation(env.reset()))
        self._needs_reset = False
        return np.stack(obs)

    def step(self, actions: np.ndarray) -> StepResult:
        if self._needs_reset:
            raise RuntimeError("dmc_reacher_easy: reset() is needed after construction")
        actions = np.clip(actions, -1.0, 1.0)
        obs, reward = [], []
        for env, a in zip(self._envs, actions, strict=True):
            timestep = env.step(a)
            obs.append(self._observation(timestep))
            reward.append(timestep.reward)
        r = np.asarray(reward, dtype=np.float64)
        return StepResult(np.stack(obs), r, r[:, None].copy())

    def qpos(self) -> np.ndarray:
        return np.stack([env.physics.data.qpos.copy() for env in self._envs])

    def body_positions(self) -> np.ndarray:
        """World positions of every body, (N, nbody, 3), from the current ``qpos``."""
        return body_positions([(e.physics.model.ptr, e.physics.data.ptr) for e in self._envs])

    def model_xml(self) -> str:
        return self._xml
