"""The tabular learners of thesis §2-4-1, for E experiments as one array.

Q tables are shaped (E, n_states, n_actions); every update is one vectorised numpy
expression over the experiments, each on its own row, so experiments never mix.

- ``monte_carlo``: first-visit Monte Carlo control (thesis Alg. 6): after each episode,
  every (s, a) first visited at step t moves to the mean of its returns,
  Q ← Q + (G_t − Q)/N(s, a).
- ``sarsa``: Q(s, a) ← Q(s, a) + α (r + γ Q(s', a') − Q(s, a))  (eq. 2-22).
- ``sarsa_lambda``: backward SARSA(λ) with accumulating traces (Alg. 3): E(s, a) += 1,
  Q ← Q + α δ E, E ← λγ E for every (s, a).
- ``q_learning``: Q(s, a) ← Q(s, a) + α (r + γ max_a' Q(s', a') − Q(s, a))  (Alg. 4).

Exploration is ε-greedy with ε multiplied by ``exploration_decay`` after every episode
(Tables A-1..A-3). Alg. 6 writes ε = 1/i for Monte Carlo; Example 2.1 (Table A-1) uses the
factor 0.9996 per episode, and so do we. Ties in argmax are broken at random (all entries
start at 0, and a fixed tie-break would walk every early episode into the same wall).
Terminal states (the maze's goal) are not bootstrapped from.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from flexrl_core.config import ExperimentConfig


class TabularLearners:
    """Q tables (and visit counts / traces) of E experiments over a discrete task."""

    def __init__(self, config: ExperimentConfig) -> None:
        spec = config.task_spec()
        if not spec.discrete or spec.observation_low is None or spec.observation_high is None:
            raise ValueError(f"task {spec.name!r} is not a discrete task with bounded states")
        self.kind = config.algorithm
        self.E = config.experiments
        self.gamma, self.alpha, self.lam = config.gamma, config.alpha, config.trace_lambda
        self.low = np.asarray(spec.observation_low, dtype=np.int64)
        self.sizes = np.asarray(spec.observation_high, dtype=np.int64) - self.low + 1  # (S,)
        self.n_states = int(np.prod(self.sizes))
        self.n_actions = int(spec.action_high[0] - spec.action_low[0]) + 1
        self.action_low = spec.action_low[0]
        shape = (self.E, self.n_states, self.n_actions)
        self.q = np.zeros(shape)  # (E, nS, nA)
        self.visits = np.zeros(shape)  # (E, nS, nA) Monte Carlo's N(s, a)
        self.traces = np.zeros(shape)  # (E, nS, nA) SARSA(λ)'s E(s, a)
        self._rows = np.arange(self.E)
        strides = np.cumprod([1, *self.sizes[:0:-1].tolist()])[::-1]  # row-major
        self._strides = strides.astype(np.float64)
        self._offset = float(self.low @ strides)

    # -- states and actions ---------------------------------------------------------------
    def index(self, observations: np.ndarray) -> np.ndarray:
        """(N, S) integer-valued observations -> (N,) state indices (row-major)."""
        flat: np.ndarray = np.rint(observations) @ self._strides - self._offset
        return flat.astype(np.int64)

    def greedy(self, q: np.ndarray, tie: np.ndarray) -> np.ndarray:
        """(..., nA) values and uniform draws -> (...,) argmax, ties broken by the draws."""
        best = q == q.max(axis=-1, keepdims=True)
        choice: np.ndarray = np.where(best, tie, -1.0).argmax(axis=-1)
        return choice

    def choose(self, s: np.ndarray, epsilon: float, u: np.ndarray) -> np.ndarray:
        """ε-greedy actions (E,) in states (E,); ``u`` (E, 2 + nA) uniform draws."""
        greedy = self.greedy(self.q[self._rows, s], u[:, 2:])
        random = np.minimum((u[:, 1] * self.n_actions).astype(np.int64), self.n_actions - 1)
        return np.where(u[:, 0] < epsilon, random, greedy)

    # -- updates ------------------------------------------------------------------------
    def begin_episode(self) -> None:
        self.traces[:] = 0.0

    def td_update(
        self,
        s: np.ndarray,
        a: np.ndarray,
        r: np.ndarray,
        s2: np.ndarray,
        a2: np.ndarray,
        terminal: np.ndarray,
        alive: np.ndarray,
    ) -> None:
        """One step of SARSA, SARSA(λ) or Q-learning for every experiment (all (E,)); rows
        with ``alive`` False (their episode already ended) are left alone."""
        e = self._rows
        greedy = self.kind == "q_learning"  # off-policy: the best next action
        next_q = self.q[e, s2].max(axis=1) if greedy else self.q[e, s2, a2]
        target = r + self.gamma * np.where(terminal, 0.0, next_q)
        delta = np.where(alive, target - self.q[e, s, a], 0.0)  # (E,)
        if self.kind == "sarsa_lambda":
            self.traces[e, s, a] += alive
            self.q += self.alpha * delta[:, None, None] * self.traces
            self.traces *= self.lam * self.gamma
        else:
            self.q[e, s, a] += self.alpha * delta

    def monte_carlo_update(
        self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray, alive: np.ndarray
    ) -> None:
        """First-visit Monte Carlo control after an episode (Alg. 6); all (T, E), ``alive``
        False for steps after the episode ended."""
        T = len(rewards)
        returns = np.zeros_like(rewards)  # (T, E) discounted return from step t
        g = np.zeros(self.E)
        for t in range(T - 1, -1, -1):
            g = np.where(alive[t], rewards[t] + self.gamma * g, 0.0)
            returns[t] = g
        seen = np.zeros((self.E, self.n_states, self.n_actions), dtype=bool)
        e = self._rows
        for t in range(T):
            s, a = states[t], actions[t]
            first = alive[t] & ~seen[e, s, a]
            seen[e, s, a] = True
            self.visits[e, s, a] += first
            n = np.maximum(self.visits[e, s, a], 1.0)
            self.q[e, s, a] += np.where(first, (returns[t] - self.q[e, s, a]) / n, 0.0)

    # -- checkpoints ----------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "q": torch.from_numpy(self.q.copy()),
            "visits": torch.from_numpy(self.visits.copy()),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for key, array in (("q", self.q), ("visits", self.visits)):
            value = state[key].numpy()
            if value.shape != array.shape:
                raise RuntimeError(f"{key}: shape {value.shape}, expected {array.shape}")
            array[:] = value


class TabularAgent:
    """The experiment-level agent of the tabular learners, with the public interface of
    :class:`~flexrl_core.agents.Agent`: ``act`` (greedy) and ``q_value`` on (E, N, dim)."""

    def __init__(self, config: ExperimentConfig) -> None:
        self.config = config
        self.spec = config.task_spec()
        self.learners = TabularLearners(config)
        self.E = config.experiments
        self.curriculum = config.build_curriculum()
        self.device = torch.device("cpu")
        self.stage = 0

    def stage_masks(self, stage: int) -> tuple[np.ndarray, np.ndarray]:
        st = self.curriculum.stages[stage]
        return st.state_mask, st.action_mask

    def set_stage(self, stage: int) -> None:
        self.stage = stage

    def experiment_view(self, experiment: int) -> TabularAgent:
        """The agent of experiment ``experiment`` alone (its table copied)."""
        if self.E == 1:
            return self
        config = self.config.with_overrides(experiments=1, seed=self.config.seed + experiment)
        view = TabularAgent(config)
        view.learners.q[:] = self.learners.q[experiment : experiment + 1]
        return view

    def tables(self) -> np.ndarray:
        """Q as (E, *state sizes, nA): for the maze (E, rows, columns, moves)."""
        L = self.learners
        return L.q.reshape(self.E, *L.sizes.tolist(), L.n_actions)

    def act(self, states: np.ndarray) -> np.ndarray:
        """Greedy actions (E, N, 1) in states (E, N, S); ties go to the lowest action."""
        s = self._states(states)
        q = self.learners.q[np.arange(self.E)[:, None], s]  # (E, N, nA)
        best: np.ndarray = q.argmax(axis=-1)[..., None] + self.learners.action_low
        return best.astype(np.float64)

    def q_value(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Q(s, a): (E, N, S), (E, N, 1) -> (E, N)."""
        s = self._states(states)
        a = np.clip(np.rint(np.asarray(actions)[..., 0] - self.learners.action_low), 0, None)
        a = np.minimum(a.astype(np.int64), self.learners.n_actions - 1)
        q: np.ndarray = self.learners.q[np.arange(self.E)[:, None], s, a]
        return q

    def _states(self, states: np.ndarray) -> np.ndarray:
        arr = np.asarray(states, dtype=np.float64)
        S = self.spec.n_observations
        if arr.ndim != 3 or arr.shape[0] != self.E or arr.shape[2] != S:
            raise ValueError(f"states must be shaped (E={self.E}, N, {S}), got {arr.shape}")
        lo = np.asarray(self.spec.observation_low)
        hi = np.asarray(self.spec.observation_high)
        if not np.isfinite(arr).all() or (arr < lo).any() or (arr > hi).any():
            raise ValueError(f"states must be cells within {lo.tolist()}..{hi.tolist()}")
        return self.learners.index(arr.reshape(-1, S)).reshape(self.E, -1)
