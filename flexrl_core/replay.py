"""Replay memory with a leading experiment axis (thesis ch. 8-1).

Each of the P learners (experiments, or experiments x sub-agents for decentralized DDPG)
has its own contents and its own sampling generator, so learners stay independent of each
other: the batch of learner p is drawn only from p's transitions with p's generator.
Transitions arrive already masked (thesis Algorithm 3: "append masked state transitions"),
unless a run keeps its memory across stage switches (``replay_at_switch``, issue 15): then
they arrive unmasked and the update applies the current stage's masks to every batch.
All learners step in lockstep, so one write index serves all of them.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor


class Batch(NamedTuple):
    states: Tensor  # (P, B, S)
    actions: Tensor  # (P, B, A), normalised to [-1, 1]
    rewards: Tensor  # (P, B)
    next_states: Tensor  # (P, B, S)
    not_done: Tensor  # (P, B): 0 only at true terminal states; time limits bootstrap


class ReplayMemory:
    """A ring buffer of ``capacity`` transitions for each of P learners, on ``device``."""

    def __init__(
        self,
        P: int,
        capacity: int,
        n_states: int,
        n_actions: int,
        rngs: list[np.random.Generator],
        device: torch.device,
    ) -> None:
        if len(rngs) != P:
            raise ValueError(f"need one sampling generator per learner ({P}), got {len(rngs)}")
        self.P, self.capacity, self.device = P, capacity, device
        self.rngs = rngs
        self.states = torch.zeros(P, capacity, n_states, device=device)
        self.actions = torch.zeros(P, capacity, n_actions, device=device)
        self.rewards = torch.zeros(P, capacity, device=device)
        self.next_states = torch.zeros(P, capacity, n_states, device=device)
        self.not_done = torch.ones(P, capacity, device=device)
        self._rows = torch.arange(P, device=device)[:, None]  # (P, 1)
        self.size = 0
        self._next = 0
        self.new = 0  # transitions added since the last mark_stage(), at most capacity

    def __len__(self) -> int:
        return self.size

    def clear(self) -> None:
        """Forget everything (thesis §4-2: emptied at every stage switch)."""
        self.size = 0
        self._next = 0
        self.new = 0

    def mark_stage(self) -> None:
        """A stage begins and the memory is kept (issue 15): what is stored so far counts
        as earlier stages' transitions for :meth:`sample`'s ``old_fraction``."""
        self.new = 0

    def add(
        self,
        states: Tensor,
        actions: Tensor,
        rewards: Tensor,
        next_states: Tensor,
        not_done: Tensor | None = None,
    ) -> None:
        """One transition per learner: states (P, S), actions (P, A), rewards (P,)."""
        i = self._next
        self.states[:, i] = states
        self.actions[:, i] = actions
        self.rewards[:, i] = rewards
        self.next_states[:, i] = next_states
        self.not_done[:, i] = 1.0 if not_done is None else not_done
        self._next = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        self.new = min(self.new + 1, self.capacity)

    # -- checkpoints (exact resume, issue 24) --------------------------------------------
    _FIELDS = ("states", "actions", "rewards", "next_states", "not_done")

    def state_dict(self) -> dict[str, Any]:
        """The stored transitions (only the filled part: a memory of 100 000 that holds 3 000
        costs 3 000 on disk) and the ring's counters. The sampling generators are the
        trainer's to checkpoint, with its other generators."""
        n = self.size
        return {
            "size": n,
            "next": self._next,
            "new": self.new,
            **{name: getattr(self, name)[:, :n].clone() for name in self._FIELDS},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        n = int(state["size"])
        if n > self.capacity:
            raise ValueError(
                f"the checkpoint's replay memory holds {n} transitions, more than this "
                f"run's capacity {self.capacity}"
            )
        for name in self._FIELDS:
            saved = state[name]
            ours = getattr(self, name)
            if saved.shape[0] != self.P or saved.shape[2:] != ours.shape[2:]:
                raise ValueError(
                    f"the checkpoint's replay {name} has shape {tuple(saved.shape)}, this "
                    f"run's is ({self.P}, {self.capacity}, ...{tuple(ours.shape[2:])})"
                )
            ours[:, :n] = saved.to(ours.device)
        self.size, self._next, self.new = n, int(state["next"]), int(state["new"])

    def sample(self, batch_size: int, old_fraction: float | None = None) -> Batch:
        """A uniform minibatch for every learner, each from its own generator.

        ``old_fraction``: ``round(old_fraction * batch_size)`` of the batch come uniformly
        from the transitions stored before the last :meth:`mark_stage`, the rest from those
        after it (all from the newer ones while no older ones are left)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay memory")
        old = self.size - self.new
        if old_fraction is None or old == 0 or self.new == 0:
            idx = np.stack([rng.integers(0, self.size, size=batch_size) for rng in self.rngs])
        else:
            n_old = round(old_fraction * batch_size)
            # k-th newest transition sits at (_next - 1 - k) mod capacity; the newest
            # ``new`` ones are this stage's, the ``old`` ones before them earlier stages'
            back = np.stack(
                [
                    np.concatenate(
                        [
                            rng.integers(0, self.new, size=batch_size - n_old),
                            self.new + rng.integers(0, old, size=n_old),
                        ]
                    )
                    for rng in self.rngs
                ]
            )
            idx = (self._next - 1 - back) % self.capacity
        idx_t = torch.from_numpy(idx).to(self.device)  # (P, B)
        r = self._rows
        return Batch(
            self.states[r, idx_t],
            self.actions[r, idx_t],
            self.rewards[r, idx_t],
            self.next_states[r, idx_t],
            self.not_done[r, idx_t],
        )
