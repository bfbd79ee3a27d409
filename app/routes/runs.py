"""``/api/runs``: create (from a preset or a full config), list, show, cancel, resume and
delete runs. Creating or resuming queues a job in this server's job manager; runs trained
by the CLI in the same data folder are listed alike (but only their own process stops
them)."""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from flexrl_app.deps import (
    AgentsDep,
    JobsDep,
    RunDep,
    StoreDep,
    WholeRunId,
    conflict,
    field_error,
    find_run,
    invalid,
)
from flexrl_app.jobs import JobConflictError, JobManager
from flexrl_app.routes.presets import stage_rows
from flexrl_app.schemas import (
    EvaluationOut,
    JobAction,
    Progress,
    RunAnnotate,
    RunCreate,
    RunOut,
)
from flexrl_core.agents.base import resolve_device
from flexrl_core.agents.formats import MAX_FILE_BYTES, PolicyFormatError
from flexrl_core.config import ExperimentConfig
from flexrl_core.policies import import_policy, imported_source
from flexrl_core.presets import preset
from flexrl_core.resources import PrecisionError, TooLargeError, check_precision
from flexrl_core.store import STARTABLE, RunRecord, RunStatus, RunStore, StoreError
from flexrl_core.trainers.imported import NOT_TRAINABLE

router = APIRouter(prefix="/api/runs", tags=["runs"])
# a path of its own: under /api/runs, "import" would read as a run id to GET and DELETE
imports_router = APIRouter(prefix="/api/imports", tags=["runs"])

NOT_FOUND = {404: {"description": "no such run"}}
WHOLE_ID = {400: {"description": "a prefix where the run's whole id is needed"}}
CONFLICT = {409: {"description": "the run's state does not allow it"}}


def run_out(run: RunRecord, store: RunStore, jobs: JobManager) -> RunOut:
    config = run.experiment_config()
    curriculum = config.build_curriculum()
    starts = [s.start_episode for s in curriculum.stages]
    upcoming = min(run.episodes_done, run.episodes - 1)  # the episode trained next
    summary = store.latest_evaluation(run.id)
    job = jobs.state(run.id)
    stored = {k: v for k, v in dataclasses.asdict(run).items() if k != "config"}
    return RunOut(
        **stored,
        config=config,
        stages=stage_rows(config),
        progress=Progress(
            episodes_done=run.episodes_done,
            episodes=run.episodes,
            fraction=run.episodes_done / run.episodes,
            stage=curriculum.stage(upcoming),
            stages=curriculum.num_stages,
            stage_starts=starts,
            eta_s=jobs.progress.eta_s(run),
        ),
        job=job,
        source=imported_source(store, run.id) if run.status == "imported" else None,
        # a study's or search's run is resumed through it (JobManager.resume)
        resumable=job is None and run.status in STARTABLE and run.study is None,
        latest_evaluation=(
            EvaluationOut(
                episode=summary.episode,
                stage=summary.stage,
                mean=_finite(summary.mean),
                std=_finite(summary.std),
                returns=[_finite(r) for r in summary.returns],
            )
            if summary is not None
            else None
        ),
    )


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


def check_runnable(config: ExperimentConfig, loc: list[str | int], jobs: JobManager) -> None:
    """422 for a run this server cannot train: CUDA asked for and absent, bf16 where the
    hardware only emulates it, or more memory than the server's budget (naming the fields
    that make it large)."""
    if config.algorithm == "imported":
        raise field_error([*loc, "algorithm"], NOT_TRAINABLE)
    if config.device == "cuda":
        try:
            resolve_device("cuda")
        except ValueError as exc:
            raise field_error([*loc, "device"], str(exc)) from None
    try:
        check_precision(config)
    except PrecisionError as exc:
        raise field_error([*loc, "precision"], str(exc)) from None
    try:
        jobs.check_fits(config)
    except TooLargeError as exc:
        raise HTTPException(
            status_code=422,
            detail=[{"loc": [*loc, f], "msg": str(exc), "type": "too_large"} for f in exc.fields],
        ) from None


@router.post("", status_code=201, response_model=RunOut)
def create_run(body: RunCreate, response: Response, store: StoreDep, jobs: JobsDep) -> RunOut:
    """Create a run and queue it; it trains when a job slot is free."""
    if body.preset is not None:
        try:
            config = preset(body.preset)
        except ValueError as exc:
            raise field_error(["body", "preset"], str(exc)) from None
        if body.overrides:
            try:
                config = config.with_overrides(**body.overrides)
            except ValidationError as exc:
                raise invalid(exc, ("body", "overrides")) from None
        loc: list[str | int] = ["body", "overrides"]
    else:
        assert body.config is not None  # RunCreate checks that one of them is given
        config, loc = body.config, ["body", "config"]
    check_runnable(config, loc, jobs)
    run = store.create_run(config, name=body.name or config.name or body.preset)
    try:
        jobs.submit(run.id)
    except JobConflictError as exc:  # shutting down: the run stays queued, resumable later
        raise conflict(exc) from None
    response.headers["Location"] = f"/api/runs/{run.id}"
    return run_out(store.get_run(run.id), store, jobs)


@imports_router.post(
    "",
    status_code=201,
    response_model=RunOut,
    responses={413: {"description": "over the size limit"}, 422: {"description": "refused"}},
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}
            },
        }
    },
)
async def import_run(
    request: Request,
    store: StoreDep,
    jobs: JobsDep,
    task: Annotated[str, Query(description="the task the policy acts in")],
    filename: Annotated[
        str, Query(min_length=1, max_length=200, description="the file's name (its format)")
    ],
    name: Annotated[str | None, Query(max_length=200)] = None,
) -> RunOut:
    """Import a policy trained elsewhere (issue 38 §3): the request's body is the file's
    bytes, a Stable-Baselines3 ``.zip`` or a zip of ``flexrl-policy.toml`` and its state
    dict; at most 64 MiB. Nothing in it is unpickled. The new run has status
    ``imported`` and one checkpoint, and is inspected like any run."""
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > MAX_FILE_BYTES:
            raise HTTPException(
                413, f"{filename}: over {MAX_FILE_BYTES // 2**20} MiB; policy files up to that"
            )
        chunks.append(chunk)
    if not size:
        raise field_error(["body"], "empty body: send the policy file's bytes")
    try:
        run = await run_in_threadpool(
            import_policy, store.data_dir, task, data=b"".join(chunks), filename=filename, name=name
        )
    except PolicyFormatError as exc:
        raise field_error(["body"], str(exc)) from None
    return run_out(store.get_run(run.id), store, jobs)


@router.get("", response_model=list[RunOut])
def list_runs(
    store: StoreDep,
    jobs: JobsDep,
    status: Annotated[RunStatus | None, Query(description="only runs with this status")] = None,
) -> list[RunOut]:
    """Every run in the data folder, newest first (CLI runs included)."""
    return [run_out(r, store, jobs) for r in store.list_runs(status)]


@router.get("/{run_id}", response_model=RunOut, responses=NOT_FOUND)
def get_run(run: RunDep, store: StoreDep, jobs: JobsDep) -> RunOut:
    return run_out(run, store, jobs)


@router.patch("/{run_id}", response_model=RunOut, responses=NOT_FOUND)
def annotate_run(body: RunAnnotate, run: RunDep, store: StoreDep, jobs: JobsDep) -> RunOut:
    """Set the run's tags and/or note (issue 41 §3); its training, if any, goes on."""
    try:
        updated = store.annotate(run.id, body.tags, body.note)
    except ValueError as exc:
        field = "note" if str(exc).startswith("the note") else "tags"
        raise field_error(["body", field], str(exc)) from None
    return run_out(updated, store, jobs)


@router.post(
    "/{run_id}/cancel",
    status_code=202,
    response_model=JobAction,
    responses={**NOT_FOUND, **CONFLICT},
)
def cancel_run(run: RunDep, store: StoreDep, jobs: JobsDep) -> JobAction:
    """Stop a running job at its next episode boundary (it keeps what it recorded, and
    can be resumed), or drop a queued one."""
    try:
        action = jobs.cancel(run)
    except JobConflictError as exc:
        raise conflict(exc) from None
    return JobAction(action=action, run=run_out(store.get_run(run.id), store, jobs))  # type: ignore[arg-type]


@router.post(
    "/{run_id}/resume",
    status_code=202,
    response_model=JobAction,
    responses={**NOT_FOUND, **CONFLICT},
)
def resume_run(run: RunDep, store: StoreDep, jobs: JobsDep) -> JobAction:
    """Queue an interrupted or cancelled run to continue from its newest good checkpoint.
    The replay memory is not checkpointed: the run re-enters its stage with an empty
    memory and warm-up episodes, as at a stage switch (thesis §4-2)."""
    try:
        jobs.resume(run)
    except JobConflictError as exc:
        raise conflict(exc) from None
    except TooLargeError as exc:  # the server's budget is smaller than the one it ran with
        raise HTTPException(status_code=422, detail=str(exc)) from None
    return JobAction(action="queued", run=run_out(store.get_run(run.id), store, jobs))


@router.delete(
    "/{run_id}",
    status_code=204,
    response_class=Response,
    responses={**NOT_FOUND, **CONFLICT, **WHOLE_ID},
)
def delete_run(run_id: WholeRunId, store: StoreDep, jobs: JobsDep, agents: AgentsDep) -> Response:
    """Remove a run that is not training, with its metrics, events and checkpoint files.
    Only by its whole id: a prefix, which reads a run everywhere else, deletes nothing."""
    run = find_run(run_id, store)  # not RunDep, whose path parameter says "or a prefix"
    if run_id != run.id:
        raise HTTPException(400, f"deleting needs the run's whole id ({run.id!r}), not {run_id!r}")
    state = jobs.state(run.id)
    if state == "queued":
        jobs.cancel(run)
    elif state == "running" or run.status == "running":
        raise HTTPException(409, f"run {run.id} is training; cancel it before deleting it")
    try:
        store.delete_run(run.id)
    except StoreError as exc:
        raise HTTPException(409, str(exc)) from None
    jobs.progress.forget(run.id)
    agents.forget(run.id)
    return Response(status_code=204)
