"""Scripted teachers: fixed controllers for the actions a curriculum stage does not control.

Thesis §9 and ch. 11 recommend a 'teacher' for uncontrollable actions, "such that
exploration of the environment is possible" while the agent learns the other actions
(``ExperimentConfig.teacher = "scripted"``). A teacher maps the task's raw, unmasked
observation ``(N, S)`` to normalised actions ``(N, A)`` in [-1, 1] for *every* action; the
training loop uses only the entries the stage masks out. Teachers are registered per task
name, like the tasks themselves; a task without one cannot use ``teacher = "scripted"``.

A teacher is deliberately modest: it has to move the states its actions affect through
the interesting part of the state space, not to solve the task.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from flexrl_core.tasks.base import TaskSpec, task_spec

Teacher = Callable[[np.ndarray], np.ndarray]  # (N, S) raw observation -> (N, A) in [-1, 1]

_TEACHERS: dict[str, Callable[[TaskSpec], Teacher]] = {}


def register_teacher(task: str, factory: Callable[[TaskSpec], Teacher]) -> None:
    """Register ``factory(spec) -> teacher`` as the scripted teacher of ``task``."""
    _TEACHERS[task] = factory


def teacher_names() -> list[str]:
    """Tasks that have a scripted teacher."""
    return sorted(_TEACHERS)


def make_teacher(task: str) -> Teacher:
    try:
        factory = _TEACHERS[task]
    except KeyError:
        raise ValueError(
            f"task {task!r} has no scripted teacher; tasks with one: {', '.join(teacher_names())}"
        ) from None
    return factory(task_spec(task))


def _cartpoles_teacher(spec: TaskSpec) -> Teacher:
    """Energy pumping for every cart (Åström & Furuta 2000, "Swinging up a pendulum by
    energy control", Automatica): push the cart so that the pole's energy grows towards
    the upright's, plus a weak pull back to the rail's centre. It swings the poles up
    and over, which is what the states of a swing-up need to be visited; it does not
    balance them."""
    obs, act = spec.observation_names, spec.action_names
    carts = [a.rsplit("/", 1)[0] for a in act]
    idx = {
        name: np.array([obs.index(f"{c}/{name}") for c in carts])
        for name in ("x", "pole_cos", "pole_sin", "x_vel", "pole_ang_vel")
    }
    # ω²/(2 ω0²) + cos θ is 1 upright at rest; ω0² = g / l of dm_control's pole (l = 0.5 m
    # to its centre of mass is the scale that matters, not the exact value)
    omega0_sq = 9.81 / 0.5

    def teacher(observation: np.ndarray) -> np.ndarray:
        o = np.asarray(observation, dtype=np.float64)
        cos, omega = o[:, idx["pole_cos"]], o[:, idx["pole_ang_vel"]]
        x, x_vel = o[:, idx["x"]], o[:, idx["x_vel"]]
        energy = 0.5 * omega**2 / omega0_sq + cos  # (N, K); 1 at the upright
        pump = -2.0 * (1.0 - energy) * np.sign(omega * cos)
        return np.clip(pump - 0.5 * x - 0.2 * x_vel, -1.0, 1.0)  # (N, K)

    return teacher


for _name in ("cartpole", "two_cartpoles", "two_cartpoles_sparse"):
    register_teacher(_name, _cartpoles_teacher)
