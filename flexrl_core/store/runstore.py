"""The run store: runs, metrics, events and checkpoint rows in SQLite (WAL), checkpoint
files beside it. See :mod:`flexrl_core.store` for the data folder's layout.

Thread-safety: one SQLite connection per thread (``check_same_thread=False`` only so that
:meth:`RunStore.close` can close them all), short ``BEGIN IMMEDIATE`` write transactions
and a busy timeout, so training threads and API readers share one store.
"""

from __future__ import annotations

import json
import math
import os
import re
import secrets
import socket
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any, Literal

from flexrl_core.config import ExperimentConfig
from flexrl_core.events import (
    EpisodeEnd,
    Evaluation,
    Event,
    RunEnded,
    RunResumed,
    StatusChanged,
)
from flexrl_core.store.checkpoints import CheckpointsMixin
from flexrl_core.store.liveness import current_boot_id, process_alive, process_token
from flexrl_core.store.records import (
    RUN_COLUMNS,
    EvalSummary,
    EventRecord,
    MetricRow,
    RunRecord,
    StoreError,
    UnknownRunError,
    summarise_evaluation,
)
from flexrl_core.store.schema import (
    RUN_STATUSES,
    SCHEMA_VERSION,
    STARTABLE,
    TABLES,
    RunStatus,
    rebuilds,
    statements,
)

DB_NAME = "flexrl.db"
DEFAULT_DATA_DIR = "./flexrl-data"

_RUN_SELECT = ", ".join(RUN_COLUMNS)
TAG_RE = re.compile(r"[A-Za-z0-9_.:/+-]{1,40}")
MAX_TAGS, MAX_NOTE = 20, 10_000


def default_data_dir() -> Path:
    """``$FLEXRL_DATA`` if set, else ``./flexrl-data``."""
    return Path(os.environ.get("FLEXRL_DATA") or DEFAULT_DATA_DIR)


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


class RunStore(CheckpointsMixin):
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
        self._host, self._boot = socket.gethostname(), current_boot_id()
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
            # one read transaction: the version and the tables of one moment, even while
            # another process or thread creates the schema (else it could be seen half-made:
            # its tables committed after our version was read)
            conn.execute("BEGIN")
            try:
                version = conn.execute("PRAGMA user_version").fetchone()[0]
                tables = {
                    r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")
                }
            finally:
                conn.execute("COMMIT")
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
        if version == SCHEMA_VERSION and not tables >= TABLES:
            raise StoreError(
                f"{where} says schema version {version} but lacks tables "
                f"{', '.join(sorted(TABLES - tables))}; it was left untouched."
            )
        # WAL: readers (the web API) never block the writer (a training thread).
        self.journal_mode = self._wal(conn)
        if version < SCHEMA_VERSION:
            rebuild = bool(tables) and rebuilds(version)
            if rebuild:  # a no-op inside a transaction: set before it
                conn.execute("PRAGMA foreign_keys = OFF")
            try:
                with self._write() as w:
                    # re-read inside the write lock: another process may have migrated it
                    current = w.execute("PRAGMA user_version").fetchone()[0]
                    for statement in statements(current):
                        w.execute(statement)
                    broken = w.execute("PRAGMA foreign_key_check").fetchall()
                    if broken:  # rolled back by _write: the file stays as it was
                        raise StoreError(f"{where}: migration broke foreign keys: {broken[:3]}")
                    w.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            finally:
                if rebuild:
                    conn.execute("PRAGMA foreign_keys = ON")

    @staticmethod
    def _wal(conn: sqlite3.Connection) -> str:
        """Switch a new database to WAL, once: the mode is the file's, so a store opened
        after another has switched it only reads it. Switching needs the file to itself,
        and SQLite answers "database is locked" at once, without its busy timeout, while
        another connection is using it (runs opening a new folder together, then writing):
        try again for the busy timeout's 30 s."""
        mode = str(conn.execute("PRAGMA journal_mode").fetchone()[0]).lower()
        deadline = time.monotonic() + 30.0
        while mode != "wal":
            try:
                mode = str(conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]).lower()
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) or time.monotonic() > deadline:
                    raise
                time.sleep(0.01)
                continue
            if mode != "wal":  # a file system without shared memory: keep what it allows
                break
        return mode

    def schema_version(self) -> int:
        return int(self._conn().execute("PRAGMA user_version").fetchone()[0])

    # -- runs -------------------------------------------------------------------------
    def create_run(
        self, config: ExperimentConfig, name: str | None = None, study: str | None = None
    ) -> RunRecord:
        """A new ``queued`` run of ``config`` (in ``study``, if given);
        :func:`flexrl_core.train` with ``run_id=`` starts it (:meth:`start_run` claims it
        for the training process)."""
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
                " created_at, updated_at, study) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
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
                    study,
                ),
            )
            self._insert_event(conn, run_id, StatusChanged(status))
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

    def list_runs(self, status: str | None = None, study: str | None = None) -> list[RunRecord]:
        """Runs, newest first; only those with ``status`` / in ``study`` when given."""
        where, args = [], []
        for column, value in (("status", status), ("study", study)):
            if value is not None:
                where.append(f"{column} = ?")
                args.append(value)
        sql = f"SELECT {_RUN_SELECT} FROM runs"
        if where:
            sql += " WHERE " + " AND ".join(where)
        rows = self._conn().execute(sql + " ORDER BY created_at DESC", args).fetchall()
        return [self._run_record(r) for r in rows]

    @staticmethod
    def _run_record(row: tuple[Any, ...]) -> RunRecord:
        r = dict(zip(RUN_COLUMNS, row, strict=True))  # columns are RunRecord's fields
        return RunRecord(
            **{**r, "config": json.loads(r["config"]), "tags": tuple(json.loads(r["tags"]))}
        )

    def annotate(
        self, run_id: str, tags: list[str] | None = None, note: str | None = None
    ) -> RunRecord:
        """Set a run's tags and/or note (issue 41 §3). A tag is 1-40 characters of letters,
        digits and ``-_.:/+``; at most 20 tags; a note at most 10 000 characters. Its
        training is not touched (a running run keeps training)."""
        run = self.get_run(run_id)
        if tags is not None:
            tags = list(dict.fromkeys(t.strip() for t in tags if t.strip()))
            bad = [t for t in tags if not TAG_RE.fullmatch(t)]
            if bad:
                raise ValueError(f"tag {bad[0]!r}: 1-40 letters, digits or -_.:/+ (no spaces)")
            if len(tags) > MAX_TAGS:
                raise ValueError(f"{len(tags)} tags; at most {MAX_TAGS}")
        if note is not None and len(note) > MAX_NOTE:
            raise ValueError(f"the note has {len(note)} characters; at most {MAX_NOTE}")
        with self._write() as conn:
            if tags is not None:
                conn.execute("UPDATE runs SET tags = ? WHERE id = ?", (json.dumps(tags), run.id))
            if note is not None:
                conn.execute("UPDATE runs SET note = ? WHERE id = ?", (note, run.id))
        return self.get_run(run.id)

    def start_run(
        self, run_id: str, resume_after: int | None = None, exact: bool = True
    ) -> RunRecord:
        """Claim a run for this process (status ``running``, with its pid) before training.

        ``resume_after`` is the episode of the checkpoint the run continues from (``None``:
        from scratch); metrics of later episodes are deleted, because the resumed run trains
        those episodes again (the event log keeps them, after a ``resumed`` event, which says
        whether the run continues ``exact``-ly or re-enters its stage with warm-up)."""
        run = self.get_run(run_id)
        now = time.time()
        with self._write() as conn:
            status, pid, host, boot, start = conn.execute(
                "SELECT status, pid, host, boot_id, proc_start FROM runs WHERE id = ?", (run.id,)
            ).fetchone()
            if status == "running" and process_alive(pid, host, boot, start):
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
                    process_token(os.getpid()),
                    now,
                    now,
                    first,
                    run.id,
                ),
            )
            if resume_after is not None:  # from a checkpoint (a re-queued run included)
                self._insert_event(conn, run.id, RunResumed(first, status, exact))
            self._insert_event(conn, run.id, StatusChanged("running"))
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
            self._insert_event(conn, run_id, StatusChanged(status, error))

    def reap_interrupted(self) -> list[str]:
        """Mark ``running`` runs whose process is gone as ``interrupted``; their ids."""
        rows = (
            self._conn()
            .execute("SELECT id, pid, host, boot_id, proc_start FROM runs WHERE status = 'running'")
            .fetchall()
        )
        reaped = []
        for run_id, pid, host, boot, start in rows:
            if process_alive(pid, host, boot, start):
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
                    self._insert_event(conn, run_id, StatusChanged("interrupted", msg))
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
    def _insert_event(conn: sqlite3.Connection, run_id: str, event: Event) -> int:
        (seq,) = conn.execute(
            "SELECT COALESCE(MAX(seq), 0) + 1 FROM events WHERE run_id = ?", (run_id,)
        ).fetchone()
        conn.execute(
            "INSERT INTO events (run_id, seq, kind, data, created_at) VALUES (?, ?, ?, ?, ?)",
            (run_id, seq, event.kind, json.dumps(event.to_dict()), time.time()),
        )
        return int(seq)

    def record(self, run_id: str, event: Event) -> int:
        """Store one training event in one transaction: the event, plus the metrics of an
        episode or evaluation, or the final status of a ``RunEnded``. Returns its seq."""
        now = time.time()
        with self._write() as conn:
            if isinstance(event, EpisodeEnd):
                loss: list[float | None] = [*event.critic_loss] or [None] * len(event.returns)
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
            return self._insert_event(conn, run_id, event)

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
        args: tuple[str, ...] = (run_id,)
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
        return [summarise_evaluation(rows) for _, rows in sorted(by_episode.items())]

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
        return summarise_evaluation(rows)
