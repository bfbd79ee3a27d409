"""``/api/searches``: the curriculum searches in the data folder (``flexrl search``, issue
22), read-only: each search's trials (parameters, objective, or while it trains its
objective so far, stopped early, run id: a trial is an ordinary run, ``/api/runs/{run_id}``)
and its held-out comparison, which is an ordinary study (``/api/studies/{study_id}/report``).

What a search stands at is ``flexrl_core.search.listing``'s (``flexrl searches`` prints the
same); this module only serves it."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path

from flexrl_app.deps import SettingsDep
from flexrl_core.search import listing

router = APIRouter(prefix="/api/searches", tags=["searches"])

SearchId = Annotated[str, Path(pattern=r"^[A-Za-z0-9_.=-]{1,128}$", description="a search id")]
NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"description": "no such search in the data folder"}
}


@router.get("", summary="curriculum searches in the data folder, newest first")
def list_searches(settings: SettingsDep) -> list[dict[str, Any]]:
    return listing.list_searches(settings.data_dir)


@router.get(
    "/{search_id}",
    summary="a search: its trials and, once run, the held-out comparison's summary",
    responses=NOT_FOUND,
)
def get_search(settings: SettingsDep, search_id: SearchId) -> dict[str, Any]:
    try:
        return listing.search_view(settings.data_dir, search_id)
    except listing.UnknownSearchError as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None
