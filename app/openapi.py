"""What the OpenAPI schema says beyond the routes' own declarations, declared once for
the whole API rather than on each route:

- every operation that takes a JSON body may answer 400 when the body is not JSON at all
  (FastAPI's own answer, before validation);
- a 405 names, in ``Allow``, every method the path has (Starlette names only the methods
  of the first route it matched, though GET and POST of one path are separate routes);
- links from the run that ``POST /api/runs`` creates to every operation on that run, and
  from a run's checkpoint list to the operations on a checkpoint, so a client (and a
  stateful fuzzer) can follow them.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import Response
from fastapi.routing import APIRoute
from starlette.exceptions import HTTPException as StarletteHTTPException

BAD_BODY = {400: {"description": "the body is not JSON"}}


def document(app: FastAPI, routers: list[APIRouter]) -> None:
    """Call before the routers are included: FastAPI includes them lazily."""
    routes = [r for router in routers for r in router.routes if isinstance(r, APIRoute)]
    for route in routes:
        if route.body_field is not None:
            route.responses = {**BAD_BODY, **route.responses}
    app.state.api_routes = routes
    app.add_exception_handler(StarletteHTTPException, _http_error)
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            _link_created_run(generate())
        return app.openapi_schema  # type: ignore[return-value]

    app.openapi = openapi  # type: ignore[method-assign]


async def _http_error(request: Request, exc: StarletteHTTPException) -> Response:
    """FastAPI's own answer, with a 405's ``Allow`` naming every method of the path."""
    if exc.status_code == 405:
        methods: set[str] = set()
        for route in request.app.state.api_routes:
            if route.path_regex.match(request.url.path):
                methods |= route.methods
        if methods:
            exc.headers = {**(exc.headers or {}), "Allow": ", ".join(sorted(methods))}
    return await http_exception_handler(request, exc)


def _link_created_run(schema: dict[str, Any]) -> None:
    """Links from ``POST /api/runs``'s 201 to each operation with a ``{run_id}``."""
    links = {}
    for path, item in schema.get("paths", {}).items():
        if "{run_id}" not in path:
            continue
        for method, op in item.items():
            params = [p["name"] for p in op.get("parameters", []) if p.get("in") == "path"]
            if params != ["run_id"]:  # e.g. a checkpoint tag as well: nothing to link it to
                continue
            links[op["operationId"]] = {
                "operationId": op["operationId"],
                "parameters": {"run_id": "$response.body#/id"},
                "description": f"{method.upper()} {path} of the created run",
            }
    created = schema["paths"]["/api/runs"]["post"]["responses"]["201"]
    created["links"] = links
    on_checkpoint = {
        op["operationId"]: {
            "operationId": op["operationId"],
            "parameters": {"run_id": "$request.path.run_id", "tag": "$response.body#/0/tag"},
            "description": f"{method.upper()} {path} of the run's oldest checkpoint",
        }
        for path, item in schema["paths"].items()
        if "{tag}" in path
        for method, op in item.items()
    }
    listed = schema["paths"]["/api/runs/{run_id}/checkpoints"]["get"]["responses"]["200"]
    listed["links"] = on_checkpoint
