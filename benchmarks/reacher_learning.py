"""Does DDPG learn the Reacher? Learning curves with saturation diagnostics (issue 10).

Trains one config (a preset, or a task with overrides) and records, per training episode:
the training return of every experiment, and two diagnostics of the actor on the states
the episode visited: the mean and max pre-tanh magnitude |z| of the actor's output, and
the fraction of actions with |tanh z| > 0.99 (saturated). Every evaluation (thesis
protocol: deterministic policy, ``eval_starts`` random starts, every ``eval_interval``
episodes) is recorded with the stage. The zero-action policy's return is measured from
the same evaluation start distribution as a reference line (independent of the agent).

Writes one JSON file (``--out``) with the config, the curves, mean ± std over experiments
of every evaluation, the zero-action baseline and wall time; prints a short table.

    OMP_NUM_THREADS=1 nice -n 19 .venv/bin/python benchmarks/reacher_learning.py \\
        --preset reacher-ddpg --experiments 3 --episodes 100 --out /work/data/reacher/ddpg.json

Several ``--preset`` may be given: they run one after another into the same file.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flexrl_core.config import ExperimentConfig
from flexrl_core.events import Evaluation
from flexrl_core.presets import preset
from flexrl_core.tasks import make_task
from flexrl_core.trainers.ddpg import DDPGTrainer

SATURATED = 0.99  # |tanh z| above this counts as a saturated action (|z| > 2.65)


def pre_tanh(trainer: DDPGTrainer, states: torch.Tensor) -> torch.Tensor:
    """The actor's output before its tanh: states (P, N, S), masked -> (P, N, A)."""
    learners = trainer.agent.learners
    actor = learners.actor
    with torch.no_grad():
        out = actor.net(states * learners.state_mask)  # (P, C, N, G)
        P, C, N, G = out.shape
        out = out.permute(0, 2, 1, 3).reshape(P, N, C * G)
        return out.index_select(2, actor.flat_index)


def episode_diagnostics(trainer: DDPGTrainer) -> dict[str, list[float]]:
    """Pre-tanh statistics of the current actor on the last episode's states (replay)."""
    replay, steps = trainer.replay, trainer.steps
    end = replay._next if replay._next > 0 else replay.size
    start = max(0, end - steps)
    states = replay.states[:, start:end]  # (P, T, S)
    mask = trainer.agent.learners.action_mask  # (P, 1, A)
    z = pre_tanh(trainer, states).abs() * mask  # (P, T, A); masked actions count as 0
    n_open = mask.sum(dim=2).clamp(min=1)  # (P, 1)
    mean = z.sum(dim=2) / n_open
    sat = (torch.tanh(z) > SATURATED).float().sum(dim=2) / n_open
    return {
        "z_mean": mean.mean(dim=1).tolist(),
        "z_max": z.amax(dim=(1, 2)).tolist(),
        "saturated": sat.mean(dim=1).tolist(),
    }


def zero_action_baseline(config: ExperimentConfig, starts: int, seed: int) -> dict[str, Any]:
    """Return of the all-zero action from ``starts`` random starts of the final stage's
    task (for a flexible task also of stage 0's), with the run's episode length."""
    out = {}
    curriculum = config.build_curriculum()
    stages = {0, curriculum.num_stages - 1}
    for stage in sorted(stages):
        st = curriculum.stages[stage]
        task = make_task(config.task, starts)
        task.set_stage(stage, st.state_mask, st.action_mask)
        task.reset([np.random.default_rng([seed, 99, i]) for i in range(starts)])
        total = np.zeros(starts)
        for _ in range(config.episode_length()):
            total += task.step(np.zeros((starts, task.spec.n_actions))).reward
        out[f"stage{stage}"] = {"mean": float(total.mean()), "std": float(total.std())}
    return out


def train_with_diagnostics(
    config: ExperimentConfig, label: str, save: Callable[[dict[str, Any]], None]
) -> dict[str, Any]:
    """Train ``config``; ``save`` gets the run's record (so far) after every evaluation."""
    trainer = DDPGTrainer(config)
    episodes: list[dict[str, Any]] = []
    evaluations: list[dict[str, Any]] = []
    run: dict[str, Any] = {
        "label": label,
        "status": "running",
        "config": config.model_dump(mode="json"),
        "episodes": episodes,
        "evaluations": evaluations,
    }

    def emit(event) -> None:
        kind = event.kind
        if kind == "episode":
            episodes.append(
                {"episode": event.episode, "stage": event.stage, "returns": event.returns}
            )
        elif isinstance(event, Evaluation):
            r = np.asarray(event.returns)
            evaluations.append(
                {
                    "episode": event.episode,
                    "stage": event.stage,
                    "returns": event.returns,
                    "mean": float(r.mean()),
                    "std": float(r.std()),
                }
            )
            print(
                f"{label:>24} ep {event.episode:4d} stage {event.stage} eval "
                f"{r.mean():7.1f} ± {r.std():6.1f}  "
                f"sat {np.mean(episodes[-1].get('saturated', [0])):.2f} "
                f"|z| {np.mean(episodes[-1].get('z_mean', [0])):.2f}",
                flush=True,
            )
            save(run)
        elif kind == "ended" and event.error:
            print(f"{label}: {event.status}: {event.error.splitlines()[0]}", flush=True)

    def after_episode(tr: DDPGTrainer, evaluation) -> None:
        episodes[-1].update(episode_diagnostics(tr))

    # the saturation numbers of an episode are attached before its evaluation prints
    def emit_ordered(event) -> None:
        if isinstance(event, Evaluation):
            episodes[-1].update(episode_diagnostics(trainer))
        emit(event)

    t0 = time.perf_counter()
    result = trainer.run(emit_ordered, after_episode=after_episode)
    run["status"], run["wall_s"] = result.status, time.perf_counter() - t0
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", action="append", default=[], help="preset name (repeatable)")
    ap.add_argument(
        "--task", action="append", default=[], help="a task, normal DDPG with Table 4 defaults"
    )
    ap.add_argument("--experiments", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=None)
    ap.add_argument("--episode-steps", type=int, default=None)
    ap.add_argument("--set", action="append", default=[], help="config override key=json")
    ap.add_argument("--baseline-starts", type=int, default=50)
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args()

    overrides: dict[str, Any] = {"experiments": args.experiments, "torch_threads": 1}
    if args.episodes is not None:
        overrides["episodes"] = args.episodes
    if args.episode_steps is not None:
        overrides["episode_steps"] = args.episode_steps
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key] = json.loads(value)
    configs = []
    for name in args.preset:
        configs.append((name, preset(name).with_overrides(**overrides)))
    for name in args.task:
        configs.append((name, ExperimentConfig(task=name, **overrides)))
    if not configs:
        ap.error("give --preset or --task")

    report: dict[str, Any] = {
        "script": "benchmarks/reacher_learning.py",
        "machine": {"platform": platform.platform(), "torch": torch.__version__},
        "overrides": overrides,
        "runs": [],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for label, cfg in configs:
        zero = zero_action_baseline(cfg, args.baseline_starts, seed=12345)
        print(f"{label}: zero-action {zero}", flush=True)
        done = list(report["runs"])

        def save(run: dict[str, Any], done=done, zero=zero) -> None:
            report["runs"] = [*done, {**run, "zero_action": zero}]
            args.out.write_text(json.dumps(report, indent=1))

        save(train_with_diagnostics(cfg, label, save))
        run = report["runs"][-1]
        print(f"{label}: zero-action {run['zero_action']}, wall {run['wall_s']:.0f} s", flush=True)


if __name__ == "__main__":
    main()
