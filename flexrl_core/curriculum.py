"""Curricula: which state entries are observed and which actions controlled, per episode.

Thesis §3, Definition 1, eq. 6: ``(M_s, M_a) = CU(e)``. A curriculum is a list of stages,
each opening from a start episode; a stage is written either as 0/1 vectors in the task's
entry order (exactly like the thesis's Tables 2, 3 and 6-1) or as names / glob patterns
over the task's named entries (``cart1/*``, ``*``).

Stages only ever *open* entries: an entry observed in stage k stays observed afterwards.
That is what the zero-initialised weights of flexible DDPG rely on (thesis §4-1), so a
curriculum that closes an entry again is rejected.

The *group* of an entry is the stage in which it is first opened. Groups decide which
weights start at zero in the multi-column actor (thesis Fig. 3) and which columns the
multi-column and progressive critics have (thesis ch. 5).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flexrl_core.tasks.base import TaskSpec

Selector = Sequence[str] | Sequence[int]


@dataclass(frozen=True)
class Stage:
    start_episode: int
    state_mask: np.ndarray  # (S,) float32 0/1
    action_mask: np.ndarray  # (A,) float32 0/1


def _resolve(
    selector: Any, names: tuple[str, ...], spec: TaskSpec, what: str, where: str
) -> np.ndarray:
    """A 0/1 vector or a list of names/globs -> float32 mask over ``names``."""
    if isinstance(selector, str):
        selector = [selector]
    if not isinstance(selector, Sequence) or isinstance(selector, bytes):
        raise ValueError(f"{where}: {what} must be a list of names/patterns or a 0/1 vector")
    items = list(selector)
    if items and all(isinstance(v, (bool, int)) and not isinstance(v, str) for v in items):
        if len(items) != len(names):
            raise ValueError(
                f"{where}: {what} vector has {len(items)} entries, task {spec.name!r} has "
                f"{len(names)} ({', '.join(names)})"
            )
        if any(int(v) not in (0, 1) for v in items):
            raise ValueError(f"{where}: {what} vector must hold only 0 and 1, got {items}")
        return np.asarray(items, dtype=np.float32)
    mask = np.zeros(len(names), dtype=np.float32)
    for pattern in items:
        if not isinstance(pattern, str):
            raise ValueError(
                f"{where}: {what} mixes names and numbers ({pattern!r}); use one or the other"
            )
        matched = set(spec.match(pattern))
        hits = [i for i, n in enumerate(names) if n in matched]
        if not hits:
            raise ValueError(
                f"{where}: {what} entry {pattern!r} matches nothing in task {spec.name!r}; "
                f"its {what} are: {', '.join(names)}"
            )
        mask[hits] = 1.0
    return mask


class Curriculum:
    """Stages -> (state mask, action mask) for every episode (thesis eq. 6).

    ``stages`` is a sequence of mappings ``{"start_episode": int, "states": selector,
    "actions": selector}``; a selector is a list of entry names / glob patterns, or a 0/1
    vector in the task's order. ``states`` and ``actions`` default to everything.
    """

    def __init__(self, spec: TaskSpec, stages: Sequence[Mapping[str, Any]]) -> None:
        self.spec = spec
        if not stages:
            raise ValueError("curriculum: needs at least one stage")
        built: list[Stage] = []
        for k, raw in enumerate(stages):
            where = f"curriculum stage {k}"
            if not isinstance(raw, Mapping):
                raise ValueError(f"{where}: must be a table with start_episode, states, actions")
            unknown = set(raw) - {"start_episode", "states", "actions"}
            if unknown:
                raise ValueError(
                    f"{where}: unknown field(s) {sorted(unknown)}; "
                    "allowed: start_episode, states, actions"
                )
            start = raw.get("start_episode", 0 if k == 0 else None)
            if not isinstance(start, int) or isinstance(start, bool) or start < 0:
                raise ValueError(f"{where}: start_episode must be an integer >= 0, got {start!r}")
            if k == 0 and start != 0:
                raise ValueError(f"{where}: the first stage must start at episode 0, not {start}")
            if built and start <= built[-1].start_episode:
                raise ValueError(
                    f"{where}: start_episode {start} must be greater than the previous "
                    f"stage's ({built[-1].start_episode})"
                )
            s_mask = _resolve(
                raw.get("states", ["*"]), spec.observation_names, spec, "states", where
            )
            a_mask = _resolve(raw.get("actions", ["*"]), spec.action_names, spec, "actions", where)
            if not a_mask.any():
                raise ValueError(f"{where}: controls no action; a stage needs at least one")
            if not s_mask.any():
                raise ValueError(f"{where}: observes no state; a stage needs at least one")
            if built:
                prev = built[-1]
                closed = [
                    n
                    for n, now, before in zip(
                        spec.entry_names(),
                        np.concatenate([s_mask, a_mask]),
                        np.concatenate([prev.state_mask, prev.action_mask]),
                        strict=True,
                    )
                    if before and not now
                ]
                if closed:
                    raise ValueError(
                        f"{where}: closes {', '.join(closed)} opened earlier; stages may "
                        "only open entries (thesis §4-1: weights of new entries start at zero)"
                    )
            built.append(Stage(start, s_mask, a_mask))
        self.stages: tuple[Stage, ...] = tuple(built)
        starts = np.array([s.start_episode for s in built])
        self._starts = starts

    @classmethod
    def full(cls, spec: TaskSpec) -> Curriculum:
        """Normal DDPG: one stage that observes and controls everything."""
        return cls(spec, [{"start_episode": 0, "states": ["*"], "actions": ["*"]}])

    @property
    def num_stages(self) -> int:
        return len(self.stages)

    def stage(self, episode: int) -> int:
        """Index of the stage active in ``episode`` (0-based training episodes)."""
        if episode < 0:
            raise ValueError(f"episode must be >= 0, got {episode}")
        return int(np.searchsorted(self._starts, episode, side="right") - 1)

    def masks(self, episode: int) -> tuple[np.ndarray, np.ndarray]:
        """(state mask (S,), action mask (A,)) for ``episode`` — thesis eq. 6."""
        st = self.stages[self.stage(episode)]
        return st.state_mask, st.action_mask

    def is_switch(self, episode: int) -> bool:
        """True when ``episode`` is the first episode of a stage after the first."""
        return episode > 0 and any(s.start_episode == episode for s in self.stages[1:])

    def state_groups(self) -> np.ndarray:
        """(S,) stage in which each state entry is first observed; -1 if never."""
        return self._groups([s.state_mask for s in self.stages])

    def action_groups(self) -> np.ndarray:
        """(A,) stage in which each action is first controlled; -1 if never."""
        return self._groups([s.action_mask for s in self.stages])

    @staticmethod
    def _groups(masks: list[np.ndarray]) -> np.ndarray:
        stacked = np.stack(masks)  # (K, n)
        opened = stacked.any(axis=0)
        return np.where(opened, stacked.argmax(axis=0), -1).astype(np.int64)

    def table(self) -> list[dict[str, Any]]:
        """The stages as the thesis writes them: rows of 0/1 over the named entries."""
        return [
            {
                "start_episode": s.start_episode,
                "states": [int(v) for v in s.state_mask],
                "actions": [int(v) for v in s.action_mask],
            }
            for s in self.stages
        ]

    def __repr__(self) -> str:
        rows = "; ".join(
            f"ep {s.start_episode}: {''.join(str(int(v)) for v in s.state_mask)}|"
            f"{''.join(str(int(v)) for v in s.action_mask)}"
            for s in self.stages
        )
        return f"Curriculum({self.spec.name}: {rows})"
