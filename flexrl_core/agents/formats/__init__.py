"""Policy files in and out, one reader or writer per format (issue 38 §3).

A policy file is data, never code: nothing here unpickles. A zip's members are read with
limits (:data:`MAX_FILE_BYTES`, :data:`MAX_MEMBERS`, :data:`MAX_UNCOMPRESSED_BYTES`,
checked on the bytes actually inflated, not on the sizes the zip claims), JSON as JSON,
tensors with ``torch.load(weights_only=True)`` (which refuses any pickled object that is not
a tensor or a plain container, before it could run). Readers:

- :mod:`.sb3`: a Stable-Baselines3 ``.zip`` (TD3, DDPG, SAC, PPO, A2C with ``MlpPolicy``);
- :mod:`.manifest`: a PyTorch state dict described by a small TOML manifest
  (``flexrl-policy.toml``; CleanRL-style scripts), as two files or zipped together.

Each returns a canonical state (:mod:`flexrl_core.agents.imported`) checked against the
task: an observation or action size that differs is refused, naming both sizes.
"""

from __future__ import annotations

import hashlib
import io
import zipfile
from pathlib import Path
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


def read_policy(path: str | Path, spec: TaskSpec) -> ImportedPolicy:
    """The policy in file ``path`` for task ``spec``: an SB3 zip, a manifest bundle zip,
    or a manifest ``.toml`` with its weights beside it."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise PolicyFormatError(
                f"{path.name} is {size / 2**20:.1f} MiB; policy files up to "
                f"{MAX_FILE_BYTES // 2**20} MiB are imported"
            )
        data = path.read_bytes()
    except OSError as exc:
        raise PolicyFormatError(f"{path}: {exc.strerror or exc}") from None
    if path.suffix == ".toml":
        from flexrl_core.agents.formats import manifest

        return manifest.read_manifest_file(path, data, spec)
    return read_policy_bytes(data, path.name, spec)


def read_policy_bytes(data: bytes, filename: str, spec: TaskSpec) -> ImportedPolicy:
    """The policy in the bytes of a zip named ``filename`` (an upload)."""
    from flexrl_core.agents.formats import manifest, sb3

    members = read_zip(data, filename)
    if MANIFEST_NAME in members:
        policy = manifest.read_manifest_bundle(members, filename, spec)
    elif "data" in members or "policy.pth" in members:
        policy = sb3.read_sb3(members, filename, spec)
    else:
        names = ", ".join(sorted(members)[:8]) or "nothing"
        raise PolicyFormatError(
            f"{filename} is neither a Stable-Baselines3 zip (members 'data' and "
            f"'policy.pth') nor a policy bundle ({MANIFEST_NAME} and its weights); it "
            f"holds {names}"
        )
    policy.state["imported"]["source"] = filename
    policy.state["imported"]["sha256"] = hashlib.sha256(data).hexdigest()
    return policy


__all__ = [
    "MANIFEST_NAME",
    "MAX_FILE_BYTES",
    "MAX_MEMBERS",
    "MAX_UNCOMPRESSED_BYTES",
    "ImportedPolicy",
    "PolicyFormatError",
    "check_sizes",
    "load_tensors",
    "read_policy",
    "read_policy_bytes",
    "read_zip",
]
