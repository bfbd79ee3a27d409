"""``/api/studies``: the studies in the data folder (``flexrl study``), their live summary
(statistics and verdicts from the runs as they are now) and their report page.

The numbers are ``flexrl_core.studies``'s; this module only serves them. The report is the
same self-contained HTML that ``flexrl report`` writes, rendered afresh from the store on
every request, so the dashboard's Studies tab shows a running study's curves grow."""

from __future__ import annotations

from typing import Annotated, Any

from anyio import to_thread
from fastapi import APIRouter, HTTPException, Path
from fastapi.responses import HTMLResponse

from flexrl_app.deps import SettingsDep
from flexrl_core.studies.analysis import summarize
from flexrl_core.studies.records import list_study_records, read_study_record
from flexrl_core.studies.report import render_report
from flexrl_core.studies.spec import StudyError

router = APIRouter(prefix="/api/studies", tags=["studies"])

StudyId = Annotated[str, Path(pattern=r"^[A-Za-z0-9_.=-]{1,128}$", description="a study id")]


def _record(settings: SettingsDep, study_id: str) -> dict[str, Any]:
    try:
        return read_study_record(settings.data_dir, study_id)
    except StudyError as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None


NOT_FOUND = {404: {"description": "no such study in the data folder"}}


@router.get("", summary="studies in the data folder, newest first")
def list_studies(settings: SettingsDep) -> list[dict[str, Any]]:
    records = list_study_records(settings.data_dir)
    records.sort(key=lambda r: -r.get("updated_at", 0))
    keys = ("study_id", "name", "title", "figure", "scale", "status", "runs", "wall_s")
    return [{k: r.get(k) for k in keys} for r in records]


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
