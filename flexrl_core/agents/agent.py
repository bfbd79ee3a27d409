"""E experiments' policies and value functions, over the P batched learners.

Flexible and normal DDPG have one learner per experiment. Decentralized DDPG (thesis §3-3,
§5, Fig. 7) has one learner per experiment and sub-task: learner (e, g) observes only the
states and controls only the actions of sub-task g, and learns from reward component g;
the experiment's action is the sum of its learners' (disjoint) masked actions. Both are the
same batched DDPG with different masks: composition, not a second training loop.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from flexrl_core.agents.ddpg import DDPGLearners, LearnerLayout
from flexrl_core.config import ExperimentConfig
from flexrl_core.curriculum import Curriculum


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' was asked for but torch sees no CUDA device")
    return torch.device(name)


def learner_seed(experiment_seed: int, learner: int) -> int:
    """The seed of learner ``learner`` of the experiment seeded ``experiment_seed``: one
    62-bit draw of numpy's SeedSequence of the pair, so that ``2 * seed + 1`` (actor and
    critic generators, ``agents/ddpg.py``) still fits torch's 64-bit seeds."""
    state = np.random.SeedSequence([experiment_seed, learner]).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(2))


class Agent:
    """The policy and critic of E experiments; arrays are shaped (E, N, dim)."""

    def __init__(self, config: ExperimentConfig, device: torch.device | None = None) -> None:
        self.config = config
        self.spec = spec = config.task_spec()
        self.curriculum: Curriculum = config.build_curriculum()
        self.device = device or resolve_device(config.device)
        self.E = config.experiments
        S, A = spec.n_observations, spec.n_actions
        if config.algorithm == "decentralized":
            # Sub-task g owns the entries its patterns match (thesis §3-3).
            self.subtasks = list(spec.subtasks)
            sub_s = np.zeros((len(self.subtasks), S), dtype=np.float32)
            sub_a = np.zeros((len(self.subtasks), A), dtype=np.float32)
            for g, name in enumerate(self.subtasks):
                owned = {n for p in spec.subtasks[name] for n in spec.match(p)}
                sub_s[g] = [n in owned for n in spec.observation_names]
                sub_a[g] = [n in owned for n in spec.action_names]
            self.reward_index: np.ndarray | None = np.array(
                [spec.reward_components.index(n) for n in self.subtasks]
            )
            critic_hidden = config.critic_column_hidden  # Table 4: 100 in decentralized DDPG
        else:
            self.subtasks = []
            sub_s, sub_a = np.ones((1, S), np.float32), np.ones((1, A), np.float32)
            self.reward_index = None
            critic_hidden = None
        self.G = sub_s.shape[0]  # learners per experiment
        self._sub_s, self._sub_a = sub_s, sub_a
        P = self.E * self.G
        # Learner (e, g) is index e * G + g; its seed depends only on (seed + e, g), and
        # distinct pairs never share a seed, however many sub-tasks there are.
        seeds = [learner_seed(config.seed + e, g) for e in range(self.E) for g in range(self.G)]
        s_groups = np.where(np.tile(sub_s, (self.E, 1)) > 0, self.curriculum.state_groups(), -1)
        a_groups = np.where(np.tile(sub_a, (self.E, 1)) > 0, self.curriculum.action_groups(), -1)
        layout = LearnerLayout(s_groups, a_groups, config.build_action_columns())
        self.learners = DDPGLearners(config, layout, seeds, self.device, critic_hidden)
        self.P = P
        low = torch.tensor(spec.action_low, dtype=torch.float32, device=self.device)
        high = torch.tensor(spec.action_high, dtype=torch.float32, device=self.device)
        self._scale, self._offset = (high - low) / 2, (high + low) / 2
        self.stage = -1
        self.set_stage(0)

    # -- stages and masks ---------------------------------------------------------------
    def stage_masks(self, stage: int) -> tuple[np.ndarray, np.ndarray]:
        st = self.curriculum.stages[stage]
        return st.state_mask, st.action_mask

    def set_stage(self, stage: int) -> None:
        s_mask, a_mask = self.stage_masks(stage)
        sm = np.tile(self._sub_s * s_mask, (self.E, 1))  # (P, S)
        am = np.tile(self._sub_a * a_mask, (self.E, 1))  # (P, A)
        self.learners.set_masks(sm, am)
        if self.config.critic_freeze_earlier:  # issue 15: earlier columns frozen
            self.learners.freeze_critic_columns(below=stage)
        self._action_mask = torch.as_tensor(a_mask, device=self.device)  # (A,), for act()
        self.stage = stage

    # -- experiments <-> learners -----------------------------------------------------
    def to_learners(self, x: Tensor) -> Tensor:
        """(E, N, D) -> (P, N, D): every learner of an experiment sees its data."""
        return x if self.G == 1 else x.repeat_interleave(self.G, dim=0)

    def to_experiments(self, actions: Tensor) -> Tensor:
        """(P, N, A) masked learner actions -> (E, N, A); sub-tasks' actions are disjoint."""
        if self.G == 1:
            return actions
        return actions.view(self.E, self.G, *actions.shape[1:]).sum(dim=1)

    def learner_rewards(self, reward: np.ndarray, components: np.ndarray) -> np.ndarray:
        """(E,), (E, C) -> (P,): the total reward, or each sub-agent's own component."""
        if self.reward_index is None:
            return reward
        return components[:, self.reward_index].reshape(-1)

    def scale(self, normalised: Tensor) -> Tensor:
        """[-1, 1] -> the task's action bounds."""
        return normalised * self._scale + self._offset

    def unscale(self, actions: Tensor) -> Tensor:
        return (actions - self._offset) / self._scale

    # -- public, numpy in and out ------------------------------------------------------
    def act(self, states: np.ndarray) -> np.ndarray:
        """Deterministic masked policy of the current stage: (E, N, S) -> (E, N, A), in the
        task's units. Masked actions are exactly 0 only when 0 lies mid-range, as it does in
        every task here."""
        x = self._as_tensor(states, self.spec.n_observations, "states")
        a = self.to_experiments(self.learners.act(self.to_learners(x)))
        return (self.scale(a) * self._action_mask).cpu().numpy()

    def q_value(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Q(s, a) under the current stage's masks: (E, N, S), (E, N, A) -> (E, N).

        For decentralized DDPG it is the sum of the sub-agents' values."""
        x = self._as_tensor(states, self.spec.n_observations, "states")
        a = self._as_tensor(actions, self.spec.n_actions, "actions")
        if x.shape[:2] != a.shape[:2]:
            raise ValueError(f"states {tuple(x.shape)} and actions {tuple(a.shape)} disagree")
        q = self.learners.q_value(self.to_learners(x), self.to_learners(self.unscale(a)))
        return q.view(self.E, self.G, -1).sum(dim=1).cpu().numpy()

    def _as_tensor(self, x: np.ndarray, dim: int, what: str) -> Tensor:
        arr = np.asarray(x, dtype=np.float32)
        if arr.ndim != 3 or arr.shape[0] != self.E or arr.shape[2] != dim:
            raise ValueError(f"{what} must be shaped (E={self.E}, N, {dim}), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{what} contain NaN or inf")
        return torch.from_numpy(arr).to(self.device)
