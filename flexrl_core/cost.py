"""What a run costs: its experiment-steps, its FLOPs, this machine's matmul ceiling, and
an estimate of its time measured here (issue 24 §5, issue 25 §1).

- **FLOPs** are counted, not modelled: one update (and one acting step) of the config's
  networks runs under a dispatch recorder that sees every matmul torch executes, autograd's
  included (``bmm``, ``baddbmm``, ``mm``, ``addmm``; the batched dot products of 1-output
  layers are counted as ``2·n`` each). ``step_flops`` is one training step of every
  learner: ``updates_per_step`` updates and one forward pass of the actor.
- **The ceiling** is a large single-precision GEMM (``sgemm_gflops``) timed in the same
  process: what the CPU's matmuls reach at best. A run's share of it is its FLOPs over its
  CPU time, against that rate.
- **The estimate** (``calibrate`` then ``estimate_seconds``) times a short episode of the
  config's own networks at its own E on this machine (training steps, warm-up steps and
  evaluation steps apart) and scales it to the run's episodes, warm-ups and evaluations.
  It is the time of one process with the core to itself; a shared machine is slower.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from flexrl_core.config import ExperimentConfig
from flexrl_core.config_learners import TD3Config
from flexrl_core.config_sections import DDPG, MODERN

ACTOR_CRITICS = DDPG + MODERN  # the learners DDPGTrainer runs: their steps are matmuls

_MATMULS = {
    torch.ops.aten.mm.default: "mm",
    torch.ops.aten.bmm.default: "bmm",
    torch.ops.aten.baddbmm.default: "baddbmm",
    torch.ops.aten.addmm.default: "addmm",
    torch.ops.aten.linalg_vecdot.default: "vecdot",
}


def count_matmul_flops(fn: Callable[[], object]) -> int:
    """FLOPs of every matmul ``fn`` dispatches (after autograd and autocast)."""
    from torch.utils._python_dispatch import TorchDispatchMode

    total = [0]

    class Counter(TorchDispatchMode):  # type: ignore[no-untyped-call]
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # type: ignore[no-untyped-def]
            kind = _MATMULS.get(func)
            if kind == "vecdot":
                x = args[0]
                total[0] += 2 * x.numel()
            elif kind is not None:
                x, y = args[-2], args[-1]
                if x.dim() == 3:
                    total[0] += 2 * x.shape[0] * x.shape[1] * x.shape[2] * y.shape[2]
                else:
                    total[0] += 2 * x.shape[0] * x.shape[1] * y.shape[1]
            return func(*args, **(kwargs or {}))

    with Counter():  # type: ignore[no-untyped-call]
        fn()
    return total[0]


def step_flops(config: ExperimentConfig) -> int:
    """Matmul FLOPs of one training step of every learner of ``config`` (DDPG and its
    variants, TD3 and SAC: ``updates_per_step`` updates plus acting; chapter 2's learners: 0, their
    updates are not matmuls worth counting)."""
    if config.algorithm not in ACTOR_CRITICS:
        return 0
    from flexrl_core.trainers.ddpg import DDPGTrainer

    trainer = DDPGTrainer(config.with_overrides(device="cpu", buffer_size=config.batch_size))
    trainer.enter_stage(trainer.curriculum.num_stages - 1)  # every input open
    replay = trainer.replay
    replay.size, replay._next = replay.capacity, 0  # zeros are as good as data for counting
    learners = trainer.agent.learners
    batch = replay.sample(config.batch_size)
    # TD3 moves its actor once every policy_delay updates: the mean over one such cycle
    cycle = (config.td3 or TD3Config()).policy_delay if config.algorithm == "td3" else 1
    update = count_matmul_flops(lambda: [learners.update(batch) for _ in range(cycle)]) // cycle
    state = replay.states[:, :1]
    act = count_matmul_flops(lambda: learners.act(state))
    return update * config.updates_per_step + act


def experiment_steps(config: ExperimentConfig, episodes: int | None = None) -> int:
    """Training steps of all experiments over ``episodes`` (default: the whole run),
    warm-up episodes at each stage switch included; evaluation steps not."""
    n = config.episodes if episodes is None else episodes
    stages = [s.start_episode for s in config.build_curriculum().stages]
    warm = config.warmup_episodes * sum(1 for start in stages if start < max(n, 1))
    return config.experiments * (n + warm) * config.episode_length()


def evaluations(config: ExperimentConfig, episodes: int | None = None) -> int:
    """Evaluations in the first ``episodes`` episodes (every ``eval_interval`` and at the
    end of every stage, as the trainer does)."""
    n = config.episodes if episodes is None else episodes
    curriculum = config.build_curriculum()
    return sum(
        1
        for ep in range(n)
        if (ep + 1) % config.eval_interval == 0
        or ep + 1 == config.episodes
        or curriculum.is_switch(ep + 1)
    )


def sgemm_gflops(n: int = 1024, repeats: int = 5) -> float:
    """GFLOP/s of an n x n float32 GEMM with the current torch threads: the ceiling."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


@dataclass(frozen=True)
class Calibration:
    """Seconds per step of one run's experiments, measured here (all E at once)."""

    train_step_s: float  # a training step: act, task step, store, update(s)
    warmup_step_s: float  # a warm-up step: act, task step, store
    eval_step_s: float  # an evaluation step of all E x eval_starts instances
    torch_threads: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def calibrate(config: ExperimentConfig, steps: int = 40) -> Calibration:
    """Time ``steps`` steps of training, warm-up and evaluation of ``config``'s networks at
    its E, on the CPU, with the torch threads now set (a few seconds at the thesis's
    sizes). Chapter 2's learners: their whole episode, as training steps."""
    replayed = config.algorithm in (*ACTOR_CRITICS, "dqn")  # a replay
    short = config.with_overrides(
        device="cpu",
        episode_steps=steps,
        **({"buffer_size": max(config.batch_size, 4 * steps)} if replayed else {}),
    )
    threads = torch.get_num_threads()
    if config.algorithm not in ACTOR_CRITICS:
        from flexrl_core.trainers import make_trainer

        trainer: Any = make_trainer(short)
        t = time.perf_counter()
        trainer.run_episode()
        per = (time.perf_counter() - t) / steps
        t = time.perf_counter()
        trainer.evaluate_now(0)
        return Calibration(per, per, (time.perf_counter() - t) / steps, threads)
    from flexrl_core.trainers.ddpg import DDPGTrainer

    tr = DDPGTrainer(short)
    tr.enter_stage(tr.curriculum.num_stages - 1)
    t = time.perf_counter()
    while len(tr.replay) < config.batch_size:
        tr.run_episode(learn=False)
    warm = (time.perf_counter() - t) / (len(tr.replay))
    t = time.perf_counter()
    tr.run_episode(learn=True)
    train_s = (time.perf_counter() - t) / steps
    t = time.perf_counter()
    tr.evaluate_now(0)
    eval_s = (time.perf_counter() - t) / steps
    return Calibration(train_s, warm, eval_s, threads)


def estimate_seconds(
    config: ExperimentConfig, cal: Calibration, episodes: int | None = None
) -> float:
    """Seconds ``config`` takes for its first ``episodes`` (default all) by ``cal``."""
    n = config.episodes if episodes is None else episodes
    steps = config.episode_length()
    train = n * steps
    warm = experiment_steps(config, n) // config.experiments - train
    evals = evaluations(config, n) * steps
    return train * cal.train_step_s + warm * cal.warmup_step_s + evals * cal.eval_step_s


def shape_key(config: ExperimentConfig) -> str:
    """What a calibration depends on: the networks, E, the task, the evaluation size."""
    fields = (
        "task",
        "algorithm",
        "critic",
        "experiments",
        "actor_hidden",
        "actor_layers",
        "critic_hidden",
        "critic_column_hidden",
        "critic_layers",
        "batch_size",
        "updates_per_step",
        "eval_starts",
        "precision",
    )
    d = config.model_dump()
    ddpg = config.algorithm in ACTOR_CRITICS
    columns = len(config.build_action_columns()) if ddpg else 0
    stages = config.build_curriculum().num_stages
    return "|".join(f"{f}={d.get(f)}" for f in fields) + f"|columns={columns}|stages={stages}"
