"""What the run store hands out: typed records of runs, metrics, events and checkpoints,
and the errors it raises. Each record is declared once; the SQL columns of ``runs`` are
:class:`RunRecord`'s fields (``tests/test_store.py`` checks the table against it)."""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, NamedTuple

from flexrl_core.config import ExperimentConfig, parse_config
from flexrl_core.events import pooled_mean_std


# -- errors -------------------------------------------------------------------------------
class StoreError(RuntimeError):
    """A problem with the data folder, said in words a user can act on."""


class UnknownRunError(StoreError, LookupError):
    """No run has this id (or id prefix)."""


class CheckpointError(StoreError):
    """A checkpoint is missing, damaged or does not fit the run."""


# -- records ------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunRecord:
    id: str
    name: str
    config: dict[str, Any]  # ExperimentConfig as JSON
    task: str
    experiments: int
    episodes: int
    status: str
    episodes_done: int
    created_at: float
    started_at: float | None
    updated_at: float
    ended_at: float | None
    error: str
    pid: int | None
    host: str | None
    study: str | None = None  # the study this run belongs to (flexrl_core.studies), if any
    tags: tuple[str, ...] = ()  # the user's labels (issue 41 §3), kept by export
    note: str = ""  # the user's free text about the run

    def experiment_config(self) -> ExperimentConfig:
        return parse_config(self.config)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: every field, times as ISO 8601 UTC strings."""
        d = asdict(self)
        for key in _TIME_FIELDS:
            d[key] = iso_time(d[key])
        d["tags"] = list(self.tags)
        return d


RUN_COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(RunRecord))
"""The ``runs`` columns a :class:`RunRecord` is read from, in field order."""
_TIME_FIELDS = ("created_at", "started_at", "updated_at", "ended_at")


class MetricRow(NamedTuple):
    run_id: str
    kind: str  # "train" or "eval"
    episode: int
    stage: int
    experiment: int
    value: float  # train: the episode's return; eval: mean return over the starts
    std: float | None  # eval: std over the starts
    components: tuple[float, ...]  # (C,) per reward component, as value
    critic_loss: float | None  # train only


class EventRecord(NamedTuple):
    run_id: str
    seq: int
    kind: str
    data: dict[str, Any]  # Event.to_dict(), or a store event (``status``, ``resumed``)
    created_at: float


class CheckpointRecord(NamedTuple):
    run_id: str
    tag: str
    episode: int  # last trained episode; the checkpoint continues at episode + 1
    stage: int
    path: Path
    size: int
    sha256: str
    created_at: float


class EvalSummary(NamedTuple):
    """One evaluation over all experiments (thesis Fig. 7/8: one point of the curve)."""

    episode: int
    stage: int
    returns: tuple[float, ...]  # (E,) mean over starts
    mean: float  # over experiments
    std: float  # over every experiment and start (pooled from the per-experiment stds)


def summarise_evaluation(rows: list[MetricRow]) -> EvalSummary:
    """One evaluation's rows (one per experiment) -> its point on the learning curve."""
    returns = [r.value if r.value is not None else math.nan for r in rows]
    mean, std = pooled_mean_std(returns, [r.std or 0.0 for r in rows])
    return EvalSummary(rows[0].episode, rows[0].stage, tuple(returns), mean, std)


def iso_time(t: float | None) -> str | None:
    if t is None:
        return None
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + f".{int(t % 1 * 1000):03d}Z"
