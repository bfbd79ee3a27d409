"""What the viewer is handed (STYLE 9, like mjviser's ``Viewer(step_fn=, render_fn=)``):
functions that list runs and checkpoints, load an agent and record a rollout, and the
records they return. :func:`store_sources` makes the listing functions from a run store;
:class:`Sources` bundles them with the rollouts every viewer session shares. No viser here."""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from typing import NamedTuple

from flexrl_app.agents import LoadedAgent
from flexrl_app.labels import checkpoint_label
from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.evaluation import Rollout
from flexrl_core.inspection import experiment_view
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
RolloutFn = Callable[..., Rollout]
"""``(agent, experiment, seed)`` -> the recorded rollout; the default, ``rollout_for``, also
takes ``steps=`` (the first steps only), which is what makes previews possible."""

PREVIEW_STEPS = 100
"""Steps of a rollout recorded first and shown at once, while the whole episode (1000 steps
on the cartpoles: 3-8 s of CPU) is recorded in the background and then swapped in place
(issue 21.5: a replay ready in <= 5 s). A deterministic policy from the same start: the
preview is exactly the whole episode's first steps."""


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
        preview_steps: int | None = None,
    ) -> None:
        self.list_runs, self.list_checkpoints = list_runs, list_checkpoints
        self.load_agent, self._rollout, self.keep = load_agent, rollout, keep
        self.preview_steps = preview_steps
        """Record this many steps first (see :data:`PREVIEW_STEPS`); ``None``: no previews
        (an injected rollout function need not take ``steps=``)."""
        self._rollouts: OrderedDict[tuple, Rollout] = OrderedDict()
        self._recording: dict[tuple, Future] = {}  # whole rollouts being recorded now
        self._lock = threading.Lock()

    def cached(self, run_id: str, ck: CheckpointChoice, e: int, seed: int) -> Rollout | None:
        """The whole rollout, if it was recorded already."""
        key = (run_id, ck.tag, ck.episode, e, seed)
        with self._lock:
            hit = self._rollouts.get(key)
            if hit is not None:
                self._rollouts.move_to_end(key)
            return hit

    def preview(
        self, run_id: str, ck: CheckpointChoice, agent: DDPGAgent, e: int, seed: int
    ) -> Rollout | None:
        """The first :attr:`preview_steps` of the rollout, when previews are on, the
        whole one is not recorded yet and is longer. The caller holds the agent's lock."""
        steps = self.preview_steps
        if steps is None or steps >= agent.config.episode_length():
            return None
        if self.cached(run_id, ck, e, seed) is not None:
            return None
        return self._rollout(agent, e, seed, steps=steps)  # type: ignore[no-any-return]

    def recorded(
        self,
        run_id: str,
        ck: CheckpointChoice,
        agent: DDPGAgent,
        e: int,
        seed: int,
        view: DDPGAgent | None = None,
    ) -> Rollout:
        """The rollout of ``agent`` (experiment ``e``, start ``seed``), recorded once.
        The caller holds the agent's lock, or passes ``view``: a one-experiment copy of
        experiment ``e`` (``experiment_view``) that is rolled out instead, no lock held."""
        key = (run_id, ck.tag, ck.episode, e, seed)
        with self._lock:
            hit = self._rollouts.get(key)
            if hit is not None:
                self._rollouts.move_to_end(key)
                return hit
            running = self._recording.get(key)  # another session records it now: wait
            if running is None:
                self._recording[key] = mine = Future()
        if running is not None:
            return running.result()
        try:
            if view is None:
                rollout = self._rollout(agent, e, seed)
            else:
                rollout = dataclasses.replace(self._rollout(view, 0, seed), experiment=e)
        except BaseException as exc:
            with self._lock:
                del self._recording[key]
            mine.set_exception(exc)
            raise
        with self._lock:
            self._rollouts[key] = rollout
            while len(self._rollouts) > self.keep:
                self._rollouts.popitem(last=False)
            del self._recording[key]
        mine.set_result(rollout)
        return rollout

    def record_whole(
        self, replays: Sequence[Replay], previews: Sequence[int]
    ) -> dict[int, Rollout]:
        """The whole rollouts of ``replays[k]`` for k in ``previews`` (shown as previews),
        each on a private one-experiment copy of its agent: the agent's lock is held only
        to copy it, so surfaces and the API are not kept waiting by the recording."""
        whole = {}
        for k in previews:
            r = replays[k]
            with r.loaded.lock:
                view = experiment_view(r.agent, r.experiment)
            whole[k] = self.recorded(r.run_id, r.checkpoint, r.agent, r.experiment, r.seed, view)
        return whole
