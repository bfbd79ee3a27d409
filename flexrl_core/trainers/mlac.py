"""Training MLAC (thesis Alg. 8, Example 2.5): online, one update per step, Gaussian
exploration A = π(S') + N(0, σ²) with σ = ``ou_sigma`` (normalised units) multiplied by
``exploration_decay`` after every episode (Table A-5: 0.999). Evaluation from the task's
evaluation start (the pendulum at rest), with the exploration of the moment when
``eval_policy = "behaviour"`` (Fig. 2-21), else the deterministic π.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from flexrl_core.agents.mlac import MLACAgent
from flexrl_core.config import ExperimentConfig
from flexrl_core.trainers.loop import EpisodeLoop
from flexrl_core.trainers.registry import register_algorithm


class MLACTrainer(EpisodeLoop):
    def __init__(self, config: ExperimentConfig, agent: MLACAgent | None = None) -> None:
        super().__init__(config, agent or MLACAgent(config))

    def initial_exploration(self) -> float:
        return self.config.ou_sigma

    def _actions(self, obs: np.ndarray, sigma: float, noise: np.ndarray, n: int) -> np.ndarray:
        E = self.config.experiments
        phi, _ = self.learners.features(obs.reshape(E, n, -1))
        a = self.learners.policy(phi).reshape(-1)
        return np.clip(a + sigma * noise, -1.0, 1.0)  # type: ignore[no-any-return]

    def run_episode(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        E, L, u_max = self.config.experiments, self.learners, self.agent.u_max
        sigma = self.exploration(self.episode)
        noise = np.stack([g.standard_normal(self.steps) for g in self.explore_rngs], axis=1)
        obs = self.task.reset(self.env_rngs)
        returns = np.zeros(E)
        comps = np.zeros((E, len(self.spec.reward_components)))
        td = np.zeros(E)
        L.begin_episode()
        for t in range(self.steps):
            a = self._actions(obs, sigma, noise[t], 1)
            nxt, reward, components = self.task.step((a * u_max)[:, None])
            td += L.update(obs, a, reward, nxt)
            returns += reward
            comps += components
            obs = nxt
        return returns, comps, td / self.steps

    def evaluate(self, rngs: Sequence[np.random.Generator]) -> tuple[np.ndarray, np.ndarray]:
        E, task, u_max = self.config.experiments, self.eval_task, self.agent.u_max
        n = task.num_instances // E
        behaviour = self.config.eval_policy == "behaviour"
        sigma = self.exploration(self.episode) if behaviour else 0.0
        noise = np.stack([g.standard_normal(self.steps) for g in rngs], axis=1)
        obs = task.reset(rngs)
        returns = np.zeros(task.num_instances)
        comps = np.zeros((task.num_instances, len(self.spec.reward_components)))
        for t in range(self.steps):
            a = self._actions(obs, sigma, noise[t], n)
            obs, reward, components = task.step((a * u_max)[:, None])
            returns += reward
            comps += components
        return returns.reshape(E, n), comps.reshape(E, n, -1)


register_algorithm("mlac", trainer=MLACTrainer, agent=lambda config, device: MLACAgent(config))
