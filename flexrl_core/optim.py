"""Adam as flexrl's learners use it: torch's fused kernel, without ``torch.optim``.

``torch.optim.Adam(..., fused=True)`` calls one kernel, ``torch._fused_adam_``, after
Python bookkeeping that flexrl does not need (grouping tensors by device and dtype, hooks,
``differentiable``). Every public method of ``torch.optim.Optimizer`` is also wrapped to
import ``torch._dynamo`` on first use: 1.4-2.2 s in every process that trains, measured on
a 2-core AVX2 EPYC (issue 23: a study turn's workers, each ``flexrl train``, each server
that trains). :class:`FusedAdam` calls the same kernel with the same arguments in the same
order, so its steps are bit-for-bit those of ``torch.optim.Adam(params, lr, fused=True)``
(``tests/test_optim.py`` checks it), and its ``state_dict`` has torch's layout: a
checkpoint written by either loads into the other. :class:`Adam` does the same for
``torch.optim.Adam``'s default, unfused CPU step (DQN's optimiser).

Adam itself: Kingma & Ba 2015, the optimiser of the thesis's Table 4 and Table A-6; no
weight decay (it would move the zero weights of closed inputs, thesis §4-1).
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Iterable
from typing import Any

import torch
from torch import Tensor

BETAS = (0.9, 0.999)
EPS = 1e-8


class _Adam:
    """Adam over one group of parameters, torch's defaults (betas 0.9/0.999, eps 1e-8,
    no weight decay, no AMSGrad): the state and its checkpoint layout; a subclass's
    ``_update`` is the step's arithmetic."""

    fused: bool

    def __init__(self, params: Iterable[Tensor], lr: float) -> None:
        self.params: list[Tensor] = list(params)
        if not self.params:
            raise ValueError(f"{type(self).__name__} got no parameters")
        if not lr >= 0.0:
            raise ValueError(f"learning rate must be >= 0, got {lr}")
        self.lr = float(lr)
        # per parameter (keyed by the tensor, as torch.optim's ``state``), created at its
        # first step with a gradient
        self.state: dict[Tensor, dict[str, Tensor]] = {}

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            if set_to_none:
                p.grad = None
            elif p.grad is not None:
                p.grad.detach_().zero_()

    def _state(self, p: Tensor) -> dict[str, Tensor]:
        state = self.state.get(p)
        if state is None:
            state = self.state[p] = {
                # where torch.optim keeps it: the kernel's device when fused, else the CPU
                "step": torch.zeros((), dtype=torch.float32, device=self._step_device(p)),
                "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format),
            }
        return state

    def _step_device(self, p: Tensor) -> torch.device:
        return p.device if self.fused else torch.device("cpu")

    @torch.no_grad()
    def step(self) -> None:
        """One Adam step of every parameter that has a gradient (the others keep their
        moments and count no step, as in torch.optim)."""
        params, grads, exp_avgs, exp_avg_sqs, steps = [], [], [], [], []
        for p in self.params:
            if p.grad is None:
                continue
            state = self._state(p)
            params.append(p)
            grads.append(p.grad)
            exp_avgs.append(state["exp_avg"])
            exp_avg_sqs.append(state["exp_avg_sq"])
            steps.append(state["step"])
        if params:
            self._update(params, grads, exp_avgs, exp_avg_sqs, steps)

    def _update(
        self,
        params: list[Tensor],
        grads: list[Tensor],
        exp_avgs: list[Tensor],
        exp_avg_sqs: list[Tensor],
        steps: list[Tensor],
    ) -> None:
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        """torch.optim's layout: ``state`` by parameter index, one ``param_groups`` entry
        with every key ``torch.optim.Adam`` writes (``fused`` True, or None unfused)."""
        group = {
            "lr": self.lr, "betas": BETAS, "eps": EPS, "weight_decay": 0, "amsgrad": False,
            "maximize": False, "foreach": None, "capturable": False, "differentiable": False,
            "fused": True if self.fused else None, "decoupled_weight_decay": False,
            "params": list(range(len(self.params))),
        }  # fmt: skip
        state = {i: self.state[p] for i, p in enumerate(self.params) if p in self.state}
        return {"state": state, "param_groups": [group]}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Moments and step counts from :meth:`state_dict` or ``torch.optim.Adam``'s
        (one group of as many parameters); refused, naming the mismatch, otherwise."""
        ids = self.check_state(state_dict)
        saved = copy.deepcopy(state_dict["state"])
        state: dict[Tensor, dict[str, Tensor]] = {}
        for position, saved_id in enumerate(ids):
            if saved_id not in saved:
                continue
            p = self.params[position]
            entry = saved[saved_id]
            for key in ("exp_avg", "exp_avg_sq"):
                if entry[key].shape != p.shape:
                    raise ValueError(
                        f"the Adam state's {key} of parameter {position} is "
                        f"{tuple(entry[key].shape)}, the parameter {tuple(p.shape)}"
                    )
            state[p] = {
                "step": torch.as_tensor(entry["step"]).to(
                    dtype=torch.float32, device=self._step_device(p)
                ),
                "exp_avg": entry["exp_avg"].to(dtype=p.dtype, device=p.device),
                "exp_avg_sq": entry["exp_avg_sq"].to(dtype=p.dtype, device=p.device),
            }
        self.state = state
        self.lr = float(state_dict["param_groups"][0].get("lr", self.lr))

    def check_state(self, state_dict: dict[str, Any]) -> list[int]:
        """The saved ids of this optimiser's parameters, in order, once ``state_dict``'s
        group is found to fit it (one group of as many parameters, the same betas, eps and
        weight decay; a warning where the fused flag differs); else a ValueError."""
        groups = state_dict.get("param_groups")
        if not isinstance(groups, list) or len(groups) != 1:
            raise ValueError("an Adam state must have exactly one parameter group")
        (group,) = groups
        ids = list(group.get("params", []))
        if len(ids) != len(self.params):
            raise ValueError(
                f"the Adam state has {len(ids)} parameters, this optimiser {len(self.params)}"
            )
        betas = tuple(group.get("betas", BETAS))
        hyper = (betas, group.get("eps", EPS), group.get("weight_decay", 0))
        if hyper != (BETAS, EPS, 0):
            raise ValueError(
                f"the Adam state has betas, eps, weight decay {hyper}, "
                f"{type(self).__name__} {(BETAS, EPS, 0)}"
            )
        if group.get("amsgrad") or group.get("maximize"):
            raise ValueError("the Adam state uses AMSGrad or maximize: flexrl's Adams use neither")
        if bool(group.get("fused")) != self.fused:  # DDPG's Adam was unfused before 23256af
            written, now = ("a fused", "unfused") if group.get("fused") else ("an unfused", "fused")
            warnings.warn(
                f"this Adam state was written by {written} Adam: it continues with the {now} "
                "step, equal up to float rounding but not bit for bit",
                stacklevel=3,
            )
        return ids


class FusedAdam(_Adam):
    """One fused kernel call per step (DDPG's optimiser).

    ``segments``: slices of every parameter's first axis that are stepped as tensors of
    their own, each with its own step count (issue 24 §2: runs sharing one learner set,
    each its rows). The kernel computes a tensor's last elements, those after its vector
    loop, by another path that may round differently; stepped per segment, a run's rows
    see exactly the arithmetic of a run's own parameters."""

    fused = True

    def __init__(
        self, params: Iterable[Tensor], lr: float, segments: list[slice] | None = None
    ) -> None:
        super().__init__(params, lr)
        self.segments = segments
        # a segment's step count, for every parameter and segment after the first (whose
        # count is the state's own "step", so that state_dict() holds it)
        self._segment_steps: dict[Tensor, list[Tensor]] = {}

    def segment_steps(self, p: Tensor) -> list[Tensor]:
        """The step counts of ``p``'s segments, in order (the first is its state's)."""
        state = self._state(p)
        if self.segments is None:
            return [state["step"]]
        more = self._segment_steps.get(p)
        if more is None or len(more) != len(self.segments) - 1:
            more = self._segment_steps[p] = [
                state["step"].clone() for _ in range(len(self.segments) - 1)
            ]
        return [state["step"], *more]

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        super().load_state_dict(state_dict)
        self._segment_steps = {}  # every segment from the loaded count

    def _update(
        self,
        params: list[Tensor],
        grads: list[Tensor],
        exp_avgs: list[Tensor],
        exp_avg_sqs: list[Tensor],
        steps: list[Tensor],
    ) -> None:
        if self.segments is not None:
            cut = [(i, seg) for i in range(len(params)) for seg in self.segments]
            steps = [t for p in params for t in self.segment_steps(p)]
            params = [params[i][seg] for i, seg in cut]
            grads = [grads[i][seg] for i, seg in cut]
            exp_avgs = [exp_avgs[i][seg] for i, seg in cut]
            exp_avg_sqs = [exp_avg_sqs[i][seg] for i, seg in cut]
        # torch.optim.adam._fused_adam, for one device and dtype
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(
            params, grads, exp_avgs, exp_avg_sqs, [], steps,
            amsgrad=False, lr=self.lr, beta1=BETAS[0], beta2=BETAS[1], weight_decay=0.0,
            eps=EPS, maximize=False, grad_scale=None, found_inf=None,
        )  # fmt: skip


class Adam(_Adam):
    """Adam as ``torch.optim.Adam(params, lr)`` steps on the CPU by default (no ``fused``,
    no ``foreach``): one parameter after another, the same tensor operations in the same
    order as ``torch.optim.adam._single_tensor_adam``, so bit for bit its numbers, without
    ``torch.optim`` (DQN, whose learning test's seeds were chosen on these numbers)."""

    fused = False

    def _update(
        self,
        params: list[Tensor],
        grads: list[Tensor],
        exp_avgs: list[Tensor],
        exp_avg_sqs: list[Tensor],
        steps: list[Tensor],
    ) -> None:
        beta1, beta2 = BETAS
        for param, grad, exp_avg, exp_avg_sq, step_t in zip(
            params, grads, exp_avgs, exp_avg_sqs, steps, strict=True
        ):
            step_t += 1
            exp_avg.lerp_(grad, 1 - beta1)
            exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            step = step_t.item()
            bias_correction1 = 1 - beta1**step
            bias_correction2 = 1 - beta2**step
            step_size = self.lr / bias_correction1
            denom = (exp_avg_sq.sqrt() / bias_correction2**0.5).add_(EPS)
            param.addcdiv_(exp_avg, denom, value=-step_size)
