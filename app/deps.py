"""Dependencies of the routes, in one place (STYLE 8): the app's shared objects, the token
check, validated path parameters, and how errors become HTTP answers.

Shared objects live on ``app.state`` (set up by the lifespan in ``app/main.py``); routes
get them through the ``*Dep`` annotations, never through module globals.
"""

from __future__ import annotations

import logging
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Path, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError

from flexrl_app.agents import AgentCache, LoadedAgent
from flexrl_app.child_jobs import StudyConflictError
from flexrl_app.jobs import JobConflictError, JobManager
from flexrl_app.settings import Settings
from flexrl_core.config import validation_problems
from flexrl_core.resources import PrecisionError, TooLargeError
from flexrl_core.store import CheckpointError, RunRecord, RunStore, UnknownRunError


# -- shared objects -----------------------------------------------------------------------
def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_jobs(request: Request) -> JobManager:
    return request.app.state.jobs


def get_store(request: Request) -> RunStore:
    return request.app.state.jobs.store


def get_viewer(request: Request) -> Any:
    """The running ``flexrl_app.viewer.FlexViewer``, or None when disabled or failed to start."""
    return request.app.state.viewer


def get_agents(request: Request) -> AgentCache:
    return request.app.state.agents


SettingsDep = Annotated[Settings, Depends(get_settings)]
JobsDep = Annotated[JobManager, Depends(get_jobs)]
StoreDep = Annotated[RunStore, Depends(get_store)]
ViewerDep = Annotated[Any, Depends(get_viewer)]


# -- the token ----------------------------------------------------------------------------
def require_token(request: Request) -> None:
    """On a non-loopback bind every API call carries the token: ``Authorization: Bearer
    <token>``, or ``?token=`` where a browser cannot set headers (EventSource)."""
    expected = request.app.state.settings.token
    if expected is None:
        return
    given = request.query_params.get("token") or ""
    auth = request.headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        given = auth[7:].strip()
    if not secrets.compare_digest(given.encode(), expected.encode()):
        raise token_refused(given)


def token_refused(given: str) -> HTTPException:
    """The 401 for a call without the token, or with another one (the page tells a
    rejected token from a missing one). It never repeats what was given."""
    detail = (
        "token rejected: this is not the server's access token"
        if given
        else "this server needs its access token (printed when it started, or $FLEXRL_TOKEN)"
    )
    return HTTPException(status_code=401, detail=detail, headers={"WWW-Authenticate": "Bearer"})


# -- path parameters ----------------------------------------------------------------------
RUN_ID_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
TAG_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"
RunId = Annotated[
    str, Path(pattern=RUN_ID_PATTERN, description="run id, or a unique prefix of one")
]
WholeRunId = Annotated[
    str,
    Path(pattern=RUN_ID_PATTERN, description="the run's whole id (deleting takes no prefix)"),
]
Tag = Annotated[
    str,
    Path(
        pattern=TAG_PATTERN,
        description="checkpoint tag (latest, stage-0-end, eval-49) or an episode number",
    ),
]


def find_run(run_id: RunId, store: StoreDep) -> RunRecord:
    try:
        return store.get_run(run_id)
    except UnknownRunError as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None


RunDep = Annotated[RunRecord, Depends(find_run)]


def conflict(exc: JobConflictError) -> HTTPException:
    return HTTPException(status_code=409, detail=str(exc))


# -- errors -------------------------------------------------------------------------------
def field_error(loc: list[str | int], msg: str, kind: str = "value_error") -> HTTPException:
    """A 422 shaped like FastAPI's own validation errors, so the page reads one format."""
    return HTTPException(status_code=422, detail=[{"loc": loc, "msg": msg, "type": kind}])


@contextmanager
def launch_refusals() -> Iterator[None]:
    """A study's or a search's launch refused as HTTP: 409 while one runs here (or the
    server stops), 422 at ``scale`` for a run too large for the machine or a precision
    the CPU lacks."""
    try:
        yield
    except StudyConflictError as exc:
        raise HTTPException(status_code=409, detail=str(exc)) from None
    except TooLargeError as exc:
        raise field_error(["body", "scale"], str(exc), "too_large") from None
    except PrecisionError as exc:
        raise field_error(["body", "scale"], str(exc)) from None


def describe_errors(
    exc: ValidationError | RequestValidationError, prefix: tuple[Any, ...] = ()
) -> list[dict[str, Any]]:
    """Validation errors as JSON-safe ``{loc, msg, type}`` with the field named."""
    return [
        {"loc": list(p.loc), "msg": p.msg, "type": p.type} for p in validation_problems(exc, prefix)
    ]


def invalid(exc: ValidationError, prefix: tuple[Any, ...] = ()) -> HTTPException:
    """A 422 for a config that failed validation, each field named under ``prefix``."""
    return HTTPException(status_code=422, detail=describe_errors(exc, prefix))


async def validation_error_handler(request: Request, exc: RequestValidationError) -> JSONResponse:
    return JSONResponse(status_code=422, content={"detail": describe_errors(exc)})


# -- agents for inspection ----------------------------------------------------------------
def loaded_agent(agents: AgentCache, run: RunRecord, tag: str) -> LoadedAgent:
    """The cached agent of a run's checkpoint, or a 404 naming what is missing."""
    try:
        return agents.get(run.id, tag)
    except CheckpointError as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None


AgentsDep = Annotated[AgentCache, Depends(get_agents)]


# -- the viewer ---------------------------------------------------------------------------
def open_viewer(settings: Settings, agents: AgentCache) -> Any:
    """Start the viser 3D viewer over the data folder, or None when disabled. A viewer
    that fails to start (e.g. no free port) leaves the dashboard running without it. It
    shares the API's agent cache: one agent per checkpoint in memory, whoever asked."""
    if settings.viewer_port is None:
        return None
    try:
        from flexrl_app.viewer import FlexViewer  # viser is heavy: only when a viewer is wanted

        return FlexViewer.from_store(
            settings.data_dir, host=settings.viewer_host, port=settings.viewer_port, agents=agents
        )
    except Exception:
        logging.getLogger("flexrl.serve").exception("the 3D viewer did not start")
        return None
