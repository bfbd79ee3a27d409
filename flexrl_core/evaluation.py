"""The thesis's evaluation protocol and rollout recording.

Evaluation (thesis Fig. 7 and 8 captions, §9-2): every ``eval_interval`` episodes, each
experiment's deterministic policy (no noise) runs from ``eval_starts`` randomised start
states under the current stage; we record the mean return and the per-component returns.

A rollout records everything needed to plot it (thesis Figs. 4-1 to 4-8) and replay it in
the 3D viewer exactly (``qpos`` of every step, the stage's MJCF).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.tasks.base import Task


class EvalVisits(NamedTuple):
    """What an evaluation visited, per experiment and start: the observations the policy
    saw (unmasked, T + 1 of them), the actions it sent and the rewards it got."""

    states: np.ndarray  # (E, n, T + 1, S)
    actions: np.ndarray  # (E, n, T, A), the task's units
    rewards: np.ndarray  # (E, n, T)


class EvalResult(NamedTuple):
    returns: np.ndarray  # (E, n) undiscounted return per start
    components: np.ndarray  # (E, n, C)
    visits: EvalVisits | None = None  # with ``record=True``


def evaluate(
    agent: DDPGAgent,
    task: Task,
    rngs: list[np.random.Generator],
    steps: int,
    record: bool = False,
) -> EvalResult:
    """Run the deterministic policy on ``task``, which holds E x n instances (experiment-
    major: instances e*n .. e*n+n-1 belong to experiment e). ``record``: keep the visited
    states, actions and rewards too (the critic's calibration at every evaluation)."""
    E = agent.E
    n = task.num_instances // E
    state_mask = agent.stage_masks(agent.stage)[0]
    obs = task.reset(rngs)
    returns = np.zeros(task.num_instances)
    comps = np.zeros((task.num_instances, len(task.spec.reward_components)))
    seen: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for _ in range(steps):
        actions = agent.act((obs * state_mask).reshape(E, n, -1))  # (E, n, A)
        before = obs
        obs, reward, components = task.step(actions.reshape(E * n, -1).astype(np.float64))
        returns += reward
        comps += components
        if record:
            seen.append((before, actions, reward))
    visits = None
    if record:
        states = np.stack([s for s, _, _ in seen] + [obs], axis=1)  # (E*n, T + 1, S)
        visits = EvalVisits(
            states.reshape(E, n, steps + 1, -1),
            np.stack([a for _, a, _ in seen], axis=2),  # (E, n, T, A)
            np.stack([r for _, _, r in seen], axis=1).reshape(E, n, steps),
        )
    return EvalResult(returns.reshape(E, n), comps.reshape(E, n, -1), visits)


@dataclass(frozen=True)
class Rollout:
    """One deterministic episode of one experiment, named for plots and replay."""

    task: str
    experiment: int
    stage: int
    observation_names: list[str]
    action_names: list[str]
    reward_components: list[str]
    control_timestep: float
    states: np.ndarray  # (T + 1, S) unmasked observations
    actions: np.ndarray  # (T, A) sent to the task
    rewards: np.ndarray  # (T,)
    components: np.ndarray  # (T, C)
    qpos: np.ndarray  # (T + 1, nq)
    model_xml: str | None


def record_rollout(
    agent: DDPGAgent, task: Task, experiment: int, seed: int, steps: int | None = None
) -> Rollout:
    """Roll out experiment ``experiment``'s deterministic policy on a one-instance ``task``
    (already set to the agent's stage) from the start drawn with ``seed``."""
    if not 0 <= experiment < agent.E:
        raise ValueError(f"experiment must be in [0, {agent.E}), got {experiment}")
    if task.num_instances != 1:
        raise ValueError("record_rollout needs a one-instance task")
    steps = steps or agent.config.episode_length()
    spec = task.spec
    state_mask = agent.stage_masks(agent.stage)[0]
    obs = task.reset([np.random.default_rng(seed)])
    states, actions, rewards, comps, qpos = [obs[0]], [], [], [], [task.qpos()[0]]
    batch = np.zeros((agent.E, 1, spec.n_observations))
    for _ in range(steps):
        batch[experiment, 0] = obs[0] * state_mask
        a = agent.act(batch)[experiment]  # (1, A)
        obs, reward, comp = task.step(a.astype(np.float64))
        states.append(obs[0])
        actions.append(a[0])
        rewards.append(reward[0])
        comps.append(comp[0])
        qpos.append(task.qpos()[0])
    return Rollout(
        task=spec.name,
        experiment=experiment,
        stage=agent.stage,
        observation_names=list(spec.observation_names),
        action_names=list(spec.action_names),
        reward_components=list(spec.reward_components),
        control_timestep=spec.control_timestep,
        states=np.asarray(states),
        actions=np.asarray(actions),
        rewards=np.asarray(rewards),
        components=np.asarray(comps),
        qpos=np.asarray(qpos),
        model_xml=task.model_xml(),
    )


__all__ = ["EvalResult", "Rollout", "evaluate", "record_rollout"]
