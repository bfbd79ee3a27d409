"""What Ray Tune costs a search (issue 22, Performance): the wall time of a search's trial
phase (``flexrl search``: Ray start-up, Tune's bookkeeping, a checkpoint per episode sent
back to the driver and copied into the store) against the same trials, the same configs,
trained as plain sequential runs (``flexrl_core.train``) into a store, as a ratio.

ASHA is kept from stopping anything (its grace period is the whole run), so both sides
train exactly the same episodes. The search runs twice: one trial at a time (the overhead
alone: same work, same order) and as many at once as the machine's cores hold (what a
user gets). A large float32 GEMM timed in the same run names the machine's speed
(STYLE.md #16), beside its CPU. Writes ``docs/benchmarks/search_overhead.json``.

    .venv/bin/python benchmarks/search_overhead.py [--trials 3] [--episodes 4] [--steps 20]
    .venv/bin/python benchmarks/search_overhead.py --trials 2 --episodes 12 --steps 250 \
        --out docs/benchmarks/search_overhead_250.json   # the Reacher search's horizon episodes
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from flexrl_core import train
from flexrl_core.config import parse_config
from flexrl_core.cost import sgemm_gflops
from flexrl_core.resources import cpu_flags, cpu_model
from flexrl_core.search import SearchRunner, search_from_dict

OUT = Path(__file__).resolve().parent.parent / "docs" / "benchmarks" / "search_overhead.json"


def definition(trials: int, episodes: int, steps: int, seeds: int) -> dict[str, object]:
    return {
        "kind": "search",
        "name": "overhead",
        "preset": "reacher-flexible-50",
        "normal": "reacher-ddpg",
        "trials": trials,
        "space": {
            "switch": {"randint": [1, episodes - 1]},
            "replay_at_switch": {"choice": ["clear", "keep"]},
            "distill_weight": {"uniform": [0.0, 5.0]},
        },
        "asha": {"grace_period": episodes},  # nothing stopped early: the same work
        "scales": {
            "smoke": {
                "seeds": seeds,
                "episodes": episodes,
                "episode_steps": steps,
                "eval_interval": 2,
                "eval_starts": 2,
                "flexible_switch": 1,
            }
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    import ray

    search = search_from_dict(definition(args.trials, args.episodes, args.steps, args.seeds))
    root = Path(tempfile.mkdtemp(prefix="search-overhead-"))
    configs = SearchRunner(search, "smoke", root / "plain", seed=0).configs

    t0 = time.perf_counter()
    for config in configs:  # the same trials as plain runs, one after another
        train(parse_config(config), data_dir=root / "plain-runs")
    plain_s = time.perf_counter() - t0

    runs: dict[str, dict[str, float]] = {}
    for label, concurrent in (("one_at_a_time", 1), ("parallel", None)):
        runner = SearchRunner(search, "smoke", root / label, seed=0)
        t0 = time.perf_counter()
        runner.run_trials("auto", max_concurrent=concurrent)  # starts a local Ray
        wall = time.perf_counter() - t0
        trials = runner.trials()
        assert all(t["run_status"] == "finished" for t in trials), trials
        cpus = ray.cluster_resources().get("CPU", 0.0)
        ray.shutdown()
        runs[label] = {
            "wall_s": wall,
            "ratio_to_plain": wall / plain_s,
            "overhead_per_trial_s": (wall - plain_s) / args.trials,
            "ray_cpus": cpus,
            # the largest Tune checkpoint kept: the trainer's state with its replay memory
            "largest_checkpoint_mb": max(
                (f.stat().st_size for f in (root / label).rglob("state.pt")), default=0
            )
            / 2**20,
        }
        print(f"{label}: {wall:.1f} s, {wall / plain_s:.2f}x the plain runs' {plain_s:.1f} s")

    steps = sum(
        parse_config(c).experiments * parse_config(c).episodes * args.steps for c in configs
    )
    out = {
        "what": "a search's trial phase on Ray Tune against the same trials as plain "
        "sequential runs (flexrl_core.train); ratio = search wall time / plain wall time",
        "cpu": cpu_model(),
        "cpu_features": sorted(f for f in cpu_flags() if f.startswith(("avx512", "amx"))),
        "cores": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "sgemm_gflops_1thread": sgemm_gflops(),
        "python": platform.python_version(),
        "ray": ray.__version__,
        "trials": args.trials,
        "seeds_per_trial": args.seeds,
        "episodes": args.episodes,
        "episode_steps": args.steps,
        "experiment_steps": steps,
        "plain_sequential_s": plain_s,
        "search": runs,
        "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "note": f"Reacher, {args.episodes} episodes of {args.steps} steps per trial, "
        "thesis networks, torch_threads 1 per trial. one_at_a_time: the overhead alone "
        "(Ray start-up, a worker per trial, a Tune checkpoint per episode copied into the "
        "driver's store); parallel: as many trials at once as the machine's CPUs hold. A "
        "shared, loaded machine: the load average at the end is recorded. The fixed "
        "start-up cost shrinks in the ratio as a trial's episodes grow; a checkpoint per "
        "episode does not (it grows with the replay memory).",
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
