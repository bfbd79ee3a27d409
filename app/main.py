"""The dashboard's FastAPI app: routers, settings and the lifespan that starts and stops
the job manager and the 3D viewer. Nothing else lives here (STYLE 8)."""

from __future__ import annotations

import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import torch
from anyio import to_thread
from fastapi import Depends, FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.staticfiles import StaticFiles
from starlette.middleware.trustedhost import TrustedHostMiddleware

from flexrl_app import openapi
from flexrl_app.agents import AgentCache
from flexrl_app.deps import open_viewer, require_token, validation_error_handler
from flexrl_app.jobs import JobManager
from flexrl_app.redact import redacting
from flexrl_app.routes import (
    checkpoints,
    compare,  # two checkpoints from one start, filmstrips (issue 13.8)
    config,
    health,
    maze,  # chapter 2's maze heat maps (static/js/maze.js)
    metrics,
    pages,
    presets,
    runs,
    search,  # curriculum searches (flexrl_core/search, issue 22)
    studies,  # the Studies tab (flexrl_core/studies)
    tasks,
    viewer,
    viewer_proxy,  # /viewer: the 3D viewer through this port and token (issue 13.5b)
)
from flexrl_app.settings import Settings

API_ROUTERS = (
    health, tasks, presets, config, runs, metrics, checkpoints, compare, viewer, studies, maze,
    search,
)  # fmt: skip


def create_app(settings: Settings) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # One process-wide cap for the API, the viewer and every job (DESIGN pitfalls:
        # CPU-heavy training threads starve the web server of the GIL and the cores).
        torch.set_num_threads(settings.torch_threads)
        with redacting(settings.token):  # uvicorn logs each path, ?token= and all (issue 21.6)
            app.state.closing = threading.Event()
            app.state.jobs = JobManager(
                settings.data_dir, settings.max_jobs, settings.torch_threads, settings.memory_budget
            )
            app.state.jobs.adopt_queued()  # runs a crashed server left queued (issue 12.5)
            app.state.agents = AgentCache(app.state.jobs.store)
            # the task catalog's views (~1 s of CPU) built beside the start-up, so that the
            # page's first GET /api/tasks does not pay them, nor a job's API calls wait;
            # joined at shutdown (a daemon thread still in MuJoCo at exit can segfault)
            catalog = threading.Thread(target=tasks.list_tasks, name="flexrl-tasks")
            catalog.start()
            app.state.viewer = await to_thread.run_sync(open_viewer, settings, app.state.agents)
            try:
                yield
            finally:
                app.state.closing.set()
                await to_thread.run_sync(catalog.join)
                if app.state.viewer is not None:
                    await to_thread.run_sync(app.state.viewer.close)
                await to_thread.run_sync(app.state.jobs.shutdown, settings.shutdown_timeout_s)

    app = FastAPI(
        title="flexrl dashboard",
        description="Flexible DDPG (Dorscheidt 2018): launch, watch, compare and inspect runs.",
        lifespan=lifespan,
        docs_url=None,  # served offline by routes/pages.py
        redoc_url=None,
    )
    app.state.settings = settings
    if settings.trusted_hosts is not None:
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=list(settings.trusted_hosts))
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    openapi.document(
        app,
        [m.router for m in API_ROUTERS]
        + [metrics.kinds_router, metrics.curves_router, runs.imports_router],
    )
    for module in API_ROUTERS:
        app.include_router(module.router, dependencies=[Depends(require_token)])
    app.include_router(metrics.kinds_router, dependencies=[Depends(require_token)])
    app.include_router(runs.imports_router, dependencies=[Depends(require_token)])
    app.include_router(metrics.curves_router, dependencies=[Depends(require_token)])
    app.include_router(pages.router)
    app.include_router(viewer_proxy.router)  # checks the token itself (query or cookie)
    app.mount("/static", StaticFiles(directory=settings.static_dir), name="static")
    return app
