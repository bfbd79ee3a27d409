"""Checkpoint files: written atomically, read back only when they verify.

A file is written to a temporary name, fsync'ed and renamed, then its folder is fsync'ed;
the store records its size and SHA-256 only after the rename and checks both on every
read, so a crash never leaves a half-written checkpoint that reads as good.
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
from typing import Any, BinaryIO

TEMP_SUFFIX = ".partial"
_CHUNK = 16 << 20


# torch is imported where a checkpoint is encoded or decoded, not with the store: the
# CLI's commands that only read records answer without loading it (~2 s).


def encode_state(state: dict[str, Any]) -> bytes:
    import torch

    buffer = io.BytesIO()
    torch.save(state, buffer)
    return buffer.getvalue()


def decode_state(data: bytes, map_location: Any = "cpu") -> dict[str, Any]:
    """The state in ``data``; tensors only (``weights_only``), no pickled code runs."""
    import torch

    state: dict[str, Any] = torch.load(
        io.BytesIO(data), map_location=map_location, weights_only=True
    )
    return state


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def write_atomic(final: Path, data: bytes) -> None:
    """``final`` holds ``data`` completely, or does not exist. A write that fails (a full
    disk, an I/O error) removes its temporary file before the error goes on."""
    temp = final.parent / f".{final.name}{TEMP_SUFFIX}"
    try:
        with open(temp, "wb") as f:
            write_all(f, data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temp, final)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    _fsync_dir(final.parent)


def write_all(f: BinaryIO, data: bytes) -> None:
    """Write ``data`` in 16 MiB pieces (a failure part-way is a failure, never a short
    file taken as whole)."""
    view = memoryview(data)
    for i in range(0, len(view), _CHUNK):
        f.write(view[i : i + _CHUNK])


def read_verified(path: Path, size: int, digest: str) -> bytes | None:
    """The bytes of ``path`` if they have this size and SHA-256, else None (OSError if the
    file cannot be read)."""
    data = path.read_bytes()
    if len(data) != size or sha256(data) != digest:
        return None
    return data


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
