"""Training throughput: experiment-steps per second at the thesis's sizes on TwoCartpoles.

One experiment-step = one task step + one actor forward pass + one DDPG update (critic and
actor step, soft target update), the inner loop of thesis Algorithm 3. Measured for:

- flexrl with E = 1, 4, 15, 30, 60 experiments batched as one network (thesis ch. 8,
  eq. 8-6), in float32 and with ``precision = "bf16"``, with the memory per experiment;
- the same E experiments run one after another (E runs with E = 1: what an unbatched
  implementation of the thesis's 15-seed experiments does);
- Stable-Baselines3's DDPG (optional ``bench`` extra) on the same dm_control cartpole
  physics (``flexrl_core.tasks.gym.TaskEnv("two_cartpoles")``), configured alike: critic
  3 x 200, actor 3 x 200 (SB3 has no multi-column actor; 200 = our two 100-unit columns
  side by side), leaky ReLU, batch 64, Adam 1e-4 for both, τ = 0.01, γ = 0.99, buffer
  100 000, OU noise μ = 0, σ = 0.3, θ = 0.15 with dt = 1 (our discretisation), one
  gradient step per environment step.

Every configuration first fills its replay memory with one untimed batch worth of steps
(warm-up), then is timed for ``--steps`` steps, in ``--repeats`` interleaved rounds. Both
wall time and process CPU time are recorded: the machine is shared, and with one torch
thread the CPU time is what the step costs when it has the core to itself, while the wall
time also holds the waits for the other processes. Ratios are taken between figures of the
same kind from the same run; the spread over rounds is reported as the noise.

Also measured:

- the **matmul ceiling**: every matmul of one E = 15 update is recorded (shapes, strides,
  dtypes) and replayed alone, back to back; the update's time is reported as a % of that
  (the update cannot do fewer FLOPs: the ceiling is its own matmuls at full speed);
- a **whole run**: ``two-cartpoles-flexible`` at a reduced scale through ``train`` with a
  run store (evaluations, checkpoints, SQLite writes included), with the share of time in
  evaluation, against SB3 doing the same steps, evaluations and checkpoints;
- where CUDA is present, the same E = 15 step on the GPU, eager and with the update
  captured as a CUDA graph. **This path has not been run on a GPU** (none was available
  when it was written); CPU-only machines print "no CUDA: skipped".
- a torch.profiler table and a cProfile of one E = 15 episode (``--no-profile`` skips).

Writes ``benchmarks/results/throughput.json``.

Tried and not adopted (December 2026, 1 thread, AMD EPYC with AVX-512 BF16, shared):
``torch.compile`` (inductor C++) of the four networks' forward passes compiled in 66 s and
made the update slower (53-57 ms against 30 ms eager, CPU time); oneDNN's
``torch.backends.mkldnn.matmul.fp32_precision = "bf16"`` made fp32 matmuls ~14% faster
here (it ran oneDNN's fp32 kernel) but would silently switch to bf16 on AMX machines;
larger malloc mmap/trim thresholds (the update page-faults only ~6 times); batching the
evaluation further (``mujoco.rollout``): evaluation is already one policy call per step for
all E x eval_starts instances and ~8% of a whole run. Tried on 20 December 2026 (same CPU,
quiet): bf16 copies of the weights written by the optimiser and the target update and read
by the matmuls in place of autocast's casts (issue 24 §4; bit for bit autocast's update):
0.91x (26.1 against 23.8 ms at E = 15), the casts moved rather than saved (commit 085366e,
reverted).

    .venv/bin/python benchmarks/throughput.py [--steps 300] [--threads 1] [--repeats 3]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import platform
import pstats
import statistics
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flexrl_core.config import ExperimentConfig
from flexrl_core.trainers.ddpg import DDPGTrainer

RESULTS = Path(__file__).resolve().parent / "results" / "throughput.json"
TASK = "two_cartpoles"
SCALING = (1, 4, 15, 30, 60)
SEQUENTIAL = (4, 15)
SB3 = "SB3 DDPG, one run"


def flexrl_config(E: int, steps: int, seed: int = 0, **kw: Any) -> ExperimentConfig:
    # Table 4 everything (the ExperimentConfig defaults); episodes of exactly `steps` steps
    return ExperimentConfig(task=TASK, experiments=E, episode_steps=steps, seed=seed, **kw)


def _warm(trainer: DDPGTrainer) -> None:
    """Fill the replay memory past one batch without training (untimed)."""
    trainer.enter_stage(0)
    trainer.run_episode(learn=False)
    assert len(trainer.replay) >= trainer.config.batch_size


class _Clock:
    def __enter__(self) -> _Clock:
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


def state_bytes(trainer: DDPGTrainer) -> dict[str, int]:
    """Bytes held in tensors: networks + targets + gradients + Adam moments, and replay."""
    learners = trainer.agent.learners
    modules = (learners.actor, learners.critic, learners.actor_target, learners.critic_target)
    nets = sum(t.nbytes for m in modules for t in (*m.parameters(), *m.buffers()))
    grads = sum(p.nbytes for m in modules[:2] for p in m.parameters())  # allocated by updates
    moments = sum(
        v.nbytes
        for opt in (learners.actor_opt, learners.critic_opt)
        for st in opt.state.values()
        for v in st.values()
        if torch.is_tensor(v)
    )
    rep = trainer.replay
    replay = sum(
        t.nbytes for t in (rep.states, rep.actions, rep.rewards, rep.next_states, rep.not_done)
    )
    return {"networks_grads_adam": nets + grads + moments, "replay": replay}


def measure_flexrl(E: int, steps: int, precision: str = "fp32") -> dict[str, Any]:
    rss0 = _rss_bytes()
    trainer = DDPGTrainer(flexrl_config(E, steps, precision=precision))
    _warm(trainer)
    with _Clock() as c:
        trainer.run_episode(learn=True)
    mem = state_bytes(trainer)
    return {
        "seconds": c.wall,
        "cpu_seconds": c.cpu,
        "experiment_steps_per_s": E * steps / c.wall,
        "experiment_steps_per_cpu_s": E * steps / c.cpu,
        "bytes_per_experiment": {k: v // E for k, v in mem.items()},
        "rss_growth_per_experiment": (_rss_bytes() - rss0) // E,
    }


def measure_sequential(E: int, steps: int) -> dict[str, Any]:
    """E one-experiment runs, one after another (seeds 0..E-1); set-up is not timed."""
    wall = cpu = 0.0
    for e in range(E):
        trainer = DDPGTrainer(flexrl_config(1, steps, seed=e))
        _warm(trainer)
        with _Clock() as c:
            trainer.run_episode(learn=True)
        wall, cpu = wall + c.wall, cpu + c.cpu
    return {
        "seconds": wall,
        "cpu_seconds": cpu,
        "experiment_steps_per_s": E * steps / wall,
        "experiment_steps_per_cpu_s": E * steps / cpu,
    }


def _sb3_model(env: Any, seed: int = 0) -> Any:
    from stable_baselines3 import DDPG
    from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise

    cfg = ExperimentConfig(task=TASK)
    n = env.action_space.shape[0]
    noise = OrnsteinUhlenbeckActionNoise(
        mean=np.full(n, cfg.ou_mu), sigma=np.full(n, cfg.ou_sigma), theta=cfg.ou_theta, dt=1.0
    )
    return DDPG(
        "MlpPolicy",
        env,
        learning_rate=cfg.actor_lr,  # SB3 has one rate; Table 4 has 1e-4 for both
        buffer_size=cfg.buffer_size,
        learning_starts=cfg.batch_size,
        batch_size=cfg.batch_size,
        tau=cfg.tau,
        gamma=cfg.gamma,
        train_freq=1,
        gradient_steps=1,
        action_noise=noise,
        policy_kwargs={
            "net_arch": {
                "pi": [cfg.actor_hidden * n] * cfg.actor_layers,  # our n columns side by side
                "qf": [cfg.critic_hidden] * cfg.critic_layers,
            },
            "activation_fn": torch.nn.LeakyReLU,
        },
        device="cpu",
        seed=seed,
        verbose=0,
    )


def _sb3_available() -> str | None:
    try:
        import stable_baselines3
    except ImportError:
        return None
    return stable_baselines3.__version__


def measure_sb3(steps: int) -> dict[str, Any] | None:
    if _sb3_available() is None:
        return None
    from flexrl_core.tasks.gym import TaskEnv

    model = _sb3_model(TaskEnv(TASK))
    model.learn(total_timesteps=model.batch_size)  # warm-up: fills the buffer, no updates
    with _Clock() as c:
        model.learn(total_timesteps=steps, reset_num_timesteps=False)
    return {
        "seconds": c.wall,
        "cpu_seconds": c.cpu,
        "experiment_steps_per_s": steps / c.wall,
        "experiment_steps_per_cpu_s": steps / c.cpu,
    }


# -- the matmul ceiling -----------------------------------------------------------------
_MATMULS = {
    torch.ops.aten.bmm.default,
    torch.ops.aten.baddbmm.default,
    torch.ops.aten.mm.default,
    torch.ops.aten.addmm.default,
}


def _record_matmuls(fn: Callable[[], object]) -> list[tuple[Any, list[Any], dict[str, Any]]]:
    """Every matmul ``fn`` dispatches (after autograd and autocast), as replayable calls on
    fresh tensors of the same shapes, strides and dtypes."""
    from torch.utils._python_dispatch import TorchDispatchMode

    calls: list[tuple[Any, list[Any], dict[str, Any]]] = []

    class Recorder(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            kwargs = kwargs or {}
            if func in _MATMULS:
                specs = [
                    (a.shape, a.stride(), a.dtype) if isinstance(a, torch.Tensor) else a
                    for a in args
                ]
                calls.append((func, specs, dict(kwargs)))
            return func(*args, **kwargs)

    with Recorder():
        fn()
    gen = torch.Generator().manual_seed(0)

    def fresh(spec: Any) -> Any:
        if not isinstance(spec, tuple):
            return spec
        shape, stride, dtype = spec
        return torch.empty_strided(shape, stride, dtype=dtype).normal_(generator=gen)

    return [(func, [fresh(s) for s in specs], kwargs) for func, specs, kwargs in calls]


def _matmul_flops(calls: list[tuple[Any, list[Any], dict[str, Any]]]) -> int:
    total = 0
    for _func, args, _kw in calls:
        x, y = args[-2], args[-1]
        if x.dim() == 3:
            total += 2 * x.shape[0] * x.shape[1] * x.shape[2] * y.shape[2]
        else:
            total += 2 * x.shape[0] * x.shape[1] * y.shape[1]
    return total


def _kind() -> str:
    """What a timing means here: one thread's CPU time is the step's cost when it has the
    core to itself; with more threads the CPU time adds theirs up, so wall time is used."""
    return "cpu" if torch.get_num_threads() == 1 else "wall"


def large_sgemm(precision: str, size: int = 2048, n: int = 5, rounds: int = 5) -> float:
    """GFLOP/s of one large square matmul (``size``², the dtype the update's matmuls run
    in): the yardstick issue 24 asks every figure to be set against, measured in the same
    run at the same thread count."""
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(size, size, generator=gen).to(dtype)
    b = torch.randn(size, size, generator=gen).to(dtype)
    a @ b
    best = np.inf
    for _ in range(rounds):
        with _Clock() as c:
            for _ in range(n):
                a @ b
        best = min(best, getattr(c, _kind()) / n)
    return 2 * size**3 / best / 1e9


def measure_ceiling(E: int, precision: str, n: int = 20, rounds: int = 5) -> dict[str, Any]:
    """One update's matmuls alone vs the whole update, interleaved, best of ``rounds``,
    and both against a large SGEMM (or bf16 GEMM) of the same run."""
    trainer = DDPGTrainer(flexrl_config(E, 200, precision=precision))
    _warm(trainer)
    learners = trainer.agent.learners
    batch = trainer.replay.sample(trainer.config.batch_size)
    for _ in range(3):
        learners.update(batch)
    calls = _record_matmuls(lambda: learners.update(batch))
    flops = _matmul_flops(calls)
    kind = _kind()

    def matmuls() -> None:
        for func, args, kwargs in calls:
            func(*args, **kwargs)

    matmuls()
    best = {"matmuls": np.inf, "update": np.inf}
    pcts = []
    for _ in range(rounds):
        with _Clock() as cm:
            for _ in range(n):
                matmuls()
        with _Clock() as cu:
            for _ in range(n):
                learners.update(batch)
        tm, tu = getattr(cm, kind), getattr(cu, kind)
        best["matmuls"] = min(best["matmuls"], tm / n)
        best["update"] = min(best["update"], tu / n)
        pcts.append(100 * tm / tu)
    sgemm = large_sgemm(precision)
    update_rate = flops / best["update"] / 1e9
    ceiling_rate = flops / best["matmuls"] / 1e9
    return {
        "E": E,
        "precision": precision,
        "threads": torch.get_num_threads(),
        "matmuls_per_update": len(calls),
        "gflop_per_update": flops / 1e9,
        "ceiling_ms": best["matmuls"] * 1e3,
        "ceiling_gflop_per_s": ceiling_rate,
        "update_ms": best["update"] * 1e3,
        "update_gflop_per_s": update_rate,
        "update_pct_of_ceiling": 100 * best["matmuls"] / best["update"],
        "update_pct_of_ceiling_per_round": [round(p, 1) for p in pcts],
        "large_gemm_gflop_per_s": sgemm,
        "ceiling_pct_of_large_gemm": 100 * ceiling_rate / sgemm,
        "update_pct_of_large_gemm": 100 * update_rate / sgemm,
        "timing": "process CPU time, one torch thread" if kind == "cpu" else "wall time",
    }


def whole_run(E: int, episodes: int, steps: int, eval_interval: int) -> dict[str, Any]:
    """``two-cartpoles-flexible`` shrunk to ``episodes`` x ``steps`` (switch halfway), with a
    run store: evaluations, checkpoints (every episode and every evaluation) and SQLite
    writes included. Evaluation and the episodes are timed by wrapping the DDPGTrainer's
    methods; the rest (store, checkpoints, set-up of the tasks) is the remainder."""
    from flexrl_core.presets import preset
    from flexrl_core.runs import train

    switch = episodes // 2
    curriculum = [
        {"start_episode": 0, "states": ["cart1/*"], "actions": ["cart1/force"]},
        {"start_episode": switch, "states": ["*"], "actions": ["*"]},
    ]
    config = preset("two-cartpoles-flexible").with_overrides(
        experiments=E,
        episodes=episodes,
        episode_steps=steps,
        eval_interval=eval_interval,
        curriculum=curriculum,
        torch_threads=torch.get_num_threads(),
    )
    spent = {"evaluate_now": 0.0, "run_episode": 0.0}
    originals = {name: getattr(DDPGTrainer, name) for name in spent}

    def timed(name: str) -> Callable[..., Any]:
        original = originals[name]

        def wrapper(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                spent[name] += time.perf_counter() - start

        return wrapper

    for name in spent:
        setattr(DDPGTrainer, name, timed(name))
    try:
        with tempfile.TemporaryDirectory() as data, _Clock() as c:
            result = train(config, data_dir=data)
    finally:
        for name, original in originals.items():
            setattr(DDPGTrainer, name, original)
    n_evals = len(result.evaluations)
    return {
        "preset": "two-cartpoles-flexible",
        "E": E,
        "episodes": episodes,
        "episode_steps": steps,
        "switch_at": switch,
        "eval_interval": eval_interval,
        "eval_starts": config.eval_starts,
        "evaluations": n_evals,
        "status": result.status,
        "seconds": c.wall,
        "cpu_seconds": c.cpu,
        "evaluation_seconds": spent["evaluate_now"],
        "evaluation_share": spent["evaluate_now"] / c.wall,
        "episodes_seconds": spent["run_episode"],
        "store_checkpoints_other_seconds": c.wall - spent["evaluate_now"] - spent["run_episode"],
    }


def whole_run_sb3(
    episodes: int, steps: int, eval_interval: int, eval_starts: int
) -> dict[str, Any] | None:
    """ONE SB3 experiment doing what one flexrl experiment does in ``whole_run``: a
    warm-up episode, then ``episodes`` x ``steps`` steps with an update each, evaluated
    every ``eval_interval`` episodes from ``eval_starts`` starts (SB3's EvalCallback) and
    the model saved at every evaluation. SB3 runs experiments one at a time, so E of them
    take E times this; the caller multiplies."""
    if _sb3_available() is None:
        return None
    from gymnasium.wrappers import TimeLimit
    from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
    from stable_baselines3.common.monitor import Monitor

    from flexrl_core.tasks.gym import TaskEnv

    spent = {"eval": 0.0}

    class SaveAndTime(BaseCallback):
        def __init__(self, folder: str) -> None:
            super().__init__()
            self.folder = folder

        def _on_step(self) -> bool:
            self.model.save(f"{self.folder}/model")
            return True

    def env() -> Any:
        return Monitor(TimeLimit(TaskEnv(TASK), max_episode_steps=steps))

    model = _sb3_model(env())
    model.learning_starts = steps  # one warm-up episode, as flexrl's warm-up
    with tempfile.TemporaryDirectory() as folder, _Clock() as c:
        evaluator = EvalCallback(
            env(),
            n_eval_episodes=eval_starts,
            eval_freq=eval_interval * steps,
            callback_after_eval=SaveAndTime(folder),
            verbose=0,
        )
        original = evaluator._on_step

        def timed_on_step() -> bool:
            start = time.perf_counter()
            try:
                return original()
            finally:
                spent["eval"] += time.perf_counter() - start

        evaluator._on_step = timed_on_step
        model.learn(total_timesteps=(episodes + 1) * steps, callback=evaluator)
    return {
        "E": 1,
        "episodes": episodes,
        "episode_steps": steps,
        "seconds": c.wall,
        "cpu_seconds": c.cpu,
        "evaluation_seconds": spent["eval"],
        "evaluation_share": spent["eval"] / c.wall,
    }


# -- CUDA (not run on a GPU yet) ---------------------------------------------------------
def measure_cuda(E: int, steps: int) -> dict[str, Any]:
    """E-experiment steps/s on the GPU, eager and with the update captured as a CUDA graph.

    UNTESTED ON A GPU: written on a CPU-only machine. The graphed update follows the
    whole-network capture recipe of the CUDA-graphs docs: static batch tensors that each
    step's sample is copied into, Adam with ``capturable=True``, three warm-up updates on
    a side stream, then one capture; each step replays it."""
    if not torch.cuda.is_available():
        return {"skipped": "no CUDA"}
    dev = torch.device("cuda")
    out: dict[str, Any] = {"device": torch.cuda.get_device_name(dev)}
    trainer = DDPGTrainer(flexrl_config(E, steps).with_overrides(device="cuda"))
    _warm(trainer)
    torch.cuda.synchronize()
    with _Clock() as c:
        trainer.run_episode(learn=True)
        torch.cuda.synchronize()
    out["eager_experiment_steps_per_s"] = E * steps / c.wall

    learners = trainer.agent.learners
    for name, params, lr in (
        ("actor_opt", learners._actor_params, trainer.config.actor_lr),
        ("critic_opt", learners._critic_params, trainer.config.critic_lr),
    ):
        setattr(learners, name, torch.optim.Adam(params, lr=lr, capturable=True, foreach=True))
    static = trainer.replay.sample(trainer.config.batch_size)
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):
        for _ in range(3):
            learners.update(static)
    torch.cuda.current_stream().wait_stream(side)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        learners.update(static)
    torch.cuda.synchronize()
    with _Clock() as c:
        for _ in range(steps):
            fresh = trainer.replay.sample(trainer.config.batch_size)
            for dst, src in zip(static, fresh, strict=True):
                dst.copy_(src)
            graph.replay()
        torch.cuda.synchronize()
    out["graphed_update_per_s"] = steps / c.wall
    out["graphed_update_ms"] = c.wall / steps * 1e3
    out["note"] = "graphed: updates only (no task steps); path not yet run on a GPU"
    return out


def profile_step(E: int, steps: int, precision: str) -> tuple[str, str]:
    """Where one E-experiment training step spends its time: (cProfile, torch.profiler)."""
    trainer = DDPGTrainer(flexrl_config(E, steps, precision=precision))
    _warm(trainer)
    trainer.run_episode(learn=True)  # warm caches and allocator first
    prof = cProfile.Profile()
    prof.enable()
    trainer.run_episode(learn=True)
    prof.disable()
    out = io.StringIO()
    stats = pstats.Stats(prof, stream=out).strip_dirs().sort_stats("tottime")
    out.write(f"cProfile, {steps} steps of E = {E} (per-step time = total / {steps}):\n")
    stats.print_stats(14)
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as tprof:
        trainer.run_episode(learn=True)
    table = tprof.key_averages().table(sort_by="self_cpu_time_total", row_limit=16)
    return out.getvalue(), table


def _spread(values: list[float]) -> dict[str, float]:
    return {
        "min": min(values),
        "median": statistics.median(values),
        "max": max(values),
        "spread_pct": 100 * (max(values) - min(values)) / statistics.median(values),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="timed steps per configuration")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved rounds")
    parser.add_argument("--scaling", default=",".join(map(str, SCALING)), help="E values")
    parser.add_argument("--precisions", default="fp32,bf16")
    parser.add_argument("--sequential", default=",".join(map(str, SEQUENTIAL)), help="E values")
    parser.add_argument("--no-ceiling", action="store_true")
    parser.add_argument("--no-profile", action="store_true")
    parser.add_argument(
        "--merge",
        nargs="+",
        type=Path,
        help="only combine these result files (runs of parts of this benchmark) into --out",
    )
    parser.add_argument("--no-whole-run", action="store_true")
    parser.add_argument("--whole-run", default="15,8,200,2", help="E,episodes,steps,interval")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.merge:
        parts = [json.loads(f.read_text()) for f in args.merge]
        args.out.write_text(json.dumps({"parts": parts}, indent=2) + "\n")
        print(f"wrote {args.out} from {len(parts)} parts")
        return
    torch.set_num_threads(args.threads)
    scaling = [int(e) for e in args.scaling.split(",") if e]
    precisions = [p for p in args.precisions.split(",") if p]
    sequential = [int(e) for e in args.sequential.split(",") if e]
    sb3_version = _sb3_available()

    # Every configuration is measured `--repeats` times in interleaved rounds: the best
    # round is the headline (other load only ever slows a round down), and the rounds'
    # spread is the noise.
    plan: list[tuple[str, int, Callable[[], dict[str, Any] | None]]] = []
    for precision in precisions:
        for E in scaling:
            name = f"flexrl batched E={E} {precision}"
            plan.append((name, E, partial(measure_flexrl, E, args.steps, precision)))
    for E in sequential:
        plan.append(
            (f"flexrl sequential {E} x E=1 fp32", E, partial(measure_sequential, E, args.steps))
        )
    plan.append((SB3, 1, partial(measure_sb3, args.steps)))
    rounds: dict[str, list[dict[str, Any]]] = {}
    for round_ in range(args.repeats):
        for name, _E, measure in plan:
            got = measure()
            if got is None:
                continue
            rounds.setdefault(name, []).append(got)
            print(
                f"  round {round_ + 1}: {name}: {got['experiment_steps_per_s']:.0f} /s wall, "
                f"{got['experiment_steps_per_cpu_s']:.0f} /s CPU",
                flush=True,
            )
    rows = []
    for name, E, _ in plan:
        if name not in rounds:
            continue
        got = rounds[name]
        best = max(got, key=lambda r: r["experiment_steps_per_s"])
        row = {"config": name, "E": E, **best}
        row["experiment_steps_per_cpu_s"] = max(r["experiment_steps_per_cpu_s"] for r in got)
        row["rounds_wall"] = _spread([r["experiment_steps_per_s"] for r in got])
        row["rounds_cpu"] = _spread([r["experiment_steps_per_cpu_s"] for r in got])
        rows.append(row)
    by_name = {r["config"]: r for r in rows}
    sb3 = by_name.get(SB3)
    if sb3 is not None:
        sb3["version"] = sb3_version
    for r in rows:
        if sb3 is not None:
            r["vs_sb3_wall"] = r["experiment_steps_per_s"] / sb3["experiment_steps_per_s"]
            r["vs_sb3_cpu"] = r["experiment_steps_per_cpu_s"] / sb3["experiment_steps_per_cpu_s"]
            # per round: the ratio of figures taken minutes apart in the same round
            r["vs_sb3_cpu_per_round"] = [
                round(a["experiment_steps_per_cpu_s"] / b["experiment_steps_per_cpu_s"], 2)
                for a, b in zip(rounds[r["config"]], rounds[SB3], strict=False)
            ]
        seq = by_name.get(f"flexrl sequential {r['E']} x E=1 fp32")
        if "batched" in r["config"] and seq is not None:
            r["vs_sequential_cpu"] = (
                r["experiment_steps_per_cpu_s"] / seq["experiment_steps_per_cpu_s"]
            )

    head = (
        f"TwoCartpoles, thesis sizes (Table 4), {args.steps} timed steps, {args.threads} "
        f"thread(s), best of {args.repeats} rounds"
    )
    print(f"\n{head}")
    cols = ("configuration", "/s wall", "/s CPU", "ms CPU/step", "xSB3 wall", "xSB3 CPU", "noise")
    print(
        f"{cols[0]:34s} {cols[1]:>8s} {cols[2]:>8s} {cols[3]:>11s} {cols[4]:>9s} "
        f"{cols[5]:>8s} {cols[6]:>6s}"
    )
    for r in rows:
        ms = r["cpu_seconds"] / args.steps * 1e3
        vw = f"{r['vs_sb3_wall']:.2f}" if "vs_sb3_wall" in r else ""
        vc = f"{r['vs_sb3_cpu']:.2f}" if "vs_sb3_cpu" in r else ""
        noise = f"{r['rounds_cpu']['spread_pct']:.0f}%"
        print(
            f"{r['config']:34s} {r['experiment_steps_per_s']:8,.0f} "
            f"{r['experiment_steps_per_cpu_s']:8,.0f} {ms:11.2f} {vw:>9s} {vc:>8s} {noise:>6s}"
        )
    if sb3 is None:
        print(
            "(stable-baselines3 not installed: `pip install -c constraints.txt stable-baselines3`)"
        )
    memory = {
        r["E"]: {**r["bytes_per_experiment"], "rss_growth": r["rss_growth_per_experiment"]}
        for r in rows
        if "bytes_per_experiment" in r and r["config"].endswith("fp32")
    }
    if memory:
        print("\nmemory per experiment (bytes, fp32):")
    for E, m in memory.items():
        print(
            f"  E={E:3d}: tensors {m['networks_grads_adam']:,} + replay {m['replay']:,}; "
            f"RSS growth {m['rss_growth']:,}"
        )

    ceilings = []
    for precision in [] if args.no_ceiling else precisions:
        ceil = measure_ceiling(15, precision)
        ceilings.append(ceil)
        print(
            f"\nE=15 update, {precision}: {ceil['matmuls_per_update']} matmuls, "
            f"{ceil['gflop_per_update']:.3f} GFLOP; matmuls alone {ceil['ceiling_ms']:.2f} ms "
            f"({ceil['ceiling_gflop_per_s']:.0f} GFLOP/s); the update {ceil['update_ms']:.2f} ms "
            f"({ceil['update_gflop_per_s']:.0f} GFLOP/s) = {ceil['update_pct_of_ceiling']:.0f}% "
            f"of the ceiling (rounds {ceil['update_pct_of_ceiling_per_round']})\n"
            f"  against a 2048² GEMM of the same run ({ceil['large_gemm_gflop_per_s']:.0f} "
            f"GFLOP/s, {ceil['threads']} thread(s)): the matmuls "
            f"{ceil['ceiling_pct_of_large_gemm']:.0f}%, the update "
            f"{ceil['update_pct_of_large_gemm']:.0f}% (issue 24's goal: 75% on 2 threads)"
        )
        step = by_name.get(f"flexrl batched E=15 {precision}")
        if step is not None:
            spent = step["cpu_seconds"] if args.threads == 1 else step["seconds"]  # wall
            step_ms = spent / args.steps * 1e3
            ceil["step_ms"] = step_ms
            ceil["step_timing"] = "process CPU time" if args.threads == 1 else "wall time"
            ceil["step_pct_of_ceiling"] = 100 * ceil["ceiling_ms"] / step_ms
            print(
                f"  the whole step (task, acting, replay, update) {step_ms:.2f} ms = "
                f"{ceil['step_pct_of_ceiling']:.0f}% of the ceiling"
            )

    whole = None
    if not args.no_whole_run:
        E, episodes, steps, interval = (int(v) for v in args.whole_run.split(","))
        ours = whole_run(E, episodes, steps, interval)
        theirs = whole_run_sb3(episodes, steps, interval, ours["eval_starts"])
        whole = {"flexrl": ours, "sb3_one_experiment": theirs}
        print(
            f"\nwhole run, two-cartpoles-flexible, E={E}, {episodes} episodes x {steps} steps, "
            f"eval every {interval} (x{ours['eval_starts']} starts), store + checkpoints: "
            f"{ours['seconds']:.1f} s wall ({ours['cpu_seconds']:.1f} s CPU), evaluation "
            f"{100 * ours['evaluation_share']:.1f}%, store/checkpoints/other "
            f"{ours['store_checkpoints_other_seconds']:.1f} s"
        )
        if theirs is not None:
            whole["sb3_E_experiments_seconds"] = theirs["seconds"] * E
            whole["sb3_E_experiments_cpu_seconds"] = theirs["cpu_seconds"] * E
            whole["speedup_wall"] = theirs["seconds"] * E / ours["seconds"]
            whole["speedup_cpu"] = theirs["cpu_seconds"] * E / ours["cpu_seconds"]
            print(
                f"  SB3, one experiment the same: {theirs['seconds']:.1f} s wall "
                f"({theirs['cpu_seconds']:.1f} s CPU, evaluation "
                f"{100 * theirs['evaluation_share']:.1f}%); x{E} experiments one after another "
                f"= {whole['sb3_E_experiments_seconds']:.0f} s: flexrl is "
                f"{whole['speedup_wall']:.1f}x faster (wall), {whole['speedup_cpu']:.1f}x (CPU)"
            )

    cuda = measure_cuda(15, args.steps)
    if "skipped" in cuda:
        print("\nGPU: no CUDA: skipped (the CUDA path in this benchmark has not been run on a GPU)")
    else:
        print(f"\nGPU: {cuda}")

    profiles = None
    if not args.no_profile:
        profiles = {}
        for precision in precisions:
            cprof, tprof = profile_step(15, min(args.steps, 100), precision)
            print(f"\n[{precision}] " + cprof)
            print(f"torch.profiler, one E = 15 episode, {precision}, by self CPU time:")
            print(tprof)
            profiles[precision] = {"cprofile": cprof, "torch_profiler": tprof}

    meta = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "sb3": sb3_version,
        "machine": platform.machine(),
        "cpu": _cpu_name(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "threads": args.threads,
        "timed_steps": args.steps,
        "repeats": args.repeats,
        "task": TASK,
        "note": "shared machine: CPU-time figures are the step's own cost; wall includes waits",
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "meta": meta,
        "results": rows,
        "memory_per_experiment": memory,
        "ceiling": ceilings,
        "whole_run": whole,
        "cuda": cuda,
        "profile": profiles,
    }
    args.out.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {args.out}")


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


if __name__ == "__main__":
    main()
