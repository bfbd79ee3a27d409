"""Stable-Baselines3 ``.zip`` files, read without unpickling (issue 38 §3).

SB3 saves ``data`` (JSON; the entries it could not write as JSON carry a ``:serialized:``
cloudpickle string, never decoded here, beside readable fields such as a Box's ``_shape``,
``low`` and ``high``) and ``policy.pth`` (the policy's state dict). The layer names are
those of SB3's ``policies.py`` (stable_baselines3 2.x):

- TD3 and DDPG (``TD3Policy``): ``actor.mu`` = Linear, act, ..., Linear, Tanh; critics
  ``critic.qf<k>`` = MLP on cat(obs, action), the action in SB3's [−1, 1] (the replay
  memory holds the scaled actions). DDPG is TD3 with one critic, no target smoothing.
- SAC (``SACPolicy``): ``actor.latent_pi`` then ``actor.mu``; the deterministic action is
  tanh(mu) (``actor.log_std`` is the exploration's, not read); critics as TD3's.
- PPO and A2C (``ActorCriticPolicy``): ``mlp_extractor.policy_net`` then ``action_net``
  (a Gaussian's mean, which ``predict`` clips to the bounds); ``mlp_extractor.value_net``
  then ``value_net``: V(s).

SB3 acts in [−1, 1] and rescales to the action space's bounds (``unscale_action``): the
actor's output is mapped with the bounds read from ``data``, not the task's, so a policy
trained on other bounds acts as it did. The architecture is read from the tensors'
shapes; the activation from ``policy_kwargs``' readable ``activation_fn`` (SB3's default:
ReLU for the off-policy learners, Tanh for PPO and A2C).
"""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np
from torch import Tensor

from flexrl_core.agents.formats.common import (
    ImportedPolicy,
    PolicyFormatError,
    check_sizes,
    load_tensors,
)
from flexrl_core.agents.imported import network_shapes
from flexrl_core.tasks.base import TaskSpec

_ACTIVATION_CLASSES = {
    "ReLU": "relu",
    "Tanh": "tanh",
    "ELU": "elu",
    "LeakyReLU": "leaky_relu",
    "GELU": "gelu",
    "SiLU": "silu",
    "Sigmoid": "sigmoid",
    "Softplus": "softplus",
}


def read_sb3(members: dict[str, bytes], filename: str, spec: TaskSpec) -> ImportedPolicy:
    for needed in ("data", "policy.pth"):
        if needed not in members:
            raise PolicyFormatError(f"{filename} has no member {needed!r}: not an SB3 zip")
    try:
        data = json.loads(members["data"])
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PolicyFormatError(
            f"{filename}: member 'data' is not JSON ({exc}); an SB3 zip's 'data' is JSON, "
            "and flexrl reads nothing pickled"
        ) from None
    if not isinstance(data, dict):
        raise PolicyFormatError(f"{filename}: member 'data' is not a JSON object")
    tensors = load_tensors(members["policy.pth"], f"{filename}: member 'policy.pth'")
    if not isinstance(tensors, dict) or not all(isinstance(v, Tensor) for v in tensors.values()):
        raise PolicyFormatError(f"{filename}: member 'policy.pth' is not a state dict")
    obs_shape, _, _ = _box(data, "observation_space", filename)
    act_shape, low, high = _box(data, "action_space", filename)
    if len(obs_shape) != 1 or len(act_shape) != 1:
        raise PolicyFormatError(
            f"{filename}: observation shape {list(obs_shape)}, action shape "
            f"{list(act_shape)}; flat (1-D) Box spaces are imported"
        )
    if data.get("use_sde"):
        raise PolicyFormatError(
            f"{filename} was trained with gSDE (use_sde = true): not imported yet"
        )
    extractors = sorted(k for k in tensors if "features_extractor" in k)
    if extractors:
        raise PolicyFormatError(
            f"{filename}: the policy has a features extractor with weights ({extractors[0]}, "
            "...); flat observations (FlattenExtractor) are imported"
        )
    module = str(_readable(data.get("policy_class"), "__module__") or "")
    off_policy = any(k.startswith("actor.") for k in tensors)
    activation = _activation(data, filename, default="relu" if off_policy else "tanh")
    out: dict[str, Tensor] = {}
    if any(re.match(r"actor\.mu\.\d+\.weight$", k) for k in tensors):  # TD3Policy
        _copy_layers(tensors, "actor.mu", out, "actor", filename)
        n_q = _copy_critics(tensors, out, filename)
        # SB3's DDPG is its TD3 with one critic, no delay and the smoothing noise clipped to 0
        ddpg = n_q == 1 and data.get("policy_delay") == 1 and not data.get("target_noise_clip")
        algorithm = "DDPG" if ddpg else "TD3"
        output, critic = "tanh-bounds", "q"
    elif "actor.mu.weight" in tensors and any(k.startswith("actor.latent_pi.") for k in tensors):
        n = _copy_layers(tensors, "actor.latent_pi", out, "actor", filename)
        out[f"actor.{n}.weight"] = tensors["actor.mu.weight"]
        out[f"actor.{n}.bias"] = tensors["actor.mu.bias"]
        _copy_critics(tensors, out, filename)
        algorithm, output, critic = "SAC", "tanh-bounds", "q"
    elif "action_net.weight" in tensors:  # ActorCriticPolicy
        n = _copy_layers(tensors, "mlp_extractor.policy_net", out, "actor", filename)
        out[f"actor.{n}.weight"] = tensors["action_net.weight"]
        out[f"actor.{n}.bias"] = tensors["action_net.bias"]
        critic = "none"
        if "value_net.weight" in tensors:
            n = _copy_layers(tensors, "mlp_extractor.value_net", out, "v", filename)
            out[f"v.{n}.weight"] = tensors["value_net.weight"]
            out[f"v.{n}.bias"] = tensors["value_net.bias"]
            critic = "v"
        algorithm = "PPO" if "n_epochs" in data else "A2C"
        output = "clip-bounds"
    else:
        some = ", ".join(sorted(tensors)[:6])
        raise PolicyFormatError(
            f"{filename}: policy.pth has none of the layouts imported (TD3/DDPG, SAC, PPO/A2C "
            f"MlpPolicy); it holds {some}, ..."
        )
    for name in ("actor", "q0", "v"):
        try:
            network_shapes(out, name)
        except ValueError as exc:
            raise PolicyFormatError(f"{filename}: {exc}") from None
    n_obs, n_act = out["actor.0.weight"].shape[1], out[f"actor.{_last(out, 'actor')}.bias"].shape[0]
    check_sizes(spec, int(n_obs), int(n_act), f"{filename} ({algorithm})")
    if (int(obs_shape[0]), int(act_shape[0])) != (int(n_obs), int(n_act)):
        raise PolicyFormatError(
            f"{filename}: its spaces say {obs_shape[0]} observations and {act_shape[0]} "
            f"actions, its weights {n_obs} and {n_act}"
        )
    meta: dict[str, Any] = {
        "format": f"sb3-{algorithm.lower()}",
        "library": f"stable-baselines3 {_version(members)}".strip(),
        "algorithm": algorithm,
        "policy_class": module,
        "activation": activation,
        "output": output,
        "action_bounds": [low.tolist(), high.tolist()],
        "critic": critic,
        "critic_actions": "normalised",
        "observation_order": list(range(spec.n_observations)),
    }
    gamma = data.get("gamma")
    gamma = float(gamma) if isinstance(gamma, int | float) and 0 <= gamma <= 1 else None
    return ImportedPolicy({"learners": out, "imported": meta}, algorithm, gamma)


def _readable(entry: Any, key: str) -> Any:
    return entry.get(key) if isinstance(entry, dict) else None


def _box(data: dict[str, Any], key: str, filename: str) -> tuple[list[int], Any, Any]:
    """A Box space's shape, low and high from the readable fields SB3 writes beside the
    pickled space."""
    space = data.get(key)
    kind = str(_readable(space, ":type:") or "")
    if "Box" not in kind or not isinstance(space, dict):
        raise PolicyFormatError(
            f"{filename}: its {key} is {kind or 'missing'}; Box spaces are imported"
        )
    try:
        shape = [int(v) for v in json.loads(str(space["_shape"]))]
        low = _array(space["low"])
        high = _array(space["high"])
    except (KeyError, ValueError, TypeError) as exc:
        raise PolicyFormatError(f"{filename}: its {key} cannot be read ({exc})") from None
    if key == "action_space" and not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise PolicyFormatError(f"{filename}: its action space is unbounded")
    return shape, low, high


def _array(text: Any) -> Any:
    """numpy's printed array (``[-1.  0.5 inf]``) as an array; nothing is evaluated."""
    body = str(text).replace("[", " ").replace("]", " ").split()
    if not body or "..." in body:
        raise ValueError(f"unreadable bounds {str(text)[:40]!r}")
    return np.array([float(v) for v in body], dtype=np.float32)


def _activation(data: dict[str, Any], filename: str, default: str) -> str:
    kwargs = data.get("policy_kwargs")
    text = str(_readable(kwargs, "activation_fn") or "")
    if not text:
        return default
    match = re.search(r"\.(\w+)'>$", text)
    name = match.group(1) if match else text
    if name not in _ACTIVATION_CLASSES:
        raise PolicyFormatError(
            f"{filename}: activation {name} is not one flexrl rebuilds "
            f"({', '.join(_ACTIVATION_CLASSES)})"
        )
    return _ACTIVATION_CLASSES[name]


def _version(members: dict[str, bytes]) -> str:
    raw = members.get("_stable_baselines3_version", b"")[:32]
    return re.sub(r"[^0-9A-Za-z.+-]", "", raw.decode("ascii", errors="replace"))


def _copy_layers(
    tensors: dict[str, Tensor], prefix: str, out: dict[str, Tensor], to: str, filename: str
) -> int:
    """Copy the Linear layers of SB3's nn.Sequential ``prefix`` (indices 0, 2, 4, ...:
    the activations between have no weights) as ``to.0``, ``to.1``...; their number."""
    pattern = re.compile(re.escape(prefix) + r"\.(\d+)\.weight$")
    indices = sorted(int(m.group(1)) for k in tensors if (m := pattern.match(k)))
    for n, i in enumerate(indices):
        bias = tensors.get(f"{prefix}.{i}.bias")
        if bias is None:
            raise PolicyFormatError(f"{filename}: {prefix}.{i} has a weight but no bias")
        out[f"{to}.{n}.weight"], out[f"{to}.{n}.bias"] = tensors[f"{prefix}.{i}.weight"], bias
    return len(indices)


def _copy_critics(tensors: dict[str, Tensor], out: dict[str, Tensor], filename: str) -> int:
    k = 0
    while any(key.startswith(f"critic.qf{k}.") for key in tensors):
        _copy_layers(tensors, f"critic.qf{k}", out, f"q{k}", filename)
        k += 1
    return k


def _last(out: dict[str, Tensor], prefix: str) -> int:
    return len(network_shapes(out, prefix)) - 1
