"""Shared MuJoCo plumbing for the task domains: many instances of one model, stepped fast.

The trainer steps E experiments (and E x 10 evaluation starts) together, so the per-step
Python work per instance is what matters: one compiled ``MjModel`` shared by all instances,
one ``MjData`` each, ``mujoco.mj_step`` called directly (no dm_control ``Physics`` wrapper
in the hot loop), state gathered into numpy arrays for vectorised observations and rewards.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import mujoco
import numpy as np

from flexrl_core.tasks.base import Task

if "DISPLAY" not in os.environ:
    # Headless: dm_control (imported lazily by the task domains for its models) would try
    # GLFW first and warn that X11 is missing; EGL renders offscreen where rendering is used.
    os.environ.setdefault("MUJOCO_GL", "egl")


class MujocoBatch:
    """``num_instances`` copies of one MuJoCo model: one shared ``MjModel``, one ``MjData`` each.

    The hot loop of every MuJoCo task here: set the controls, ``mj_step`` each instance and
    gather ``qpos``/``qvel`` into (N, nq)/(N, nv) arrays, so that the task computes
    observations and rewards with numpy over all instances at once. After ``step`` the
    position-derived fields of the ``MjData`` (``xpos``, ``xmat``) are one step stale, as
    after any ``mj_step``; the arrays here are not.
    """

    def __init__(self, xml: str, num_instances: int, n_substeps: int = 1) -> None:
        self.xml = xml
        # a private copy of a cached compile: compiling costs ~50 ms (dm_control's skybox
        # texture), copying a few; no two tasks share a mutable model
        self.model = copy.copy(_compile(xml))
        self.datas = [mujoco.MjData(self.model) for _ in range(num_instances)]
        self.n_substeps = n_substeps
        self.qpos = np.zeros((num_instances, self.model.nq))  # (N, nq)
        self.qvel = np.zeros((num_instances, self.model.nv))  # (N, nv)
        # the MjData arrays are views of its buffers, valid for its lifetime: fetching them
        # once saves an attribute lookup and a wrapper per array per instance per step
        self._views = [(d, d.ctrl, d.qpos, d.qvel) for d in self.datas]

    def set_state(self, i: int, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Start instance ``i`` afresh (time 0, controls 0, no warm start) at this state."""
        m, d = self.model, self.datas[i]
        mujoco.mj_resetData(m, d)
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        mujoco.mj_forward(m, d)  # derived fields valid at the start, as after dm_control's reset
        self.qpos[i] = d.qpos
        self.qvel[i] = d.qvel

    def step(self, ctrl: np.ndarray, only: np.ndarray | None = None) -> None:
        """Apply ``ctrl`` (N, nu) for ``n_substeps`` physics steps in every instance, or in
        those where the boolean mask ``only`` (N,) is set (the others stand still)."""
        m, n = self.model, self.n_substeps
        for i, (d, d_ctrl, d_qpos, d_qvel) in enumerate(self._views):
            if only is not None and not only[i]:
                continue
            d_ctrl[:] = ctrl[i]
            mujoco.mj_step(m, d, n)
            self.qpos[i] = d_qpos
            self.qvel[i] = d_qvel

    def body_positions(self) -> np.ndarray:
        """World positions of every body, (N, nbody, 3), from the current ``qpos``."""
        return body_positions([(self.model, d) for d in self.datas])


@lru_cache(maxsize=16)
def _compile(xml: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(xml)


def body_positions(instances: Sequence[tuple[Any, Any]]) -> np.ndarray:
    """World positions of every body, (N, nbody, 3), of (``MjModel``, ``MjData``) pairs from
    their current ``qpos`` (after a step ``xpos`` still holds the step's start): what a
    replay of ``qpos`` must reproduce. dm_control's ``Physics`` passes
    ``(physics.model.ptr, physics.data.ptr)``."""
    out = []
    for m, d in instances:
        mujoco.mj_kinematics(m, d)
        out.append(np.array(d.xpos))
    return np.stack(out)


def flatten_mjcf(xml: bytes | str, assets: dict[str, bytes]) -> str:
    """Resolve ``<include>``s so the MJCF loads with ``MjModel.from_xml_string`` alone."""
    text = xml.decode() if isinstance(xml, bytes) else xml
    return mujoco.MjSpec.from_string(text, include=assets).to_xml()


class MujocoTask(Task):
    """A task whose instances live in ``self._physics``, a :class:`MujocoBatch`: replay data
    (qpos, the model's MJCF, body positions) comes from there."""

    _physics: MujocoBatch

    def qpos(self) -> np.ndarray:
        return self._physics.qpos.copy()

    def model_xml(self) -> str:
        return self._physics.xml

    def body_positions(self) -> np.ndarray:
        """World positions of every body, (N, nbody, 3): what a replay must reproduce."""
        return self._physics.body_positions()
