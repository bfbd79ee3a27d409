"""bfloat16 copies of the float32 weights, for ``precision = "bf16"`` (issue 24 §4).

Under autocast every use of a float32 weight in a matmul casts it to bfloat16 again: the
critic's hidden weights were cast three times an update (its own forward, the target's
and, in the actor's region, once more), about 4 ms of casts in a 25 ms update at E = 15
(measured on an AMD EPYC with AVX-512 BF16, one thread). :class:`HalfWeights` keeps one
bf16 copy per weight instead, written by whatever changed the weight: the optimiser's step
(:class:`~flexrl_core.optim.FusedAdam` writes the copies of what it stepped: torch's
fused Adam kernel does not count a version, so nothing else could tell), the target
update (``DDPGLearners.update``), and, for every other in-place change (a checkpoint
loaded, a frozen column restored), at its next use, which torch's version counter tells.

:func:`half_affine` is the layer that reads them: the batched ``baddbmm`` of
``nets._affine`` on the copies, with the gradients of the float32 weights computed the way
autograd computes them under autocast (the same matmuls on the same bf16 operands, the
same casts of their results), so a bf16 update is bit for bit what it was under autocast
alone (``tests/test_mixed.py``), only with fewer casts. Not in the thesis (float32).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

BF16 = torch.bfloat16


class HalfWeights:
    """One bfloat16 copy per float32 weight, current with its weight's version."""

    def __init__(self) -> None:
        # id(weight) -> [weight, copy, the weight's version when the copy was written]
        self._entries: dict[int, list[Any]] = {}

    def __deepcopy__(self, memo: dict[int, Any]) -> HalfWeights:
        # a cloned network (a target, a kickstarting teacher) has weights of its own
        return HalfWeights()

    def __len__(self) -> int:
        return len(self._entries)

    def of(self, weight: Tensor) -> Tensor:
        """The bf16 copy of ``weight``, written now if the weight changed since."""
        entry = self._entries.get(id(weight))
        if entry is None or entry[0] is not weight:
            copy = torch.empty_like(weight, dtype=BF16, requires_grad=False)
            entry = self._entries[id(weight)] = [weight, copy, -1]
        if entry[2] != weight._version:
            with torch.no_grad():
                entry[1].copy_(weight)
            entry[2] = weight._version
        copy: Tensor = entry[1]
        return copy

    @torch.no_grad()
    def write(self, weights: list[Tensor], *, changed: bool = True) -> None:
        """Write the copies of ``weights`` (those read by a bf16 matmul so far) in one
        call: the optimiser's last act (``changed``: torch's fused Adam steps a weight
        without counting a version) and the target update's (``changed=False``: only
        those whose version moved, so a hard copy every N updates costs nothing between)."""
        live = []
        for w in weights:
            e = self._entries.get(id(w))
            if e is not None and e[0] is w and (changed or e[2] != w._version):
                live.append(e)
        if not live:
            return
        torch._foreach_copy_([e[1] for e in live], [e[0] for e in live])
        for e in live:
            e[2] = e[0]._version


class _Copied(torch.autograd.Function):
    """The bf16 copy of a float32 weight, as autocast's cast would give it: its gradient
    goes back to the weight as float32 (autocast's ``ToCopyBackward``)."""

    @staticmethod
    def forward(ctx: Any, weight: Tensor, copy: Tensor) -> Tensor:  # type: ignore[override]
        return copy.view_as(copy)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None]:  # type: ignore[override]
        return grad.float(), None


def copied(weight: Tensor, copy: Tensor) -> Tensor:
    """``copy`` (the bf16 copy of ``weight``) in the graph in place of a cast."""
    out: Tensor = _Copied.apply(weight, copy)
    return out


def bf16_autocast_on(device_type: str) -> bool:
    """Whether a bf16 autocast region is open (a bf16 update; not acting or evaluating)."""
    return torch.is_autocast_enabled(device_type) and (
        torch.get_autocast_dtype(device_type) == BF16
    )
