"""The curriculum searches of a data folder as they stand now, read only: what ``flexrl
searches`` prints and ``/api/searches`` serves.

A finished search is read from its summary (the trace its report shows). A running one
from what its driver has recorded (``trials.json``) and from the store: each trial's run
status and episodes, and, for a trial that has not ended, the objective it has reached so
far (``objective_so_far``, the number ASHA compares at its rungs) in place of one. The
driver writes the trials file whenever a trial starts or ends, with every trial's latest
result: a trial still training may be there with the objective it had then, which is not
taken for its end; and a trial's run is marked finished in the store before the file
records its end, so a trial that ran to the end has its objective from the store."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from flexrl_core.search.objective import objective_so_far
from flexrl_core.search.records import (
    SEARCH_FILE,
    SUMMARY_FILE,
    ended,
    read_json,
    read_trials,
    searches_dir,
)
from flexrl_core.search.spec import SearchError
from flexrl_core.store import RunStore, UnknownRunError

LIST_KEYS = ("search_id", "name", "title", "scale", "seed", "budget", "objective", "status",
             "phase", "wall_s", "heldout_study", "best", "created_at", "updated_at")  # fmt: skip


class UnknownSearchError(SearchError, LookupError):
    """No search of that id in the data folder; the message names those there are."""


def list_searches(data_dir: str | Path) -> list[dict[str, Any]]:
    """Every search's record (``LIST_KEYS``), the most recently updated first, with how
    many of its trials there are, have started and have ended (``trials``)."""
    records = [
        (p.parent, r)
        for p in sorted(searches_dir(data_dir).glob(f"*/{SEARCH_FILE}"))
        if (r := read_json(p)) is not None
    ]
    records.sort(key=lambda fr: -fr[1].get("updated_at", 0))
    return [
        {**{k: r.get(k) for k in LIST_KEYS}, "trials": _counts(data_dir, folder, r)}
        for folder, r in records
    ]


def _counts(data_dir: str | Path, folder: Path, record: dict[str, Any]) -> dict[str, int]:
    recorded = read_trials(folder)
    counts = {"total": len(record.get("points", [])), "started": len(recorded), "ended": 0}
    if record.get("phase") in ("heldout", "done"):  # the trial phase is over
        counts["ended"] = len(recorded)
    elif recorded:
        with RunStore(data_dir) as store:
            counts["ended"] = sum(_ended(store, entry) for entry in recorded.values())
    return counts


def _ended(store: RunStore, entry: dict[str, Any]) -> bool:
    try:
        return ended(entry, store.get_run(entry["run_id"]).status)
    except (UnknownRunError, KeyError):
        return False


def search_view(data_dir: str | Path, search_id: str) -> dict[str, Any]:
    """One search: its record, its searched space, every trial (parameters, seeds, run,
    objective or objective so far, episodes, how it ended) and its held-out comparison."""
    folder = searches_dir(data_dir) / search_id
    record = read_json(folder / SEARCH_FILE)
    if record is None:
        known = sorted(p.parent.name for p in searches_dir(data_dir).glob(f"*/{SEARCH_FILE}"))
        raise UnknownSearchError(
            f"no search {search_id!r} in the data folder (searches: {', '.join(known) or 'none'})"
        )
    summary = read_json(folder / SUMMARY_FILE)
    if summary is not None:  # the finished search's trace, as its report shows it
        trials = summary["trials"]
        held = {k: v for k, v in summary["heldout"].items() if k != "summary"}
    else:
        trials = trial_rows(data_dir, folder, record)
        held = {"study_id": record.get("heldout_study"), "seeds": record.get("heldout_seeds")}
    return {**{k: record.get(k) for k in LIST_KEYS}, "space": record["definition"]["space"],
            "trials": trials, "heldout": held}  # fmt: skip


def trial_rows(data_dir: str | Path, folder: Path, record: dict[str, Any]) -> list[dict[str, Any]]:
    """Every sampled trial of the search in ``folder`` (its record ``record``) as it stands
    now: parameters, seeds, run, objective (or objective so far), episodes, how it ended.
    What a running search shows and what a finished one's summary is made of
    (``SearchRunner.trials``)."""
    recorded = read_trials(folder)
    kind = record.get("objective", "auc")
    rows = []
    with RunStore(data_dir) as store:
        for i, point in enumerate(record.get("points", [])):
            entry = recorded.get(str(i), {})
            row: dict[str, Any] = {
                "trial": i,
                "params": point,
                "seeds": record["trial_seeds"][i],
                "run_id": entry.get("run_id"),
                "objective": entry.get("objective"),
                "episodes": entry.get("episodes", 0),
                "experiment_steps": entry.get("experiment_steps", 0),
                "stopped": entry.get("stopped"),  # None, asha, budget, error, diverged, failed
                "stopped_early": entry.get("stopped") == "asha",
                "run_status": "not started",
            }
            _progress(store, row, kind)
            rows.append(row)
    return rows


def _progress(store: RunStore, trial: dict[str, Any], kind: str) -> None:
    """A trial as its run stands in the store (module note)."""
    if not trial["run_id"]:
        return
    try:
        run = store.get_run(trial["run_id"])
    except UnknownRunError:
        trial["run_status"] = "missing"
        return
    trial["run_status"], trial["episodes"] = run.status, run.episodes_done
    if trial["stopped"] is not None:  # ASHA, the budget or an error ended it: recorded
        return
    score = objective_so_far(store, run, kind)
    if run.status == "finished":  # ran to the end, recorded or not (a driver killed between)
        trial["objective"] = score
    else:
        trial["objective"], trial["objective_so_far"] = None, score
