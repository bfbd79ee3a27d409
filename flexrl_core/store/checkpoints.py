"""The checkpoint half of the run store: files beside the database, one row per tag.

Tags: ``latest`` (the resume point), ``eval-<episode>`` (the newest
:data:`EVAL_CHECKPOINTS_KEPT`), ``stage-<k>-end`` (all kept) and, with ``keep_resume > 1``,
``resume-<episode>`` (older resume points). A trainer's state may carry a ``resume`` part
(the replay memory: what only a continuation needs, up to 100 000 transitions per
experiment). It is written only into the resume points; the evaluation and stage-end
checkpoints, kept for inspection, are written without it, so they stay small.
"""

from __future__ import annotations

import secrets
import sqlite3
import time
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

from flexrl_core.store import files
from flexrl_core.store.records import CheckpointError, CheckpointRecord

EVAL_CHECKPOINTS_KEPT = 3
"""Evaluation checkpoints kept per run (the newest); stage-end checkpoints are all kept."""

RESUME_PART = "resume"
"""The key of a state's continuation part, written only into resume points."""

_GC_MIN_AGE_S = 60.0  # leave a temp file younger than this alone: a writer may be renaming it


class CheckpointsMixin:
    """Checkpoint methods of :class:`~flexrl_core.store.RunStore`."""

    data_dir: Path

    def _conn(self) -> sqlite3.Connection:
        raise NotImplementedError

    def _write(self) -> AbstractContextManager[sqlite3.Connection]:
        raise NotImplementedError

    def checkpoint_dir(self, run_id: str) -> Path:
        return self.data_dir / "checkpoints" / run_id

    def save_checkpoint(
        self,
        run_id: str,
        state: dict[str, Any],
        episode: int,
        stage: int,
        tags: list[str],
        keep_resume: int = 1,
    ) -> list[CheckpointRecord]:
        """Write ``state`` atomically carrying ``tags``; keep the newest
        :data:`EVAL_CHECKPOINTS_KEPT` ``eval-*`` tags and the newest ``keep_resume`` resume
        points (``latest`` and ``resume-*``); delete files no tag points to.

        A state with a ``resume`` part is written twice when it carries other tags than
        ``latest``: whole as the resume point, and without that part for the others."""
        if not tags:
            raise ValueError("a checkpoint needs at least one tag")
        if keep_resume < 1:
            raise ValueError("keep_resume must be >= 1 (the latest resume point)")
        resume_tags = ["latest", *([f"resume-{episode}"] if keep_resume > 1 else [])]
        kept = [t for t in tags if t != "latest"]
        if RESUME_PART not in state:
            writes = [(state, [*kept, *(resume_tags if "latest" in tags else [])])]
        else:
            lean = {k: v for k, v in state.items() if k != RESUME_PART}
            writes = [(lean, kept)] if kept else []
            if "latest" in tags:
                writes.append((state, resume_tags))
        folder = self.checkpoint_dir(run_id)
        folder.mkdir(parents=True, exist_ok=True)
        rows = []
        for part, part_tags in writes:
            data = files.encode_state(part)
            final = folder / f"ep{episode:06d}-{secrets.token_hex(3)}.pt"
            files.write_atomic(final, data)  # removes its temp file if the write fails
            rel = final.relative_to(self.data_dir).as_posix()
            digest, now = files.sha256(data), time.time()
            rows += [(run_id, t, episode, stage, rel, len(data), digest, now) for t in part_tags]
        with self._write() as conn:
            before = self._files(conn, run_id)
            conn.executemany(
                "INSERT OR REPLACE INTO checkpoints VALUES (?, ?, ?, ?, ?, ?, ?, ?)", rows
            )
            for pattern, keep in (("eval-%", EVAL_CHECKPOINTS_KEPT), ("resume-%", keep_resume - 1)):
                old = conn.execute(
                    "SELECT tag FROM checkpoints WHERE run_id = ? AND tag LIKE ?"
                    " ORDER BY episode DESC",
                    (run_id, pattern),
                ).fetchall()
                for (tag,) in old[keep:]:
                    conn.execute(
                        "DELETE FROM checkpoints WHERE run_id = ? AND tag = ?", (run_id, tag)
                    )
            after = self._files(conn, run_id)
        for gone in before - after:  # only after the commit: a row never points to nothing
            (self.data_dir / gone).unlink(missing_ok=True)
        written = {r[1] for r in rows}
        return [r for r in self.checkpoints(run_id) if r.tag in written]

    @staticmethod
    def _files(conn: sqlite3.Connection, run_id: str) -> set[str]:
        return {
            r[0] for r in conn.execute("SELECT file FROM checkpoints WHERE run_id = ?", (run_id,))
        }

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
        what = f"checkpoint {record.tag} of run {record.run_id}"
        try:
            data = files.read_verified(record.path, record.size, record.sha256)
        except OSError as exc:
            raise CheckpointError(f"{what}: {exc}") from None
        if data is None:
            raise CheckpointError(
                f"{what} ({record.path}) is damaged: expected {record.size} bytes with "
                f"SHA-256 {record.sha256[:12]}…"
            )
        try:
            return files.decode_state(data, map_location)
        except Exception as exc:  # torch raises several types for unreadable files
            raise CheckpointError(f"{what} cannot be read: {exc}") from None

    def latest_good_checkpoint(
        self,
        run_id: str,
        map_location: Any = "cpu",
        damaged: list[CheckpointRecord] | None = None,
    ) -> tuple[CheckpointRecord, dict[str, Any]] | None:
        """The newest checkpoint that verifies, with its state; damaged ones are skipped
        (and appended to ``damaged`` if given). Of two at one episode the resume point wins
        (it carries the replay memory)."""
        seen: set[Path] = set()
        ordered = sorted(
            self.checkpoints(run_id),
            key=lambda r: (-r.episode, not r.tag.startswith(("latest", "resume-"))),
        )
        for record in ordered:
            if record.path in seen:
                continue
            seen.add(record.path)
            try:
                return record, self.load_checkpoint(record, map_location)
            except CheckpointError:
                if damaged is not None:
                    damaged.append(record)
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


__all__ = ["EVAL_CHECKPOINTS_KEPT", "RESUME_PART", "CheckpointsMixin"]
