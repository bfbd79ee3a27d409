"""A search's files in the data folder, ``<data>/searches/<search_id>/``: ``search.json``
(its record: definition, sampled trials, seeds, sessions, phase), ``trials.json`` (the
driver's: each trial's run and how it ended), and, once it has ended, ``summary.json`` and
``report.html``. Torch-free, so that what only reads a search loads neither torch nor Ray."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

SEARCH_FILE, SUMMARY_FILE, REPORT_FILE = "search.json", "summary.json", "report.html"
TRIALS_FILE = "trials.json"


def searches_dir(data_dir: str | Path) -> Path:
    return Path(data_dir) / "searches"


def read_trials(folder: Path) -> dict[str, dict[str, Any]]:
    """``trials.json``: trial index (as a string) -> its run id and how it ended."""
    path = folder / TRIALS_FILE
    if not path.exists():
        return {}
    data: dict[str, dict[str, Any]] = json.loads(path.read_text())
    return data


def ended(entry: dict[str, Any], run_status: str) -> bool:
    """Whether a recorded trial is over: it finished, or ASHA, the budget or its retries
    stopped it, or it diverged (``run_status``: its run's status in the store)."""
    return run_status == "finished" or entry.get("stopped") is not None


def read_json(path: Path) -> dict[str, Any] | None:
    """A record, or None where it is missing or half-written (a reader never fails on it)."""
    try:
        data: dict[str, Any] = json.loads(path.read_text())
        return data
    except (OSError, json.JSONDecodeError):
        return None
