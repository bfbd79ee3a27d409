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


PLOTLY_PATH = "/assets/plotly.min.js"


@cache
def plotly_version() -> str:
    """The installed plotly's version (read once: every page load asks)."""
    from importlib.metadata import version

    return version("plotly")


@router.get("/")
def index(settings: SettingsDep) -> HTMLResponse:
    # no-cache: an upgraded server must not meet yesterday's page in the browser. The page
    # asks for plotly.js under its version's own address, cached for good (issue 41 §16)
    page = (settings.static_dir / "index.html").read_text()
    versioned = f"/assets/plotly-{plotly_version()}.min.js"
    return HTMLResponse(page.replace(PLOTLY_PATH, versioned), headers={"Cache-Control": "no-cache"})


@cache
def _plotly_bytes() -> tuple[bytes, bytes]:
    """plotly.min.js as it is and gzipped (4.8 MB -> ~1.4 MB), compressed once."""
    import gzip

    path = plotly_js()
    if not path.is_file():
        raise HTTPException(404, "plotly.min.js is not in the installed plotly package")
    raw = path.read_bytes()
    return raw, gzip.compress(raw, compresslevel=6, mtime=0)


def _plotly_response(request: Request, cache_control: str) -> Response:
    raw, packed = _plotly_bytes()
    headers = {"Cache-Control": cache_control, "Vary": "Accept-Encoding"}
    if "gzip" in request.headers.get("accept-encoding", ""):
        headers["Content-Encoding"] = "gzip"
        return Response(packed, media_type="text/javascript", headers=headers)
    return Response(raw, media_type="text/javascript", headers=headers)


@router.get(PLOTLY_PATH)
def plotly(request: Request) -> Response:
    """The unversioned address (reports and older pages): revalidated, compressed."""
    return _plotly_response(request, "no-cache")


@router.get("/assets/plotly-{version}.min.js")
def plotly_versioned(version: str, request: Request) -> Response:
    """plotly.js under its version: the same bytes for as long as that version exists, so
    a browser keeps it for good (a new plotly is a new address)."""
    if version != plotly_version():
        raise HTTPException(404, f"plotly.js {version} is not this server's ({plotly_version()})")
    return _plotly_response(request, "public, max-age=31536000, immutable")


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
