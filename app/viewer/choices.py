"""What the viewer is handed (STYLE 9, like mjviser's ``Viewer(step_fn=, render_fn=)``):
functions that list runs and checkpoints, load an agent and record a rollout, and the
records they return. :func:`store_sources` makes the listing functions from a run store;
:class:`Sources` bundles them with the rollouts every viewer session shares. No viser here."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from typing import NamedTuple

from flexrl_app.agents import LoadedAgent
from flexrl_app.labels import checkpoint_label
from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.evaluation import Rollout
from flexrl_core.store import RunStore


class RunChoice(NamedTuple):
    id: str
    label: str
    experiments: int


class CheckpointChoice(NamedTuple):
    tag: str  # "stage-0-end", "latest", "eval-49", ...
    label: str  # "end of stage 0 (episode 49)"
    stage: int
    episode: int


class Replay(NamedTuple):
    """One loaded checkpoint's rollout, as shown."""

    run_id: str
    checkpoint: CheckpointChoice
    experiment: int
    seed: int
    loaded: LoadedAgent  # the agent, its lock and its one-experiment views
    rollout: Rollout

    @property
    def agent(self) -> DDPGAgent:
        return self.loaded.agent


ListRuns = Callable[[], Sequence[RunChoice]]
ListCheckpoints = Callable[[str], Sequence[CheckpointChoice]]
LoadAgent = Callable[[str, str], LoadedAgent]
RolloutFn = Callable[[DDPGAgent, int, int], Rollout]


def store_sources(store: RunStore) -> tuple[ListRuns, ListCheckpoints]:
    """The run and checkpoint lists of a run store, as the viewer shows them."""

    def list_runs() -> list[RunChoice]:
        return [
            RunChoice(r.id, f"{r.id} · {r.name} ({r.task}, {r.status})", r.experiments)
            for r in store.list_runs()
        ]

    def list_checkpoints(run_id: str) -> list[CheckpointChoice]:
        records = sorted(
            store.checkpoints(run_id), key=lambda c: (c.episode, c.tag == "latest", c.tag)
        )
        return [
            CheckpointChoice(c.tag, checkpoint_label(c.tag, c.stage, c.episode), c.stage, c.episode)
            for c in records
        ]

    return list_runs, list_checkpoints


class Sources:
    """What every viewer session shares: the injected functions and the newest recorded
    rollouts (a compare view replays two checkpoints from one start; two browsers looking
    at the same checkpoint share its rollout). Thread-safe: each session has its worker."""

    def __init__(
        self,
        list_runs: ListRuns,
        list_checkpoints: ListCheckpoints,
        load_agent: LoadAgent,
        rollout: RolloutFn,
        keep: int = 6,
    ) -> None:
        self.list_runs, self.list_checkpoints = list_runs, list_checkpoints
        self.load_agent, self._rollout, self.keep = load_agent, rollout, keep
        self._rollouts: OrderedDict[tuple, Rollout] = OrderedDict()
        self._lock = threading.Lock()

    def recorded(
        self, run_id: str, ck: CheckpointChoice, agent: DDPGAgent, e: int, seed: int
    ) -> Rollout:
        """The rollout of ``agent`` (experiment ``e``, start ``seed``), recorded once.
        The caller holds the agent's lock."""
        key = (run_id, ck.tag, ck.episode, e, seed)
        with self._lock:
            hit = self._rollouts.get(key)
            if hit is not None:
                self._rollouts.move_to_end(key)
                return hit
        rollout = self._rollout(agent, e, seed)
        with self._lock:
            self._rollouts[key] = rollout
            while len(self._rollouts) > self.keep:
                self._rollouts.popitem(last=False)
        return rollout
