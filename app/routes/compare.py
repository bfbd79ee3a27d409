"""``/api/runs/{id}/compare`` and ``/api/runs/{id}/filmstrip.png``: two checkpoints'
policies from the same start, side by side (thesis Figs. 4-1 to 4-8: states and actions
over an episode), and checkpoints' rollouts as image strips of snapshots every 10 steps
(thesis Figs. 9-17), rendered by MuJoCo offscreen (``flexrl_app.filmstrip``). Issue 13.8.

Plain ``def`` routes: FastAPI runs them in its thread pool, so a rollout or a rendering
never blocks the event loop.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import Response
from pydantic import BaseModel, Field

from flexrl_app.deps import (
    TAG_PATTERN,
    AgentsDep,
    RunDep,
    StoreDep,
    field_error,
    find_run,
    loaded_agent,
)
from flexrl_app.filmstrip import EVERY, FilmstripUnavailableError, render_filmstrip
from flexrl_app.routes.checkpoints import MAX_ROLLOUT_STEPS, NOT_FOUND, rollout
from flexrl_app.schemas import RolloutOut

router = APIRouter(prefix="/api/runs", tags=["checkpoints"])
MAX_ROWS = 2  # A and B: a strip renders up to 2 x 30 frames, a few seconds on a CPU

CheckpointQuery = Annotated[str, Query(pattern=TAG_PATTERN, description="checkpoint tag")]
Experiment = Annotated[int, Query(ge=0, description="which experiment's policy")]
Seed = Annotated[int, Query(ge=0, le=2**63 - 1, description="draws the one start state")]


class CompareOut(BaseModel):
    """Two checkpoints' rollouts of one experiment from the same start."""

    a: RolloutOut
    b: RolloutOut
    start_gap: float = Field(
        description="largest difference between the two first states: 0 when they start "
        "alike (the same seed draws the same start; the Reacher's stage-0 model lacks the "
        "outer link, whose entries then differ)"
    )


@router.get("/{run_id}/compare", response_model=CompareOut, responses=NOT_FOUND)
def compare(
    run: RunDep,
    agents: AgentsDep,
    store: StoreDep,
    a: CheckpointQuery = "stage-0-end",
    b: CheckpointQuery = "latest",
    experiment: Experiment = 0,
    seed: Seed = 0,
    steps: Annotated[
        int | None, Query(ge=1, le=MAX_ROLLOUT_STEPS, description="default: the run's")
    ] = None,
    b_run: Annotated[
        str | None,
        Query(
            pattern=r"^[A-Za-z0-9_-]{1,64}$",
            description="B from another run on the same task (issue 41 §4): what does one "
            "learner's final policy do that the other's does not; default this run",
        ),
    ] = None,
    b_experiment: Annotated[
        int | None, Query(ge=0, description="B's experiment (default: ``experiment``)")
    ] = None,
) -> CompareOut:
    """The deterministic episode of checkpoint ``a`` and of ``b`` (each at its own stage)
    from the start drawn with ``seed``; ``b`` of ``b_run`` when given."""
    other = run
    if b_run is not None:
        other = find_run(b_run, store)
        if other.task != run.task:
            raise field_error(
                ["query", "b_run"],
                f"run {other.id} is on task {other.task!r}, run {run.id} on {run.task!r}: "
                "two policies compare on one task",
            )
    ra = rollout(run, a, agents, experiment, seed, steps)
    rb = rollout(
        other, b, agents, experiment if b_experiment is None else b_experiment, seed, steps
    )
    gap = float(np.max(np.abs(np.asarray(ra.states[0]) - np.asarray(rb.states[0]))))
    return CompareOut(a=ra, b=rb, start_gap=gap)


@router.get(
    "/{run_id}/filmstrip.png",
    response_class=Response,
    responses={
        **NOT_FOUND,
        200: {"content": {"image/png": {}}, "description": "one row of snapshots per tag"},
        503: {"description": "no OpenGL backend for MuJoCo's offscreen renderer"},
    },
)
def filmstrip(
    run: RunDep,
    agents: AgentsDep,
    tag: Annotated[
        list[Annotated[str, Field(pattern=TAG_PATTERN)]] | None,
        Query(min_length=1, max_length=MAX_ROWS, description="checkpoint tags, a row each"),
    ] = None,
    experiment: Experiment = 0,
    seed: Seed = 0,
    every: Annotated[int, Query(ge=1, le=1000, description="steps between snapshots")] = EVERY,
) -> Response:
    """Snapshots of each checkpoint's rollout from the start drawn with ``seed``, every
    ``every`` steps from the first (at most 30, thinned evenly): one PNG, one row per
    tag, one camera for all. Header ``X-Filmstrip-Steps`` lists each column's step."""
    tag = tag or ["latest"]
    if not 1 <= len(tag) <= MAX_ROWS:  # the schema says so too
        raise field_error(["query", "tag"], f"give 1 to {MAX_ROWS} checkpoint tags")
    if experiment >= run.experiments:
        detail = f"run {run.id} has no experiment {experiment} (query.experiment)"
        raise HTTPException(status_code=404, detail=detail)
    recorded = []
    for t in tag:
        loaded = loaded_agent(agents, run, t)
        with loaded.lock:
            recorded.append(loaded.rollout(experiment, seed))
    try:
        strip = render_filmstrip(recorded, every)
    except FilmstripUnavailableError as exc:
        raise HTTPException(status_code=503, detail=str(exc)) from None
    headers = {
        "X-Filmstrip-Steps": ",".join(map(str, strip.steps)),
        "X-Filmstrip-Frame": f"{strip.width}x{strip.height}",
        "Cache-Control": "no-store",
    }
    return Response(strip.png, media_type="image/png", headers=headers)
