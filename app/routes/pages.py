"""The dashboard page and its offline assets: ``/`` is ``static/index.html``, ``/static``
the page's own files, ``/assets/plotly.min.js`` the plotly.js bundled in the installed
plotly package (no CDN anywhere: the page works without a network)."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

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
