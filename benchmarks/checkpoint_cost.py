"""What exact resume costs (issue 24): the resume checkpoint of a run at the thesis's size.

TwoCartpoles, Table 4: E = 15 experiments batched, replay 100 000 transitions per learner,
full (it is full from episode 100 on: 1000 steps an episode). Measured for flexible DDPG
(15 learners) and decentralized DDPG (30: two per experiment):

- bytes on disk of the ``latest`` checkpoint (with the replay memory) and of an evaluation
  checkpoint (without it), as the run store writes them;
- seconds to write one (``DDPGTrainer.state_dict`` + encode + SHA-256 + write + fsync +
  rename + SQLite row) and to load one back (read + verify + decode + load), wall and CPU;
- the same against 1000 DDPG updates (an episode's training) timed in the same run, as a
  ratio: a checkpoint every episode (the default) costs this share of an episode.

Writes ``benchmarks/results/checkpoint_cost.json`` (``--out`` elsewhere). The CPU is named
in the output: these machines differ from session to session.

    .venv/bin/python benchmarks/checkpoint_cost.py [--experiments 15] [--updates 50]
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import torch

from flexrl_core import preset
from flexrl_core.resources import cpu_flags, cpu_model
from flexrl_core.store import RunStore
from flexrl_core.trainers.ddpg import DDPGTrainer


def _timed(fn):  # type: ignore[no-untyped-def]
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def measure(name: str, experiments: int, updates: int, folder: Path) -> dict[str, object]:
    config = preset(name).with_overrides(experiments=experiments, torch_threads=1)
    trainer = DDPGTrainer(config)
    replay = trainer.replay
    g = torch.Generator().manual_seed(0)
    for t in (replay.states, replay.next_states, replay.actions, replay.rewards):
        t.copy_(torch.randn(t.shape, generator=g))
    replay.size, replay._next = replay.capacity, 0  # full, as from episode 100 on
    trainer.episode = 120

    batch = replay.sample(config.batch_size)
    trainer.agent.learners.update(batch)  # warm up
    _, upd_wall, upd_cpu = _timed(
        lambda: [
            trainer.agent.learners.update(replay.sample(config.batch_size)) for _ in range(updates)
        ]
    )
    per_update_wall, per_update_cpu = upd_wall / updates, upd_cpu / updates

    with RunStore(folder / name) as store:
        run = store.create_run(config)
        store.start_run(run.id)
        # an episode that both evaluates and is the resume point: two files, as in training
        records, save_wall, save_cpu = _timed(
            lambda: store.save_checkpoint(
                run.id, trainer.state_dict(), 119, 1, ["eval-119", "latest"]
            )
        )
        sizes = {r.tag: r.size for r in records}
        _, only_latest_wall, only_latest_cpu = _timed(
            lambda: store.save_checkpoint(run.id, trainer.state_dict(), 120, 1, ["latest"])
        )
        fresh = DDPGTrainer(config)
        (_record, state), load_wall, load_cpu = _timed(lambda: store.latest_good_checkpoint(run.id))
        _, restore_wall, restore_cpu = _timed(lambda: fresh.load_state_dict(state))
        _, fill_wall, fill_cpu = _timed(
            lambda: fresh.replay.load_state_dict(state["resume"]["replay"])
        )
    episode_wall, episode_cpu = 1000 * per_update_wall, 1000 * per_update_cpu
    return {
        "preset": name,
        "experiments": experiments,
        "learners": trainer.agent.P,
        "buffer_size": config.buffer_size,
        "latest_bytes": sizes["latest"],
        "eval_bytes": sizes["eval-119"],
        "save_latest_s": {"wall": only_latest_wall, "cpu": only_latest_cpu},
        "save_eval_and_latest_s": {"wall": save_wall, "cpu": save_cpu},
        "load_s": {
            "wall": load_wall + restore_wall + fill_wall,
            "cpu": load_cpu + restore_cpu + fill_cpu,
        },
        "update_s": {"wall": per_update_wall, "cpu": per_update_cpu},
        "latest_per_episode_of_updates": {
            "wall": only_latest_wall / episode_wall,
            "cpu": only_latest_cpu / episode_cpu,
        },
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiments", type=int, default=15)
    p.add_argument("--updates", type=int, default=50)
    p.add_argument("--out", default="benchmarks/results/checkpoint_cost.json")
    args = p.parse_args()
    torch.set_num_threads(1)
    flags = cpu_flags()
    out: dict[str, object] = {
        "cpu": cpu_model(),
        "cpu_features": sorted(f for f in flags if f.startswith(("avx512", "amx", "avx2"))),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": 1,
        "measured_at": time.strftime("%Y-%m-%d %H:%M"),
        "runs": [],
    }
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("two-cartpoles-flexible", "two-cartpoles-decentralized"):
            row = measure(name, args.experiments, args.updates, Path(tmp))
            out["runs"].append(row)  # type: ignore[attr-defined]
            mb = row["latest_bytes"] / 2**20  # type: ignore[operator]
            print(
                f"{name}: latest {mb:.0f} MiB, eval {row['eval_bytes'] / 2**10:.0f} KiB; "  # type: ignore[operator]
                f"save {row['save_latest_s']['wall']:.2f} s wall "  # type: ignore[index]
                f"({row['latest_per_episode_of_updates']['wall']:.1%} of an episode's updates), "  # type: ignore[index]
                f"load {row['load_s']['wall']:.2f} s"  # type: ignore[index]
            )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out} ({out['cpu']})")


if __name__ == "__main__":
    main()
