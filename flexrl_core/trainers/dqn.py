"""Training DQN (thesis Alg. 7, Example 2.4): ε-greedy over the discrete torques, every
transition into each experiment's replay memory, one update per step once a minibatch is
there; ε multiplied by ``exploration_decay`` after each episode (Table A-4: 0.98).
Evaluation: ``eval_starts`` episodes from the task's evaluation start (the pendulum at
rest), ε-greedy at the current ε with ``eval_policy = "behaviour"`` (Fig. 2-18).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from flexrl_core.agents.base import resolve_device
from flexrl_core.agents.dqn import DQNAgent
from flexrl_core.config import ExperimentConfig
from flexrl_core.replay import ReplayMemory
from flexrl_core.trainers.loop import EpisodeLoop
from flexrl_core.trainers.registry import register_algorithm

_REPLAY = 4  # generator stream, as flexrl_core.training's


class DQNTrainer(EpisodeLoop):
    def __init__(self, config: ExperimentConfig, agent: DQNAgent | None = None) -> None:
        if config.torch_threads:
            torch.set_num_threads(config.torch_threads)
        super().__init__(config, agent or DQNAgent(config, resolve_device(config.device)))
        E, dev = config.experiments, self.agent.device
        self.replay_rngs = [np.random.default_rng([config.seed + e, _REPLAY]) for e in range(E)]
        S = self.spec.n_observations
        self.replay = ReplayMemory(E, config.buffer_size, S, 1, self.replay_rngs, dev)

    def extra_state(self) -> dict[str, list[Any]]:
        return {"replay": self.replay_rngs}

    def resume_state(self) -> dict[str, Any]:
        return {"replay": self.replay.state_dict()}

    def load_resume_state(self, resume: dict[str, Any]) -> None:
        self.replay.load_state_dict(resume["replay"])

    def _choose(self, obs: np.ndarray, eps: float, u: np.ndarray, n: int) -> np.ndarray:
        """ε-greedy action indices (E * n,) for observations (E * n, S); ``u`` (E * n, 2)."""
        E, K = self.config.experiments, self.learners.K
        greedy = self.agent.values(obs.reshape(E, n, -1)).argmax(axis=2).reshape(-1)
        random = np.minimum((u[:, 1] * K).astype(np.int64), K - 1)
        return np.where(u[:, 0] < eps, random, greedy)  # type: ignore[no-any-return]

    def run_episode(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cfg, E, dev = self.config, self.config.experiments, self.agent.device
        eps = self.exploration(self.episode)
        u = np.stack([g.random((self.steps, 2)) for g in self.explore_rngs], axis=1)
        obs = self.task.reset(self.env_rngs)
        returns = np.zeros(E)
        comps = np.zeros((E, len(self.spec.reward_components)))
        loss_sum, n_updates = torch.zeros(E, device=dev), 0
        for t in range(self.steps):
            k = self._choose(obs, eps, u[t], 1)
            nxt, reward, components = self.task.step(self.learners.torques[k][:, None])
            self.replay.add(
                torch.as_tensor(obs, dtype=torch.float32, device=dev),
                torch.as_tensor(k[:, None], dtype=torch.float32, device=dev),
                torch.as_tensor(reward, dtype=torch.float32, device=dev),
                torch.as_tensor(nxt, dtype=torch.float32, device=dev),
            )
            if len(self.replay) >= cfg.batch_size:
                for _ in range(cfg.updates_per_step):
                    loss_sum += self.learners.update(self.replay.sample(cfg.batch_size))
                    n_updates += 1
            returns += reward
            comps += components
            obs = nxt
        return returns, comps, (loss_sum / max(n_updates, 1)).cpu().numpy()

    def evaluate(self, rngs: Sequence[np.random.Generator]) -> tuple[np.ndarray, np.ndarray]:
        E, task = self.config.experiments, self.eval_task
        n = task.num_instances // E
        eps = self.exploration(self.episode) if self.config.eval_policy == "behaviour" else 0.0
        u = np.stack([g.random((self.steps, 2)) for g in rngs], axis=1)  # (T, E * n, 2)
        obs = task.reset(rngs)
        returns = np.zeros(task.num_instances)
        comps = np.zeros((task.num_instances, len(self.spec.reward_components)))
        for t in range(self.steps):
            k = self._choose(obs, eps, u[t], n)
            obs, reward, components = task.step(self.learners.torques[k][:, None])
            returns += reward
            comps += components
        return returns.reshape(E, n), comps.reshape(E, n, -1)


register_algorithm(
    "dqn", trainer=DQNTrainer, agent=lambda config, device: DQNAgent(config, device=device)
)
