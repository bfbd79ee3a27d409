"""Any Gymnasium environment by id (issue 38 §2): ``gym/<id>``, e.g. ``gym/Pendulum-v1``,
or ``gym/InvertedDoublePendulum-v5`` with gymnasium's MuJoCo environments.

Registered when first named (Gymnasium's registry is open: no list of ids to show). Each
instance is ``gymnasium.make(id).unwrapped``: the environment without its wrappers, so
that flexrl's trainer, not a ``TimeLimit``, ends an episode at ``spec.episode_steps`` (the
id's ``max_episode_steps``, else 1000). Entries are ``obs/<i>`` and ``act/<i>`` (a
Gymnasium space does not name its elements); the bounds are the spaces'. Both spaces must
be flat ``Box``es: flexrl's learners are continuous. An environment's own termination (the
double pendulum falling) is a true terminal (``Task.terminated``): the instance stands
absorbing, reward 0, until the next reset. A MuJoCo environment (``env.unwrapped.model``)
replays in the 3D viewer from its own MJCF; any other has no 3D model, as the viewer says.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from flexrl_core.tasks.base import StepResult, Task, TaskSpec, register, register_resolver

PREFIX = "gym/"
DEFAULT_EPISODE_STEPS = 1000


# Gymnasium's id grammar: [namespace/]name[-vN]. Its "module:id" form imports the module
# named before the colon: never from a name a user (or an HTTP client) types
_ID = re.compile(r"[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)?")


def _make(env_id: str) -> Any:
    import gymnasium

    if not _ID.fullmatch(env_id):
        raise ValueError(
            f"gym/{env_id}: not a Gymnasium id ([namespace/]name-vN: letters, digits, "
            "'_', '.', '-'; no 'module:' prefix)"
        )
    try:
        return gymnasium.make(env_id, disable_env_checker=True).unwrapped
    except Exception as exc:
        raise ValueError(f"gym/{env_id}: {type(exc).__name__}: {exc}") from None


def _box_bounds(space: Any, what: str, name: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    from gymnasium import spaces

    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise ValueError(
            f"{name}: its {what} space is {space}; flexrl needs a flat Box (continuous "
            "states and actions)"
        )
    return tuple(map(float, space.low)), tuple(map(float, space.high))


def spec_for(name: str, env: Any) -> TaskSpec:
    obs_low, obs_high = _box_bounds(env.observation_space, "observation", name)
    act_low, act_high = _box_bounds(env.action_space, "action", name)
    if not all(map(math.isfinite, act_low + act_high)):
        raise ValueError(f"{name}: its action space is unbounded; flexrl scales actions to it")
    import gymnasium

    steps = gymnasium.spec(name[len(PREFIX) :]).max_episode_steps  # the id's, not unwrapped's
    obs = tuple(f"obs/{i}" for i in range(len(obs_low)))
    act = tuple(f"act/{i}" for i in range(len(act_low)))
    mujoco_based = hasattr(env, "model") and hasattr(env, "data")
    return TaskSpec(
        name=name,
        description=f"Gymnasium {name[len(PREFIX) :]}, unwrapped",
        observation_names=obs,
        action_names=act,
        action_low=act_low,
        action_high=act_high,
        reward_components=("reward",),
        episode_steps=int(steps or DEFAULT_EPISODE_STEPS),
        control_timestep=float(getattr(env, "dt", 0.0) or 0.05),
        observation_low=obs_low,
        observation_high=obs_high,
        reward_range=(-math.inf, math.inf),
        uses_mujoco=mujoco_based,
        units=dict.fromkeys(obs + act, ""),
    )


class GymTask(Task):
    """``num_instances`` of one Gymnasium environment."""

    def __init__(self, num_instances: int = 1, spec: TaskSpec | None = None) -> None:
        assert spec is not None
        super().__init__(num_instances, spec)
        self.env_id = spec.name[len(PREFIX) :]
        self._envs = [_make(self.env_id) for _ in range(num_instances)]
        self._low, self._high = np.asarray(spec.action_low), np.asarray(spec.action_high)
        self._obs = np.zeros((num_instances, spec.n_observations))
        self._ended = np.zeros(num_instances, dtype=bool)

    def reset(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        self._check_rngs(rngs)
        for i, (env, rng) in enumerate(zip(self._envs, rngs, strict=True)):
            obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)))
            self._obs[i] = obs
        self._ended[:] = False
        return self._obs.copy()

    def step(self, actions: np.ndarray) -> StepResult:
        actions = np.minimum(np.maximum(actions, self._low), self._high)
        r = np.zeros(self.num_instances)
        for i, env in enumerate(self._envs):
            if self._ended[i]:
                continue  # absorbing after its own termination
            obs, reward, terminated, _, _ = env.step(actions[i].astype(env.action_space.dtype))
            self._obs[i], r[i] = obs, float(reward)
            self._ended[i] = bool(terminated)
        return StepResult(self._obs.copy(), r, r[:, None].copy())

    def terminated(self) -> np.ndarray:
        return self._ended.copy()

    def qpos(self) -> np.ndarray:
        if not self.spec.uses_mujoco:
            return np.zeros((self.num_instances, 0))
        return np.stack([np.asarray(env.data.qpos).copy() for env in self._envs])

    def body_positions(self) -> np.ndarray:
        """World positions of every body, (N, nbody, 3), from the current ``qpos``."""
        from flexrl_core.tasks.mujoco import body_positions

        return body_positions([(env.model, env.data) for env in self._envs])

    def model_xml(self) -> str | None:
        if not self.spec.uses_mujoco:
            return None
        return _model_xml(self._envs[0])


def _model_xml(env: Any) -> str | None:
    """The MJCF of a Gymnasium MuJoCo environment, from its model file, self-contained."""
    import mujoco

    path = getattr(env, "fullpath", None)
    if not path:
        return None
    return mujoco.MjSpec.from_file(str(path)).to_xml()


def _resolve(name: str) -> None:
    env = _make(name[len(PREFIX) :])
    try:
        spec = spec_for(name, env)
    finally:
        env.close()
    register(name, spec)(GymTask)


register_resolver(PREFIX, "any Gymnasium environment with Box spaces (gym/Pendulum-v1)", _resolve)
