"""``/api/searches``: the curriculum searches in the data folder (``flexrl search``, issue
22), read-only: each search's trials (parameters, objective, stopped early, run id: a trial
is an ordinary run, ``/api/runs/{run_id}``) and its held-out comparison, which is an
ordinary study (``/api/studies/{study_id}/report``).

The numbers are ``flexrl_core.search``'s; this module only reads the files the search
writes (``search.json``, ``trials.json``, ``summary.json``)."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path

from flexrl_app.deps import SettingsDep
from flexrl_core.search.runner import SEARCH_FILE, SUMMARY_FILE, searches_dir
from flexrl_core.search.trial import objective_so_far, read_trials
from flexrl_core.store import RunStore, UnknownRunError

router = APIRouter(prefix="/api/searches", tags=["searches"])

SearchId = Annotated[str, Path(pattern=r"^[A-Za-z0-9_.=-]{1,128}$", description="a search id")]
NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"description": "no such search in the data folder"}
}
_LIST_KEYS = ("search_id", "name", "title", "scale", "seed", "budget", "objective", "status",
              "phase", "wall_s", "heldout_study", "best", "created_at", "updated_at")  # fmt: skip


def _read(path: Any) -> dict[str, Any] | None:
    try:
        data: dict[str, Any] = json.loads(path.read_text())
        return data
    except (OSError, json.JSONDecodeError):
        return None


def _progress(store: RunStore, trial: dict[str, Any], kind: str) -> None:
    """A trial of a running search, as its run stands in the store: its status, episodes
    and, until it has ended, the objective it has reached so far (``objective_so_far``,
    which ASHA compares at its rungs) in place of one. The driver writes the trials file
    when a trial starts or ends, with every trial's latest result: a trial still training
    may be there with the objective it had then."""
    if not trial.get("run_id"):
        trial["run_status"] = "not started"
        return
    try:
        run = store.get_run(trial["run_id"])
    except UnknownRunError:
        trial["run_status"] = "missing"
        return
    trial["run_status"], trial["episodes"] = run.status, run.episodes_done
    if trial.get("stopped") is None and run.status != "finished":  # not ended
        trial["objective"] = None
        trial["objective_so_far"] = objective_so_far(store, run, kind)


@router.get("", summary="curriculum searches in the data folder, newest first")
def list_searches(settings: SettingsDep) -> list[dict[str, Any]]:
    records = [
        r
        for p in sorted(searches_dir(settings.data_dir).glob(f"*/{SEARCH_FILE}"))
        if (r := _read(p)) is not None
    ]
    records.sort(key=lambda r: -r.get("updated_at", 0))
    return [{k: r.get(k) for k in _LIST_KEYS} for r in records]


@router.get(
    "/{search_id}",
    summary="a search: its trials and, once run, the held-out comparison's summary",
    responses=NOT_FOUND,
)
def get_search(settings: SettingsDep, search_id: SearchId) -> dict[str, Any]:
    folder = searches_dir(settings.data_dir) / search_id
    record = _read(folder / SEARCH_FILE)
    if record is None:
        known = sorted(
            p.parent.name for p in searches_dir(settings.data_dir).glob(f"*/{SEARCH_FILE}")
        )
        raise HTTPException(
            status_code=404,
            detail=f"no search {search_id!r} in the data folder (searches: "
            f"{', '.join(known) or 'none'})",
        )
    summary = _read(folder / SUMMARY_FILE)
    if summary is not None:  # the finished search's trace, as its report shows it
        trials = summary["trials"]
        held = {k: v for k, v in summary["heldout"].items() if k != "summary"}
    else:  # still running: what the driver has recorded so far, and the store's progress
        ended = read_trials(folder)
        trials = [
            {"trial": i, "params": p, "seeds": record["trial_seeds"][i], **ended.get(str(i), {})}
            for i, p in enumerate(record.get("points", []))
        ]
        with RunStore(settings.data_dir) as store:
            for t in trials:
                t["stopped_early"] = t.get("stopped") == "asha"
                _progress(store, t, record.get("objective", "auc"))
        held = {"study_id": record.get("heldout_study"), "seeds": record.get("heldout_seeds")}
    return {**{k: record.get(k) for k in _LIST_KEYS}, "space": record["definition"]["space"],
            "trials": trials, "heldout": held}  # fmt: skip
