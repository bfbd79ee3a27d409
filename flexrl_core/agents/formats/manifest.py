"""A plain PyTorch state dict with a small TOML manifest, for CleanRL-style scripts.

``flexrl-policy.toml`` says which tensors make which network; the weights file beside it
(or in the same zip) is a ``torch.save`` of a state dict, or of a list or tuple of them
(CleanRL's TD3 saves ``(actor, qf1, qf2)``)::

    weights = "td3.cleanrl_model"   # beside the manifest (or in the zip)
    activation = "relu"             # between the layers: relu, tanh, elu, ...
    observations = ["cart/x", ...]  # optional: the order the network reads the task's
                                    # entries in (default: the task's own order)

    [actor]
    part = 0                        # which state dict of a list/tuple (default 0)
    layers = ["fc1", "fc2", "fc_mu"]  # its Linear layers in order, by name
    output = "tanh-affine"          # tanh, linear, tanh-affine (agents/imported.py)
    scale = "action_scale"          # tanh-affine: tanh(z) * scale + offset
    offset = "action_bias"

    [[critics]]                     # none, one, or twin Q-networks on cat(obs, action)
    part = 1
    layers = ["fc1", "fc2", "fc3"]
    actions = "task"                # the action as the env took it, or "normalised"

    [value]                         # or V(s) instead of Q-networks
    layers = [...]
"""

from __future__ import annotations

import hashlib
import tomllib
from pathlib import Path, PurePosixPath
from typing import Any

from torch import Tensor

from flexrl_core.agents.formats.common import (
    MANIFEST_NAME,
    MAX_FILE_BYTES,
    ImportedPolicy,
    PolicyFormatError,
    check_sizes,
    load_tensors,
)
from flexrl_core.agents.imported import ACTIVATIONS, network_shapes
from flexrl_core.tasks.base import TaskSpec

_TOP = {"weights", "activation", "observations", "actor", "critics", "value", "gamma"}
_NET = {"part", "layers"}
_ACTOR = _NET | {"output", "scale", "offset"}
_CRITIC = _NET | {"actions"}
_OUTPUTS = ("tanh", "linear", "tanh-affine")


def read_manifest_file(path: Path, text: bytes, spec: TaskSpec) -> ImportedPolicy:
    """A manifest on disk; its weights file named relative to it."""
    manifest = _parse(text, path.name)
    weights = path.parent / _weights_name(manifest, path.name)
    try:
        if weights.stat().st_size > MAX_FILE_BYTES:
            raise PolicyFormatError(
                f"{weights.name} is over {MAX_FILE_BYTES // 2**20} MiB: not imported"
            )
        data = weights.read_bytes()
    except OSError as exc:
        raise PolicyFormatError(f"{path.name}: weights {weights}: {exc.strerror or exc}") from None
    policy = _build(manifest, data, weights.name, spec, path.name)
    policy.state["imported"]["source"] = path.name
    policy.state["imported"]["sha256"] = hashlib.sha256(text + data).hexdigest()
    return policy


def read_manifest_bundle(
    members: dict[str, bytes], filename: str, spec: TaskSpec
) -> ImportedPolicy:
    """A zip holding ``flexrl-policy.toml`` and its weights."""
    where = f"{filename}: {MANIFEST_NAME}"
    manifest = _parse(members[MANIFEST_NAME], where)
    name = _weights_name(manifest, where)
    if name not in members:
        raise PolicyFormatError(f"{where} names weights {name!r}, which {filename} lacks")
    return _build(manifest, members[name], f"{filename}: {name}", spec, where)


def _parse(text: bytes, where: str) -> dict[str, Any]:
    try:
        manifest = tomllib.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise PolicyFormatError(f"{where} is not TOML: {exc}") from None
    _known(manifest, _TOP, where)
    if "actor" not in manifest:
        raise PolicyFormatError(f"{where} has no [actor] table")
    return manifest


def _weights_name(manifest: dict[str, Any], where: str) -> str:
    name = manifest.get("weights")
    if not isinstance(name, str) or not name:
        raise PolicyFormatError(f"{where}: weights must name the state dict's file")
    pure = PurePosixPath(name)
    if pure.is_absolute() or ".." in pure.parts:
        raise PolicyFormatError(f"{where}: weights {name!r} must lie beside the manifest")
    return name


def _known(table: Any, keys: set[str], where: str) -> None:
    if not isinstance(table, dict):
        raise PolicyFormatError(f"{where} must be a table")
    unknown = sorted(set(table) - keys)
    if unknown:
        raise PolicyFormatError(
            f"{where}: unknown key {unknown[0]!r}; known: {', '.join(sorted(keys))}"
        )


def _build(
    manifest: dict[str, Any], data: bytes, weights: str, spec: TaskSpec, where: str
) -> ImportedPolicy:
    content = load_tensors(data, weights)
    parts = list(content) if isinstance(content, list | tuple) else [content]
    for i, part in enumerate(parts):
        if not isinstance(part, dict) or not all(isinstance(v, Tensor) for v in part.values()):
            raise PolicyFormatError(f"{weights}: part {i} is not a state dict of tensors")
    activation = manifest.get("activation", "relu")
    if activation not in ACTIVATIONS:
        raise PolicyFormatError(
            f"{where}: activation {activation!r}; one of {', '.join(ACTIVATIONS)}"
        )
    out: dict[str, Tensor] = {}
    actor = manifest["actor"]
    _known(actor, _ACTOR, f"{where} [actor]")
    source = _copy(actor, parts, "actor", out, f"{where} [actor]", weights)
    output = actor.get("output", "tanh")
    if output not in _OUTPUTS:
        raise PolicyFormatError(f"{where} [actor]: output {output!r}; one of {', '.join(_OUTPUTS)}")
    if output == "tanh-affine":
        for key, to in (("scale", "actor.scale"), ("offset", "actor.offset")):
            name = actor.get(key)
            if name not in source:
                raise PolicyFormatError(
                    f"{where} [actor]: output tanh-affine needs {key} = the name of a tensor "
                    f"in the state dict (got {name!r})"
                )
            out[to] = source[name].reshape(-1)
    critic = "none"
    critics = manifest.get("critics", [])
    if not isinstance(critics, list):
        raise PolicyFormatError(f"{where}: critics must be an array of tables ([[critics]])")
    for k, table in enumerate(critics):
        _known(table, _CRITIC, f"{where} [[critics]] {k}")
        _copy(table, parts, f"q{k}", out, f"{where} [[critics]] {k}", weights)
        critic = "q"
    if "value" in manifest:
        if critics:
            raise PolicyFormatError(f"{where}: give [[critics]] or [value], not both")
        _known(manifest["value"], _NET, f"{where} [value]")
        _copy(manifest["value"], parts, "v", out, f"{where} [value]", weights)
        critic = "v"
    critic_actions = "normalised"
    if critics:
        chosen = {t.get("actions", "task") for t in critics}
        if len(chosen) > 1 or not chosen <= {"task", "normalised"}:
            raise PolicyFormatError(
                f"{where}: every critic's actions must be 'task' or 'normalised', the same"
            )
        critic_actions = chosen.pop()
    order = _order(manifest, spec, where)
    n_obs = int(out["actor.0.weight"].shape[1])
    n_act = int(out[f"actor.{len(network_shapes(out, 'actor')) - 1}.bias"].shape[0])
    check_sizes(spec, n_obs, n_act, where)
    for k in range(len(critics)):
        if out[f"q{k}.0.weight"].shape[1] != n_obs + n_act:
            raise PolicyFormatError(
                f"{where} [[critics]] {k} reads {out[f'q{k}.0.weight'].shape[1]} inputs; "
                f"cat(obs, action) has {n_obs + n_act}"
            )
    if critic == "v" and out["v.0.weight"].shape[1] != n_obs:
        raise PolicyFormatError(
            f"{where} [value] reads {out['v.0.weight'].shape[1]} inputs; the task has {n_obs}"
        )
    gamma = manifest.get("gamma")
    meta = {
        "format": "torch-manifest",
        "library": "pytorch state dict",
        "algorithm": "manifest",
        "activation": activation,
        "output": output,
        "action_bounds": None,
        "critic": critic,
        "critic_actions": critic_actions,
        "observation_order": order,
    }
    g = float(gamma) if isinstance(gamma, int | float) and 0 <= gamma <= 1 else None
    return ImportedPolicy({"learners": out, "imported": meta}, "manifest", g)


def _copy(
    table: dict[str, Any],
    parts: list[dict[str, Tensor]],
    to: str,
    out: dict[str, Tensor],
    where: str,
    weights: str,
) -> dict[str, Tensor]:
    part = table.get("part", 0)
    if not isinstance(part, int) or not 0 <= part < len(parts):
        raise PolicyFormatError(f"{where}: part {part!r}; {weights} holds {len(parts)}")
    source = parts[part]
    layers = table.get("layers")
    if not isinstance(layers, list) or not layers or not all(isinstance(n, str) for n in layers):
        raise PolicyFormatError(f"{where}: layers must list the Linear layers' names in order")
    for i, name in enumerate(layers):
        for end in ("weight", "bias"):
            key = f"{name}.{end}"
            if key not in source:
                near = ", ".join(sorted(k for k in source if k.endswith(".weight"))[:8])
                raise PolicyFormatError(
                    f"{where}: no tensor {key!r} in {weights} (part {part}); its layers: {near}"
                )
            out[f"{to}.{i}.{end}"] = source[key]
    try:
        network_shapes(out, to)
    except ValueError as exc:
        raise PolicyFormatError(f"{where}: {exc}") from None
    return source


def _order(manifest: dict[str, Any], spec: TaskSpec, where: str) -> list[int]:
    names = manifest.get("observations")
    if names is None:
        return list(range(spec.n_observations))
    if not isinstance(names, list) or sorted(map(str, names)) != sorted(spec.observation_names):
        raise PolicyFormatError(
            f"{where}: observations must name each of task {spec.name!r}'s "
            f"{spec.n_observations} entries once ({', '.join(spec.observation_names)})"
        )
    return [spec.observation_names.index(n) for n in names]
