"""A search's objective (``trial.py``'s module note says why it is this one): the area under
a trial's evaluation curve of the whole task, an evaluation before the curriculum's last
stage counting 0; or, with ``objective = "last"``, its last whole-task evaluation.

Apart from the trainable so that what reads a search without training it (``flexrl
searches``, ``/api/searches``) computes a trial's objective so far without torch or Ray."""

from __future__ import annotations

import numpy as np

from flexrl_core.events import Evaluation
from flexrl_core.store import EvalSummary, RunRecord, RunStore
from flexrl_core.studies import stats


def objective(points: list[tuple[int, float]], kind: str) -> float:
    """The search's objective from ``(episode, whole-task mean return or 0)`` points."""
    if not points:
        return 0.0
    if kind == "last":
        return float(points[-1][1])
    episodes = np.array([p[0] for p in points])
    values = np.array([[p[1] for p in points]])  # (1 seed: the mean curve, points)
    return float(stats.auc(values, episodes)[0])


def whole_task_point(evaluation: Evaluation | EvalSummary, last_stage: int) -> tuple[int, float]:
    """One evaluation as the objective counts it: its mean return in the last stage, else 0."""
    whole = evaluation.stage == last_stage
    return evaluation.episode, float(np.mean(evaluation.returns)) if whole else 0.0


def objective_so_far(store: RunStore, run: RunRecord, kind: str) -> float | None:
    """A trial's objective from its run's stored evaluations: what the trial reported to
    Tune after its latest evaluation, for a trial that has not ended yet (the trials file
    holds a trial's objective for good once it has). None before its first evaluation."""
    evaluations = store.evaluations(run.id)
    if not evaluations:
        return None
    last_stage = run.experiment_config().build_curriculum().num_stages - 1
    return objective([whole_task_point(e, last_stage) for e in evaluations], kind)
