"""A study's variants batched into one network (issue 24 §2), against the same variants
trained as separate runs, measured in the same run:

- ``update``: one DDPG update of k runs' learners as one batched set
  (``agents/shared.py``) against k updates of one run's learners each, at E seeds per run
  (TwoCartpoles, the thesis's network sizes, one torch thread);
- ``study``: ``beyond-twocartpoles`` at a small scale (E seeds, ``--episodes`` episodes of
  ``--steps`` steps, the switch at episode 1) on both cores (two worker processes),
  unbatched against ``--batch``: 7 of its 10 variants share one learner set there;
- ``sb3``: experiment-steps per second of one Stable-Baselines3 DDPG run on the same task
  (``benchmarks/throughput.py``'s peer), where SB3 is installed (``pip install .[bench]``).

The load average before each setup is recorded: these numbers mean something only on a
quiet machine. Writes ``docs/benchmarks/batched_variants.json``.

    .venv/bin/python benchmarks/batched_variants.py [--seeds 1 2 5 --episodes 3 --steps 200]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from flexrl_core.agents.ddpg import learner_plan
from flexrl_core.agents.shared import group_by_batch_key, shared_learners
from flexrl_core.cost import experiment_steps
from flexrl_core.replay import Batch
from flexrl_core.resources import cpu_flags, cpu_model
from flexrl_core.studies import builtin_study, expand, run_study
from flexrl_core.studies.spec import Scale

STUDY = "beyond-twocartpoles"


def _batch(P: int, S: int, A: int, B: int) -> Batch:
    g = torch.Generator().manual_seed(0)
    return Batch(
        torch.randn(P, B, S, generator=g),
        torch.rand(P, B, A, generator=g) * 2 - 1,
        torch.randn(P, B, generator=g),
        torch.randn(P, B, S, generator=g),
        torch.ones(P, B),
    )


def _update_ms(learners: Any, batch: Batch, repeats: int) -> float:
    for _ in range(5):
        learners.update(batch)
    start = time.perf_counter()
    for _ in range(repeats):
        learners.update(batch)
    return (time.perf_counter() - start) / repeats * 1e3


def measure_update(seeds: int, runs: int, repeats: int) -> dict[str, float]:
    torch.set_num_threads(1)
    config = expand(builtin_study(STUDY), "medium")["flexible"].with_overrides(experiments=seeds)
    plan = learner_plan(config)
    cpu = torch.device("cpu")
    alone = shared_learners(config, [plan], cpu)
    together = shared_learners(config, [plan] * runs, cpu)
    one = _update_ms(alone, _batch(alone.P, alone.S, alone.A, config.batch_size), repeats)
    all_ = _update_ms(
        together, _batch(together.P, together.S, together.A, config.batch_size), repeats
    )
    return {
        "seeds_per_run": seeds,
        "runs": runs,
        "one_run_update_ms": one,
        "batched_update_ms": all_,
        "speedup": runs * one / all_,
    }


def measure_study(scale: Scale, batch: bool) -> dict[str, float]:
    study = replace(builtin_study(STUDY), scales={"medium": scale})
    with tempfile.TemporaryDirectory() as data:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        load = os.getloadavg()[0]
        w, c = time.perf_counter(), time.process_time()
        # whole runs, as measured before turns were the default (docs/benchmarks/...json)
        outcome = run_study(
            study,
            "medium",
            data,
            torch_threads=1,
            workers=2,
            batch=batch,
            reuse=False,
            balance=False,
        )
        wall, cpu = time.perf_counter() - w, time.process_time() - c
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        assert outcome.status == "finished", outcome.status
    children = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu + children, "load_average_before": load}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 5])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--sb3-steps", type=int, default=2000)
    parser.add_argument("--out", default="docs/benchmarks/batched_variants.json")
    args = parser.parse_args()

    updates, studies = [], []
    for seeds in args.seeds:
        scale = Scale(
            seeds=seeds,
            episodes=args.episodes,
            episode_steps=args.steps,
            eval_interval=args.episodes,
            eval_starts=2,
            switch_factor=0.0,  # both stages visited
            note="benchmark",
        )
        configs = expand(replace(builtin_study(STUDY), scales={"medium": scale}), "medium")
        groups = [[list(configs)[i] for i in g] for g in group_by_batch_key(list(configs.values()))]
        runs = max(len(g) for g in groups)
        updates.append(measure_update(seeds, runs, args.repeats))
        print("update", json.dumps(updates[-1]), flush=True)
        steps = sum(experiment_steps(c) for c in configs.values())
        row: dict[str, Any] = {"seeds": seeds, "experiment_steps": steps, "groups": groups}
        for name, batch in (("separate", False), ("batched", True)):
            row[name] = measure_study(scale, batch)
            row[name]["experiment_steps_per_s"] = steps / row[name]["wall_s"]
            print(seeds, name, json.dumps(row[name]), flush=True)
        row["speedup"] = row["separate"]["wall_s"] / row["batched"]["wall_s"]
        studies.append(row)

    sb3 = None
    try:
        sys.path.insert(0, str(Path(__file__).parent))
        from throughput import measure_sb3  # the peer, measured as throughput.py does

        sb3 = measure_sb3(args.sb3_steps)
    except ImportError:
        pass
    out = {
        "cpu": cpu_model(),
        "cpu_features": sorted(f for f in cpu_flags() if f.startswith(("avx512", "amx"))),
        "cores": len(os.sched_getaffinity(0)),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "study": STUDY,
        "episodes": args.episodes,
        "episode_steps": args.steps,
        "update": updates,
        "study_on_two_workers": studies,
        "sb3_one_run": sb3,
        "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(
        json.dumps(
            {"update": [u["speedup"] for u in updates], "study": [s["speedup"] for s in studies]}
        )
    )


if __name__ == "__main__":
    main()
