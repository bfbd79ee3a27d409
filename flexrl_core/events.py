"""Typed events the training loop emits; the store, the CLI and the web listen.

The loop knows nothing of where events go (STYLE: pure maths, thin runner). Arrays are
plain lists so events serialise to JSON as they are: per-experiment values are indexed by
experiment, per-component values by ``TaskSpec.reward_components``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar, Literal


@dataclass(frozen=True)
class Event:
    kind: ClassVar[str] = "event"

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, **asdict(self)}


@dataclass(frozen=True)
class RunStarted(Event):
    kind: ClassVar[str] = "started"
    experiments: int
    episodes: int
    stages: list[int]  # start episode of each stage
    start_episode: int = 0  # > 0 when a run resumes


@dataclass(frozen=True)
class StageSwitch(Event):
    """A stage begins: replay memory cleared, warm-up follows (thesis §4-2)."""

    kind: ClassVar[str] = "stage"
    episode: int
    stage: int


@dataclass(frozen=True)
class EpisodeEnd(Event):
    """Undiscounted training-episode return (with exploration noise) per experiment."""

    kind: ClassVar[str] = "episode"
    episode: int
    stage: int
    returns: list[float]  # (E,)
    components: list[list[float]]  # (E, C)
    critic_loss: list[float] = field(default_factory=list)  # (E,) mean over the episode
    # The actor on the episode's states, over its open actions (issue 10: a saturated tanh
    # locks the policy into constant ±1 actions): mean |z| before the tanh, and the
    # fraction of actions with |tanh z| > 0.99
    preact_abs: list[float] = field(default_factory=list)  # (E,)
    saturated: list[float] = field(default_factory=list)  # (E,)


@dataclass(frozen=True)
class Evaluation(Event):
    """Deterministic policy from ``eval_starts`` randomised starts (thesis Fig. 7, 8)."""

    kind: ClassVar[str] = "evaluation"
    episode: int
    stage: int
    returns: list[float]  # (E,) mean over starts
    returns_std: list[float]  # (E,) std over starts
    components: list[list[float]]  # (E, C) mean over starts
    # The critic on the evaluation's own episodes (actor-critic learners; issue 21 §2):
    # mean Q(s, π(s)) / mean discounted return, and their Pearson r, per experiment; None
    # where undefined (episodes shorter than the discount horizon; ``diagnostics``)
    q_ratio: list[float | None] = field(default_factory=list)  # (E,)
    q_pearson: list[float | None] = field(default_factory=list)  # (E,)

    def pooled(self) -> tuple[float, float]:
        """(mean over experiments, std over every experiment and start)."""
        return pooled_mean_std(self.returns, self.returns_std)


def pooled_mean_std(means: Sequence[float], stds: Sequence[float]) -> tuple[float, float]:
    """Mean and std of the union of equal-sized groups given each group's mean and std:
    the std pools within- and between-group spread, ``E[std_e² + (mean_e − mean)²]``."""
    mean = sum(means) / len(means)
    var = sum(s * s + (m - mean) ** 2 for m, s in zip(means, stds, strict=True)) / len(means)
    return mean, math.sqrt(var)


@dataclass(frozen=True)
class CheckpointSaved(Event):
    kind: ClassVar[str] = "checkpoint"
    episode: int
    stage: int
    tag: str
    path: str


@dataclass(frozen=True)
class RunEnded(Event):
    kind: ClassVar[str] = "ended"
    status: Literal["finished", "cancelled", "failed", "diverged"]
    episodes: int  # training episodes completed
    error: str = ""
    experiment: int | None = None  # for "diverged": the first experiment that did


# -- what the run store adds to a run's event log -----------------------------------------
@dataclass(frozen=True)
class StatusChanged(Event):
    """The store changed a run's status (created, queued, claimed, stopped, reaped)."""

    kind: ClassVar[str] = "status"
    status: str
    error: str = ""


@dataclass(frozen=True)
class RunResumed(Event):
    """The store re-opened a run from a checkpoint; metrics after it were dropped."""

    kind: ClassVar[str] = "resumed"
    from_episode: int
    previous_status: str
    exact: bool = True  # False: from a checkpoint without the replay memory (warm-up again)


@dataclass(frozen=True)
class PolicyImported(Event):
    """A policy trained elsewhere became this run (``flexrl import``, issue 38 §3)."""

    kind: ClassVar[str] = "imported"
    format: str  # sb3-td3, sb3-sac, sb3-ppo, ..., torch-manifest
    source: str  # the file's name as it was handed in
    sha256: str  # of the file's bytes
    algorithm: str  # as the file names it (TD3, SAC, PPO, ...)
    library: str  # what wrote it (stable-baselines3 2.x, a PyTorch state dict)
    critic: str  # q (Q-networks), v (a value network) or none
    networks: dict[str, list[list[int]]] = field(default_factory=dict)  # (out, in) per layer


EVENT_TYPES: tuple[type[Event], ...] = (
    RunStarted,
    StageSwitch,
    EpisodeEnd,
    Evaluation,
    CheckpointSaved,
    RunEnded,
    StatusChanged,
    RunResumed,
    PolicyImported,
)
"""Every kind of event a run's log holds; the ``kind`` strings are declared only on these
classes (the API serves them to the page at ``/api/events/kinds``)."""


def event_kinds() -> dict[str, str]:
    """Class name -> kind string, for every event type."""
    return {cls.__name__: cls.kind for cls in EVENT_TYPES}
