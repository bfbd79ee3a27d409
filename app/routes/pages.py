"""The dashboard page and its offline assets: ``/`` is ``static/index.html``, ``/static``
the page's own files, ``/assets/plotly.min.js`` the plotly.js bundled in the installed
plotly package, and the API docs ``/docs`` (Swagger UI) and ``/redoc`` (ReDoc) from the
assets the ``fastapi-offline`` package ships (swagger-ui-dist and redoc, with their
licences in that package). No CDN anywhere: the page and the docs work without a network."""

from __future__ import annotations

from functools import cache
from importlib.resources import files
from pathlib import Path

from fastapi import APIRouter, HTTPException, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, Response

from flexrl_app.deps import SettingsDep

router = APIRouter(tags=["page"], include_in_schema=False)


def plotly_js() -> Path:
    return Path(str(files("plotly") / "package_data" / "plotly.min.js"))


@router.get("/")
def index(settings: SettingsDep) -> FileResponse:
    # no-cache: an upgraded server must not meet yesterday's page in the browser
    return FileResponse(settings.static_dir / "index.html", headers={"Cache-Control": "no-cache"})


@router.get("/assets/plotly.min.js")
def plotly() -> FileResponse:
    path = plotly_js()
    if not path.is_file():
        raise HTTPException(404, "plotly.min.js is not in the installed plotly package")
    return FileResponse(path, media_type="text/javascript")


# -- the API docs, offline ------------------------------------------------------------------
DOCS_ASSETS = {  # name -> media type, as fastapi-offline ships them
    "swagger-ui-bundle.js": "text/javascript",
    "swagger-ui.css": "text/css",
    "redoc.standalone.js": "text/javascript",
    "favicon.png": "image/png",
}


def docs_asset(name: str) -> Path:
    return Path(str(files("fastapi_offline") / "static" / name))


REDOC_LOGO = "https://cdn.redoc.ly/redoc/logo-mini.svg"
"""The one remote asset the ReDoc bundle fetches (its "powered by" logo): served with our
own icon in its place, so no request leaves this machine (checked by the browser test)."""


@cache
def _redoc_bundle() -> bytes:
    text = docs_asset("redoc.standalone.js").read_text(encoding="utf-8")
    return text.replace(REDOC_LOGO, "/assets/docs/favicon.png").encode()


@router.get("/assets/docs/{name}", response_model=None)
def docs_file(name: str) -> FileResponse | Response:
    if name not in DOCS_ASSETS:
        raise HTTPException(404, f"no docs asset {name!r}")
    path = docs_asset(name)
    if not path.is_file():
        raise HTTPException(404, f"{name} is not in the installed fastapi-offline package")
    if name == "redoc.standalone.js":
        return Response(_redoc_bundle(), media_type=DOCS_ASSETS[name])
    return FileResponse(path, media_type=DOCS_ASSETS[name])


@router.get("/docs")
def swagger_ui(request: Request) -> HTMLResponse:
    return get_swagger_ui_html(
        openapi_url=request.app.openapi_url,
        title=f"{request.app.title} · API docs",
        swagger_js_url="/assets/docs/swagger-ui-bundle.js",
        swagger_css_url="/assets/docs/swagger-ui.css",
        swagger_favicon_url="/assets/docs/favicon.png",
    )


@router.get("/redoc")
def redoc(request: Request) -> HTMLResponse:
    return get_redoc_html(
        openapi_url=request.app.openapi_url,
        title=f"{request.app.title} · API reference",
        redoc_js_url="/assets/docs/redoc.standalone.js",
        redoc_favicon_url="/assets/docs/favicon.png",
        with_google_fonts=False,
    )
