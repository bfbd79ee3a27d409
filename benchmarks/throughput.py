"""Training throughput: experiment-steps per second at the thesis's sizes on TwoCartpoles.

One experiment-step = one task step + one actor forward pass + one DDPG update (critic and
actor step, soft target update), the inner loop of thesis Algorithm 3. Measured for:

- flexrl with E = 1, 4, 15 experiments batched as one network (thesis ch. 8, eq. 8-6);
- the same E experiments run one after another (E runs with E = 1: what an unbatched
  implementation of the thesis's 15-seed experiments does);
- Stable-Baselines3's DDPG (optional ``bench`` extra) on the same dm_control cartpole
  physics (``flexrl_core.tasks.gym.TaskEnv("two_cartpoles")``), configured alike: critic
  3 x 200, actor 3 x 200 (SB3 has no multi-column actor; 200 = our two 100-unit columns
  side by side), leaky ReLU, batch 64, Adam 1e-4 for both, τ = 0.01, γ = 0.99, buffer
  100 000, OU noise μ = 0, σ = 0.3, θ = 0.15 with dt = 1 (our discretisation), one
  gradient step per environment step.

Every configuration first fills its replay memory with one untimed batch worth of steps
(warm-up), then is timed for a fixed number of steps (``--steps``). Evaluation is not
included. torch runs with ``--threads`` intra-op threads for every configuration. One
E = 15 step is then profiled with cProfile and torch.profiler. Prints a table of ratios and
writes ``benchmarks/results/throughput.json``.

    .venv/bin/python benchmarks/throughput.py [--steps 300] [--threads 1] [--repeats 2]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import platform
import pstats
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import torch

from flexrl_core.config import ExperimentConfig
from flexrl_core.training import Trainer

RESULTS = Path(__file__).resolve().parent / "results" / "throughput.json"
TASK = "two_cartpoles"
BATCHED = (1, 4, 15)


def flexrl_config(E: int, steps: int, seed: int = 0) -> ExperimentConfig:
    # Table 4 everything (the ExperimentConfig defaults); episodes of exactly `steps` steps
    return ExperimentConfig(task=TASK, experiments=E, episode_steps=steps, seed=seed)


def _warm(trainer: Trainer) -> None:
    """Fill the replay memory past one batch without training (untimed)."""
    trainer.enter_stage(0)
    trainer.run_episode(learn=False)
    assert len(trainer.replay) >= trainer.config.batch_size


def measure_flexrl(E: int, steps: int, seed: int = 0) -> dict[str, float]:
    trainer = Trainer(flexrl_config(E, steps, seed))
    _warm(trainer)
    start = time.perf_counter()
    trainer.run_episode(learn=True)
    elapsed = time.perf_counter() - start
    return {"seconds": elapsed, "experiment_steps_per_s": E * steps / elapsed}


def measure_sequential(E: int, steps: int) -> dict[str, float]:
    """E one-experiment runs, one after another (seeds 0..E-1); set-up is not timed."""
    elapsed = 0.0
    for e in range(E):
        trainer = Trainer(flexrl_config(1, steps, seed=e))
        _warm(trainer)
        start = time.perf_counter()
        trainer.run_episode(learn=True)
        elapsed += time.perf_counter() - start
    return {"seconds": elapsed, "experiment_steps_per_s": E * steps / elapsed}


def measure_sb3(steps: int) -> dict[str, Any] | None:
    try:
        import stable_baselines3
        from stable_baselines3 import DDPG
        from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise
    except ImportError:
        return None
    import numpy as np

    from flexrl_core.tasks.gym import TaskEnv

    cfg = ExperimentConfig(task=TASK)
    env = TaskEnv(TASK)
    n = env.action_space.shape[0]
    noise = OrnsteinUhlenbeckActionNoise(
        mean=np.full(n, cfg.ou_mu),
        sigma=np.full(n, cfg.ou_sigma),
        theta=cfg.ou_theta,
        dt=1.0,
    )
    hidden_pi = cfg.actor_hidden * n  # our n columns of 100, side by side
    model = DDPG(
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
                "pi": [hidden_pi] * cfg.actor_layers,
                "qf": [cfg.critic_hidden] * cfg.critic_layers,
            },
            "activation_fn": torch.nn.LeakyReLU,
        },
        device="cpu",
        seed=0,
        verbose=0,
    )
    model.learn(total_timesteps=cfg.batch_size)  # warm-up: fills the buffer, no updates
    start = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    elapsed = time.perf_counter() - start
    return {
        "seconds": elapsed,
        "experiment_steps_per_s": steps / elapsed,
        "version": stable_baselines3.__version__,
    }


def profile_step(E: int, steps: int) -> tuple[str, str]:
    """Where one E-experiment training step spends its time: (cProfile, torch.profiler)."""
    trainer = Trainer(flexrl_config(E, steps))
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
    table = tprof.key_averages().table(sort_by="self_cpu_time_total", row_limit=14)
    return out.getvalue(), table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="timed steps per configuration")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=2, help="rounds; the best is kept")
    parser.add_argument("--no-profile", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    # Every configuration is measured `--repeats` times in interleaved rounds and its best
    # round kept: on a shared machine other load only ever slows a round down.
    plan: list[tuple[str, int, Callable[[], dict[str, Any] | None]]] = []
    for E in BATCHED:
        plan.append((f"flexrl batched E={E}", E, partial(measure_flexrl, E, args.steps)))
    for E in BATCHED[1:]:
        plan.append((f"flexrl sequential {E} x E=1", E, partial(measure_sequential, E, args.steps)))
    plan.append(("SB3 DDPG, one run", 1, partial(measure_sb3, args.steps)))
    best: dict[str, dict[str, Any]] = {}
    for round_ in range(args.repeats):
        for name, E, measure in plan:
            got = measure()
            if got is None:
                continue
            if name not in best or got["seconds"] < best[name]["seconds"]:
                best[name] = {"config": name, "E": E, **got}
            print(f"  round {round_ + 1}: {name}: {got['experiment_steps_per_s']:.0f}", flush=True)
    rows = [best[name] for name, _, _ in plan if name in best]
    sb3 = best.get("SB3 DDPG, one run")
    if sb3 is not None:
        sb3["config"] = f"SB3 {sb3.pop('version')} DDPG, one run"

    single = rows[0]["experiment_steps_per_s"]
    ref = sb3["experiment_steps_per_s"] if sb3 else None
    sequential = {r["E"]: r["experiment_steps_per_s"] for r in rows if "sequential" in r["config"]}
    sequential[1] = single
    for r in rows:
        speed = r["experiment_steps_per_s"]
        r["vs_sequential"] = speed / sequential[r["E"]] if "batched" in r["config"] else None
        r["vs_sb3"] = speed / ref if ref else None

    head = (
        f"TwoCartpoles, thesis sizes (Table 4), {args.steps} timed steps, {args.threads} thread(s)"
    )
    print(f"\n{head}")
    cols = ("configuration", "exp-steps/s", "ms/step", "x sequential", "x SB3")
    print(f"{cols[0]:34s} {cols[1]:>12s} {cols[2]:>8s} {cols[3]:>13s} {cols[4]:>7s}")
    for r in rows:
        ms = r["seconds"] / args.steps * 1e3
        seq = f"{r['vs_sequential']:.2f}" if r["vs_sequential"] else ""
        vs = f"{r['vs_sb3']:.2f}" if r["vs_sb3"] else ""
        print(
            f"{r['config']:34s} {r['experiment_steps_per_s']:12,.0f} {ms:8.2f} {seq:>13s} {vs:>7s}"
        )
    if ref is None:
        print(
            "(stable-baselines3 not installed: `pip install -c constraints.txt stable-baselines3`)"
        )
    else:
        target = rows[2]["vs_sb3"]
        verdict = "meets" if target >= 6 else "misses"
        print(f"E=15 batched is {target:.1f}x SB3 single-run steps/s ({verdict} the 6x target)")

    profiles = None
    if not args.no_profile:
        cprof, tprof = profile_step(15, min(args.steps, 100))
        print("\n" + cprof)
        print("torch.profiler, one E = 15 episode of the same steps, by self CPU time:")
        print(tprof)
        profiles = {"cprofile": cprof, "torch_profiler": tprof}

    meta = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "machine": platform.machine(),
        "processor": platform.processor(),
        "threads": args.threads,
        "timed_steps": args.steps,
        "repeats": args.repeats,
        "task": TASK,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps({"meta": meta, "results": rows, "profile": profiles}, indent=2) + "\n"
    )
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
