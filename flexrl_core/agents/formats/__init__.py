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
from pathlib import Path

from flexrl_core.agents.formats import manifest, sb3
from flexrl_core.agents.formats.common import (
    MANIFEST_NAME,
    MAX_FILE_BYTES,
    MAX_MEMBERS,
    MAX_UNCOMPRESSED_BYTES,
    ImportedPolicy,
    PolicyFormatError,
    check_sizes,
    load_tensors,
    read_zip,
)
from flexrl_core.tasks.base import TaskSpec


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
        return manifest.read_manifest_file(path, data, spec)
    return read_policy_bytes(data, path.name, spec)


def read_policy_bytes(data: bytes, filename: str, spec: TaskSpec) -> ImportedPolicy:
    """The policy in the bytes of a zip named ``filename`` (an upload)."""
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
