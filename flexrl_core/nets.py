"""Batched flexible networks: E experiments x C columns in one set of tensors.

Thesis ch. 8, eq. 8-6: ``P[e,i,k] = O[e,i,j] W[e,j,k] + b[e,k]`` — every experiment has its
own weights, and all experiments are evaluated in one batched matmul. We add a column axis
C (the multi-column actor of thesis §4-2 / Fig. 3 and the multi-column and progressive
critics of ch. 5), so a layer's weight is ``(E, C, in, out)`` and activations are
``(E, C, B, features)``.

Flexibility (thesis §4-1): networks always have the final stage's input and output sizes.
Inputs not yet in the curriculum arrive as exact zeros, and the weights leaving them start
at exactly zero. Gradients of those weights are ``x_i * delta = 0`` (thesis eq. 7-9), so
they stay zero — under Adam too, whose step is ``m / (sqrt(v) + eps) = 0`` for a weight
that has only ever seen zero gradients — and a new stage starts from the old functions.

Two kinds of zero are kept apart:
- ``zero_init`` (E, C, in): start at zero, free to learn once the input is non-zero.
- ``connect`` (C, in): structural; weights outside it are multiplied by 0 in every forward
  pass and never exist (the multi-column critic's "inputs of a stage connect to one
  column only", thesis §5-1).
"""

from __future__ import annotations

import itertools
import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# Final-layer init range: DDPG (Lillicrap et al. 2016, §7), which the thesis builds on;
# the thesis itself gives no initialisation (its Table 4 lists only the activation).
OUTPUT_INIT = 3e-3


class ColumnMLP(nn.Module):
    """C columns of an MLP for each of E experiments, in batched tensors.

    Input (E, B, n_in), shared by all columns; output (E, C, B, n_out). With
    ``lateral=True`` each layer after the first of column k also receives the previous
    layer of every column j < k through zero-initialised lateral weights (progressive
    networks, Rusu et al. 2016; thesis ch. 5 and §9 recommendations).
    """

    def __init__(
        self,
        E: int,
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
        self.E, self.C, self.n_in, self.hidden, self.n_out = E, C, n_in, hidden, n_out
        self.slope = slope
        sizes = [n_in] + [hidden] * layers + [n_out]
        self.weights = nn.ParameterList(
            nn.Parameter(torch.empty(E, C, a, b)) for a, b in itertools.pairwise(sizes)
        )
        self.biases = nn.ParameterList(nn.Parameter(torch.zeros(E, C, 1, b)) for b in sizes[1:])
        connect = torch.ones(C, n_in, dtype=torch.bool) if connect is None else connect.bool()
        if connect.shape != (C, n_in):
            raise ValueError(f"connect mask must be ({C}, {n_in}), got {tuple(connect.shape)}")
        self.register_buffer("connect", connect[None, :, :, None].float())  # (1, C, in, 1)
        self._structural = not bool(connect.all())  # skip the multiply when all connect
        zero_init = torch.zeros(E, C, n_in, dtype=torch.bool) if zero_init is None else zero_init
        self.register_buffer("zero_init", zero_init.expand(E, C, n_in).bool().clone())
        self.lateral = lateral and C > 1
        if self.lateral:
            # Lateral into layer l (l = 1..layers) from layer l-1 of earlier columns:
            # a (C*h_in, C*h_out) block matrix whose blocks j -> k exist only for j < k.
            self.laterals = nn.ParameterList(
                nn.Parameter(torch.zeros(E, C * a, C * b)) for a, b in itertools.pairwise(sizes[1:])
            )
            for i, (a, b) in enumerate(itertools.pairwise(sizes[1:])):
                block = torch.ones(C, C).tril(-1).T  # block[j, k] = 1 for j < k
                self.register_buffer(
                    f"lateral_mask{i}", block.repeat_interleave(a, 0).repeat_interleave(b, 1)[None]
                )

    @torch.no_grad()
    def reset_parameters(self, generators: list[torch.Generator]) -> None:
        """Initialise each experiment from its own generator (same seed, same weights,
        whatever E is): He-uniform for leaky ReLU (He et al. 2015, the activation the
        thesis cites), small uniform output layer, zero biases and laterals."""
        if len(generators) != self.E:
            raise ValueError(f"need {self.E} generators, got {len(generators)}")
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

    def forward(self, x: Tensor) -> Tensor:
        """x (E, B, n_in) -> (E, C, B, n_out)."""
        E, B = x.shape[0], x.shape[1]
        w0 = self.weights[0] * self.connect if self._structural else self.weights[0]
        h = _affine(x.unsqueeze(1).expand(E, self.C, B, x.shape[2]), w0, self.biases[0])
        for i in range(1, len(self.weights)):
            h = F.leaky_relu(h, self.slope)  # (E, C, B, H)
            z = _affine(h, self.weights[i], self.biases[i])
            if self.lateral:
                lat = self.laterals[i - 1] * getattr(self, f"lateral_mask{i - 1}")
                flat = h.permute(0, 2, 1, 3).reshape(E, B, -1)  # (E, B, C*H)
                z = z + torch.bmm(flat, lat).view(E, B, self.C, -1).permute(0, 2, 1, 3)
            h = z
        return h


def _affine(h: Tensor, w: Tensor, b: Tensor) -> Tensor:
    """(E, C, B, in) @ (E, C, in, out) + (E, C, 1, out) as one fused batched matmul
    (thesis eq. 8-6 with a column axis); fusing the bias saved ~7% of an update."""
    E, C, B, n_in = h.shape
    out = torch.baddbmm(
        b.reshape(E * C, 1, -1), h.reshape(E * C, B, n_in), w.reshape(E * C, n_in, -1)
    )
    return out.view(E, C, B, -1)


class Actor(nn.Module):
    """Multi-column actor (thesis §4-2, Fig. 3): one column per action group.

    Every column sees the whole (masked) state; column c produces the actions of its group
    through tanh, in [-1, 1] (scaled to the task's bounds outside the network). Weights from
    states of another curriculum group than the column's start at zero (Fig. 3 caption: no
    coordination assumed at first) and may grow once both are open.
    """

    def __init__(
        self,
        E: int,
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
        C, G = len(action_columns), max(len(c) for c in action_columns)
        self.net = ColumnMLP(E, C, n_states, hidden, layers, G, slope=slope, zero_init=zero_init)
        # action a is slot (column c, position p) of the flattened (C * G) outputs
        flat = torch.empty(self.n_actions, dtype=torch.long)
        for c, actions in enumerate(action_columns):
            for p, a in enumerate(actions):
                flat[a] = c * G + p
        self.register_buffer("flat_index", flat)

    def forward(self, states: Tensor) -> Tensor:
        """states (E, B, S), already masked -> actions (E, B, A) in [-1, 1]."""
        return torch.tanh(self.preactivation(states))

    def preactivation(self, states: Tensor) -> Tensor:
        """states (E, B, S), already masked -> the actions before the tanh, (E, B, A)."""
        out = self.net(states)  # (E, C, B, G)
        E, C, B, G = out.shape
        out = out.permute(0, 2, 1, 3).reshape(E, B, C * G)
        return out.index_select(2, self.flat_index)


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
        E: int,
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
        if kind == "single":
            self.net = ColumnMLP(
                E, 1, n_inputs, hidden, layers, 1, slope=slope, zero_init=zero_init
            )
        elif kind in ("multi_column", "progressive"):
            groups = sorted(int(g) for g in input_groups.unique() if g >= 0)
            connect = torch.stack([input_groups == g for g in groups])  # (C, in)
            self.net = ColumnMLP(
                E,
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
        """states (E, B, S), actions (E, B, A), both masked -> Q (E, B)."""
        out = self.net(torch.cat([states, actions], dim=-1))  # (E, C, B, 1)
        return out.sum(dim=1).squeeze(-1)  # thesis Fig. 5-2: column outputs summed
