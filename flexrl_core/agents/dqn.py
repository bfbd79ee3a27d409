"""Deep Q-networks (thesis §2-4-4, Alg. 7, Example 2.4, Table A-4) for E experiments as one
batched network.

The Q-network maps a state to one value per discrete action: on a continuous-action task
``config.discrete_actions`` torques evenly spaced over the bounds (three by default: full
counterclockwise, none, full clockwise, the colours of Fig. 2-17). Its layers are the
batched ``ColumnMLP`` of the DDPG critic with one column (weights (E, in, out), each
experiment from its own seed), ReLU for ``leaky_slope = 0`` as Table A-4 has it. The
target network is a copy renewed every ``target_update_steps`` updates (Table A-4: 10;
the preset copies every 100, which stays bounded where 10 diverges, see presets.py; 0 would
track softly with ``tau``). Loss: mean squared TD error with
y = r + γ max_a Q'(s', a) (Alg. 7), summed over experiments (Adam is elementwise, so each
experiment's update is its own).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from flexrl_core.config import ExperimentConfig
from flexrl_core.nets import ColumnMLP
from flexrl_core.optim import Adam
from flexrl_core.replay import Batch


class DQNLearners:
    def __init__(self, config: ExperimentConfig, seeds: list[int], device: torch.device) -> None:
        spec = config.task_spec()
        E, S, K = len(seeds), spec.n_observations, config.discrete_actions
        if spec.n_actions != 1:
            raise ValueError(f"DQN here drives one action; {spec.name!r} has {spec.n_actions}")
        self.E, self.S, self.K, self.device = E, S, K, device
        self.gamma, self.tau = config.gamma, config.tau
        self.copy_every = config.target_update_steps
        self.net = ColumnMLP(
            E, 1, S, config.critic_hidden, config.critic_layers, K, slope=config.leaky_slope
        )
        self.net.reset_parameters([torch.Generator().manual_seed(s * 2 + 1) for s in seeds])
        self.net.to(device)
        self.target = ColumnMLP(
            E, 1, S, config.critic_hidden, config.critic_layers, K, slope=config.leaky_slope
        ).to(device)
        self.target.load_state_dict(self.net.state_dict())
        for p in self.target.parameters():
            p.requires_grad_(False)
        # torch.optim.Adam's unfused step, without torch.optim (flexrl_core/optim.py)
        self.opt = Adam(self.net.parameters(), lr=config.critic_lr)
        self.updates = 0
        low, high = spec.action_low[0], spec.action_high[0]
        self.torques = np.linspace(low, high, K)  # (K,) task units

    @torch.no_grad()
    def values(self, states: Tensor) -> Tensor:
        """Q of every discrete action: (E, N, S) -> (E, N, K)."""
        q: Tensor = self.net(states)[:, 0]
        return q

    def update(self, batch: Batch) -> Tensor:
        """One DQN step for every experiment; returns the TD loss per experiment (E,).
        ``batch.actions[..., 0]`` holds the index of the discrete action taken."""
        a = batch.actions[..., 0].long()  # (E, B)
        with torch.no_grad():
            q2 = self.target(batch.next_states)[:, 0].max(dim=2).values  # (E, B)
            y = batch.rewards + self.gamma * batch.not_done * q2
        q = self.net(batch.states)[:, 0].gather(2, a[..., None])[..., 0]  # (E, B)
        loss = (q - y).pow(2).mean(dim=1)  # (E,)
        self.opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        self.opt.step()
        self.updates += 1
        with torch.no_grad():
            if self.copy_every:
                if (
                    self.updates % self.copy_every == 0
                ):  # a hard copy every C updates (Mnih et al.; Alg. 7 as printed omits it)
                    for t, p in zip(self.target.parameters(), self.net.parameters(), strict=True):
                        t.copy_(p)
            else:
                for t, p in zip(self.target.parameters(), self.net.parameters(), strict=True):
                    t.lerp_(p, self.tau)
        out: Tensor = loss.detach()
        return out

    def state_dict(self) -> dict[str, Any]:
        return {
            "net": self.net.state_dict(),
            "target": self.target.state_dict(),
            "opt": self.opt.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state["net"])
        self.target.load_state_dict(state["target"])
        self.opt.load_state_dict(state["opt"])
        self.updates = int(state["updates"])


class DQNAgent:
    """The experiment-level DQN agent: ``act`` (greedy torque) and ``q_value`` on (E, N,
    dim) arrays in the task's units, as :class:`~flexrl_core.agents.Agent` offers them."""

    def __init__(self, config: ExperimentConfig, device: torch.device | None = None) -> None:
        self.config = config
        self.spec = config.task_spec()
        self.E = config.experiments
        self.device = device or torch.device("cpu")
        self.curriculum = config.build_curriculum()
        self.learners = DQNLearners(config, [config.seed + e for e in range(self.E)], self.device)
        self.stage = 0

    def stage_masks(self, stage: int) -> tuple[np.ndarray, np.ndarray]:
        st = self.curriculum.stages[stage]
        return st.state_mask, st.action_mask

    def set_stage(self, stage: int) -> None:
        self.stage = stage

    def experiment_view(self, experiment: int) -> DQNAgent:
        """The agent of experiment ``experiment`` alone (its weights copied), for the
        surfaces of ``flexrl_core.inspection``."""
        if self.E == 1:
            return self
        config = self.config.with_overrides(experiments=1, seed=self.config.seed + experiment)
        view = DQNAgent(config, self.device)
        rows = slice(experiment, experiment + 1)
        with torch.no_grad():
            for src, dst in zip(
                self.learners.net.parameters(), view.learners.net.parameters(), strict=True
            ):
                dst.copy_(src[rows])
        return view

    def values(self, states: np.ndarray) -> np.ndarray:
        """(E, N, S) -> (E, N, K) Q of each discrete action."""
        return self.learners.values(self._tensor(states, "states")).cpu().numpy()

    def act(self, states: np.ndarray) -> np.ndarray:
        """The greedy torque (E, N, 1) in states (E, N, S)."""
        best = self.values(states).argmax(axis=2)
        torque: np.ndarray = self.learners.torques[best][..., None]
        return torque

    def q_value(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Q(s, a) with a snapped to the nearest discrete torque: (E, N, S), (E, N, 1) -> (E, N)."""
        q = self.values(states)
        a = np.asarray(actions, dtype=np.float64)[..., 0]
        k = np.abs(a[..., None] - self.learners.torques).argmin(axis=-1)
        out: np.ndarray = np.take_along_axis(q, k[..., None], axis=2)[..., 0]
        return out

    def _tensor(self, x: np.ndarray, what: str) -> Tensor:
        arr = np.asarray(x, dtype=np.float32)
        S = self.spec.n_observations
        if arr.ndim != 3 or arr.shape[0] != self.E or arr.shape[2] != S:
            raise ValueError(f"{what} must be shaped (E={self.E}, N, {S}), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{what} contain NaN or inf")
        return torch.from_numpy(arr).to(self.device)
