"""One long job at a time, run by a child process that a thread of the server starts and
watches: what the dashboard's studies (``flexrl_app.study_jobs``) and curriculum searches
(``flexrl_app.search_jobs``) share. A child, not a thread, because such a job trains for
hours (CPU-heavy threads starve the API of the GIL) and stops the way its command does on
Ctrl-C: cancel sends SIGINT, and the job stays resumable."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, TypeVar

log = logging.getLogger("flexrl.jobs")

EXIT_INTERRUPTED = 130


class StudyConflictError(Exception):
    """The request does not fit the state of the job or of the server (HTTP 409)."""


@dataclass(kw_only=True)
class ChildJob:
    """A job's state as the API shows it; ``key`` is its study or search id."""

    state: str = "starting"  # starting -> running -> (stopping) -> ended
    started_at: float = field(default_factory=time.time)
    proc: subprocess.Popen[bytes] | None = None
    thread: threading.Thread | None = None
    cancel: threading.Event = field(default_factory=threading.Event)
    returncode: int | None = None
    error: str | None = None

    @property
    def key(self) -> str:
        raise NotImplementedError


J = TypeVar("J", bound=ChildJob)


class ChildJobs(Generic[J]):
    """At most one job at a time; ``what`` ("study", "search") names it in messages."""

    what = "job"

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.active: J | None = None
        self.last: dict[str, J] = {}  # id -> its latest job in this server
        self._closed = False

    def job(self, key: str) -> J | None:
        with self._lock:
            if self.active is not None and self.active.key == key:
                return self.active
            return self.last.get(key)

    def _start(self, job: J, work: Callable[..., None], *args: Any) -> J:
        """Make ``job`` the active one and run ``work(job, *args)`` in a thread;
        ``StudyConflictError`` while another runs or the server stops."""
        with self._lock:
            if self._closed:
                raise StudyConflictError("the server is shutting down")
            if self.active is not None:
                raise StudyConflictError(
                    f"{self.what} {self.active.key} is {self.active.state} here; one "
                    f"{self.what} runs at a time: cancel it or wait for it to end"
                )
            self.active = job
            job.thread = threading.Thread(
                target=work, args=(job, *args), name=f"flexrl-{self.what}-{job.key}", daemon=True
            )
            job.thread.start()
        return job

    def _run_child(
        self,
        job: J,
        cmd: Sequence[str],
        env: dict[str, str],
        log_path: Path,
        ok: tuple[int, ...] = (0, 1),
    ) -> bool:
        """Start the child (output to ``log_path``) unless cancelled first, and wait for
        it; an exit other than ``ok`` (a study: success or a run that failed, which its
        record says) or an interrupt keeps the log's tail as the job's error. Whether it
        ran."""
        with self._lock:
            if job.cancel.is_set():
                job.state, job.error = "ended", "cancelled before it started"
                return False
            with open(log_path, "ab") as out:
                job.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
            job.state = "running"
        job.returncode = job.proc.wait()
        if job.returncode not in (*ok, EXIT_INTERRUPTED, -signal.SIGINT):
            job.error = _tail(log_path)
        return True

    def _ended(self, job: J) -> None:
        """The job's thread ends: it is the latest of its id, no longer active."""
        with self._lock:
            job.state = "ended"
            self.last[job.key] = job
            if self.active is job:
                self.active = None

    def cancel(self, key: str) -> str:
        """Stop the job's child as Ctrl-C stops its command: "stopping"."""
        with self._lock:
            job = self.active
            if job is None or job.key != key:
                raise StudyConflictError(f"{self.what} {key} is not running in this server")
            job.cancel.set()
            if job.proc is not None and job.proc.poll() is None:
                job.proc.send_signal(signal.SIGINT)
            job.state = "stopping"
            return job.state

    def shutdown(self, timeout: float = 60.0) -> None:
        """Stop the running job (it stays resumable) and wait for its child."""
        with self._lock:
            self._closed = True
            job = self.active
        if job is None:
            return
        self.cancel(job.key)
        if job.thread is not None:
            job.thread.join(timeout)
        if job.proc is not None and job.proc.poll() is None:
            log.warning("%s %s did not stop within %.0f s; killing it", self.what, job.key, timeout)
            job.proc.kill()  # a run it trained stays `running`; the next store to open reaps it


def child_env(threads: int) -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": str(threads)}


def _tail(path: Path, lines: int = 12) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""
