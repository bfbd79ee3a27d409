"""Using both cores for a study (issue 24 §2): fig7's three DDPGs on TwoCartpoles, trained

- ``one-process-1-thread``: variant after variant, one torch thread (the reference);
- ``one-process-2-threads``: variant after variant, two torch threads (the matmuls share
  the cores; stepping MuJoCo and the Python loop do not);
- ``two-processes-1-thread``: two worker processes of one thread each
  (``flexrl study --workers 2``, ``flexrl_core/studies/turns.py``), a variant each at a
  time, in turns of a tenth of a run (three variants outnumber two workers: the default
  since 21 December 2026; ``docs/benchmarks/study_parallel.json``, of 16 December, measured
  this setup in whole runs);
- ``two-processes-1-thread-whole-runs``: the same, each run to its end in one turn
  (``--chunk whole``; the default before turns): two variants at once, then the third
  alone beside an idle core.

Every setup trains the same runs (fig7's presets, ``--experiments`` seeds, ``--episodes``
episodes of ``--steps`` steps, switch at episode 1): the same experiment-steps. Wall time,
CPU time and experiment-steps per second of each, and the speed-ups against the reference,
measured in the same run. The load average before each setup is recorded: these numbers
mean something only on a quiet machine. Writes ``docs/benchmarks/study_parallel.json``.

    .venv/bin/python benchmarks/study_parallel.py [--experiments 5 --episodes 3 --steps 400]
        [--setups NAME ...] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from flexrl_core.cost import experiment_steps
from flexrl_core.resources import cpu_flags, cpu_model
from flexrl_core.studies import builtin_study, expand, run_study
from flexrl_core.studies.spec import Scale

SETUPS = {  # name -> (workers, torch threads per process, in turns where workers are few)
    "one-process-1-thread": (1, 1, True),
    "one-process-2-threads": (1, 2, True),
    "two-processes-1-thread": (2, 1, True),
    "two-processes-1-thread-whole-runs": (2, 1, False),
}


def measure(scale: Scale, workers: int, threads: int, balance: bool) -> dict[str, float]:
    study = replace(builtin_study("fig7"), scales={"medium": scale})
    with tempfile.TemporaryDirectory() as data:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        load = os.getloadavg()[0]
        w, c = time.perf_counter(), time.process_time()
        outcome = run_study(
            study,
            "medium",
            data,
            torch_threads=threads,
            workers=workers,
            reuse=False,
            balance=balance,
        )
        wall, cpu = time.perf_counter() - w, time.process_time() - c
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        assert outcome.status == "finished", outcome.status
    children = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu + children, "load_average_before": load}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--experiments", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--setups", nargs="+", choices=list(SETUPS), default=list(SETUPS))
    parser.add_argument("--out", default="docs/benchmarks/study_parallel.json")
    args = parser.parse_args()
    scale = Scale(
        seeds=args.experiments,
        episodes=args.episodes,
        episode_steps=args.steps,
        eval_interval=args.episodes,
        eval_starts=2,
        switch_factor=0.0,  # both stages visited
        note="benchmark",
    )
    configs = expand(replace(builtin_study("fig7"), scales={"medium": scale}), "medium")
    steps = sum(experiment_steps(c) for c in configs.values())
    results: dict[str, dict[str, float]] = {}
    for name in args.setups:
        results[name] = measure(scale, *SETUPS[name])
        results[name]["experiment_steps_per_s"] = steps / results[name]["wall_s"]
        print(name, json.dumps(results[name]), flush=True)

    def ratio(a: str, b: str) -> float | None:  # how many times faster a is than b
        return (
            results[b]["wall_s"] / results[a]["wall_s"] if a in results and b in results else None
        )

    out = {
        "cpu": cpu_model(),
        "cpu_features": sorted(f for f in cpu_flags() if f.startswith(("avx512", "amx"))),
        "cores": len(os.sched_getaffinity(0)),
        "python": platform.python_version(),
        "study": "fig7 (normal, flexible, decentralized DDPG on TwoCartpoles)",
        "experiments": args.experiments,
        "episodes": args.episodes,
        "episode_steps": args.steps,
        "experiment_steps": steps,
        "setups": results,
        "speedup_vs_one_process_1_thread": {k: ratio(k, "one-process-1-thread") for k in results},
        "two_processes_vs_one_process_2_threads": ratio(
            "two-processes-1-thread", "one-process-2-threads"
        ),
        "turns_vs_whole_runs": ratio("two-processes-1-thread", "two-processes-1-thread-whole-runs"),
        "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out["speedup_vs_one_process_1_thread"]), out["turns_vs_whole_runs"])


if __name__ == "__main__":
    main()
