"""Gymnasium adapters: any registered task as a ``gymnasium.Env``, and curriculum masks.

The ecosystem bridge of the design: ``TaskEnv("two_cartpoles")`` is a one-instance task
behind the standard ``reset``/``step`` API (float32 observations, Box spaces from the task's
spec, episodes that end only by truncation at ``spec.episode_steps``), so other libraries'
agents can run on flexrl's tasks. ``CurriculumMaskWrapper`` applies a curriculum's state and
action masks to such an env exactly as flexible DDPG does (thesis Algorithm 3: masked
observations, masked actions) and lets a flexible MDP such as the Reacher rebuild itself at
each stage switch.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from gymnasium import spaces

from flexrl_core.tasks.base import Task, make_task


def _box(low: tuple[float, ...] | None, high: tuple[float, ...] | None, n: int) -> spaces.Box:
    lo = np.full(n, -np.inf) if low is None else np.asarray(low, dtype=np.float64)
    hi = np.full(n, np.inf) if high is None else np.asarray(high, dtype=np.float64)
    return spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)


class TaskEnv(gymnasium.Env):
    """One instance of a registered task as a gymnasium environment.

    ``reset(seed=s)`` reseeds the env's numpy ``Generator`` (``self.np_random``) and the task
    draws its start state from it; ``reset()`` without a seed continues that generator.
    ``step`` never terminates; it truncates after ``spec.episode_steps`` steps. ``info``
    carries ``reward_components`` (name -> value; they sum to the reward) and ``step``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"]}  # noqa: RUF012 (gymnasium's)

    def __init__(self, name: str, render_mode: str | None = None, **task_kwargs: Any) -> None:
        self.task: Task = make_task(name, 1, **task_kwargs)
        spec = self.task.spec
        if render_mode is not None:
            if render_mode not in self.metadata["render_modes"]:
                raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
            if not spec.uses_mujoco:
                raise ValueError(f"task {name!r} has no MuJoCo model to render")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / spec.control_timestep)}
        self.observation_space = _box(
            spec.observation_low, spec.observation_high, spec.n_observations
        )
        self.action_space = spaces.Box(
            np.asarray(spec.action_low, dtype=np.float32),
            np.asarray(spec.action_high, dtype=np.float32),
            dtype=np.float32,
        )
        self._low = np.asarray(spec.action_low)
        self._high = np.asarray(spec.action_high)
        self._t: int | None = None  # control steps into the episode; None before reset
        self._renderer: Any = None
        self._render_model: Any = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs = self.task.reset([self.np_random])
        self._t = 0
        return obs[0].astype(np.float32), {"step": 0}

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._t is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(1, -1), self._low, self._high)
        obs, reward, components = self.task.step(a)
        self._t += 1
        info = {
            "reward_components": dict(
                zip(self.task.spec.reward_components, components[0].tolist(), strict=True)
            ),
            "step": self._t,
        }
        ended = self.task.terminated()
        terminated = bool(ended is not None and ended[0])  # a crash, not the time limit
        truncated = not terminated and self._t >= self.task.spec.episode_steps
        return obs[0].astype(np.float32), float(reward[0]), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """An RGB frame of the current state from the model's first camera (``rgb_array``).

        Needs an OpenGL backend: on a headless machine set ``MUJOCO_GL=egl`` (or ``osmesa``)
        before importing mujoco.
        """
        if self.render_mode is None:
            return None
        import mujoco

        xml = self.task.model_xml()
        if self._render_model is None or self._render_model[0] != xml:  # new stage, new model
            model = mujoco.MjModel.from_xml_string(xml)
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = mujoco.Renderer(model, height=240, width=320)
            self._render_model = (xml, model, mujoco.MjData(model))
        _, model, data = self._render_model
        data.qpos[:] = self.task.qpos()[0]
        mujoco.mj_forward(model, data)  # replay from qpos, as the viewer does
        self._renderer.update_scene(data, camera=0 if model.ncam else -1)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()


class CurriculumMaskWrapper(gymnasium.Wrapper):
    """Applies a curriculum's masks (thesis eq. 6, Algorithm 3) to an env.

    Each ``reset`` starts the next episode of the curriculum (the first is episode 0; pass
    ``options={"episode": k}`` to jump to episode k, e.g. for evaluation): observations are
    multiplied by that episode's state mask and actions by its action mask before they reach
    the env. When the stage changes and the wrapped env is a :class:`TaskEnv`, the task's
    ``set_stage`` hook runs first, so a flexible MDP (the Reacher's one-link stage) rebuilds
    itself before the episode. ``info`` gains ``curriculum_stage`` (and, from ``reset``,
    ``curriculum_episode``; not from ``step``, whose info must repeat for a repeated seed).
    """

    def __init__(self, env: gymnasium.Env, curriculum: Any) -> None:
        super().__init__(env)
        spec = curriculum.spec
        n_obs = int(np.prod(env.observation_space.shape or ()))
        n_act = int(np.prod(env.action_space.shape or ()))
        if (n_obs, n_act) != (spec.n_observations, spec.n_actions):
            raise ValueError(
                f"curriculum for {spec.name!r} masks {spec.n_observations} observations and "
                f"{spec.n_actions} actions; the env has {n_obs} and {n_act}"
            )
        self.curriculum = curriculum
        self.episode = -1  # the first reset starts episode 0
        self.stage: int | None = None
        self.state_mask, self.action_mask = curriculum.masks(0)

    def _enter(self, episode: int) -> None:
        self.episode = episode
        stage = self.curriculum.stage(episode)
        self.state_mask, self.action_mask = self.curriculum.masks(episode)
        if stage != self.stage:
            task_env = self.env.unwrapped
            if isinstance(task_env, TaskEnv):
                task_env.task.set_stage(stage, self.state_mask, self.action_mask)
            self.stage = stage

    def _info(self, info: dict[str, Any], **extra: Any) -> dict[str, Any]:
        return {**info, "curriculum_stage": self.stage, **extra}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        options = dict(options or {})
        episode = options.pop("episode", self.episode + 1)
        self._enter(int(episode))
        obs, info = self.env.reset(seed=seed, options=options or None)
        return self._mask_obs(obs), self._info(info, curriculum_episode=self.episode)

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        masked = np.asarray(action) * self.action_mask.reshape(np.shape(action))
        obs, reward, terminated, truncated, info = self.env.step(masked.astype(np.float32))
        return self._mask_obs(obs), reward, terminated, truncated, self._info(info)

    def _mask_obs(self, obs: np.ndarray) -> np.ndarray:
        return (np.asarray(obs) * self.state_mask.reshape(np.shape(obs))).astype(np.float32)
