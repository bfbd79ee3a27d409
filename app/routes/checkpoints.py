"""``/api/runs/{id}/checkpoints``: a run's checkpoints, and what a checkpoint's policy
does: a rollout (thesis Figs. 4-1 to 4-8) and actor / critic surfaces over two chosen
entries (thesis §9-1, Figs. 5-1, 5-4), computed by ``flexrl_core.inspection``; the
coupling index and the critic's calibration over its own rollouts (issue 21), computed by
``flexrl_core.diagnostics``.

These are plain ``def`` routes: FastAPI runs them in its thread pool, so a surface being
computed never blocks the event loop (and the live streams with it).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Mapping
from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, HTTPException, Query
from pydantic import BaseModel, Field

from flexrl_app.agents import LoadedAgent
from flexrl_app.deps import (
    AgentsDep,
    RunDep,
    StoreDep,
    Tag,
    field_error,
    find_run,
    loaded_agent,
)
from flexrl_app.labels import checkpoint_label
from flexrl_app.schemas import (
    CalibrationOut,
    CheckpointOut,
    CouplingOut,
    RangesOut,
    RolloutOut,
    SurfaceOut,
    SurfaceRequest,
)
from flexrl_core.diagnostics import (
    GroupBy,
    Network,
    NoActorCriticError,
    Tail,
    Visits,
    Weighting,
    coupling_index,
    critic_calibration,
    require_actor_critic,
    visit,
)
from flexrl_core.inspection import (
    Surface,
    action_scales,
    actor_surface,
    critic_surface,
    q_bounds,
    rollout_ranges,
    value_name,
)
from flexrl_core.store import CheckpointError, CheckpointRecord, RunRecord
from flexrl_core.tasks.base import TaskSpec

router = APIRouter(prefix="/api/runs", tags=["checkpoints"])

MAX_ROLLOUT_STEPS = 10_000
NOT_FOUND = {404: {"description": "no such run or checkpoint"}}


def checkpoint_out(c: CheckpointRecord) -> CheckpointOut:
    stored = {k: v for k, v in c._asdict().items() if k in CheckpointOut.model_fields}
    return CheckpointOut(**stored, label=checkpoint_label(c.tag, c.stage, c.episode))


@router.get("/{run_id}/checkpoints", response_model=list[CheckpointOut], responses=NOT_FOUND)
def list_checkpoints(run: RunDep, store: StoreDep) -> list[CheckpointOut]:
    """Oldest first: ``stage-<k>-end`` (all kept), ``eval-<episode>`` (the newest few),
    ``latest`` (rolling)."""
    return [checkpoint_out(c) for c in store.checkpoints(run.id)]


def _check_experiment(run: RunRecord, experiment: int, loc: list[str | int]) -> None:
    """404, as for a missing checkpoint: the experiment is a part of the run that is not
    there (the schema cannot bound it: it depends on the run)."""
    if experiment >= run.experiments:
        raise HTTPException(
            status_code=404,
            detail=f"run {run.id} has {run.experiments} experiments (0 to "
            f"{run.experiments - 1}); no experiment {experiment} ({'.'.join(map(str, loc))})",
        )


@router.get("/{run_id}/checkpoints/{tag}/rollout", response_model=RolloutOut, responses=NOT_FOUND)
def rollout(
    run: RunDep,
    tag: Tag,
    agents: AgentsDep,
    experiment: Annotated[int, Query(ge=0, description="which experiment's policy")] = 0,
    seed: Annotated[int, Query(ge=0, le=2**63 - 1, description="draws the start state")] = 0,
    steps: Annotated[
        int | None, Query(ge=1, le=MAX_ROLLOUT_STEPS, description="default: the run's")
    ] = None,
) -> RolloutOut:
    """One deterministic episode of one experiment from the start drawn with ``seed``, at
    the checkpoint's stage (its masks; the Reacher with the stage's links)."""
    _check_experiment(run, experiment, ["query", "experiment"])
    loaded = loaded_agent(agents, run, tag)
    record = loaded.checkpoint
    with loaded.lock:
        r = loaded.rollout(experiment, seed, steps)
    T = len(r.rewards)
    return RolloutOut(
        run_id=run.id,
        checkpoint=record.tag,
        episode=record.episode,
        stage=r.stage,
        experiment=experiment,
        seed=seed,
        task=r.task,
        observation_names=r.observation_names,
        action_names=r.action_names,
        reward_components=r.reward_components,
        control_timestep=r.control_timestep,
        time=(np.arange(T + 1) * r.control_timestep).tolist(),
        states=r.states.tolist(),
        actions=r.actions.tolist(),
        rewards=r.rewards.tolist(),
        components=r.components.reshape(T, -1).tolist(),
        total_return=float(r.rewards.sum()),
        component_returns=r.components.reshape(T, -1).sum(axis=0).tolist(),
    )


RANGE_STARTS = 3
"""Rollouts (start seeds 0, 1, 2: the rollout view's first starts) a checkpoint's slider
ranges are taken from."""
_ranges_cache: OrderedDict[tuple, RangesOut] = OrderedDict()
_ranges_lock = threading.Lock()


@router.get("/{run_id}/checkpoints/{tag}/ranges", response_model=RangesOut, responses=NOT_FOUND)
def ranges(
    run: RunDep,
    tag: Tag,
    agents: AgentsDep,
    experiment: Annotated[int, Query(ge=0, description="whose rollouts")] = 0,
) -> RangesOut:
    """Slider and axis ranges of every state entry (and declared angle) from the states
    this checkpoint's policy visits: its deterministic rollouts from the first
    ``RANGE_STARTS`` start seeds (issue 13 item 4), padded by 10 % and kept within each
    entry's bounds. Computed once per checkpoint file and experiment."""
    _check_experiment(run, experiment, ["query", "experiment"])
    loaded = loaded_agent(agents, run, tag)
    key = (run.id, loaded.checkpoint.sha256, experiment)
    with _ranges_lock:
        if key in _ranges_cache:
            return _ranges_cache[key]
    with loaded.lock:
        rollouts = [loaded.rollout(experiment, seed) for seed in range(RANGE_STARTS)]
    states = np.concatenate([r.states for r in rollouts])
    spec = loaded.agent.spec
    out = RangesOut(
        run_id=run.id,
        checkpoint=loaded.checkpoint.tag,
        experiment=experiment,
        seeds=list(range(RANGE_STARTS)),
        steps=len(states),
        ranges={**rollout_ranges(spec, states), **{n: _pair(spec, n) for n in spec.action_names}},
    )
    with _ranges_lock:
        _ranges_cache[key] = out
        while len(_ranges_cache) > 64:
            _ranges_cache.popitem(last=False)
    return out


def _pair(spec: TaskSpec, name: str) -> tuple[float, float]:
    i = spec.action_names.index(name)
    return float(spec.action_low[i]), float(spec.action_high[i])


def _check_names(
    body: SurfaceRequest,
    states: tuple[str, ...],
    actions: tuple[str, ...],
    spec_angles: Mapping[str, tuple[str, str]],
) -> None:
    """Every entry the body names must be the task's: a 422 at that field otherwise."""
    angles = tuple(spec_angles)
    axis_ok = (states + angles + actions) if body.kind == "critic" else states + angles
    for field in ("x", "y"):
        name = getattr(body, field)
        if name not in axis_ok:
            what = "state or action entry" if body.kind == "critic" else "state entry"
            raise field_error(
                ["body", field], f"{name!r} is not a {what} of this task: {', '.join(axis_ok)}"
            )
    if body.x == body.y:
        raise field_error(["body", "y"], "x and y must be two different entries")
    if body.action is not None and body.action not in actions:
        raise field_error(["body", "action"], f"{body.action!r} is not one of {', '.join(actions)}")
    for name in body.held_actions or []:
        if name not in actions:
            raise field_error(
                ["body", "held_actions"], f"{name!r} is not one of {', '.join(actions)}"
            )
    for field, names in (("fixed", states), ("fixed_actions", actions)):
        for name in getattr(body, field):
            if name not in names:
                raise field_error(["body", field, name], f"not one of {', '.join(names)}")
    for field in ("x_range", "y_range"):
        r = getattr(body, field)
        if r is not None and not r[0] < r[1]:
            raise field_error(["body", field], "must be [low, high] with low < high")


def _surface_of(
    loaded: LoadedAgent, body: SurfaceRequest
) -> tuple[Surface, tuple[float | None, float | None]]:
    """One checkpoint's surface as the body asks, with its z bounds."""
    agent = loaded.agent
    spec = agent.spec
    with loaded.lock:
        if body.kind == "actor":
            action = body.action or spec.action_names[0]
            s = actor_surface(
                agent, body.experiment, body.x, body.y, action, body.fixed, body.grid,
                body.x_range, body.y_range, loaded.views,
            )  # fmt: skip
            i = spec.action_names.index(action)
            return s, (spec.action_low[i], spec.action_high[i])
        held = [n for n in body.held_actions or [] if n not in (body.x, body.y)]
        fixed_actions = {k: v for k, v in body.fixed_actions.items() if k in held}
        s = critic_surface(
            agent, body.experiment, body.x, body.y, held or None, body.fixed,
            fixed_actions, body.grid, body.x_range, body.y_range, loaded.views,
        )  # fmt: skip
        lo, hi = q_bounds(agent)
    return s, (lo if np.isfinite(lo) else None, hi if np.isfinite(hi) else None)


def _difference_bounds(b: tuple[float | None, float | None]) -> tuple[float | None, float | None]:
    """The range of a − b for a, b in [lo, hi]: ±(hi − lo)."""
    if b[0] is None or b[1] is None:
        return (None, None)
    span = float(b[1]) - float(b[0])
    return (-span, span)


@router.post("/{run_id}/checkpoints/{tag}/surface", response_model=SurfaceOut, responses=NOT_FOUND)
def surface(
    run: RunDep, tag: Tag, body: SurfaceRequest, agents: AgentsDep, store: StoreDep
) -> SurfaceOut:
    """The actor's action, or the critic's value, over a grid of two entries with every
    other entry at ``fixed`` (default 0) — the verification plots of thesis §9-1.

    With ``reference`` (another checkpoint of the run), z is this checkpoint's surface
    minus the reference's over the same grid, e.g. ``latest`` − ``stage-0-end``: what
    the switch changed. Each checkpoint is evaluated at its own stage (its masks)."""
    _check_experiment(run, body.experiment, ["body", "experiment"])
    loaded = loaded_agent(agents, run, tag)
    record, spec = loaded.checkpoint, loaded.agent.spec
    _check_names(body, spec.observation_names, spec.action_names, spec.angles)
    reference = None
    if body.reference is not None:
        ref_run = run
        if body.reference_run is not None:
            ref_run = find_run(body.reference_run, store)
            if ref_run.task != run.task:
                raise field_error(
                    ["body", "reference_run"],
                    f"run {ref_run.id} is on task {ref_run.task!r}, run {run.id} on "
                    f"{run.task!r}: a difference of surfaces needs one task",
                )
            _check_experiment(ref_run, body.experiment, ["body", "experiment"])
        try:
            reference = agents.get(ref_run.id, body.reference)
        except CheckpointError as exc:
            raise field_error(["body", "reference"], str(exc)) from None
    t0 = time.perf_counter()
    try:
        s, bounds = _surface_of(loaded, body)
        if reference is not None:
            r, _ = _surface_of(reference, body)
            s = s._replace(z=s.z - r.z, z_name=f"Δ {s.z_name}")
            bounds = _difference_bounds(bounds)
        scale, unit = 1.0, ""
        if body.kind == "actor":
            scale, unit = action_scales(run.task)[s.z_name.removeprefix("Δ ")]
    except ValueError as exc:  # anything the checks above did not foresee, named
        raise field_error(["body"], str(exc)) from None
    return SurfaceOut(
        **{
            **s._asdict(),
            "x_values": s.x_values.tolist(),
            "y_values": s.y_values.tolist(),
            "z": [[float(v) if np.isfinite(v) else None for v in row] for row in s.z],
            "unobserved": list(s.unobserved),
        },
        run_id=run.id,
        checkpoint=record.tag,
        z_bounds=bounds,
        ms=(time.perf_counter() - t0) * 1e3,
        z_scale=scale,
        z_unit=unit,
        reference=reference.checkpoint.tag if reference is not None else None,
        reference_run=body.reference_run if reference is not None else None,
        reference_stage=reference.agent.stage if reference is not None else None,
    )


# -- coupling index and critic calibration (issue 21) ------------------------------------
MAX_STARTS = 20
NO_ACTOR_CRITIC = {
    **NOT_FOUND,
    409: {"description": "the run's algorithm has no DDPG actor and critic (chapter 2)"},
}
_visits_cache: OrderedDict[tuple, Visits] = OrderedDict()
_visits_lock = threading.Lock()
Starts = Annotated[
    int,
    Query(ge=1, le=MAX_STARTS, description="rollouts from start seeds 0 .. starts-1"),
]
# the coupling index's query (one checkpoint's, and the curve over all of them)
ExperimentQuery = Annotated[int, Query(ge=0, description="which experiment's networks")]
GroupsQuery = Annotated[GroupBy, Query(description="state groups: the columns")]
NetworkQuery = Annotated[Network, Query(description="actor: ∂π/∂s; critic: ∂²Q/∂a∂s")]
WeightingQuery = Annotated[
    Weighting, Query(description="raw derivatives, or times each entry's spread")
]


def _ddpg(loaded: LoadedAgent, critic: Literal["", "value", "q"] = "") -> None:
    """409 for an agent without DDPG's actor and critic, naming its algorithm, or (an
    imported policy) without the critic that ``critic`` asks for."""
    try:
        require_actor_critic(loaded.agent, critic)
    except NoActorCriticError as exc:
        raise HTTPException(status_code=409, detail=str(exc)) from None


def _visits(run: RunRecord, loaded: LoadedAgent, experiment: int, starts: int) -> Visits:
    """The checkpoint's deterministic rollouts from seeds 0 .. starts-1, once per
    checkpoint file (both views read the same states). Call with ``loaded.lock`` held."""
    assert loaded.checkpoint is not None
    key = (run.id, loaded.checkpoint.sha256, experiment, starts)
    with _visits_lock:
        hit = _visits_cache.get(key)
    if hit is None:
        hit = visit(loaded.agent, experiment, range(starts), views=loaded.views)
        with _visits_lock:
            _visits_cache[key] = hit
            while len(_visits_cache) > 16:
                _visits_cache.popitem(last=False)
    return hit


@router.get(
    "/{run_id}/checkpoints/{tag}/coupling", response_model=CouplingOut, responses=NO_ACTOR_CRITIC
)
def coupling(
    run: RunDep,
    tag: Tag,
    agents: AgentsDep,
    experiment: ExperimentQuery = 0,
    groups: GroupsQuery = "curriculum",
    network: NetworkQuery = "actor",
    weighting: WeightingQuery = "raw",
    starts: Starts = 3,
) -> CouplingOut:
    """How much each action depends on each group of states, averaged over the states
    the checkpoint's own deterministic rollouts visit (thesis Figs. 5-1, 5-4 as a number):
    see ``flexrl_core.diagnostics`` for the derivatives and the masks."""
    _check_experiment(run, experiment, ["query", "experiment"])
    loaded = loaded_agent(agents, run, tag)
    _ddpg(loaded, "q" if network == "critic" else "")
    with loaded.lock:  # ms: this request's own computing, not its wait for the lock
        t0 = time.perf_counter()
        v = _visits(run, loaded, experiment, starts)
        try:
            c = coupling_index(
                loaded.agent, experiment, v.states.reshape(-1, v.states.shape[-1]), groups,
                network, weighting, views=loaded.views,
            )  # fmt: skip
        except ValueError as exc:  # sub-tasks asked of a task without
            raise field_error(["query", "groups"], str(exc)) from None
    assert loaded.checkpoint is not None
    return CouplingOut(
        run_id=run.id,
        checkpoint=loaded.checkpoint.tag,
        experiment=experiment,
        stage=c.stage,
        network=c.network,
        group_by=groups,
        weighting=c.weighting,
        groups=c.groups,
        members=c.members,
        action_names=c.action_names,
        index=c.matrix.tolist(),
        raw=c.raw.tolist(),
        open_actions=c.open_actions,
        states=c.states,
        seeds=list(v.seeds),
        method=c.method,
        ms=(time.perf_counter() - t0) * 1e3,
    )


@router.get(
    "/{run_id}/checkpoints/{tag}/calibration",
    response_model=CalibrationOut,
    responses=NO_ACTOR_CRITIC,
)
def calibration(
    run: RunDep,
    tag: Tag,
    agents: AgentsDep,
    experiment: Annotated[int, Query(ge=0, description="which experiment's critic")] = 0,
    tail: Annotated[Tail, Query(description="the truncated return's tail")] = "drop",
    tail_tol: Annotated[float, Query(gt=0, lt=1, description="drop: γ^horizon ≤ this")] = 0.05,
    max_points: Annotated[int, Query(ge=0, le=5000, description="scatter points")] = 500,
    starts: Starts = 3,
) -> CalibrationOut:
    """The critic's Q(s, π(s)) against the discounted Monte-Carlo return of the
    deterministic policy from the same states, over the checkpoint's own rollouts."""
    _check_experiment(run, experiment, ["query", "experiment"])
    loaded = loaded_agent(agents, run, tag)
    _ddpg(loaded, "value")
    with loaded.lock:  # ms: this request's own computing, not its wait for the lock
        t0 = time.perf_counter()
        v = _visits(run, loaded, experiment, starts)
        try:
            c = critic_calibration(loaded.agent, v, tail, tail_tol, max_points, views=loaded.views)
        except ValueError as exc:  # γ = 1 with tail=drop
            raise field_error(["query", "tail"], str(exc)) from None
    T = v.rewards.shape[1]
    note = None
    if c.states == 0:
        note = (
            f"no state has {c.horizon} steps left in a {T}-step episode (γ^{c.horizon} ≤ "
            f"{tail_tol} at γ = {c.gamma}): use tail=bootstrap, or a larger tail_tol"
        )
    assert loaded.checkpoint is not None
    return CalibrationOut(
        run_id=run.id,
        checkpoint=loaded.checkpoint.tag,
        **{k: val for k, val in c._asdict().items() if k != "points"},
        seeds=list(v.seeds),
        steps=T,
        points=[(int(i), int(t), float(q), float(g)) for i, t, q, g in c.points],
        value=value_name(loaded.agent),
        note=note,
        ms=(time.perf_counter() - t0) * 1e3,
    )


class CouplingCurveOut(BaseModel):
    """The coupling index at every checkpoint of a run, oldest first (issue 21 §1: the
    curve over checkpoints); ``coupling[i]`` is ``checkpoints[i]``'s."""

    run_id: str
    checkpoints: list[CheckpointOut]
    coupling: list[CouplingOut]
    ms: float = Field(description="server time for the checkpoints not cached yet, ms")


_curve_cache: OrderedDict[tuple, CouplingOut] = OrderedDict()
_curve_lock = threading.Lock()
CURVE_CACHED = 512
"""Coupling answers kept, keyed by checkpoint file (SHA-256) and query: a checkpoint's
index is computed once, a rolling ``latest`` again when it moves on."""


@router.get("/{run_id}/coupling", response_model=CouplingCurveOut, responses=NO_ACTOR_CRITIC)
def coupling_curve(
    run: RunDep,
    store: StoreDep,
    agents: AgentsDep,
    experiment: ExperimentQuery = 0,
    groups: GroupsQuery = "curriculum",
    network: NetworkQuery = "actor",
    weighting: WeightingQuery = "raw",
    starts: Starts = 3,
) -> CouplingCurveOut:
    """The coupling index (as ``…/checkpoints/{tag}/coupling``) of every checkpoint of
    the run, each computed once per checkpoint file and query and cached."""
    _check_experiment(run, experiment, ["query", "experiment"])
    t0 = time.perf_counter()
    shown, out = [], []
    for c in store.checkpoints(run.id):
        key = (run.id, c.sha256, experiment, groups, network, weighting, starts)
        with _curve_lock:
            hit = _curve_cache.get(key)
        if hit is None:
            try:
                hit = coupling(run, c.tag, agents, experiment, groups, network, weighting, starts)
            except HTTPException as exc:
                if exc.status_code == 404:  # replaced or pruned meanwhile (eval-*)
                    continue
                raise
            with _curve_lock:
                _curve_cache[key] = hit
                while len(_curve_cache) > CURVE_CACHED:
                    _curve_cache.popitem(last=False)
        shown.append(checkpoint_out(c))
        out.append(hit.model_copy(update={"checkpoint": c.tag}))
    ms = (time.perf_counter() - t0) * 1e3
    return CouplingCurveOut(run_id=run.id, checkpoints=shown, coupling=out, ms=ms)
