"""A study's files and what every part of the studies package needs of them: ``study.json``
read and written atomically, the versions that shaped its numbers, the config a variant
runs with, and the finished run a variant may reuse. Also the :class:`BackendContext` a
backend (in-process or Ray, :mod:`.ray_backend`) sees of a :class:`~.runner.StudyRunner`.

The package's layers, top to bottom (``make lint`` holds them): ``commands`` and
``resummarize``; ``runner``; ``ray_backend``; ``report``; ``analysis``; ``verdicts``;
``stats``; ``builtin``; ``records``; ``spec``. A lazy import only points down, and only
to keep a heavy dependency (Ray) out until it is used.
"""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from flexrl_core.config import NEUTRAL_WHEN_ABSENT, ExperimentConfig
from flexrl_core.store import RunRecord, RunStore
from flexrl_core.studies.spec import StudyError

STUDY_FILE, SUMMARY_FILE, REPORT_FILE = "study.json", "summary.json", "report.html"
DONE = "finished"
BROKEN = ("failed", "diverged")


class BackendContext(Protocol):
    """What a backend needs of the study it trains (:class:`~.runner.StudyRunner` is one)."""

    study_id: str
    data_dir: Path
    folder: Path
    configs: dict[str, ExperimentConfig]
    record: dict[str, Any]
    device: str | None
    threads: int | None
    log: Callable[[str], None]


def studies_dir(data_dir: str | Path) -> Path:
    return Path(data_dir) / "studies"


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    """Write to a temporary name, fsync, rename: a kill never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temp = path.with_name(f".{path.name}.partial")
    with open(temp, "w") as f:
        json.dump(data, f, indent=1, sort_keys=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(temp, path)


def read_study_record(data_dir: str | Path, sid: str) -> dict[str, Any]:
    path = studies_dir(data_dir) / sid / STUDY_FILE
    try:
        record: dict[str, Any] = json.loads(path.read_text())
        return record
    except FileNotFoundError:
        known = sorted(p.name for p in studies_dir(data_dir).glob("*") if p.is_dir())
        raise StudyError(
            f"no study {sid!r} in {data_dir} (studies there: {', '.join(known) or 'none'})"
        ) from None
    except json.JSONDecodeError as exc:
        raise StudyError(f"{path} is damaged: {exc}") from None


def list_study_records(data_dir: str | Path) -> list[dict[str, Any]]:
    out = []
    for path in sorted(studies_dir(data_dir).glob(f"*/{STUDY_FILE}")):
        try:
            out.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError):
            continue
    return out


def versions() -> dict[str, str]:
    """Versions that shaped the numbers (and Ray's, when it is installed)."""
    from importlib import metadata

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in ("flexrl", "torch", "numpy", "scipy", "mujoco", "dm_control", "plotly", "ray"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    return out


def runtime_config(
    config: ExperimentConfig, device: str | None, threads: int | None
) -> ExperimentConfig:
    """Device and torch threads are how a run is executed, not what it is: they may differ
    between sessions of one study (and are left out of the study id)."""
    updates: dict[str, Any] = {}
    if device is not None:
        updates["device"] = device
    if threads is not None:
        updates["torch_threads"] = threads
    return config.with_overrides(**updates) if updates else config


def create_tagged_run(store: RunStore, config: ExperimentConfig, name: str, sid: str) -> str:
    """A queued run for one variant, tagged with the study (``RunRecord.study``)."""
    return store.create_run(config, name=name, study=sid).id


# How a run executes or is labelled, not what it computes (left out of a reuse match).
_EXECUTION_FIELDS = {"name", "device", "torch_threads"}


def finished_twin(store: RunStore, config: ExperimentConfig) -> RunRecord | None:
    """A finished run in ``store`` whose config equals ``config`` in every field that
    shapes its numbers, the newest first; ``None`` if there is none. A config stored
    before some fields existed matches only if every field it lacks is one whose default
    does what runs did before it (``config.NEUTRAL_WHEN_ABSENT``)."""
    want = config.model_dump(mode="json", exclude=_EXECUTION_FIELDS)
    for run in store.list_runs(status=DONE):
        if set(want) - set(run.config) - NEUTRAL_WHEN_ABSENT:
            continue  # trained by a version without a field that changes what a run does
        try:
            stored = ExperimentConfig.model_validate(run.config)
        except ValueError:
            continue
        if stored.model_dump(mode="json", exclude=_EXECUTION_FIELDS) == want:
            return run
    return None
