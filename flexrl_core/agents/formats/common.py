"""What every policy reader shares (issue 38 §3): the limits, the error, the zip and
tensor readers that never unpickle, and the size check against the task.

A policy file is data, never code: nothing here unpickles. A zip's members are read with
limits (:data:`MAX_FILE_BYTES`, :data:`MAX_MEMBERS`, :data:`MAX_UNCOMPRESSED_BYTES`,
checked on the bytes actually inflated, not on the sizes the zip claims), JSON as JSON,
tensors with ``torch.load(weights_only=True)`` (which refuses any pickled object that is not
a tensor or a plain container, before it could run). The readers are :mod:`.sb3` and
:mod:`.manifest`; the package (``flexrl_core.agents.formats``) picks one per file.
"""

from __future__ import annotations

import io
import zipfile
from typing import Any, NamedTuple

import torch

from flexrl_core.tasks.base import TaskSpec

MAX_FILE_BYTES = 64 * 2**20
"""Largest policy file (or upload) accepted: 64 MiB (SB3's TD3 for a humanoid is ~5 MiB)."""
MAX_MEMBERS = 64
"""Most members a policy zip may hold (SB3 writes 5-8)."""
MAX_UNCOMPRESSED_BYTES = 256 * 2**20
"""Most bytes all the members of a policy zip may inflate to (against zip bombs)."""

MANIFEST_NAME = "flexrl-policy.toml"


class PolicyFormatError(ValueError):
    """A policy file that cannot be imported; the message names what is wrong."""


class ImportedPolicy(NamedTuple):
    state: dict[str, Any]  # the canonical state: ``learners`` (tensors) and ``imported``
    algorithm: str  # as the file names it: TD3, SAC, PPO, ...
    gamma: float | None  # the discount it was trained with, when the file says


def read_zip(data: bytes, what: str) -> dict[str, bytes]:
    """The members of zip ``data``, inflated within the limits."""
    if len(data) > MAX_FILE_BYTES:
        raise PolicyFormatError(
            f"{what} is {len(data) / 2**20:.1f} MiB; policy files up to "
            f"{MAX_FILE_BYTES // 2**20} MiB are imported"
        )
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, OSError) as exc:
        raise PolicyFormatError(f"{what} is not a zip file ({exc})") from None
    with archive:
        infos = [i for i in archive.infolist() if not i.is_dir()]
        if len(infos) > MAX_MEMBERS:
            raise PolicyFormatError(
                f"{what} holds {len(infos)} members; at most {MAX_MEMBERS} are read"
            )
        members: dict[str, bytes] = {}
        left = MAX_UNCOMPRESSED_BYTES
        for info in infos:
            if info.file_size > left:  # what the zip claims; checked again on the bytes
                raise _bomb(what)
            try:
                with archive.open(info) as f:
                    body = f.read(left + 1)
            except (zipfile.BadZipFile, OSError, NotImplementedError, RuntimeError) as exc:
                raise PolicyFormatError(f"{what}: member {info.filename!r}: {exc}") from None
            if len(body) > left:
                raise _bomb(what)
            left -= len(body)
            members[info.filename] = body
    return members


def _bomb(what: str) -> PolicyFormatError:
    return PolicyFormatError(
        f"{what} inflates to more than {MAX_UNCOMPRESSED_BYTES // 2**20} MiB: refused "
        "(a policy zip is a few MiB)"
    )


def load_tensors(data: bytes, member: str) -> Any:
    """A ``torch.save`` file's content, tensors and plain containers only."""
    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises UnpicklingError, RuntimeError, ...
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PolicyFormatError(
            f"{member} is not a plain tensor file: it holds pickled objects that are not "
            f"tensors, which flexrl never unpickles ({first[:200]})"
        ) from None


def check_sizes(spec: TaskSpec, n_obs: int, n_act: int, what: str) -> None:
    if n_obs != spec.n_observations:
        raise PolicyFormatError(
            f"{what} reads {n_obs} observations; task {spec.name!r} has {spec.n_observations}"
        )
    if n_act != spec.n_actions:
        raise PolicyFormatError(
            f"{what} gives {n_act} actions; task {spec.name!r} has {spec.n_actions}"
        )
