"""The run store: one data folder with an SQLite database (WAL mode) and checkpoint files.

Layout of a data folder (default ``./flexrl-data``, or ``$FLEXRL_DATA``)::

    flexrl.db                        runs, metrics, events, checkpoints (schema below)
    checkpoints/<run id>/*.pt        Trainer.state_dict() of one episode, torch.save'd

What is kept, and why:

- **runs**: the full config JSON, a status (``queued``, ``running``, ``finished``,
  ``cancelled``, ``failed``, ``diverged``, ``interrupted``), timestamps, the error text,
  and the pid + host + boot id + process start time of the process that trains it. A run
  left ``running`` whose process is gone (``kill -9``, a crash, a reboot) is marked
  ``interrupted`` whenever a store is opened.
- **metrics**: one row per (kind, episode, experiment): ``train`` rows hold the training
  return (with exploration noise) of one episode, ``eval`` rows the thesis's evaluation
  (mean and std over ``eval_starts`` randomised starts, Fig. 7/8 captions); both carry the
  stage and the per-component returns. Committed once per episode, so a killed run keeps
  every episode it finished.
- **events**: every training event in order, with a per-run sequence number; a stream
  resumes with :meth:`RunStore.events_after` from the last number it saw.
- **checkpoints**: ``latest`` (rolling, every episode by default), ``eval-<episode>`` (the
  newest :data:`EVAL_CHECKPOINTS_KEPT`) and ``stage-<k>-end`` (all kept). One file may carry
  several tags. Files are written to a temporary name, fsync'ed and renamed; the row (with
  size and SHA-256) is recorded only after the rename and verified on every load, so a
  crash never leaves a half-written checkpoint that reads as good.

The replay memory is **not** checkpointed (it can hold 100 000 transitions per experiment):
a resumed run re-enters its stage with an empty memory and warm-up episodes, as at a stage
switch (thesis §4-2), so it does not continue bit-for-bit as an uninterrupted run would.

Thread-safety: one SQLite connection per thread (``check_same_thread=False`` only so that
:meth:`RunStore.close` can close them all), short ``BEGIN IMMEDIATE`` write transactions
and a busy timeout, so training threads and API readers share one store.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import secrets
import socket
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import torch

from flexrl_core.agents.agent import Agent, resolve_device
from flexrl_core.config import ExperimentConfig, parse_config
from flexrl_core.events import (
    CheckpointSaved,
    EpisodeEnd,
    Evaluation,
    Event,
    RunEnded,
    RunStarted,
)

if TYPE_CHECKING:
    from flexrl_core.training import Trainer

SCHEMA_VERSION = 1
"""Kept in ``PRAGMA user_version``; bump it (with a migration) whenever the schema changes."""
DB_NAME = "flexrl.db"
DEFAULT_DATA_DIR = "./flexrl-data"
EVAL_CHECKPOINTS_KEPT = 3
"""Evaluation checkpoints kept per run (the newest); stage-end checkpoints are all kept."""

RunStatus = Literal[
    "queued", "running", "finished", "cancelled", "failed", "diverged", "interrupted"
]
RUN_STATUSES: tuple[str, ...] = (
    "queued",
    "running",
    "finished",
    "cancelled",
    "failed",
    "diverged",
    "interrupted",
)
STARTABLE: tuple[str, ...] = ("queued", "interrupted", "cancelled")
"""Statuses from which :func:`flexrl_core.train` may (re)start a run."""

_TEMP_SUFFIX = ".partial"
_GC_MIN_AGE_S = 60.0  # leave a temp file younger than this alone: a writer may be renaming it

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS runs (
    id            TEXT PRIMARY KEY,
    name          TEXT NOT NULL,
    config        TEXT NOT NULL,   -- ExperimentConfig as JSON
    task          TEXT NOT NULL,
    experiments   INTEGER NOT NULL,
    episodes      INTEGER NOT NULL,
    status        TEXT NOT NULL CHECK (status IN ({", ".join(f"'{s}'" for s in RUN_STATUSES)})),
    episodes_done INTEGER NOT NULL DEFAULT 0,
    created_at    REAL NOT NULL,   -- unix seconds
    started_at    REAL,
    updated_at    REAL NOT NULL,
    ended_at      REAL,
    error         TEXT NOT NULL DEFAULT '',
    pid           INTEGER,         -- the training process, to tell a dead run from a live one
    host          TEXT,
    boot_id       TEXT,
    proc_start    TEXT             -- start time of pid, against pid reuse
);
CREATE TABLE IF NOT EXISTS metrics (
    run_id      TEXT NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    kind        TEXT NOT NULL CHECK (kind IN ('train', 'eval')),
    episode     INTEGER NOT NULL,
    stage       INTEGER NOT NULL,
    experiment  INTEGER NOT NULL,
    value       REAL,              -- train: episode return, eval: mean over starts
    std         REAL,              -- eval: std over starts, train: NULL
    components  TEXT NOT NULL,     -- JSON list, one return per reward component
    critic_loss REAL,              -- train only: mean critic loss over the episode
    PRIMARY KEY (run_id, kind, episode, experiment)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS events (
    run_id     TEXT NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    seq        INTEGER NOT NULL,   -- 1, 2, ... per run
    kind       TEXT NOT NULL,
    data       TEXT NOT NULL,      -- the event as JSON
    created_at REAL NOT NULL,
    PRIMARY KEY (run_id, seq)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS checkpoints (
    run_id     TEXT NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    tag        TEXT NOT NULL,      -- latest, eval-<episode>, stage-<k>-end
    episode    INTEGER NOT NULL,   -- last trained episode (0-based), a resume starts at +1
    stage      INTEGER NOT NULL,   -- the stage that episode was trained and evaluated in
    file       TEXT NOT NULL,      -- relative to the data folder
    size       INTEGER NOT NULL,
    sha256     TEXT NOT NULL,
    created_at REAL NOT NULL,
    PRIMARY KEY (run_id, tag)
);
CREATE INDEX IF NOT EXISTS runs_by_status ON runs(status);
"""
_TABLES = {"runs", "metrics", "events", "checkpoints"}
_RUN_COLUMNS = (
    "id", "name", "config", "task", "experiments", "episodes", "status", "episodes_done",
    "created_at", "started_at", "updated_at", "ended_at", "error", "pid", "host",
)  # fmt: skip
_RUN_SELECT = ", ".join(_RUN_COLUMNS)


# -- errors -------------------------------------------------------------------------------
class StoreError(RuntimeError):
    """A problem with the data folder, said in words a user can act on."""


class UnknownRunError(StoreError, LookupError):
    """No run has this id (or id prefix)."""


class CheckpointError(StoreError):
    """A checkpoint is missing, damaged or does not fit the run."""


# -- records ------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunRecord:
    id: str
    name: str
    config: dict[str, Any]  # ExperimentConfig as JSON
    task: str
    experiments: int
    episodes: int
    status: str
    episodes_done: int
    created_at: float
    started_at: float | None
    updated_at: float
    ended_at: float | None
    error: str
    pid: int | None
    host: str | None

    def experiment_config(self) -> ExperimentConfig:
        return parse_config(self.config)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "name": self.name,
            "task": self.task,
            "status": self.status,
            "experiments": self.experiments,
            "episodes": self.episodes,
            "episodes_done": self.episodes_done,
            "created_at": _iso(self.created_at),
            "started_at": _iso(self.started_at),
            "updated_at": _iso(self.updated_at),
            "ended_at": _iso(self.ended_at),
            "error": self.error,
            "pid": self.pid,
            "host": self.host,
            "config": self.config,
        }


class MetricRow(NamedTuple):
    run_id: str
    kind: str  # "train" or "eval"
    episode: int
    stage: int
    experiment: int
    value: float  # train: the episode's return; eval: mean return over the starts
    std: float | None  # eval: std over the starts
    components: tuple[float, ...]  # (C,) per reward component, as value
    critic_loss: float | None  # train only


class EventRecord(NamedTuple):
    run_id: str
    seq: int
    kind: str
    data: dict[str, Any]  # Event.to_dict(), or a store event (``status``, ``resumed``)
    created_at: float


class CheckpointRecord(NamedTuple):
    run_id: str
    tag: str
    episode: int  # last trained episode; the checkpoint continues at episode + 1
    stage: int
    path: Path
    size: int
    sha256: str
    created_at: float


class EvalSummary(NamedTuple):
    """One evaluation over all experiments (thesis Fig. 7/8: one point of the curve)."""

    episode: int
    stage: int
    returns: tuple[float, ...]  # (E,) mean over starts
    mean: float  # over experiments
    std: float  # over every experiment and start (pooled from the per-experiment stds)


# -- process identity (is the process that claimed a run still alive?) ---------------------
def _boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def _proc_stat(pid: int) -> tuple[str, str] | None:
    """(state, start time) of ``pid`` from /proc, or None where /proc is unavailable."""
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return ("gone", "")
    except OSError:
        return None
    fields = raw[raw.rfind(")") + 2 :].split()  # the command name may contain spaces
    return fields[0], fields[19]  # state (field 3), starttime (field 22)


def _process_token(pid: int) -> str:
    stat = _proc_stat(pid)
    return stat[1] if stat else ""


def _process_alive(
    pid: int | None, host: str | None, boot_id: str | None, start: str | None
) -> bool:
    """Whether the process that claimed a run may still be running it. A run claimed on
    another host cannot be checked and counts as alive."""
    if pid is None:
        return False
    if host and host != socket.gethostname():
        return True
    if boot_id and _boot_id() and boot_id != _boot_id():
        return False  # the machine rebooted since
    stat = _proc_stat(pid)
    if stat is not None:
        state, started = stat
        if state in ("gone", "Z", "X"):  # a zombie is dead: killed, not yet reaped
            return False
        return not start or started == start  # a different start time: the pid was reused
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _iso(t: float | None) -> str | None:
    if t is None:
        return None
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + f".{int(t % 1 * 1000):03d}Z"


def default_data_dir() -> Path:
    """``$FLEXRL_DATA`` if set, else ``./flexrl-data``."""
    return Path(os.environ.get("FLEXRL_DATA") or DEFAULT_DATA_DIR)


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return  # e.g. Windows: directories cannot be opened; the rename is still atomic
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# -- the store ----------------------------------------------------------------------------
class RunStore:
    """Runs, metrics, events and checkpoints in one data folder.

    Opening a store validates the database (a newer schema or a file that is not a flexrl
    database raises :class:`StoreError` and leaves the file untouched), creates it when
    absent, and marks runs whose training process is gone as ``interrupted``.
    """

    def __init__(self, data_dir: str | Path | None = None) -> None:
        self.data_dir = Path(data_dir) if data_dir is not None else default_data_dir()
        self.db_path = self.data_dir / DB_NAME
        if self.data_dir.exists() and not self.data_dir.is_dir():
            raise StoreError(f"data folder {self.data_dir} exists and is not a folder")
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self._local = threading.local()
        self._lock = threading.Lock()
        self._conns: list[sqlite3.Connection] = []
        self._closed = False
        self._host, self._boot = socket.gethostname(), _boot_id()
        try:
            self._open_schema()
        except BaseException:
            self.close()
            raise
        self.reap_interrupted()
        self._collect_garbage()

    # -- connections ------------------------------------------------------------------
    def _conn(self) -> sqlite3.Connection:
        if self._closed:
            raise StoreError("the run store is closed")
        conn = getattr(self._local, "conn", None)
        if conn is None:
            # isolation_level=None: we issue BEGIN/COMMIT ourselves, so transactions are
            # exactly as short as the `with self._write()` blocks.
            conn = sqlite3.connect(
                self.db_path, timeout=30.0, isolation_level=None, check_same_thread=False
            )
            try:
                conn.execute("PRAGMA busy_timeout = 30000")
                conn.execute("PRAGMA foreign_keys = ON")
                # FULL: a commit is on disk before it returns (one fsync per episode: cheap)
                conn.execute("PRAGMA synchronous = FULL")
            except sqlite3.Error:
                conn.close()
                raise
            self._local.conn = conn
            with self._lock:
                self._conns.append(conn)
        return conn

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def close(self) -> None:
        """Close every thread's connection; the store cannot be used afterwards."""
        with self._lock:
            self._closed = True
            conns, self._conns = self._conns, []
        for conn in conns:
            with suppress(sqlite3.Error):
                conn.close()

    def __enter__(self) -> RunStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- schema -----------------------------------------------------------------------
    def _open_schema(self) -> None:
        """Validate an existing database by reading only, then create what is missing."""
        where = f"{self.db_path}"
        try:
            conn = self._conn()
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            tables = {
                r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")
            }
            check = conn.execute("PRAGMA quick_check(1)").fetchone()[0] if tables else "ok"
        except sqlite3.DatabaseError as exc:
            raise StoreError(
                f"{where} is not a readable flexrl database ({exc}); it was left untouched. "
                "Move it away or point --data / FLEXRL_DATA at another folder."
            ) from None
        if check != "ok":
            raise StoreError(
                f"{where} is damaged (integrity check: {check}); it was left untouched. "
                "Move it away or point --data / FLEXRL_DATA at another folder."
            )
        if version > SCHEMA_VERSION:
            raise StoreError(
                f"{where} has schema version {version}, written by a newer flexrl; this one "
                f"knows versions up to {SCHEMA_VERSION}. Upgrade flexrl to open it (the file "
                "was left untouched)."
            )
        if version == 0 and tables:
            raise StoreError(
                f"{where} is an SQLite database but not a flexrl one (tables: "
                f"{', '.join(sorted(tables))}); it was left untouched."
            )
        if version == SCHEMA_VERSION and not tables >= _TABLES:
            raise StoreError(
                f"{where} says schema version {version} but lacks tables "
                f"{', '.join(sorted(_TABLES - tables))}; it was left untouched."
            )
        # WAL: readers (the web API) never block the writer (a training thread).
        mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        self.journal_mode = str(mode).lower()
        if version < SCHEMA_VERSION:
            with self._write() as w:
                # re-read inside the write lock: another process may have created it
                if w.execute("PRAGMA user_version").fetchone()[0] == 0:
                    for statement in _SCHEMA.split(";"):  # (no ";" inside the comments)
                        if statement.strip():
                            w.execute(statement)
                    w.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    def schema_version(self) -> int:
        return int(self._conn().execute("PRAGMA user_version").fetchone()[0])

    # -- runs -------------------------------------------------------------------------
    def create_run(self, config: ExperimentConfig, name: str | None = None) -> RunRecord:
        """A new ``queued`` run of ``config``; :func:`flexrl_core.train` with ``run_id=``
        starts it (:meth:`start_run` claims it for the training process)."""
        status = "queued"
        now = time.time()
        label = name or config.name or config.task
        with self._write() as conn:
            while True:
                run_id = secrets.token_hex(4)
                if not conn.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone():
                    break
            conn.execute(
                "INSERT INTO runs (id, name, config, task, experiments, episodes, status,"
                " created_at, updated_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    run_id,
                    label,
                    config.model_dump_json(),
                    config.task,
                    config.experiments,
                    config.episodes,
                    status,
                    now,
                    now,
                ),
            )
            self._insert_event(conn, run_id, "status", {"status": status})
        return self.get_run(run_id)

    def get_run(self, run_id: str) -> RunRecord:
        """The run with this id, or with this unique id prefix."""
        conn = self._conn()
        row = conn.execute(f"SELECT {_RUN_SELECT} FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None and run_id:
            like = run_id.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
            rows = conn.execute(
                f"SELECT {_RUN_SELECT} FROM runs WHERE id LIKE ? ESCAPE '\\' LIMIT 2", (like,)
            ).fetchall()
            if len(rows) > 1:
                raise UnknownRunError(
                    f"run id prefix {run_id!r} is ambiguous; give more characters"
                )
            row = rows[0] if rows else None
        if row is None:
            raise UnknownRunError(
                f"no run {run_id!r} in {self.data_dir} (`flexrl runs` lists them)"
            )
        return self._run_record(row)

    def list_runs(self, status: str | None = None) -> list[RunRecord]:
        """Runs, newest first."""
        conn = self._conn()
        if status is None:
            rows = conn.execute(
                f"SELECT {_RUN_SELECT} FROM runs ORDER BY created_at DESC"
            ).fetchall()
        else:
            rows = conn.execute(
                f"SELECT {_RUN_SELECT} FROM runs WHERE status = ? ORDER BY created_at DESC",
                (status,),
            ).fetchall()
        return [self._run_record(r) for r in rows]

    @staticmethod
    def _run_record(row: tuple) -> RunRecord:
        r = dict(zip(_RUN_COLUMNS, row, strict=True))  # columns are RunRecord's fields
        return RunRecord(**{**r, "config": json.loads(r["config"])})

    def start_run(self, run_id: str, resume_after: int | None = None) -> RunRecord:
        """Claim a run for this process (status ``running``, with its pid) before training.

        ``resume_after`` is the episode of the checkpoint the run continues from (``None``:
        from scratch); metrics of later episodes are deleted, because the resumed run trains
        those episodes again (the event log keeps them, after a ``resumed`` event)."""
        run = self.get_run(run_id)
        now = time.time()
        with self._write() as conn:
            status, pid, host, boot, start = conn.execute(
                "SELECT status, pid, host, boot_id, proc_start FROM runs WHERE id = ?", (run.id,)
            ).fetchone()
            if status == "running" and _process_alive(pid, host, boot, start):
                raise StoreError(f"run {run.id} is already running (pid {pid} on {host})")
            if status not in (*STARTABLE, "running"):
                raise StoreError(
                    f"run {run.id} is {status}; only {', '.join(STARTABLE)} runs can be started "
                    "or resumed"
                )
            first = 0 if resume_after is None else resume_after + 1
            conn.execute("DELETE FROM metrics WHERE run_id = ? AND episode >= ?", (run.id, first))
            conn.execute(
                "UPDATE runs SET status = 'running', pid = ?, host = ?, boot_id = ?,"
                " proc_start = ?, started_at = COALESCE(started_at, ?), updated_at = ?,"
                " ended_at = NULL, error = '', episodes_done = ? WHERE id = ?",
                (
                    os.getpid(),
                    self._host,
                    self._boot,
                    _process_token(os.getpid()),
                    now,
                    now,
                    first,
                    run.id,
                ),
            )
            if resume_after is not None:  # from a checkpoint (a re-queued run included)
                self._insert_event(
                    conn, run.id, "resumed", {"from_episode": first, "previous_status": status}
                )
            self._insert_event(conn, run.id, "status", {"status": "running"})
        return self.get_run(run.id)

    def set_status(self, run_id: str, status: RunStatus, error: str = "") -> None:
        if status not in RUN_STATUSES:
            raise ValueError(f"unknown status {status!r}; one of {', '.join(RUN_STATUSES)}")
        now = time.time()
        ended = now if status not in ("queued", "running") else None
        with self._write() as conn:
            conn.execute(
                "UPDATE runs SET status = ?, error = ?, updated_at = ?, ended_at = ? WHERE id = ?",
                (status, error, now, ended, run_id),
            )
            self._insert_event(conn, run_id, "status", {"status": status, "error": error})

    def reap_interrupted(self) -> list[str]:
        """Mark ``running`` runs whose process is gone as ``interrupted``; their ids."""
        rows = (
            self._conn()
            .execute("SELECT id, pid, host, boot_id, proc_start FROM runs WHERE status = 'running'")
            .fetchall()
        )
        reaped = []
        for run_id, pid, host, boot, start in rows:
            if _process_alive(pid, host, boot, start):
                continue
            msg = (
                f"the training process (pid {pid} on {host}) ended without finishing the run; "
                f"`flexrl resume {run_id}` continues from the latest checkpoint"
            )
            with self._write() as conn:
                # only if nobody claimed it in the meantime
                changed = conn.execute(
                    "UPDATE runs SET status = 'interrupted', error = ?, updated_at = ?,"
                    " ended_at = ? WHERE id = ? AND status = 'running' AND pid IS ?",
                    (msg, time.time(), time.time(), run_id, pid),
                ).rowcount
                if changed:
                    self._insert_event(
                        conn, run_id, "status", {"status": "interrupted", "error": msg}
                    )
                    reaped.append(run_id)
        return reaped

    def delete_run(self, run_id: str) -> None:
        """Remove a run that is not running, with its metrics, events and checkpoints."""
        run = self.get_run(run_id)
        if run.status == "running":
            raise StoreError(f"run {run.id} is running; stop it before deleting it")
        with self._write() as conn:
            conn.execute("DELETE FROM runs WHERE id = ?", (run.id,))
        folder = self.checkpoint_dir(run.id)
        if folder.is_dir():
            for f in folder.iterdir():
                f.unlink(missing_ok=True)
            folder.rmdir()

    # -- events and metrics -----------------------------------------------------------
    @staticmethod
    def _insert_event(conn: sqlite3.Connection, run_id: str, kind: str, data: dict) -> int:
        (seq,) = conn.execute(
            "SELECT COALESCE(MAX(seq), 0) + 1 FROM events WHERE run_id = ?", (run_id,)
        ).fetchone()
        conn.execute(
            "INSERT INTO events (run_id, seq, kind, data, created_at) VALUES (?, ?, ?, ?, ?)",
            (run_id, seq, kind, json.dumps(data), time.time()),
        )
        return int(seq)

    def record(self, run_id: str, event: Event) -> int:
        """Store one training event in one transaction: the event, plus the metrics of an
        episode or evaluation, or the final status of a ``RunEnded``. Returns its seq."""
        now = time.time()
        with self._write() as conn:
            if isinstance(event, EpisodeEnd):
                loss = event.critic_loss or [None] * len(event.returns)
                conn.executemany(
                    "INSERT OR REPLACE INTO metrics VALUES (?, 'train', ?, ?, ?, ?, NULL, ?, ?)",
                    [
                        (
                            run_id,
                            event.episode,
                            event.stage,
                            e,
                            _finite_or_none(r),
                            json.dumps(c),
                            _finite_or_none(lo),
                        )
                        for e, (r, c, lo) in enumerate(
                            zip(event.returns, event.components, loss, strict=True)
                        )
                    ],
                )
                conn.execute(
                    "UPDATE runs SET episodes_done = MAX(episodes_done, ?), updated_at = ?"
                    " WHERE id = ?",
                    (event.episode + 1, now, run_id),
                )
            elif isinstance(event, Evaluation):
                conn.executemany(
                    "INSERT OR REPLACE INTO metrics VALUES (?, 'eval', ?, ?, ?, ?, ?, ?, NULL)",
                    [
                        (
                            run_id,
                            event.episode,
                            event.stage,
                            e,
                            _finite_or_none(r),
                            _finite_or_none(s),
                            json.dumps(c),
                        )
                        for e, (r, s, c) in enumerate(
                            zip(event.returns, event.returns_std, event.components, strict=True)
                        )
                    ],
                )
            elif isinstance(event, RunEnded):
                conn.execute(
                    "UPDATE runs SET status = ?, error = ?, updated_at = ?, ended_at = ?"
                    " WHERE id = ?",
                    (event.status, event.error, now, now, run_id),
                )
            return self._insert_event(conn, run_id, event.kind, event.to_dict())

    def append_event(self, run_id: str, kind: str, data: dict[str, Any]) -> int:
        """Append a free-form event (e.g. from the job manager); returns its seq."""
        with self._write() as conn:
            return self._insert_event(conn, run_id, kind, data)

    def events_after(
        self, run_id: str, seq: int = 0, limit: int | None = None
    ) -> list[EventRecord]:
        """Events of a run with a sequence number above ``seq``, in order."""
        rows = (
            self._conn()
            .execute(
                "SELECT run_id, seq, kind, data, created_at FROM events WHERE run_id = ?"
                " AND seq > ? ORDER BY seq LIMIT ?",
                (run_id, seq, -1 if limit is None else limit),
            )
            .fetchall()
        )
        return [EventRecord(r[0], r[1], r[2], json.loads(r[3]), r[4]) for r in rows]

    def metrics(self, run_id: str, kind: Literal["train", "eval"] | None = None) -> list[MetricRow]:
        """Metric rows ordered by kind (eval, train), episode and experiment."""
        sql = "SELECT * FROM metrics WHERE run_id = ?"
        args: tuple = (run_id,)
        if kind is not None:
            sql += " AND kind = ?"
            args = (run_id, kind)
        rows = self._conn().execute(sql + " ORDER BY kind, episode, experiment", args).fetchall()
        return [
            MetricRow(r[0], r[1], r[2], r[3], r[4], r[5], r[6], tuple(json.loads(r[7])), r[8])
            for r in rows
        ]

    def evaluations(self, run_id: str) -> list[EvalSummary]:
        """The run's learning curve: one summary per evaluation, in episode order."""
        by_episode: dict[int, list[MetricRow]] = {}
        for m in self.metrics(run_id, "eval"):
            by_episode.setdefault(m.episode, []).append(m)
        return [_summarise(rows) for _, rows in sorted(by_episode.items())]

    def latest_evaluation(self, run_id: str) -> EvalSummary | None:
        conn = self._conn()
        (episode,) = conn.execute(
            "SELECT MAX(episode) FROM metrics WHERE run_id = ? AND kind = 'eval'", (run_id,)
        ).fetchone()
        if episode is None:
            return None
        rows = [
            m for m in self.metrics(run_id, "eval") if m.episode == episode
        ]  # small: E rows of one episode among the run's evaluations
        return _summarise(rows)

    # -- checkpoints ------------------------------------------------------------------
    def checkpoint_dir(self, run_id: str) -> Path:
        return self.data_dir / "checkpoints" / run_id

    def save_checkpoint(
        self, run_id: str, state: dict[str, Any], episode: int, stage: int, tags: list[str]
    ) -> list[CheckpointRecord]:
        """Write ``state`` atomically as one file carrying ``tags``; keep the newest
        :data:`EVAL_CHECKPOINTS_KEPT` ``eval-*`` tags; delete files no tag points to."""
        if not tags:
            raise ValueError("a checkpoint needs at least one tag")
        folder = self.checkpoint_dir(run_id)
        folder.mkdir(parents=True, exist_ok=True)
        buffer = io.BytesIO()
        torch.save(state, buffer)
        data = buffer.getvalue()
        digest = hashlib.sha256(data).hexdigest()
        final = folder / f"ep{episode:06d}-{secrets.token_hex(3)}.pt"
        temp = folder / f".{final.name}{_TEMP_SUFFIX}"
        with open(temp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temp, final)
        _fsync_dir(folder)
        rel = final.relative_to(self.data_dir).as_posix()
        now = time.time()
        with self._write() as conn:
            before = {
                r[0]
                for r in conn.execute("SELECT file FROM checkpoints WHERE run_id = ?", (run_id,))
            }
            conn.executemany(
                "INSERT OR REPLACE INTO checkpoints VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                [(run_id, tag, episode, stage, rel, len(data), digest, now) for tag in tags],
            )
            evals = conn.execute(
                "SELECT tag FROM checkpoints WHERE run_id = ? AND tag LIKE 'eval-%'"
                " ORDER BY episode DESC",
                (run_id,),
            ).fetchall()
            for (tag,) in evals[EVAL_CHECKPOINTS_KEPT:]:
                conn.execute("DELETE FROM checkpoints WHERE run_id = ? AND tag = ?", (run_id, tag))
            after = {
                r[0]
                for r in conn.execute("SELECT file FROM checkpoints WHERE run_id = ?", (run_id,))
            }
        for gone in before - after:  # only after the commit: a row never points to nothing
            (self.data_dir / gone).unlink(missing_ok=True)
        return [r for r in self.checkpoints(run_id) if r.tag in tags]

    def checkpoints(self, run_id: str) -> list[CheckpointRecord]:
        """Recorded checkpoints, oldest first (temp files and unrecorded files never
        appear here)."""
        rows = (
            self._conn()
            .execute("SELECT * FROM checkpoints WHERE run_id = ? ORDER BY episode, tag", (run_id,))
            .fetchall()
        )
        return [
            CheckpointRecord(r[0], r[1], r[2], r[3], self.data_dir / r[4], r[5], r[6], r[7])
            for r in rows
        ]

    def checkpoint(self, run_id: str, which: str | int | None = None) -> CheckpointRecord:
        """A checkpoint by tag (``latest``, ``stage-0-end``, ``eval-49``), by episode, or
        (``None``) the newest."""
        records = self.checkpoints(run_id)
        if not records:
            raise CheckpointError(f"run {run_id} has no checkpoint yet")
        if which is None:
            return max(records, key=lambda r: (r.episode, r.created_at))
        if isinstance(which, int) or (isinstance(which, str) and which.isdigit()):
            hits = [r for r in records if r.episode == int(which)]
        else:
            hits = [r for r in records if r.tag == which]
        if not hits:
            tags = ", ".join(r.tag for r in records)
            raise CheckpointError(f"run {run_id} has no checkpoint {which!r}; it has: {tags}")
        return hits[0]

    def load_checkpoint(
        self, record: CheckpointRecord, map_location: Any = "cpu"
    ) -> dict[str, Any]:
        """The state saved in ``record``, after checking its size and SHA-256."""
        try:
            data = record.path.read_bytes()
        except OSError as exc:
            raise CheckpointError(
                f"checkpoint {record.tag} of run {record.run_id}: {exc}"
            ) from None
        if len(data) != record.size or hashlib.sha256(data).hexdigest() != record.sha256:
            raise CheckpointError(
                f"checkpoint {record.tag} of run {record.run_id} ({record.path}) is damaged: "
                f"{len(data)} bytes, expected {record.size} with SHA-256 {record.sha256[:12]}…"
            )
        try:
            return torch.load(io.BytesIO(data), map_location=map_location, weights_only=True)
        except Exception as exc:  # torch raises several types for unreadable files
            raise CheckpointError(
                f"checkpoint {record.tag} of run {record.run_id} cannot be read: {exc}"
            ) from None

    def latest_good_checkpoint(
        self, run_id: str, map_location: Any = "cpu"
    ) -> tuple[CheckpointRecord, dict[str, Any]] | None:
        """The newest checkpoint that verifies, with its state; damaged ones are skipped."""
        seen: set[Path] = set()
        for record in sorted(self.checkpoints(run_id), key=lambda r: -r.episode):
            if record.path in seen:
                continue
            seen.add(record.path)
            try:
                return record, self.load_checkpoint(record, map_location)
            except CheckpointError:
                continue
        return None

    def _collect_garbage(self) -> None:
        """Delete leftovers of crashed writers: temp files and files no row points to, of
        runs that are not running (a live writer may be between rename and record)."""
        root = self.data_dir / "checkpoints"
        if not root.is_dir():
            return
        conn = self._conn()
        status = dict(conn.execute("SELECT id, status FROM runs").fetchall())
        referenced = {r[0] for r in conn.execute("SELECT file FROM checkpoints")}
        now = time.time()
        for folder in root.iterdir():
            if not folder.is_dir() or status.get(folder.name) == "running":
                continue
            if folder.name not in status and not any(folder.iterdir()):
                folder.rmdir()
                continue
            for f in folder.iterdir():
                rel = f.relative_to(self.data_dir).as_posix()
                try:
                    old = now - f.stat().st_mtime > _GC_MIN_AGE_S
                except FileNotFoundError:
                    continue
                if rel not in referenced and old:
                    f.unlink(missing_ok=True)


def _summarise(rows: list[MetricRow]) -> EvalSummary:
    returns = [r.value if r.value is not None else math.nan for r in rows]
    stds = [r.std or 0.0 for r in rows]
    mean = sum(returns) / len(returns)
    # pooled over every experiment and start: E[std_e² + (mean_e − mean)²]
    var = sum(s * s + (m - mean) ** 2 for m, s in zip(returns, stds, strict=True)) / len(rows)
    return EvalSummary(rows[0].episode, rows[0].stage, tuple(returns), mean, math.sqrt(var))


# -- training into the store --------------------------------------------------------------
class RunRecorder:
    """The store's side of one training run: ``emit`` and ``after_episode`` for
    :meth:`Trainer.run`. Events are stored before they reach ``on_event``, so anything a
    listener sees is already in the store."""

    def __init__(
        self,
        store: RunStore,
        run_id: str,
        on_event: Callable[[Event], None] | None = None,
        checkpoint_every: int = 1,
    ) -> None:
        if checkpoint_every < 0:
            raise ValueError("checkpoint_every must be >= 0")
        self.store, self.run_id = store, run_id
        self.on_event = on_event
        self.checkpoint_every = checkpoint_every
        self.ended: RunEnded | None = None
        self.last_checkpoint_episode: int | None = None

    def emit(self, event: Event) -> None:
        self.store.record(self.run_id, event)
        if isinstance(event, RunEnded):
            self.ended = event
        if isinstance(event, RunStarted) and event.start_episode > 0:
            self.last_checkpoint_episode = event.start_episode - 1
        if self.on_event is not None:
            self.on_event(event)

    def after_episode(self, trainer: Trainer, evaluation: Evaluation | None) -> None:
        """Checkpoint at evaluations, at the end of every stage, and every
        ``checkpoint_every`` episodes as ``latest``."""
        done = trainer.episode  # episodes trained so far; the last one is done - 1
        curriculum = trainer.curriculum
        tags = []
        if evaluation is not None:
            tags.append(f"eval-{done - 1}")
        if done == trainer.config.episodes or curriculum.is_switch(done):
            tags.append(f"stage-{curriculum.stage(done - 1)}-end")
        if tags or (self.checkpoint_every and done % self.checkpoint_every == 0):
            tags.append("latest")
            self.checkpoint(trainer, tags)

    def checkpoint(self, trainer: Trainer, tags: list[str]) -> list[CheckpointRecord]:
        episode = trainer.episode - 1
        stage = trainer.curriculum.stage(episode)
        records = self.store.save_checkpoint(
            self.run_id, trainer.state_dict(), episode, stage, tags
        )
        self.last_checkpoint_episode = episode
        for r in records:
            if r.tag != "latest":  # the rolling one would add an event every episode
                self.emit(CheckpointSaved(episode, stage, r.tag, str(r.path)))
        return records

    def finish(self, trainer: Trainer, error: BaseException | None) -> None:
        """After :meth:`Trainer.run` returned or raised: a cancelled run gets a final
        ``latest`` checkpoint (it stopped at an episode boundary); a run that ended without
        a ``RunEnded`` (Ctrl-C, a crash outside the loop) is marked ``interrupted``."""
        if self.ended is not None:
            cancelled = self.ended.status == "cancelled"
            if (
                cancelled
                and trainer.episode > 0
                and self.last_checkpoint_episode != trainer.episode - 1
            ):
                self.checkpoint(trainer, ["latest"])
            return
        why = "interrupted" if error is None else f"{type(error).__name__}: {error}".rstrip(": ")
        self.store.set_status(
            self.run_id,
            "interrupted",
            f"training stopped mid-episode ({why}); `flexrl resume {self.run_id}` continues "
            "from the latest checkpoint",
        )


# -- agents from checkpoints --------------------------------------------------------------
def load_agent(
    data_dir: str | Path | None,
    run_id: str,
    checkpoint: str | int | None = None,
    device: str | torch.device | None = None,
) -> Agent:
    """The agent of a stored run at a checkpoint (a tag such as ``stage-0-end``,
    ``eval-49`` or ``latest``, an episode number, or ``None`` for the newest), with the
    checkpoint's weights and its stage's masks set. ``act(states)`` and
    ``q_value(states, actions)`` take arrays shaped ``(E, N, dim)``."""
    with RunStore(data_dir) as store:
        run = store.get_run(run_id)
        record = store.checkpoint(run.id, checkpoint)
        config = run.experiment_config()
        dev = torch.device(device) if device is not None else resolve_device(config.device)
        state = store.load_checkpoint(record, map_location=dev)
    agent = Agent(config, device=dev)
    try:
        agent.learners.load_state_dict(state["learners"])
    except (KeyError, RuntimeError) as exc:
        raise CheckpointError(
            f"checkpoint {record.tag} of run {run.id} does not fit its config: {exc}"
        ) from None
    agent.set_stage(record.stage)
    return agent


__all__ = [
    "DB_NAME",
    "EVAL_CHECKPOINTS_KEPT",
    "RUN_STATUSES",
    "SCHEMA_VERSION",
    "STARTABLE",
    "CheckpointError",
    "CheckpointRecord",
    "EvalSummary",
    "EventRecord",
    "MetricRow",
    "RunRecord",
    "RunRecorder",
    "RunStore",
    "StoreError",
    "UnknownRunError",
    "default_data_dir",
    "load_agent",
]
