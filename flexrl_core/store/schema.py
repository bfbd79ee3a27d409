"""The run store's SQLite schema, its version and its migrations.

``PRAGMA user_version`` holds the schema version. A new database gets every migration in
order; an older one gets the ones it lacks, in one write transaction. A database of a newer
version is refused by :class:`flexrl_core.store.RunStore` (and left untouched).
"""

from __future__ import annotations

from typing import Literal

RunStatus = Literal[
    "queued", "running", "finished", "cancelled", "failed", "diverged", "interrupted", "imported"
]
"""``imported``: a policy trained elsewhere (``flexrl import``), one checkpoint, never trained."""
RUN_STATUSES: tuple[str, ...] = RunStatus.__args__  # type: ignore[attr-defined]
_V1_STATUSES = RUN_STATUSES[:7]  # the statuses version 1's CHECK knew (v3 adds imported)
STARTABLE: tuple[str, ...] = ("queued", "interrupted", "cancelled")
"""Statuses from which :func:`flexrl_core.train` may (re)start a run."""

_RUN_COLUMNS = """
    id            TEXT PRIMARY KEY,
    name          TEXT NOT NULL,
    config        TEXT NOT NULL,   -- ExperimentConfig as JSON
    task          TEXT NOT NULL,
    experiments   INTEGER NOT NULL,
    episodes      INTEGER NOT NULL,
    status        TEXT NOT NULL CHECK (status IN (STATUSES)),
    episodes_done INTEGER NOT NULL DEFAULT 0,
    created_at    REAL NOT NULL,   -- unix seconds
    started_at    REAL,
    updated_at    REAL NOT NULL,
    ended_at      REAL,
    error         TEXT NOT NULL DEFAULT '',
    pid           INTEGER,         -- the training process, to tell a dead run from a live one
    host          TEXT,
    boot_id       TEXT,
    proc_start    TEXT             -- start time of pid, against pid reuse"""


def _statuses(statuses: tuple[str, ...]) -> str:
    return ", ".join(f"'{s}'" for s in statuses)


_V1 = f"""
CREATE TABLE IF NOT EXISTS runs ({_RUN_COLUMNS.replace("STATUSES", _statuses(_V1_STATUSES))}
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

# v2: runs can belong to a study (flexrl_core.studies); NULL for a run of its own.
_V2 = """
ALTER TABLE runs ADD COLUMN study TEXT;
CREATE INDEX IF NOT EXISTS runs_by_study ON runs(study);
"""

# v3: status 'imported' (issue 38 §3). SQLite cannot alter a CHECK, so the runs table is
# rebuilt (sqlite.org/lang_altertable.html, "making other kinds of table schema changes"),
# with foreign keys off so that dropping the old table deletes no metrics, events or
# checkpoints (RunStore._open_schema turns them off for a rebuild, and checks them after).
_V3 = f"""
CREATE TABLE runs_v3 ({_RUN_COLUMNS.replace("STATUSES", _statuses(RUN_STATUSES))}
    ,study        TEXT
);
INSERT INTO runs_v3 SELECT id, name, config, task, experiments, episodes, status,
    episodes_done, created_at, started_at, updated_at, ended_at, error, pid, host, boot_id,
    proc_start, study FROM runs;
DROP TABLE runs;
ALTER TABLE runs_v3 RENAME TO runs;
CREATE INDEX IF NOT EXISTS runs_by_status ON runs(status);
CREATE INDEX IF NOT EXISTS runs_by_study ON runs(study)
"""

# v4: a run's tags (a JSON list of strings) and free-text note (issue 41 §3)
_V4 = """
ALTER TABLE runs ADD COLUMN tags TEXT NOT NULL DEFAULT '[]';
ALTER TABLE runs ADD COLUMN note TEXT NOT NULL DEFAULT ''
"""

MIGRATIONS: tuple[str, ...] = (_V1, _V2, _V3, _V4)
"""``MIGRATIONS[k]`` takes a database from version k to k + 1 (statements split on ";",
so no ";" inside the SQL comments)."""
SCHEMA_VERSION = len(MIGRATIONS)
"""Kept in ``PRAGMA user_version``; add a migration to change the schema."""
TABLES = frozenset({"runs", "metrics", "events", "checkpoints"})


REBUILDS = frozenset({2})
"""Migrations (by index) that rebuild a table: run with foreign keys off."""


def rebuilds(version: int) -> bool:
    """Whether bringing a database of ``version`` up to date rebuilds a table."""
    return any(k >= version for k in REBUILDS)


def statements(version: int) -> list[str]:
    """The SQL statements that bring a database of ``version`` up to date."""
    return [s for m in MIGRATIONS[version:] for s in m.split(";") if s.strip()]
