"""Issue 39 §2: proof that flexrl's TD3 and SAC are the real algorithms.

Three measurements, each one part of this script (``--part``), all written to one JSON
(default ``docs/benchmarks/modern_learners.json``, merged part by part) with the CPU named:

``returns``: dm_control's cartpole swing-up, ``--episodes`` (100) of 1000 steps, ``--seeds``
(5) seeds batched as one run per learner, with the papers' settings (presets
``cartpole-swingup-{ddpg,td3,sac}``: 2 x 256 ReLU, Adam 3e-4, batch 256, τ 0.005). The
final return is the mean evaluation return over the last evaluation (10 starts per seed).
Published state-based figures at 100 k steps: SAC about 820-850, TD3 about 780 (the issue's
sources). Targets: SAC ≥ 820, TD3 ≥ 780, DDPG reported beside them.

``sb3``: against Stable-Baselines3's TD3 and SAC on flexrl's own ``TaskEnv("cartpole")``,
the same hyperparameters (the presets' sizes, learning rates, batch, τ, γ, buffer; TD3's
delay 2, smoothing 0.2 clipped at 0.5, exploration N(0, 0.1); SAC's automatic α from 1.0,
target −|A|), ``--sb3-steps`` steps per seed, the same seeds. **The rule, fixed before any
result was read:** for each learner, the 95 % Welch t-interval of (flexrl's mean final
return − SB3's), over the seeds' final returns (each the mean over 10 deterministic
evaluation episodes from flexrl's own evaluation starts), must lie inside ±10 % of SB3's
mean final return. Warm-up differs by design: flexrl's first episode is acted by the
policy with noise (thesis Alg. 3), SB3's ``learning_starts`` steps are uniform random;
both are set to one episode's worth of steps.

``throughput``: experiment-steps per CPU second at E = 15 with Table 4's sizes on
TwoCartpoles (flexrl: one batched run of 15; SB3: one seed, the figure multiplied by 15
seeds run one after another), ``--steps`` timed steps after one untimed batch.
Target: ≥ 3x SB3 for each learner.

    .venv/bin/python benchmarks/modern_learners.py --part returns [--episodes 100]
    .venv/bin/python benchmarks/modern_learners.py --part sb3 [--sb3-steps 20000]
    .venv/bin/python benchmarks/modern_learners.py --part throughput [--steps 300]

``--quick`` shrinks every part to a smoke run (its figures are not the benchmark's and are
written to ``benchmarks/results/`` instead).
"""

from __future__ import annotations

import argparse
import fcntl
import json
import platform
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flexrl_core.config import ExperimentConfig
from flexrl_core.presets import preset
from flexrl_core.runs import train

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "benchmarks" / "modern_learners.json"
QUICK_OUT = ROOT / "benchmarks" / "results" / "modern_learners-quick.json"
TARGETS = {"sac": 820.0, "td3": 780.0}


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def cpu_flags() -> list[str]:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            return sorted(f for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16") if f in flags)
    return []


def cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def welch(a: list[float], b: list[float]) -> tuple[float, float, float]:
    """Mean difference a − b and its 95 % Welch t-interval."""
    from scipy import stats

    x, y = np.asarray(a, float), np.asarray(b, float)
    va, vb = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    diff = float(x.mean() - y.mean())
    se = float(np.sqrt(va + vb))
    if se == 0:
        return diff, diff, diff
    dof = (va + vb) ** 2 / (va**2 / (len(x) - 1) + vb**2 / (len(y) - 1))
    half = float(stats.t.ppf(0.975, dof)) * se
    return diff, diff - half, diff + half


# -- returns ---------------------------------------------------------------------------------
def _train_or_resume(
    config: ExperimentConfig, data: Path | None, name: str
) -> tuple[list[Any], int]:
    """The run's evaluations, and how many of its episodes were trained before this
    process: trained here (0), or (with ``--data``) the stored run of that name reused when
    finished and resumed when interrupted, so that an hours-long part stopped with its
    session goes on where it stopped."""
    if data is None:
        return list(train(config).evaluations), 0
    from flexrl_core.store import RunStore

    with RunStore(data) as store:
        runs = [r for r in store.list_runs() if r.name == name]
    run_id = runs[0].id if runs else None
    done_before = runs[0].episodes_done if runs else 0
    if runs and runs[0].status != "finished":
        train(None, data_dir=data, run_id=run_id)
    elif not runs:
        run_id = train(config, data_dir=data, name=name).run_id
    with RunStore(data) as store:
        assert run_id is not None
        return list(store.evaluations(run_id)), done_before


def part_returns(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for learner in args.learners:
        config = preset(f"cartpole-swingup-{learner}").with_overrides(
            episodes=args.episodes, experiments=args.seeds, torch_threads=1, device="cpu"
        )
        if args.quick:
            config = config.with_overrides(episode_steps=100, eval_interval=1, eval_starts=2)
        t0, c0 = time.perf_counter(), cpu_seconds()
        evaluations, done_before = _train_or_resume(
            config, args.data, f"modern-{learner}-{args.episodes}x{args.seeds}"
        )
        per_seed = [float(r) for r in evaluations[-1].returns]
        entry = {
            "episodes": args.episodes,
            "steps_per_episode": config.episode_length(),
            "seeds": args.seeds,
            "final_per_seed": per_seed,
            "final_mean": float(np.mean(per_seed)),
            "final_std": float(np.std(per_seed, ddof=1)) if len(per_seed) > 1 else 0.0,
            "curve": [[e.episode + 1, float(np.mean(e.returns))] for e in evaluations],
            # this process's share only: a run resumed from a stored one (or reused whole)
            # was partly trained by earlier processes, whose time no store keeps
            "episodes_trained_before": done_before,
            "wall_s_this_process": time.perf_counter() - t0,
            "cpu_s_this_process": cpu_seconds() - c0,
        }
        if learner in TARGETS:
            entry["target"] = TARGETS[learner]
            entry["meets_target"] = entry["final_mean"] >= TARGETS[learner]
        out[learner] = entry
        print(f"{learner}: final {entry['final_mean']:.1f} ± {entry['final_std']:.1f}", flush=True)
    return out


# -- against SB3 -------------------------------------------------------------------------------
def _sb3_final(learner: str, seed: int, steps: int, config: ExperimentConfig) -> float:
    """SB3's final return on TaskEnv("cartpole"), evaluated as flexrl evaluates."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.noise import NormalActionNoise

    from flexrl_core.tasks import make_task
    from flexrl_core.tasks.gym import TaskEnv

    env = TaskEnv("cartpole")
    hidden = [config.actor_hidden] * config.actor_layers
    common = dict(
        learning_rate=config.actor_lr,
        buffer_size=config.buffer_size,
        batch_size=config.batch_size,
        tau=config.tau,
        gamma=config.gamma,
        learning_starts=config.episode_length(),
        policy_kwargs=dict(net_arch=hidden, activation_fn=torch.nn.ReLU),
        seed=seed,
        device="cpu",
    )
    if learner == "td3":
        n = env.action_space.shape[0]
        model: Any = sb3.TD3("MlpPolicy", env, policy_delay=2, target_policy_noise=0.2,
                             target_noise_clip=0.5,
                             action_noise=NormalActionNoise(np.zeros(n), 0.1 * np.ones(n)),
                             **common)  # fmt: skip
    else:
        model = sb3.SAC("MlpPolicy", env, ent_coef="auto_1.0", **common)
    model.learn(steps)
    task = make_task("cartpole", 10)
    obs = task.reset([np.random.default_rng([seed, 99, i]) for i in range(10)])
    total = np.zeros(10)
    for _ in range(config.episode_length()):
        action, _ = model.predict(obs.astype(np.float32), deterministic=True)
        obs, reward, _ = task.step(np.asarray(action, dtype=np.float64))
        total += reward
    return float(total.mean())


def part_sb3(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for learner in [x for x in ("td3", "sac") if x in args.learners]:
        base = preset(f"cartpole-swingup-{learner}")
        config = base.with_overrides(task="cartpole", experiments=args.seeds, torch_threads=1,
                                     device="cpu", eval_starts=10)  # fmt: skip
        steps = config.episode_length()
        episodes = max(2, args.sb3_steps // steps)
        config = config.with_overrides(episodes=episodes, eval_interval=episodes)
        ours = [float(r) for r in train(config).final_evaluation().returns]  # type: ignore[union-attr]
        theirs = [_sb3_final(learner, config.seed + e, episodes * steps, config)
                  for e in range(args.seeds)]  # fmt: skip
        diff, low, high = welch(ours, theirs)
        margin = 0.1 * abs(float(np.mean(theirs)))
        out[learner] = {
            "steps_per_seed": episodes * steps,
            "flexrl_final_per_seed": ours,
            "sb3_final_per_seed": theirs,
            "difference": diff,
            "difference_ci95": [low, high],
            "margin": margin,
            "within_margin": -margin <= low and high <= margin,
        }
        print(f"{learner}: flexrl − SB3 {diff:.1f} [{low:.1f}, {high:.1f}], margin ±{margin:.1f}")
    return out


# -- throughput ------------------------------------------------------------------------------
def part_throughput(args: argparse.Namespace) -> dict[str, Any]:
    import stable_baselines3 as sb3

    from flexrl_core.tasks.gym import TaskEnv
    from flexrl_core.trainers import make_trainer

    out: dict[str, Any] = {}
    for learner in ("td3", "sac"):
        config = preset(f"two-cartpoles-{learner}").with_overrides(
            experiments=15, episode_steps=args.steps, torch_threads=1, device="cpu"
        )
        trainer: Any = make_trainer(config)
        trainer.enter_stage(0)
        trainer.run_episode(learn=False)  # fills one batch and more
        c0 = cpu_seconds()
        trainer.run_episode(learn=True)
        ours = 15 * args.steps / (cpu_seconds() - c0)
        env = TaskEnv("two_cartpoles")
        kw = dict(learning_rate=config.actor_lr, batch_size=config.batch_size, tau=config.tau,
                  buffer_size=config.buffer_size, learning_starts=config.batch_size,
                  policy_kwargs=dict(net_arch=dict(pi=[200] * 3, qf=[200] * 3)),
                  device="cpu", seed=0)  # fmt: skip
        cls = sb3.TD3 if learner == "td3" else sb3.SAC
        model = cls("MlpPolicy", env, **kw)
        model.learn(config.batch_size)  # untimed: the first batch
        c0 = cpu_seconds()
        model.learn(args.steps, reset_num_timesteps=False)
        theirs = args.steps / (cpu_seconds() - c0)  # one seed; 15 seeds take 15x as long
        out[learner] = {
            "experiments": 15,
            "flexrl_experiment_steps_per_cpu_s": ours,
            "sb3_experiment_steps_per_cpu_s": theirs,
            "ratio": ours / theirs,
            "meets_3x": ours / theirs >= 3,
        }
        print(f"{learner}: flexrl {ours:.0f}, SB3 {theirs:.0f} experiment-steps/CPU s, "
              f"{ours / theirs:.2f}x")  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", choices=("returns", "sb3", "throughput"), required=True)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--learners", nargs="+", default=["ddpg", "td3", "sac"])
    ap.add_argument("--sb3-steps", type=int, default=20_000)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--quick", action="store_true", help="a smoke run of the part")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--data", type=Path, help="returns: a run store, so a stopped part resumes")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.quick:
        args.episodes, args.seeds, args.sb3_steps, args.steps = 2, 2, 400, 50
    out = args.out or (QUICK_OUT if args.quick else OUT)
    parts = {"returns": part_returns, "sb3": part_sb3, "throughput": part_throughput}
    result = parts[args.part](args)
    out.parent.mkdir(parents=True, exist_ok=True)
    # learners of a part may run in parallel processes: one read-merge-write at a time (a
    # lock file outside the checkout, never removed, so every process locks the same one)
    lock_path = Path(tempfile.gettempdir()) / f"flexrl-{out.name}.lock"
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        data = json.loads(out.read_text()) if out.exists() else {}
        entry = {
            "cpu": cpu_name(),
            "cpu_flags": cpu_flags(),
            "torch": torch.__version__,
            "quick": args.quick,
            "measured": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        }
        earlier = data.get(args.part, {})
        same_machine = all(earlier.get(k) == entry[k] for k in ("cpu", "cpu_flags", "torch"))
        # a part's learners measured by separate processes on the same machine merge, learner
        # by learner; on another machine the part starts over (never mixed across CPUs)
        results = {**earlier.get("results", {}), **result} if same_machine else result
        data[args.part] = {**entry, "results": results}
        out.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
