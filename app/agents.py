"""The one cache of agents loaded from checkpoints, shared by the API and the 3D viewer.

A slider drag asks for many surfaces of the same checkpoint, and the viewer replays the
checkpoints the page inspects: both get their agents here, injected (``app.state.agents``
for the routes, ``FlexViewer.from_store(agents=...)`` for the viewer). Keyed by the
checkpoint file's SHA-256, so a rolling ``latest`` that moved on is loaded afresh. No web
framework and no viser here: ``flexrl_app.deps`` turns the store's errors into HTTP answers.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, field

from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.evaluation import Rollout
from flexrl_core.inspection import Views, rollout_for
from flexrl_core.runs import load_agent
from flexrl_core.store import CheckpointError, CheckpointRecord, RunStore

DEFAULT_SIZE = 6
"""Agents kept: the page's checkpoint plus the viewer's two compared ones, with room."""
ROLLOUTS_KEPT = 16
"""Rollouts kept per agent: the Rollout tab's, the Compare tab's and its filmstrip's (the
same episodes again), the slider ranges' three starts, with room (a 1000-step TwoCartpoles
rollout is ~0.3 MB)."""


@dataclass
class LoadedAgent:
    """An agent as the inspectors use it: one evaluation at a time (``lock``), and its
    one-experiment views (``flexrl_core.inspection.experiment_view``) kept beside it."""

    agent: DDPGAgent
    checkpoint: CheckpointRecord | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    views: Views = field(default_factory=dict)
    rollouts: OrderedDict[tuple[int, int, int | None], Rollout] = field(default_factory=OrderedDict)

    def rollout(self, experiment: int, seed: int, steps: int | None = None) -> Rollout:
        """``rollout_for`` of this agent, recorded once per (experiment, seed, steps): the
        Compare tab's filmstrip replays the episodes its charts just drew, and the slider
        ranges the Rollout tab's first starts (issue 41 §2). The policy is deterministic
        and the checkpoint fixed (the cache is keyed by its file's hash), so a kept
        rollout is the one that would be recorded again. The caller holds ``lock``."""
        if steps == self.agent.config.episode_length():
            steps = None  # the same episode
        key = (experiment, seed, steps)
        hit = self.rollouts.get(key)
        if hit is None:
            hit = self.rollouts[key] = rollout_for(self.agent, experiment, seed, steps, self.views)
            while len(self.rollouts) > ROLLOUTS_KEPT:
                self.rollouts.popitem(last=False)
        self.rollouts.move_to_end(key)
        return hit


class AgentCache:
    """The newest ``size`` agents loaded from the run store, least recently used out."""

    def __init__(self, store: RunStore, size: int = DEFAULT_SIZE) -> None:
        if size < 1:
            raise ValueError(f"size must be >= 1, got {size}")
        self.store, self.size = store, size
        self._agents: OrderedDict[tuple[str, str], LoadedAgent] = OrderedDict()
        self._lock = threading.Lock()

    def checkpoint(self, run_id: str, tag: str | int | None) -> CheckpointRecord:
        """The stored checkpoint a tag names (``CheckpointError`` when there is none)."""
        return self.store.checkpoint(run_id, tag)

    def get(self, run_id: str, tag: str | int | None) -> LoadedAgent:
        """The agent of ``run_id`` at checkpoint ``tag`` (a tag, an episode, or ``None``:
        the newest), loaded on CPU (surfaces are small, and a GPU may be busy training)."""
        for attempt in range(2):  # a rolling checkpoint may be replaced while we load it
            record = self.checkpoint(run_id, tag)
            key = (run_id, record.sha256)
            with self._lock:
                hit = self._agents.get(key)
                if hit is not None:
                    self._agents.move_to_end(key)
                    return hit
            try:
                agent = load_agent(self.store.data_dir, run_id, record.tag, device="cpu")
            except CheckpointError:
                if attempt == 0:
                    continue
                raise
            with self._lock:
                entry = self._agents.setdefault(key, LoadedAgent(agent, record))
                self._agents.move_to_end(key)
                while len(self._agents) > self.size:
                    self._agents.popitem(last=False)
            return entry
        raise AssertionError("unreachable")  # pragma: no cover

    def forget(self, run_id: str) -> None:
        """Drop a run's agents (it was deleted)."""
        with self._lock:
            for key in [k for k in self._agents if k[0] == run_id]:
                del self._agents[key]

    def __len__(self) -> int:
        with self._lock:
            return len(self._agents)
