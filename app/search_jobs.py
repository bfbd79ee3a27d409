"""Curriculum searches launched from the dashboard (issue 41 §6), as studies are: one at a
time, each a child process that a background thread of the server starts and watches.

The child is ``flexrl search FILE.toml --scale S --seed N`` itself, on the server's data
folder: the command the README gives, so a search started here resumes with it after the
server stopped, and the Studies tab reads its trials and its held-out comparison from the
folder as it reads any search's (``flexrl_core.search.listing``). A built-in search's TOML
or the uploaded one is written to ``<data>/search-jobs/<search_id>.toml`` first; the
child's output goes to ``<search_id>.log`` beside it. With ``flexrl serve --ray ADDRESS``
the child's trials go to that Ray cluster (``--ray ADDRESS``), else to a local Ray on this
machine's cores. Cancel stops it as Ctrl-C stops the command: the trials stay resumable.

A search is refused before it starts when a trial's run would not fit the server's memory
budget, or its TOML names no valid search; the refusal names the field.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flexrl_app.study_jobs import StudyConflictError, _tail, check_runnable
from flexrl_core.config import ExperimentConfig
from flexrl_core.search.builtin import builtin_search_text
from flexrl_core.search.runner import SearchRunner
from flexrl_core.search.spec import Search, SearchError, search_from_dict

log = logging.getLogger("flexrl.searches")

JOBS_DIR = "search-jobs"
EXIT_INTERRUPTED = 130


def search_of(name: str | None, toml: str | None) -> tuple[Search, str]:
    """The search a launch names, a built-in's name or TOML text, and its TOML;
    ``SearchError`` naming what is wrong."""
    if (name is None) == (toml is None):
        raise SearchError("give either `name` (a built-in search) or `toml`")
    text = builtin_search_text(name) if name is not None else toml
    assert text is not None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SearchError(f"the search is not valid TOML: {exc}") from None
    return search_from_dict(data, name or "the TOML search"), text


@dataclass
class SearchJob:
    search_id: str
    scale: str
    seed: int
    state: str = "starting"  # starting -> running -> (stopping) -> ended
    started_at: float = field(default_factory=time.time)
    proc: subprocess.Popen[bytes] | None = None
    thread: threading.Thread | None = None
    cancel: threading.Event = field(default_factory=threading.Event)
    returncode: int | None = None
    error: str | None = None

    def view(self) -> dict[str, Any]:
        return {
            "search_id": self.search_id,
            "scale": self.scale,
            "seed": self.seed,
            "state": self.state,
            "started_at": self.started_at,
            "returncode": self.returncode,
            "error": self.error,
        }


class SearchJobs:
    """The dashboard's search job: at most one at a time (see the module docstring)."""

    def __init__(
        self, data_dir: str | Path, torch_threads: int, memory_budget: int, ray: str | None
    ) -> None:
        self.data_dir = Path(data_dir)
        self.folder = self.data_dir / JOBS_DIR
        self.torch_threads, self.memory_budget, self.ray = torch_threads, memory_budget, ray
        self._lock = threading.Lock()
        self.active: SearchJob | None = None
        self.last: dict[str, SearchJob] = {}  # search id -> its latest job in this server
        self._closed = False

    def job(self, sid: str) -> SearchJob | None:
        with self._lock:
            if self.active is not None and self.active.search_id == sid:
                return self.active
            return self.last.get(sid)

    def launch(self, runner: SearchRunner, text: str) -> SearchJob:
        """Start (or continue) the search in the background; ``StudyConflictError`` while
        another search runs here, ``ResourceError`` when a trial would not fit."""
        trials = {
            f"trial {i}": ExperimentConfig.model_validate(c) for i, c in enumerate(runner.configs)
        }
        check_runnable(trials, self.memory_budget)
        with self._lock:
            if self._closed:
                raise StudyConflictError("the server is shutting down")
            if self.active is not None:
                raise StudyConflictError(
                    f"search {self.active.search_id} is {self.active.state} here; one search "
                    "runs at a time: cancel it or wait for it to end"
                )
            job = SearchJob(runner.search_id, runner.scale, runner.seed)
            self.active = job
            job.thread = threading.Thread(
                target=self._work, args=(job, text), name=f"flexrl-search-{job.search_id}",
                daemon=True,
            )  # fmt: skip
            job.thread.start()
        return job

    def cancel(self, sid: str) -> str:
        """Stop the search's child as Ctrl-C stops ``flexrl search``: "stopping"."""
        with self._lock:
            job = self.active
            if job is None or job.search_id != sid:
                raise StudyConflictError(f"search {sid} is not running in this server")
            job.cancel.set()
            if job.proc is not None and job.proc.poll() is None:
                job.proc.send_signal(signal.SIGINT)
            job.state = "stopping"
            return job.state

    def shutdown(self, timeout: float = 60.0) -> None:
        """Stop the running search (it stays resumable) and wait for its child."""
        with self._lock:
            self._closed = True
            job = self.active
        if job is None:
            return
        self.cancel(job.search_id)
        if job.thread is not None:
            job.thread.join(timeout)
        if job.proc is not None and job.proc.poll() is None:
            log.warning("search %s did not stop within %.0f s; killing it", job.search_id, timeout)
            job.proc.kill()

    def _work(self, job: SearchJob, text: str) -> None:
        sid = job.search_id
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            path = self.folder / f"{sid}.toml"
            path.write_text(text)
            log_path = self.folder / f"{sid}.log"
            cmd = [
                sys.executable, "-m", "flexrl_core.cli", "--data", str(self.data_dir),
                "search", str(path), "--scale", job.scale, "--seed", str(job.seed),
                "--torch-threads", str(self.torch_threads), "--ray", self.ray or "auto",
            ]  # fmt: skip
            env = {**os.environ, "OMP_NUM_THREADS": str(self.torch_threads)}
            if self.ray is None:
                env.pop("RAY_ADDRESS", None)  # "auto": this machine's own Ray
            with self._lock:
                if job.cancel.is_set():
                    job.state, job.error = "ended", "cancelled before it started"
                    return
                with open(log_path, "ab") as out:
                    job.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
                job.state = "running"
            job.returncode = job.proc.wait()
            if job.returncode not in (0, EXIT_INTERRUPTED, -signal.SIGINT):
                job.error = _tail(log_path)
        except Exception as exc:  # the job dies, never the server
            log.exception("search %s failed to start", sid)
            job.error = f"{type(exc).__name__}: {exc}"
        finally:
            with self._lock:
                job.state = "ended"
                self.last[sid] = job
                if self.active is job:
                    self.active = None
