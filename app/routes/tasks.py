"""``/api/tasks``: every registered task with its named entries, reward components and
the default ranges of its entries (for curriculum tables, plots and sliders)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Path

from flexrl_app.schemas import StageMask, TaskOut, task_spec_out
from flexrl_core.inspection import action_scales, entry_range
from flexrl_core.tasks import task_names, task_spec
from flexrl_core.tasks.base import TaskSpec

router = APIRouter(prefix="/api/tasks", tags=["tasks"])


def _mask(spec: TaskSpec, patterns: tuple[str, ...]) -> StageMask:
    """The entries a sub-task's patterns name, as 0/1 rows (the library's own matching)."""
    hits = {n for p in patterns for n in spec.match(p)}
    return StageMask(
        states=[int(n in hits) for n in spec.observation_names],
        actions=[int(n in hits) for n in spec.action_names],
    )


def task_out(spec: TaskSpec) -> TaskOut:
    # declared angles (spec.angles) are entries of their own for sliders and axes, in rad
    names = spec.observation_names + tuple(spec.angles) + spec.action_names
    return TaskOut(
        spec=task_spec_out(spec),
        entry_ranges={n: entry_range(spec, n) for n in names},
        units={**{n: spec.units.get(n, "") for n in names}, **dict.fromkeys(spec.angles, "rad")},
        action_scales=action_scales(spec.name),
        subtask_masks={k: _mask(spec, v) for k, v in spec.subtasks.items()},
    )


_listed: dict[str, TaskOut] = {}  # name -> its view; a spec does not change once registered


@router.get("", response_model=list[TaskOut])
def list_tasks() -> list[TaskOut]:
    """Every registered task. Each view is built once (60-odd of them, ~1.2 s in all on a
    2-core EPYC, and the page asks at every load); a task registered later (a Gymnasium
    id named since) is added when it first appears."""
    names = task_names()
    for n in names:
        if n not in _listed:
            _listed[n] = task_out(task_spec(n))
    return [_listed[n] for n in names]


@router.get(
    "/{name:path}", response_model=TaskOut, responses={404: {"description": "unknown task"}}
)
def get_task(name: str = Path(max_length=100)) -> TaskOut:
    """One task; a family's name holds a slash (``dmc/walker-walk``, ``gym/Pendulum-v1``:
    a Gymnasium id is registered when first named)."""
    try:
        spec = task_spec(name)
    except ValueError as exc:  # unknown, or a gym id that cannot be a task: says why
        raise HTTPException(404, str(exc)) from None
    return task_out(spec)
