"""``/api/runs/{id}/checkpoints/{tag}/maze``: a tabular maze run's value function and
greedy policy at a checkpoint, cell by cell — the heat maps with arrows of thesis
Figs. 2-6..2-13, drawn by ``static/js/maze.js``."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, HTTPException, Query
from pydantic import BaseModel, Field

from flexrl_app.deps import AgentsDep, RunDep, Tag, loaded_agent
from flexrl_core.config import TABULAR
from flexrl_core.tasks.maze import MOVES, maze_layout

router = APIRouter(prefix="/api/runs", tags=["maze"])


class MazeOut(BaseModel):
    """One experiment's Q table over the maze at a checkpoint (cells row-major, top row
    first as in Fig. 2-5)."""

    run_id: str
    checkpoint: str
    episode: int
    experiment: int
    algorithm: str
    rows: int
    cols: int
    walls: list[list[bool]] = Field(description="(rows, cols) True on a wall")
    start: tuple[int, int] = Field(description="(row, column) of the blue start square")
    goal: tuple[int, int] = Field(description="(row, column) of the green goal square")
    moves: list[str] = Field(description="the actions, in the order of q's last axis")
    q: list[list[list[float]]] = Field(description="(rows, cols, moves) Q(s, a)")
    value: list[list[float | None]] = Field(
        description="(rows, cols) max over moves of Q (Figs. 2-6, 2-9, 2-12); null on walls"
    )
    policy: list[list[int | None]] = Field(
        description="(rows, cols) index of the greedy move (Figs. 2-7, 2-10, 2-13); null on "
        "walls, the goal and cells never updated (all moves still equal)"
    )


@router.get(
    "/{run_id}/checkpoints/{tag}/maze",
    response_model=MazeOut,
    responses={
        404: {"description": "no such run or checkpoint"},
        409: {"description": "the run is not a tabular maze run: it has no maze view"},
    },
)
def maze(
    run: RunDep,
    tag: Tag,
    agents: AgentsDep,
    experiment: Annotated[int, Query(ge=0, description="which experiment's table")] = 0,
) -> MazeOut:
    config = run.experiment_config()
    if config.task != "maze" or config.algorithm not in TABULAR:
        # the request is well formed; the run it names has no such view (409, like a
        # checkpoint asked of a run in a state that lacks it), so a schema-valid request
        # is never a 422
        raise HTTPException(
            status_code=409,
            detail=f"run {run.id} trains {config.algorithm} on {config.task!r}: the maze view "
            f"needs a tabular learner ({', '.join(TABULAR)}) on the maze",
        )
    if experiment >= run.experiments:
        raise HTTPException(
            status_code=404,
            detail=f"run {run.id} has {run.experiments} experiments; no experiment {experiment}",
        )
    loaded = loaded_agent(agents, run, tag)
    with loaded.lock:
        q = np.array(loaded.agent.tables()[experiment])  # (rows, cols, moves)
    layout = maze_layout()
    walls = layout.walls
    value = q.max(axis=2)
    undecided = (q == value[..., None]).all(axis=2)
    policy = q.argmax(axis=2)
    goal = np.zeros_like(walls)
    goal[layout.goal] = True
    record = loaded.checkpoint
    return MazeOut(
        run_id=run.id,
        checkpoint=record.tag if record else tag,
        episode=record.episode if record else -1,
        experiment=experiment,
        algorithm=config.algorithm,
        rows=walls.shape[0],
        cols=walls.shape[1],
        walls=walls.tolist(),
        start=layout.start,
        goal=layout.goal,
        moves=list(MOVES),
        q=q.tolist(),
        value=np.where(walls, None, value).tolist(),
        policy=np.where(walls | goal | undecided, None, policy).tolist(),
    )
