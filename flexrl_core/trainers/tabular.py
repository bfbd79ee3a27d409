"""Training the tabular learners (thesis §2-4-1, Examples 2.1-2.3) on a discrete task.

One episode: every experiment starts in its own random cell, acts ε-greedily and learns
online (SARSA, SARSA(λ), Q-learning) or from the whole episode (Monte Carlo control);
an experiment whose episode reached a terminal state waits for the others. Evaluation is
the thesis's: ``eval_starts`` episodes from the task's evaluation start (the maze's blue
square), with the ε-greedy policy at the current ε (``eval_policy = "behaviour"``,
Figs. 2-8, 2-11, 2-14) or the greedy one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from flexrl_core.agents.tabular import TabularAgent
from flexrl_core.config import TABULAR, ExperimentConfig
from flexrl_core.trainers.loop import EpisodeLoop
from flexrl_core.trainers.registry import register_algorithm


def _terminal(task: Any, n: int) -> np.ndarray:
    """(n,) True where an instance is in a terminal state (tasks without any: none)."""
    at_goal = getattr(task, "at_goal", None)
    return np.zeros(n, dtype=bool) if at_goal is None else np.asarray(at_goal)


class TabularTrainer(EpisodeLoop):
    def __init__(self, config: ExperimentConfig, agent: TabularAgent | None = None) -> None:
        super().__init__(config, agent or TabularAgent(config))

    def _draws(self, rngs: Sequence[np.random.Generator], n: int) -> np.ndarray:
        """(steps + 1, n, 2 + nA) uniforms for ε-greedy choices, each row block from its
        experiment's generator (experiment-major when n = E x starts)."""
        per = n // len(rngs)
        width = 2 + self.learners.n_actions
        blocks = [g.random((self.steps + 1, per, width)) for g in rngs]
        return np.concatenate(blocks, axis=1)

    def run_episode(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        L, E, cfg = self.learners, self.config.experiments, self.config
        eps = self.exploration(self.episode)
        u = self._draws(self.explore_rngs, E)
        s = L.index(self.task.reset(self.env_rngs))
        a = L.choose(s, eps, u[0])
        alive = ~_terminal(self.task, E)
        returns = np.zeros(E)
        comps = np.zeros((E, len(self.spec.reward_components)))
        history: list[tuple[np.ndarray, ...]] = []
        L.begin_episode()
        for t in range(self.steps):
            obs, reward, components = self.task.step((a + L.action_low).astype(np.float64)[:, None])
            s2 = L.index(obs)
            terminal = _terminal(self.task, E)
            a2 = L.choose(s2, eps, u[t + 1])
            if cfg.algorithm == "monte_carlo":
                history.append((s, a, reward, alive))
            else:
                L.td_update(s, a, reward, s2, a2, terminal, alive)
            returns += reward * alive
            comps += components * alive[:, None]
            alive = alive & ~terminal
            s, a = s2, a2
            if not alive.any():
                break
        if history:
            states, actions, rewards, alives = (np.stack(x) for x in zip(*history, strict=True))
            L.monte_carlo_update(states, actions, rewards, alives)
        return returns, comps, np.zeros(E)

    def evaluate(self, rngs: Sequence[np.random.Generator]) -> tuple[np.ndarray, np.ndarray]:
        L, E, task = self.learners, self.config.experiments, self.eval_task
        N = task.num_instances
        n = N // E
        eps = self.exploration(self.episode) if self.config.eval_policy == "behaviour" else 0.0
        u = self._draws(rngs, N)  # one generator per instance
        s = L.index(task.reset(rngs))
        rows = np.repeat(np.arange(E), n)
        returns = np.zeros(N)
        comps = np.zeros((N, len(self.spec.reward_components)))
        for t in range(self.steps):
            greedy = L.greedy(L.q[rows, s], u[t, :, 2:])
            random = np.minimum((u[t, :, 1] * L.n_actions).astype(np.int64), L.n_actions - 1)
            a = np.where(u[t, :, 0] < eps, random, greedy)
            obs, reward, components = task.step((a + L.action_low).astype(np.float64)[:, None])
            returns += reward  # the goal is absorbing with reward 0
            comps += components
            s = L.index(obs)
            if _terminal(task, N).all():
                break
        return returns.reshape(E, n), comps.reshape(E, n, -1)


register_algorithm(
    *TABULAR, trainer=TabularTrainer, agent=lambda config, device: TabularAgent(config)
)
