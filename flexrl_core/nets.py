"""Batched flexible networks: P learners x C columns in one set of tensors.

Thesis ch. 8, eq. 8-6: ``P[e,i,k] = O[e,i,j] W[e,j,k] + b[e,k]`` — every experiment has its
own weights, and all experiments are evaluated in one batched matmul. The leading axis here
is the learner axis P (an experiment of flexible/normal DDPG, or one sub-agent of an
experiment of decentralized DDPG; see ``agents/ddpg.py``). We add a column axis C (the
multi-column actor of thesis §4-2 / Fig. 3 and the multi-column and progressive critics of
ch. 5), so a layer's weight is ``(P, C, in, out)`` and activations are
``(P, C, B, features)``.

Flexibility (thesis §4-1): networks always have the final stage's input and output sizes.
Inputs not yet in the curriculum arrive as exact zeros, and the weights leaving them start
at exactly zero. Gradients of those weights are ``x_i * delta = 0`` (thesis eq. 7-9), so
they stay zero — under Adam too, whose step is ``m / (sqrt(v) + eps) = 0`` for a weight
that has only ever seen zero gradients — and a new stage starts from the old functions.

Two kinds of zero are kept apart:
- ``zero_init`` (P, C, in): start at zero, free to learn once the input is non-zero.
- ``connect`` (C, in): structural; weights outside it are multiplied by 0 in every forward
  pass and never exist (the multi-column critic's "inputs of a stage connect to one
  column only", thesis §5-1).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Self

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# Final-layer init range: DDPG (Lillicrap et al. 2016, §7), which the thesis builds on;
# the thesis itself gives no initialisation (its Table 4 lists only the activation).
OUTPUT_INIT = 3e-3


class ColumnMLP(nn.Module):
    """C columns of an MLP for each of P learners, in batched tensors.

    Input (P, B, n_in), shared by all columns; output (P, C, B, n_out). With
    ``lateral=True`` each layer after the first of column k also receives the previous
    layer of every column j < k through zero-initialised lateral weights (progressive
    networks, Rusu et al. 2016; thesis ch. 5 and §9 recommendations).
    """

    # buffers (register_buffer), typed here: nn.Module.__getattr__ says Tensor | Module
    connect: Tensor
    zero_init: Tensor

    def __init__(
        self,
        P: int,
        C: int,
        n_in: int,
        hidden: int,
        layers: int,
        n_out: int,
        *,
        slope: float,
        zero_init: Tensor | None = None,
        connect: Tensor | None = None,
        lateral: bool = False,
    ) -> None:
        super().__init__()
        if layers < 1:
            raise ValueError(f"need at least one hidden layer, got {layers}")
        self.P, self.C, self.n_in, self.hidden, self.n_out = P, C, n_in, hidden, n_out
        self.slope = slope
        sizes = [n_in] + [hidden] * layers + [n_out]
        self.weights = nn.ParameterList(
            nn.Parameter(torch.empty(P, C, a, b)) for a, b in itertools.pairwise(sizes)
        )
        self.biases = nn.ParameterList(nn.Parameter(torch.zeros(P, C, 1, b)) for b in sizes[1:])
        connect = torch.ones(C, n_in, dtype=torch.bool) if connect is None else connect.bool()
        if connect.shape != (C, n_in):
            raise ValueError(f"connect mask must be ({C}, {n_in}), got {tuple(connect.shape)}")
        self.register_buffer("connect", connect[None, :, :, None].float())  # (1, C, in, 1)
        self._structural = not bool(connect.all())  # skip the multiply when all connect
        zero_init = torch.zeros(P, C, n_in, dtype=torch.bool) if zero_init is None else zero_init
        self.register_buffer("zero_init", zero_init.expand(P, C, n_in).bool().clone())
        self.lateral = lateral and C > 1
        if self.lateral:
            # Lateral into layer l (l = 1..layers) from layer l-1 of earlier columns:
            # a (C*h_in, C*h_out) block matrix whose blocks j -> k exist only for j < k.
            self.laterals = nn.ParameterList(
                nn.Parameter(torch.zeros(P, C * a, C * b)) for a, b in itertools.pairwise(sizes[1:])
            )
            for i, (a, b) in enumerate(itertools.pairwise(sizes[1:])):
                block = torch.ones(C, C).tril(-1).T  # block[j, k] = 1 for j < k
                self.register_buffer(
                    f"lateral_mask{i}", block.repeat_interleave(a, 0).repeat_interleave(b, 1)[None]
                )

    @torch.no_grad()
    def reset_parameters(self, generators: list[torch.Generator]) -> None:
        """Initialise each learner from its own generator (same seed, same weights,
        whatever P is): He-uniform for leaky ReLU (He et al. 2015, the activation the
        thesis cites), small uniform output layer, zero biases and laterals."""
        if len(generators) != self.P:
            raise ValueError(f"need {self.P} generators, got {len(generators)}")
        gain = math.sqrt(2.0 / (1.0 + self.slope**2))
        fan_in_first = self.connect[0, :, :, 0].sum(dim=1).clamp(min=1.0)  # (C,)
        last = len(self.weights) - 1
        for e, gen in enumerate(generators):
            for i, w in enumerate(self.weights):
                shape = w.shape[1:]
                u = torch.rand(shape, generator=gen, dtype=w.dtype, device="cpu") * 2 - 1
                if i == last:
                    bound = torch.full((self.C, 1, 1), OUTPUT_INIT)
                elif i == 0:
                    bound = (gain * torch.sqrt(3.0 / fan_in_first)).view(self.C, 1, 1)
                else:
                    bound = torch.full((self.C, 1, 1), gain * math.sqrt(3.0 / shape[1]))
                w[e].copy_(u * bound.to(u.dtype))
        for b in self.biases:
            b.zero_()
        w0 = self.weights[0]
        w0.mul_(self.connect)  # structural zeros are zeros in the parameter too
        w0.masked_fill_(self.zero_init[..., None], 0.0)  # thesis §4-1: zero from new inputs
        if self.lateral:
            for lat in self.laterals:
                lat.zero_()

    def column_masks(self, trainable: Tensor) -> list[tuple[nn.Parameter, Tensor]]:
        """Every parameter with a 0/1 mask of its entries that belong to a column marked
        ``trainable`` (C,) — the laterals *into* that column included — broadcastable to
        the parameter (issue 15: freezing earlier columns, as Rusu et al. 2016 do)."""
        col = trainable.float().to(self.connect.device)
        per_column = col.view(1, self.C, 1, 1)  # weights (P, C, in, out), biases (P, C, 1, out)
        out = [(p, per_column) for p in (*self.weights, *self.biases)]
        if self.lateral:
            for lat in self.laterals:  # (P, C*h_in, C*h_out): output block k is column k
                out.append((lat, col.repeat_interleave(lat.shape[2] // self.C).view(1, 1, -1)))
        return out

    def _apply(self, fn: Callable[[Tensor], Tensor], recurse: bool = True) -> Self:
        self._layer_cache = None  # .to() / .cuda() may replace the parameter objects
        # torch leaves Module._apply unannotated
        result: Self = super()._apply(fn, recurse)  # type: ignore[no-untyped-call]
        return result

    def _layers(self) -> list[tuple[Tensor, Tensor]]:
        """(weight, bias) per layer, cached: indexing a ParameterList goes through string
        keys and getattr, ~0.8 ms of Python per update at E = 1 (cProfile)."""
        cache = self.__dict__.get("_layer_cache")
        if cache is None:
            cache = list(zip(self.weights, self.biases, strict=True))
            self.__dict__["_layer_cache"] = cache
        return cache

    def forward(self, x: Tensor) -> Tensor:
        """x (P, B, n_in) -> (P, C, B, n_out)."""
        P, B = x.shape[0], x.shape[1]
        h = x.unsqueeze(1).expand(P, self.C, B, x.shape[2])
        layers = self._layers()
        last = len(layers) - 1
        for i, (w, b) in enumerate(layers):
            if i == 0 and self._structural:
                w = w * self.connect
            slope = None if i == last else self.slope
            if self.lateral and i > 0:
                z = _affine(h, w, b)
                lat = self.laterals[i - 1] * getattr(self, f"lateral_mask{i - 1}")
                flat = h.permute(0, 2, 1, 3).reshape(P, B, -1)  # (P, B, C*H)
                z = z + torch.bmm(flat, lat).view(P, B, self.C, -1).permute(0, 2, 1, 3)
                h = z if slope is None else F.leaky_relu(z, slope, inplace=True)
            else:
                h = _affine(h, w, b, slope)  # (P, C, B, out)
        return h


_portable = False  # set by portable(): the operators every exporter knows


@contextmanager
def portable() -> Iterator[None]:
    """Networks built only of operators that ONNX has (no ``linalg.vecdot``), for an
    export; a plain module flag, read once per layer (``torch.onnx.is_in_onnx_export``
    costs 1.6 µs a call)."""
    global _portable
    before, _portable = _portable, True
    try:
        yield
    finally:
        _portable = before


def _affine(h: Tensor, w: Tensor, b: Tensor, slope: float | None = None) -> Tensor:
    """(P, C, B, in) @ (P, C, in, out) + (P, C, 1, out), then leaky ReLU unless ``slope``
    is None (thesis eq. 8-6 with a column axis).

    One fused batched matmul (bias included: that saved ~7% of an update), the activation
    in place on its result: baddbmm's backward needs neither, and leaky ReLU's backward
    works from its output (slope >= 0). In place on the matmul's own result, not on a view
    of it, which autograd would have to copy back into the base (``CopySlices``).

    A layer with one output (every critic's last layer, and the actor's when each column
    drives one action) is a batched dot product instead, in float32 even under bf16
    autocast: BLAS's batched GEMM with N = 1 runs at ~2 GFLOP/s here, a ~200 µs call for
    0.4 MFLOP, in the forward and twice more in the backward. (ONNX has no vecdot: inside
    :func:`portable`, as ``flexrl export-policy`` exports, the matmul is taken.)"""
    P, C, B, n_in = h.shape
    out: Tensor
    if w.shape[-1] == 1 and not _portable:
        with torch.autocast(h.device.type, enabled=False):
            out = torch.linalg.vecdot(h.float(), w.transpose(-1, -2)).unsqueeze(-1) + b
    else:
        out = torch.baddbmm(
            b.reshape(P * C, 1, -1), h.reshape(P * C, B, n_in), w.reshape(P * C, n_in, -1)
        )
    if slope is not None:
        out = F.leaky_relu(out, slope, inplace=True)
    return out.view(P, C, B, -1)


class Actor(nn.Module):
    """Multi-column actor (thesis §4-2, Fig. 3): one column per action group.

    Every column sees the whole (masked) state; column c produces the actions of its group
    through tanh, in [-1, 1] (scaled to the task's bounds outside the network). Weights from
    states of another curriculum group than the column's start at zero (Fig. 3 caption: no
    coordination assumed at first) and may grow once both are open.
    """

    flat_index: Tensor  # a buffer (register_buffer)

    def __init__(
        self,
        P: int,
        n_states: int,
        action_columns: list[list[int]],
        hidden: int,
        layers: int,
        *,
        slope: float,
        zero_init: Tensor,
    ) -> None:
        super().__init__()
        self.n_actions = sum(len(c) for c in action_columns)
        # every column has ``slots`` outputs, the most actions any column drives; a column
        # with fewer leaves its last outputs unused
        C, slots = len(action_columns), max(len(c) for c in action_columns)
        self.net = ColumnMLP(
            P, C, n_states, hidden, layers, slots, slope=slope, zero_init=zero_init
        )
        # action a is slot (column c, position k) of the flattened (C * slots) outputs
        flat = torch.empty(self.n_actions, dtype=torch.long)
        for c, actions in enumerate(action_columns):
            for k, a in enumerate(actions):
                flat[a] = c * slots + k
        self.register_buffer("flat_index", flat)
        # the common case, one action per column in action order, needs no gather
        self._identity = bool(torch.equal(flat, torch.arange(C * slots)))

    def forward(self, states: Tensor) -> Tensor:
        """states (P, B, S), already masked -> actions (P, B, A) in [-1, 1]."""
        return torch.tanh(self.preactivation(states))

    def preactivation(self, states: Tensor) -> Tensor:
        """states (P, B, S), already masked -> the actions before the tanh, (P, B, A)."""
        out: Tensor = self.net(states)  # (P, C, B, slots)
        P, C, B, slots = out.shape
        out = out.permute(0, 2, 1, 3).reshape(P, B, C * slots)
        return out if self._identity else out.index_select(2, self.flat_index)


class Critic(nn.Module):
    """Q(s, a) with states and actions entering at the input (thesis Fig. 3).

    ``kind``:
    - ``single``: one column (thesis §4-2: a single critic has to combine all inputs).
    - ``multi_column``: one column per curriculum group; a group's inputs connect to its
      column only; column outputs are summed (thesis ch. 5, Fig. 5-2).
    - ``progressive``: like multi_column, plus zero-initialised lateral connections from
      earlier columns' hidden layers, so coordination can be learned but is not assumed
      (thesis ch. 5 last paragraph, after Rusu et al. 2016). Earlier columns keep training
      (Rusu et al. freeze them; the thesis does not ask for that).
    """

    def __init__(
        self,
        P: int,
        n_inputs: int,
        input_groups: Tensor,
        hidden: int,
        layers: int,
        *,
        kind: str,
        slope: float,
        zero_init: Tensor,
    ) -> None:
        super().__init__()
        self.kind = kind
        self.column_groups: list[int] = [0]  # curriculum group of each column
        if kind == "single":
            self.net = ColumnMLP(
                P, 1, n_inputs, hidden, layers, 1, slope=slope, zero_init=zero_init
            )
        elif kind in ("multi_column", "progressive"):
            # Tensor.unique is unannotated in torch
            uniq = input_groups.unique()  # type: ignore[no-untyped-call]
            groups = sorted(int(g) for g in uniq if g >= 0)
            self.column_groups = groups
            connect = torch.stack([input_groups == g for g in groups])  # (C, in)
            self.net = ColumnMLP(
                P,
                len(groups),
                n_inputs,
                hidden,
                layers,
                1,
                slope=slope,
                zero_init=zero_init,
                connect=connect,
                lateral=kind == "progressive",
            )
        else:
            raise ValueError(
                f"unknown critic kind {kind!r}; use single, multi_column or progressive"
            )

    def forward(self, states: Tensor, actions: Tensor) -> Tensor:
        """states (P, B, S), actions (P, B, A), both masked -> Q (P, B)."""
        out: Tensor = self.net(torch.cat([states, actions], dim=-1))  # (P, C, B, 1)
        return out.sum(dim=1).squeeze(-1)  # thesis Fig. 5-2: column outputs summed
