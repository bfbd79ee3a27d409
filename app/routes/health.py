"""``/api/health``: is the server up, how busy is it."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter

from flexrl_app.deps import JobsDep, SettingsDep, ViewerDep
from flexrl_app.schemas import Health

router = APIRouter(prefix="/api/health", tags=["health"])


def _version() -> str:
    try:
        return version("flexrl")
    except PackageNotFoundError:  # running from a checkout that is not installed
        return "0+unknown"


@router.get("", response_model=Health)
def health(settings: SettingsDep, jobs: JobsDep, viewer: ViewerDep) -> Health:
    running, queued = jobs.counts()
    return Health(
        version=_version(),
        running=running,
        queued=queued,
        max_jobs=jobs.max_jobs,
        viewer=viewer is not None,
        auth_required=settings.auth_required,
        data_dir=str(settings.data_dir),
    )
