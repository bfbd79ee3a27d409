"""A policy trained elsewhere, as flexrl's inspectors use an agent (issue 38 §3).

An imported policy is a plain MLP actor and, where the file holds them, Q-networks (one or
twin) or a state-value network V(s). Every format reader
(:mod:`flexrl_core.agents.formats`) turns its file into one canonical state:

- ``learners``: the Linear layers of each network in order, ``actor.<i>.weight`` /
  ``.bias``, ``q<k>.<i>.*`` for the k-th Q-network, ``v.<i>.*`` for a value network;
  tensors only, so a checkpoint of it loads with ``torch.load(weights_only=True)``.
- ``imported``: JSON-able metadata: the format, the source file and its SHA-256, the
  activation between layers, how the actor's last layer becomes an action (``output``),
  the action bounds the file was trained with, what the critic reads, and the order in
  which the network reads the task's observations.

:class:`ImportedAgent` offers what :class:`~flexrl_core.agents.ddpg.DDPGAgent` offers the
inspectors (``act``, ``q_value``, ``learners.actor`` / ``.critic`` on normalised actions,
masks, one experiment, one stage), so rollouts, surfaces, the coupling index, the critic's
calibration and the 3D replay work on it unchanged. It never trains.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor, nn

from flexrl_core.config import ExperimentConfig
from flexrl_core.curriculum import Curriculum

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,  # torch's default slope 0.01, as SB3 builds it
    "gelu": nn.GELU,
    "silu": nn.SiLU,
    "sigmoid": nn.Sigmoid,
    "softplus": nn.Softplus,
}
"""Hidden-layer activations an imported network may use (torch's defaults)."""

Output = Literal["tanh-bounds", "clip-bounds", "tanh-affine", "tanh", "linear"]
OUTPUTS: tuple[str, ...] = Output.__args__  # type: ignore[attr-defined]
"""How the actor's last layer z becomes an action in the task's units:

- ``tanh-bounds``: ``low + (tanh z + 1)(high − low)/2`` with the file's bounds (SB3's
  TD3, DDPG and SAC, whose actors act in [−1, 1] and rescale to the action space);
- ``clip-bounds``: ``clip(z, low, high)`` (SB3's PPO and A2C: a Gaussian's mean, clipped);
- ``tanh-affine``: ``tanh(z) · scale + bias``, with the tensors ``actor.scale`` and
  ``actor.offset`` from the file (CleanRL's ``action_scale`` / ``action_bias``);
- ``tanh``: ``tanh z`` in [−1, 1] of the file's bounds, or of the task's without them;
- ``linear``: ``z`` in the task's units, clipped to its bounds.
"""

CriticKind = Literal["q", "v", "none"]


class MLP(nn.Module):
    """Linear layers with one activation between them, batched over a leading axis."""

    def __init__(self, shapes: list[tuple[int, int]], activation: str) -> None:
        super().__init__()
        self.layers = nn.ModuleList(nn.Linear(n_in, n_out) for n_out, n_in in shapes)
        self.act = ACTIVATIONS[activation]()

    def forward(self, x: Tensor) -> Tensor:
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < last:
                x = self.act(x)
        return x


def network_shapes(tensors: dict[str, Tensor], prefix: str) -> list[tuple[int, int]]:
    """The (out, in) shapes of network ``prefix``'s layers ``prefix.0``, ``prefix.1``, ...
    in a canonical state, checked to chain (each layer reads the one before)."""
    shapes: list[tuple[int, int]] = []
    while f"{prefix}.{len(shapes)}.weight" in tensors:
        w = tensors[f"{prefix}.{len(shapes)}.weight"]
        b = tensors.get(f"{prefix}.{len(shapes)}.bias")
        if w.ndim != 2 or b is None or b.shape != (w.shape[0],):
            raise ValueError(f"{prefix}.{len(shapes)}: not a Linear layer's weight and bias")
        if shapes and shapes[-1][0] != w.shape[1]:
            raise ValueError(
                f"{prefix}.{len(shapes)} reads {w.shape[1]} inputs, but the layer before "
                f"gives {shapes[-1][0]}"
            )
        shapes.append((int(w.shape[0]), int(w.shape[1])))
    return shapes


def _load_mlp(tensors: dict[str, Tensor], prefix: str, activation: str) -> MLP:
    shapes = network_shapes(tensors, prefix)
    net = MLP(shapes, activation)
    with torch.no_grad():
        for i, layer in enumerate(net.layers):
            assert isinstance(layer, nn.Linear)
            layer.weight.copy_(tensors[f"{prefix}.{i}.weight"])
            layer.bias.copy_(tensors[f"{prefix}.{i}.bias"])
    for p in net.parameters():
        p.requires_grad_(False)
    return net


class _Bounds:
    """An affine map between normalised [−1, 1] and bounds ``low``..``high``."""

    def __init__(self, low: Tensor, high: Tensor) -> None:
        self.low, self.high = low, high
        self.scale, self.offset = (high - low) / 2, (high + low) / 2

    def to_units(self, y: Tensor) -> Tensor:
        # SB3's unscale_action: low + 0.5 (y + 1)(high − low), written the same way
        return self.low + 0.5 * (y + 1.0) * (self.high - self.low)

    def to_normalised(self, a: Tensor) -> Tensor:
        return 2.0 * ((a - self.low) / (self.high - self.low)) - 1.0


def _file_bounds(meta: dict[str, Any]) -> _Bounds | None:
    """The action bounds the file was trained with, where it says them."""
    bounds = meta.get("action_bounds")
    return _Bounds(*(torch.tensor(b, dtype=torch.float32) for b in bounds)) if bounds else None


class ImportedActor(nn.Module):
    """states (P, N, S) in the task's order -> actions (P, N, A) normalised to the task's
    bounds, as :class:`flexrl_core.nets.Actor` gives them."""

    def __init__(self, net: MLP, meta: dict[str, Any], task: _Bounds, extra: dict[str, Tensor]):
        super().__init__()
        self.net, self.task = net, task
        self.output: str = meta["output"]
        self.order = torch.as_tensor(meta["observation_order"], dtype=torch.long)
        self.file = _file_bounds(meta)
        self.affine = (extra.get("actor.scale"), extra.get("actor.offset"))

    def units(self, states: Tensor) -> Tensor:
        """The action in the task's units."""
        z = self.net(states.index_select(-1, self.order))
        if self.output == "tanh-bounds":
            assert self.file is not None
            return self.file.to_units(torch.tanh(z))
        if self.output == "clip-bounds":
            assert self.file is not None
            return torch.clamp(z, self.file.low, self.file.high)
        if self.output == "tanh-affine":
            scale, offset = self.affine
            assert scale is not None and offset is not None
            return torch.tanh(z) * scale + offset
        if self.output == "tanh":  # [−1, 1] of the file's bounds, else of the task's
            return (self.file or self.task).to_units(torch.tanh(z))
        return torch.clamp(z, self.task.low, self.task.high)  # linear: task units

    def forward(self, states: Tensor) -> Tensor:
        return self.task.to_normalised(self.units(states))


class ImportedCritic(nn.Module):
    """(states (P, N, S), normalised actions (P, N, A)) -> (P, N): the smallest of the
    file's Q-networks (TD3's and SAC's twins are read as their own losses read them:
    ``min(Q1, Q2)``), or V(s) for a state-value network (the action is not read)."""

    def __init__(
        self, nets: list[MLP], kind: CriticKind, meta: dict[str, Any], task: _Bounds
    ) -> None:
        super().__init__()
        self.nets, self.kind, self.task = nn.ModuleList(nets), kind, task
        self.order = torch.as_tensor(meta["observation_order"], dtype=torch.long)
        self.actions: str = meta.get("critic_actions", "normalised")
        self.file = _file_bounds(meta)

    def each(self, states: Tensor, actions: Tensor) -> Tensor:
        """(K, P, N): every network's value."""
        s = states.index_select(-1, self.order)
        if self.kind == "v":
            return torch.stack([net(s)[..., 0] for net in self.nets])
        a = self.task.to_units(actions)
        if self.actions == "normalised":  # SB3 stores and learns the [−1, 1] actions
            a = self.file.to_normalised(a) if self.file is not None else actions
        x = torch.cat([s, a], dim=-1)
        return torch.stack([net(x)[..., 0] for net in self.nets])

    def forward(self, states: Tensor, actions: Tensor) -> Tensor:
        return self.each(states, actions).min(dim=0).values


class ImportedLearners:
    """The one learner of an imported policy, shaped as ``DDPGLearners`` for the
    inspectors: ``actor``, ``critic`` (None without a critic), masks, ``act``,
    ``q_value``; ``state_dict`` is the canonical state's tensors."""

    def __init__(self, spec: Any, state: dict[str, Any], device: torch.device) -> None:
        tensors: dict[str, Tensor] = {k: v.float() for k, v in state["learners"].items()}
        meta: dict[str, Any] = state["imported"]
        self.meta, self._tensors = meta, tensors
        self.P, self.S, self.A, self.device = 1, spec.n_observations, spec.n_actions, device
        task = _Bounds(
            torch.tensor(spec.action_low, dtype=torch.float32),
            torch.tensor(spec.action_high, dtype=torch.float32),
        )
        activation = meta["activation"]
        self.actor: ImportedActor = ImportedActor(
            _load_mlp(tensors, "actor", activation), meta, task, tensors
        ).to(device)
        self.critic_kind: CriticKind = meta.get("critic", "none")
        self.critic: ImportedCritic | None = None
        if self.critic_kind == "q":
            k, nets = 0, []
            while f"q{k}.0.weight" in tensors:
                nets.append(_load_mlp(tensors, f"q{k}", activation))
                k += 1
            self.critic = ImportedCritic(nets, "q", meta, task).to(device)
        elif self.critic_kind == "v":
            self.critic = ImportedCritic([_load_mlp(tensors, "v", activation)], "v", meta, task).to(
                device
            )
        self.state_mask = torch.ones(1, 1, self.S, device=device)
        self.action_mask = torch.ones(1, 1, self.A, device=device)

    @torch.no_grad()
    def act(self, states: Tensor) -> Tensor:
        actions: Tensor = self.actor(states * self.state_mask)
        return actions * self.action_mask

    def q(self, states: Tensor, actions: Tensor) -> Tensor:
        """The critic's value of masked inputs, with gradients (the inspectors')."""
        if self.critic is None:
            raise NoCriticError(f"the imported {self.meta['format']} policy has no critic")
        out: Tensor = self.critic(states, actions)
        return out

    def inspected_modules(self) -> dict[str, torch.nn.Module]:
        return {"actor": self.actor} | ({"critic": self.critic} if self.critic is not None else {})

    @torch.no_grad()
    def q_value(self, states: Tensor, actions: Tensor) -> Tensor:
        return self.q(states * self.state_mask, actions * self.action_mask)

    def state_dict(self) -> dict[str, Tensor]:
        return dict(self._tensors)

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        raise TypeError("an imported policy's weights are fixed: import the file again")


class NoCriticError(ValueError):
    """The imported file held no critic (a policy alone)."""


class ImportedAgent:
    """An imported policy as an experiment-level agent: one experiment, one stage (the
    whole task observed and controlled), ``act`` and ``q_value`` on (1, N, dim) arrays in
    the task's units."""

    def __init__(
        self, config: ExperimentConfig, state: dict[str, Any], device: torch.device | None = None
    ) -> None:
        self.config = config
        self.spec = config.task_spec()
        self.curriculum: Curriculum = config.build_curriculum()
        self.device = device or torch.device("cpu")
        self.E = self.P = self.G = 1
        self.subtasks: list[str] = []
        self.learners = ImportedLearners(self.spec, state, self.device)
        self.meta = self.learners.meta
        self._task = self.learners.actor.task
        self.stage = 0

    @property
    def has_critic(self) -> bool:
        return self.learners.critic is not None

    def stage_masks(self, stage: int) -> tuple[np.ndarray, np.ndarray]:
        st = self.curriculum.stages[stage]
        return st.state_mask, st.action_mask

    def set_stage(self, stage: int) -> None:
        if stage != 0:
            raise ValueError(f"an imported policy has one stage (0), not {stage}")
        self.stage = 0

    def to_learners(self, x: Tensor) -> Tensor:
        return x

    def to_experiments(self, actions: Tensor) -> Tensor:
        return actions

    def scale(self, normalised: Tensor) -> Tensor:
        return self._task.to_units(normalised)

    def unscale(self, actions: Tensor) -> Tensor:
        return self._task.to_normalised(actions)

    def act(self, states: np.ndarray) -> np.ndarray:
        """The deterministic policy (SAC's mean action, PPO's Gaussian mean): (1, N, S)
        -> (1, N, A) in the task's units, computed as the file's library computes it."""
        x = self._tensor(states, self.spec.n_observations, "states")
        with torch.no_grad():
            return self.learners.actor.units(x).cpu().numpy()

    def q_value(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """min over the file's Q-networks of Q(s, a), or V(s): (1, N, S), (1, N, A) -> (1, N)."""
        x = self._tensor(states, self.spec.n_observations, "states")
        a = self._tensor(actions, self.spec.n_actions, "actions")
        if x.shape[:2] != a.shape[:2]:
            raise ValueError(f"states {tuple(x.shape)} and actions {tuple(a.shape)} disagree")
        return self.learners.q_value(x, self.unscale(a)).cpu().numpy()

    def q_values(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Every Q-network's value (K, 1, N) (the twins apart)."""
        if self.learners.critic is None:
            raise NoCriticError(f"the imported {self.meta['format']} policy has no critic")
        x = self._tensor(states, self.spec.n_observations, "states")
        a = self._tensor(actions, self.spec.n_actions, "actions")
        with torch.no_grad():
            return self.learners.critic.each(x, self.unscale(a)).cpu().numpy()

    def _tensor(self, x: np.ndarray, dim: int, what: str) -> Tensor:
        arr = np.asarray(x, dtype=np.float32)
        if arr.ndim != 3 or arr.shape[0] != 1 or arr.shape[2] != dim:
            raise ValueError(f"{what} must be shaped (E=1, N, {dim}), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{what} contain NaN or inf")
        return torch.from_numpy(arr).to(self.device)
