"""``/api/studies``: the studies in the data folder (``flexrl study``), their live summary
(statistics and verdicts from the runs as they are now), their progress and their report
page; and studies launched, cancelled and resumed from the page (issue 21 §3).

The numbers are ``flexrl_core.studies``'s; this module only serves them. The study job
(one at a time, a child process watched by a thread) is ``flexrl_app.study_jobs``; this
router's lifespan starts it and stops it with the server. The report is the same
self-contained HTML that ``flexrl report`` writes, rendered afresh from the store."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated, Any

from anyio import to_thread
from fastapi import APIRouter, Depends, FastAPI, HTTPException, Path, Request
from fastapi.responses import HTMLResponse
from pydantic import BaseModel, ConfigDict, Field

from flexrl_app.deps import JobsDep, SettingsDep, StoreDep, field_error, launch_refusals
from flexrl_app.study_jobs import (
    Plan,
    StudyConflictError,
    StudyJobs,
    StudySource,
    builtin_catalog,
    plan_study,
    study_progress,
)
from flexrl_core.store import RunStore, UnknownRunError
from flexrl_core.studies.analysis import summarize
from flexrl_core.studies.builtin import builtin_studies
from flexrl_core.studies.records import list_study_records, read_study_record
from flexrl_core.studies.report import render_report
from flexrl_core.studies.spec import SCALES, StudyError


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Inside the app's own lifespan (FastAPI merges a router's): the job manager exists."""
    settings = app.state.settings
    app.state.studies = StudyJobs(
        settings.data_dir, settings.torch_threads, app.state.jobs.memory_budget, settings.ray
    )
    try:
        yield
    finally:
        await to_thread.run_sync(app.state.studies.shutdown, settings.shutdown_timeout_s)


router = APIRouter(prefix="/api/studies", tags=["studies"], lifespan=_lifespan)

StudyId = Annotated[str, Path(pattern=r"^[A-Za-z0-9_.=-]{1,128}$", description="a study id")]


def get_study_jobs(request: Request) -> StudyJobs:
    return request.app.state.studies


StudyJobsDep = Annotated[StudyJobs, Depends(get_study_jobs)]


class StudyLaunch(BaseModel):
    """A study to run: a built-in one by name, or a TOML definition (as ``flexrl study
    FILE.toml`` reads), at one scale."""

    model_config = ConfigDict(extra="forbid")
    name: str | None = Field(
        None, max_length=128, description="a built-in study (GET /api/studies/builtin)"
    )
    toml: str | None = Field(None, max_length=200_000, description="a TOML study definition")
    scale: str = Field("smoke", max_length=32, description=f"one of {', '.join(SCALES)}")
    chunk: int | None = Field(
        None, ge=1, le=1_000_000, description="train the variants in turns of this many episodes"
    )


class StudyResume(BaseModel):
    model_config = ConfigDict(extra="forbid")
    chunk: int | None = Field(
        None, ge=1, le=1_000_000, description="turns of this many episodes (default: as launched)"
    )


def _record(settings: SettingsDep, study_id: str) -> dict[str, Any]:
    try:
        return read_study_record(settings.data_dir, study_id)
    except StudyError as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None


NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"description": "no such study in the data folder"}
}
REFUSED: dict[int | str, dict[str, Any]] = {
    409: {"description": "a study runs already, or the study's state does not allow it"},
    422: {"description": "an unknown study or scale, a malformed TOML, or too large a study"},
}


def _progress(
    settings: SettingsDep, studies: StudyJobs, jobs: Any, store: Any, sid: str
) -> dict[str, Any]:
    job = studies.job(sid)
    try:
        record: dict[str, Any] | None = read_study_record(settings.data_dir, sid)
    except StudyError as exc:
        if job is None:
            raise HTTPException(status_code=404, detail=str(exc)) from None
        record = None  # launched, its runner not yet started
    return study_progress(record, job, store, jobs.progress, studies.spec(sid))


@router.get("", summary="studies in the data folder, newest first, with their progress")
def list_studies(
    settings: SettingsDep, studies: StudyJobsDep, jobs: JobsDep, store: StoreDep
) -> list[dict[str, Any]]:
    records = list_study_records(settings.data_dir)
    records.sort(key=lambda r: -r.get("updated_at", 0))
    keys = ("study_id", "name", "title", "figure", "scale", "status", "runs", "wall_s")
    out = []
    active = studies.active
    if active is not None and not any(r["study_id"] == active.study_id for r in records):
        plan = active.plan
        out.append(
            {"study_id": plan.study_id, "name": plan.study.name, "title": plan.study.title,
             "figure": plan.study.figure, "scale": plan.scale, "status": "queued", "runs": {},
             "wall_s": 0.0}
        )  # fmt: skip
    out += [{k: r.get(k) for k in keys} for r in records]
    for item in out:
        try:
            p = _progress(settings, studies, jobs, store, item["study_id"])
        except (KeyError, TypeError, ValueError):  # a record of an older version: listed as it is
            p = {"job": None, "episodes_done": None, "episodes": None, "eta_s": None}
        item.update({k: p[k] for k in ("job", "episodes_done", "episodes", "eta_s")})
    return out


@router.get("/builtin", summary="the built-in studies and the scales each defines")
def list_builtin() -> list[dict[str, Any]]:
    return builtin_catalog()


def _plan(body: StudyLaunch) -> Plan:
    """The launch's study, or a 422 naming the field at fault."""
    if (body.name is None) == (body.toml is None):
        raise field_error(["body", "name"], "give either `name` (a built-in study) or `toml`")
    where = "name" if body.name is not None else "toml"
    if body.name is not None:
        if body.name not in builtin_studies():
            try:
                StudySource("builtin", body.name).load()  # its message suggests a name
            except StudyError as exc:
                raise field_error(["body", "name"], str(exc)) from None
        source = StudySource("builtin", body.name)
    else:
        assert body.toml is not None
        source = StudySource("toml", body.toml)
    try:
        study = source.load()
    except StudyError as exc:
        raise field_error(["body", where], str(exc)) from None
    try:
        study.scale(body.scale)
    except StudyError as exc:
        raise field_error(["body", "scale"], str(exc)) from None
    try:
        return plan_study(source, body.scale)
    except StudyError as exc:
        raise field_error(["body", where], str(exc)) from None


def _launch(studies: StudyJobs, plan: Plan, chunk: int | None) -> None:
    try:
        with launch_refusals():
            studies.launch(plan, chunk)
    except StudyError as exc:
        raise field_error(["body", "chunk"], str(exc)) from None


@router.post(
    "",
    status_code=202,
    summary="run (or continue) a study in the background",
    responses=REFUSED,
)
def launch_study(
    body: StudyLaunch, settings: SettingsDep, studies: StudyJobsDep, jobs: JobsDep, store: StoreDep
) -> dict[str, Any]:
    """One study at a time; a finished study is not run again (its report is ready) unless
    a run of it was deleted since."""
    plan = _plan(body)
    try:
        record = read_study_record(settings.data_dir, plan.study_id)
        if record.get("status") == "finished" and _every_run_finished(store, record):
            raise HTTPException(
                status_code=409,
                detail=f"study {plan.study_id} is finished already: see its report",
            )
    except StudyError:
        pass  # a new study
    _launch(studies, plan, body.chunk)
    return _progress(settings, studies, jobs, store, plan.study_id)


@router.get(
    "/{study_id}/progress",
    summary="episodes done per variant, estimated cost and ETA",
    responses=NOT_FOUND,
)
def progress(
    settings: SettingsDep, studies: StudyJobsDep, jobs: JobsDep, store: StoreDep, study_id: StudyId
) -> dict[str, Any]:
    return _progress(settings, studies, jobs, store, study_id)


@router.post(
    "/{study_id}/cancel",
    status_code=202,
    summary="stop the study (its runs stay resumable)",
    responses={**NOT_FOUND, 409: REFUSED[409]},
)
def cancel_study(
    settings: SettingsDep, studies: StudyJobsDep, jobs: JobsDep, store: StoreDep, study_id: StudyId
) -> dict[str, Any]:
    """Stops the study the way Ctrl-C stops ``flexrl study``: the run training is marked
    ``interrupted`` at its latest checkpoint, from which resume continues exactly."""
    _progress(settings, studies, jobs, store, study_id)  # 404 for an unknown one
    try:
        studies.cancel(study_id)
    except StudyConflictError as exc:
        raise HTTPException(status_code=409, detail=str(exc)) from None
    return _progress(settings, studies, jobs, store, study_id)


def _every_run_finished(store: RunStore, record: dict[str, Any]) -> bool:
    """Whether each of the study's runs is in the store and finished: a run deleted since
    (in the dashboard) leaves a finished study with a variant to train again."""
    for run_id in record.get("runs", {}).values():
        try:
            if store.get_run(run_id).status != "finished":
                return False
        except UnknownRunError:
            return False
    return True


@router.post(
    "/{study_id}/resume",
    status_code=202,
    summary="continue an interrupted study",
    responses={**NOT_FOUND, **REFUSED},
)
def resume_study(
    settings: SettingsDep,
    studies: StudyJobsDep,
    jobs: JobsDep,
    store: StoreDep,
    study_id: StudyId,
    body: StudyResume | None = None,
) -> dict[str, Any]:
    record = _record(settings, study_id)
    if record.get("status") == "finished" and _every_run_finished(store, record):
        raise HTTPException(status_code=409, detail=f"study {study_id} is finished: nothing to run")
    spec = studies.spec(study_id)
    if spec is not None:  # launched here: the same source
        source = StudySource(**spec["source"])
    elif record.get("name") in builtin_studies():
        source = StudySource("builtin", record["name"])
    else:
        import json

        source = StudySource("definition", json.dumps(record.get("definition", {})))
    try:
        plan = plan_study(source, record["scale"])
    except StudyError as exc:
        raise HTTPException(status_code=409, detail=f"study {study_id}: {exc}") from None
    if plan.study_id != study_id:
        raise HTTPException(
            status_code=409,
            detail=f"study {study_id}: its definition changed since it ran (it expands to "
            f"{plan.study_id} now); run it with `flexrl study` and its original file",
        )
    chunk = body.chunk if body is not None and body.chunk is not None else None
    if chunk is None and spec is not None:
        chunk = spec.get("chunk")
    _launch(studies, plan, chunk)
    return _progress(settings, studies, jobs, store, study_id)


@router.get(
    "/{study_id}/summary", summary="statistics and verdicts, computed now", responses=NOT_FOUND
)
async def study_summary(settings: SettingsDep, study_id: StudyId) -> dict[str, Any]:
    record = _record(settings, study_id)
    return await to_thread.run_sync(summarize, settings.data_dir, record)


@router.get(
    "/{study_id}/report",
    response_class=HTMLResponse,
    summary="the report page",
    responses=NOT_FOUND,
)
async def study_report(settings: SettingsDep, study_id: StudyId) -> HTMLResponse:
    record = _record(settings, study_id)
    summary = await to_thread.run_sync(summarize, settings.data_dir, record)
    return HTMLResponse(render_report(summary))
