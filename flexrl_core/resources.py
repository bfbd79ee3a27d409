"""Will a run fit? Its memory, estimated from the config alone, before anything is built.

A valid config can still ask for far more than a machine has (``experiments`` × a large
``eval_starts`` is E × eval_starts MuJoCo instances; ``buffer_size`` and the hidden sizes
scale the replay and the networks). :func:`check_fits` refuses such a run with an error that
names the fields making it large and gives the estimate against the budget; the CLI, the
API and :func:`flexrl_core.train` call it before they start a run.

The estimate is an upper bound of the big allocations, not of every byte: the replay
memory (and the copy a resume checkpoint makes of it), the networks with their gradients,
Adam moments and targets, the activations of one update, the task instances for training
and evaluation, and the noise of one episode.

:func:`check_precision` refuses ``precision = "bf16"`` where the hardware has no native
bfloat16 (issue 24: on an AVX2 CPU a bf16 update ran 10x slower than fp32).
"""

from __future__ import annotations

import itertools
import os
from typing import NamedTuple

from flexrl_core.config import ExperimentConfig

FLOAT = 4  # bytes: networks and replay are float32
# Measured: one MuJoCo instance (MjModel copy + MjData with its default arena) of the
# cartpole, two-cartpole and reacher tasks costs 452–458 KiB of RSS; round up.
MUJOCO_INSTANCE_BYTES = 512 * 1024
PLAIN_INSTANCE_BYTES = 1024  # the numpy pendulum: a few floats per instance
BASE_BYTES = 64 * 1024 * 1024  # per run: one-off tensors, the task model, Python objects
DEFAULT_BUDGET_FRACTION = 0.5
"""Default budget: this fraction of the memory available when the check runs."""


class MemoryEstimate(NamedTuple):
    total: int  # bytes
    parts: dict[str, int]  # bytes per part, e.g. {"replay": ..., "eval_tasks": ...}
    fields: dict[str, tuple[str, ...]]  # the config fields each part grows with

    def largest(self) -> list[tuple[str, int]]:
        return sorted(self.parts.items(), key=lambda kv: -kv[1])


class TooLargeError(ValueError):
    """A run's estimated memory exceeds the budget; the message names the fields."""

    def __init__(self, estimate: MemoryEstimate, budget: int) -> None:
        self.estimate, self.budget = estimate, budget
        big = [(k, v) for k, v in estimate.largest() if v > 0.1 * estimate.total][:3]
        named = sorted({f for k, _ in big for f in estimate.fields[k]})
        parts = ", ".join(f"{k} {_fmt(v)}" for k, v in big)
        super().__init__(
            f"the run needs about {_fmt(estimate.total)} of memory, over the budget of "
            f"{_fmt(budget)} ({parts}); reduce {', '.join(named)}"
        )
        self.fields = named


def _mlp_params(n_in: int, hidden: int, layers: int, n_out: int) -> int:
    sizes = [n_in] + [hidden] * layers + [n_out]
    return sum(a * b + b for a, b in itertools.pairwise(sizes))


def estimate_memory(config: ExperimentConfig) -> MemoryEstimate:
    """Bytes the run will allocate at most, by part (see the module docstring)."""
    spec = config.task_spec()
    S, A = spec.n_observations, spec.n_actions
    G = len(spec.subtasks) if config.is_decentralized else 1
    P = config.experiments * G  # learners
    steps = config.episode_length()

    actor_cols = len(config.build_action_columns())
    actor = actor_cols * _mlp_params(S, config.actor_hidden, config.actor_layers, A)
    if config.critic == "single" and not config.is_decentralized:
        critic_cols, critic_h = 1, config.critic_hidden
    else:
        critic_cols = config.build_curriculum().num_stages if config.critic != "single" else 1
        critic_h = config.critic_column_hidden
    critic = critic_cols * _mlp_params(S + A, critic_h, config.critic_layers, 1)
    if config.critic == "progressive":
        critic += config.critic_layers * (critic_cols * critic_h) ** 2
    if config.algorithm in ("td3", "sac"):  # twin critics (issue 39)
        critic *= 2
    if config.algorithm == "sac":  # a log σ beside each mean
        actor = actor_cols * _mlp_params(S, config.actor_hidden, config.actor_layers, 2 * A)
    # weights, gradients, two Adam moments, targets: five copies
    networks = P * (actor + critic) * 5 * FLOAT
    # one update: the critic twice (TD and actor loss) and the actor twice (target and
    # policy), each keeping its layers' activations for backward, about 3 tensors a layer
    width = actor_cols * config.actor_hidden * config.actor_layers
    width += critic_cols * critic_h * config.critic_layers
    activations = P * config.batch_size * width * 2 * 3 * FLOAT

    replay = P * config.buffer_size * (2 * S + A + 2) * FLOAT
    instance = spec.instance_bytes or (
        MUJOCO_INSTANCE_BYTES if spec.uses_mujoco else PLAIN_INSTANCE_BYTES
    )
    tasks = config.experiments * instance
    eval_tasks = config.experiments * config.eval_starts * instance
    noise = P * steps * A * 8 * 2  # one episode of float64 draws, and a copy

    parts = {
        "replay": replay,
        # a resume checkpoint copies the filled replay and encodes it (issue 24): twice it
        "checkpoint": 2 * replay,
        "networks": networks,
        "activations": activations,
        "tasks": tasks,
        "eval_tasks": eval_tasks,
        "noise": noise,
        "base": BASE_BYTES,
    }
    fields = {
        "replay": ("experiments", "buffer_size"),
        "checkpoint": ("experiments", "buffer_size"),
        "networks": ("experiments", "actor_hidden", "critic_hidden", "critic_column_hidden"),
        "activations": ("experiments", "batch_size", "actor_hidden", "critic_hidden"),
        "tasks": ("experiments",),
        "eval_tasks": ("experiments", "eval_starts"),
        "noise": ("experiments", "episode_steps"),
        "base": (),
    }
    return MemoryEstimate(sum(parts.values()), parts, fields)


def available_memory() -> int:
    """Bytes the kernel says can be allocated without swapping (``MemAvailable``); where
    /proc is missing, the physical memory."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def default_budget() -> int:
    return int(DEFAULT_BUDGET_FRACTION * available_memory())


def check_fits(config: ExperimentConfig, budget: int | None = None) -> MemoryEstimate:
    """The run's estimate; :class:`TooLargeError` if it exceeds ``budget`` bytes (default:
    half the memory available now)."""
    estimate = estimate_memory(config)
    budget = default_budget() if budget is None else budget
    if estimate.total > budget:
        raise TooLargeError(estimate, budget)
    return estimate


class GroupTooLargeError(ValueError):
    """Runs to be trained at once in one process exceed the budget together."""


def check_group_fits(configs: list[ExperimentConfig], budget: int | None = None) -> int:
    """The summed estimate of runs trained together in one process
    (:mod:`flexrl_core.together`); :class:`GroupTooLargeError` over ``budget`` (default:
    half the memory available now), each run's own :func:`check_fits` aside."""
    total = sum(estimate_memory(c).total for c in configs)
    budget = default_budget() if budget is None else budget
    if total > budget:
        raise GroupTooLargeError(
            f"the {len(configs)} runs together need about {_fmt(total)} of memory, over the "
            f"budget of {_fmt(budget)}; train fewer of them together"
        )
    return total


# -- precision ----------------------------------------------------------------------------
BF16_OVERRIDE = "FLEXRL_ALLOW_EMULATED_BF16"
"""Set to 1 to train in bf16 where the hardware only emulates it (tests of bf16's numerics)."""

_CPU_BF16_FLAGS = ("avx512_bf16", "amx_bf16")  # /proc/cpuinfo flags of native bf16 matmuls


class PrecisionError(ValueError):
    """A precision this machine cannot run at speed; the message says what to use."""


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or the platform's word for it."""
    import platform

    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_flags() -> set[str]:
    """The CPU's feature flags (Linux); empty where they cannot be read."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def native_bf16(device: str) -> tuple[bool, str]:
    """Whether bf16 matmuls run natively on ``device`` (``cpu``, ``cuda``, ``auto``), and
    what was found, in words."""
    import torch

    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda"):
        if torch.cuda.is_available() and torch.cuda.is_bf16_supported():
            return True, f"{torch.cuda.get_device_name()} supports bf16"
        return False, "this GPU does not support bf16"
    found = [f for f in _CPU_BF16_FLAGS if f in cpu_flags()]
    if found:
        return True, f"{cpu_model()} has {' and '.join(found)}"
    return False, f"{cpu_model()} has neither AVX-512 BF16 nor AMX"


def check_precision(config: ExperimentConfig) -> None:
    """:class:`PrecisionError` for ``precision = "bf16"`` on a device that only emulates
    bf16, unless ``$FLEXRL_ALLOW_EMULATED_BF16`` is 1."""
    if config.precision != "bf16" or os.environ.get(BF16_OVERRIDE) == "1":
        return
    native, found = native_bf16(config.device)
    if not native:
        raise PrecisionError(
            f"precision: 'bf16' needs native bfloat16 matmuls, and {found}: emulated, a "
            "bf16 update runs several times slower than fp32 (10x measured on an AVX2 CPU). "
            f"Use precision = 'fp32' here (or set {BF16_OVERRIDE}=1 to run it anyway)."
        )


def _fmt(n: int) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n / 1024:.0f} KiB"
