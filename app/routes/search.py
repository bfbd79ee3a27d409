"""``/api/searches``: the curriculum searches in the data folder (``flexrl search``, issue
22): each search's trials (parameters, objective, or while it trains its objective so far,
stopped early, run id: a trial is an ordinary run, ``/api/runs/{run_id}``) and its held-out
comparison, which is an ordinary study (``/api/studies/{study_id}/report``).

And searches started from the page (issue 41 §6): ``POST /api/searches`` runs a built-in
search or an uploaded TOML in the background, as ``flexrl search`` (``flexrl_app.search_jobs``,
one at a time; on the ``flexrl serve --ray`` cluster when given), and ``…/cancel`` stops it,
resumable. What a search stands at is ``flexrl_core.search.listing``'s (``flexrl searches``
prints the same); a search this server runs also carries its ``job``."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated, Any

from anyio import to_thread
from fastapi import APIRouter, Depends, FastAPI, HTTPException, Path, Request
from pydantic import BaseModel, ConfigDict, Field

from flexrl_app.deps import SettingsDep, field_error, launch_refusals
from flexrl_app.search_jobs import SearchJobs, search_of
from flexrl_app.study_jobs import StudyConflictError
from flexrl_core.resources import default_budget
from flexrl_core.search import listing
from flexrl_core.search.builtin import builtin_catalog
from flexrl_core.search.runner import SearchRunner
from flexrl_core.search.spec import SearchError
from flexrl_core.studies.spec import SCALES, StudyError


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings = app.state.settings
    jobs = getattr(app.state, "jobs", None)  # the app's job manager; an app of this router
    budget = jobs.memory_budget if jobs is not None else default_budget()  # alone has none
    app.state.searches = SearchJobs(settings.data_dir, settings.torch_threads, budget, settings.ray)
    try:
        yield
    finally:
        await to_thread.run_sync(app.state.searches.shutdown, settings.shutdown_timeout_s)


router = APIRouter(prefix="/api/searches", tags=["searches"], lifespan=_lifespan)

SearchId = Annotated[str, Path(pattern=r"^[A-Za-z0-9_.=-]{1,128}$", description="a search id")]
NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"description": "no such search in the data folder"}
}
REFUSED: dict[int | str, dict[str, Any]] = {
    409: {"description": "a search runs here already, or this one is not running"},
    422: {"description": "no such search, scale or seed, or a trial too large for the machine"},
}


def get_search_jobs(request: Request) -> SearchJobs:
    return request.app.state.searches


SearchJobsDep = Annotated[SearchJobs, Depends(get_search_jobs)]


class SearchLaunch(BaseModel):
    """A search to run: a built-in one by name, or a TOML file's text (``kind = "search"``),
    at one scale and seed, as ``flexrl search FILE --scale S --seed N`` runs it."""

    model_config = ConfigDict(extra="forbid")
    name: str | None = Field(
        None, max_length=128, description="a built-in search (GET /api/searches/builtin)"
    )
    toml: str | None = Field(None, max_length=200_000, description="a TOML search definition")
    scale: str = Field("smoke", max_length=32, description=f"one of {', '.join(SCALES)}")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="fixes the sampled trials and seeds")


def _with_job(view: dict[str, Any], searches: SearchJobs) -> dict[str, Any]:
    job = searches.job(view["search_id"])
    return {**view, "job": job.view() if job is not None else None}


@router.get("", summary="curriculum searches in the data folder, newest first")
def list_searches(settings: SettingsDep, searches: SearchJobsDep) -> list[dict[str, Any]]:
    out = [_with_job(s, searches) for s in listing.list_searches(settings.data_dir)]
    active = searches.active  # launched, its folder not written yet
    if active is not None and not any(s["search_id"] == active.search_id for s in out):
        out.insert(0, {"search_id": active.search_id, "status": active.state,
                       "scale": active.scale, "job": active.view()})  # fmt: skip
    return out


@router.get("/builtin", summary="the built-in searches and the scales each defines")
def list_builtin() -> list[dict[str, Any]]:
    return builtin_catalog()


@router.post(
    "", status_code=202, summary="run (or resume) a search in the background", responses=REFUSED
)
def launch_search(
    body: SearchLaunch, settings: SettingsDep, searches: SearchJobsDep
) -> dict[str, Any]:
    """One search at a time. A stopped search started again resumes where it stopped; a
    finished one is refused (its report is ready)."""
    where = "name" if body.name is not None else "toml"
    try:
        search, text = search_of(body.name, body.toml)
    except (SearchError, StudyError) as exc:
        raise field_error(["body", where], str(exc)) from None
    try:
        search.scale(body.scale)
    except SearchError as exc:
        raise field_error(["body", "scale"], str(exc)) from None
    try:
        runner = SearchRunner(search, body.scale, settings.data_dir, seed=body.seed)
    except (SearchError, StudyError) as exc:
        raise field_error(["body", where], str(exc)) from None
    if runner.record.get("status") == "finished":
        raise HTTPException(
            status_code=409, detail=f"search {runner.search_id} is finished already: see its report"
        )
    with launch_refusals():
        job = searches.launch(runner, text)
    return job.view()


@router.get(
    "/{search_id}",
    summary="a search: its trials and, once run, the held-out comparison's summary",
    responses=NOT_FOUND,
)
def get_search(
    settings: SettingsDep, searches: SearchJobsDep, search_id: SearchId
) -> dict[str, Any]:
    try:
        return _with_job(listing.search_view(settings.data_dir, search_id), searches)
    except listing.UnknownSearchError as exc:
        job = searches.job(search_id)
        if job is not None:  # launched here, its folder not written yet
            return {"search_id": search_id, "status": job.state, "trials": [], "job": job.view()}
        raise HTTPException(status_code=404, detail=str(exc)) from None


@router.post(
    "/{search_id}/cancel",
    status_code=202,
    summary="stop a search this server runs (resumable)",
    responses=REFUSED,
)
def cancel_search(searches: SearchJobsDep, search_id: SearchId) -> dict[str, Any]:
    try:
        searches.cancel(search_id)
    except StudyConflictError as exc:
        raise HTTPException(status_code=409, detail=str(exc)) from None
    job = searches.job(search_id)
    assert job is not None
    return job.view()
