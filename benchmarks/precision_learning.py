"""Does bf16 learn as well as fp32? dm_control cartpole swing-up, E experiments, both precisions.

Normal DDPG at Table 4's settings (the ExperimentConfig defaults) on the ``cartpole`` task,
``--episodes`` episodes of 1000 steps, evaluated every ``--eval-interval`` episodes from 10
random starts; the same seeds for both precisions. Writes the two evaluation curves (mean
and standard deviation over experiments of each experiment's mean return) to ``--out``.

    nice -n 19 .venv/bin/python benchmarks/precision_learning.py --episodes 100 --experiments 3
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from flexrl_core.config import ExperimentConfig
from flexrl_core.runs import train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--experiments", type=int, default=3)
    parser.add_argument("--eval-interval", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--precisions", default="fp32,bf16")
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "precision.json"
    )
    args = parser.parse_args()
    out: dict = {"task": "cartpole", "experiments": args.experiments, "curves": {}}
    for precision in args.precisions.split(","):
        config = ExperimentConfig(
            task="cartpole",
            experiments=args.experiments,
            episodes=args.episodes,
            eval_interval=args.eval_interval,
            torch_threads=args.threads,
            precision=precision,
        )
        start = time.perf_counter()

        def show(event, precision=precision):
            if event.kind == "evaluation":
                mean = float(np.mean(event.returns))
                print(f"  {precision} episode {event.episode}: {mean:.0f}", flush=True)

        result = train(config, on_event=show)
        seconds = time.perf_counter() - start
        curve = [
            {
                "episode": ev.episode,
                "steps": (ev.episode + 1) * config.episode_length(),
                "mean": float(np.mean(ev.returns)),
                "std": float(np.std(ev.returns)),
                "returns": ev.returns,
            }
            for ev in result.evaluations
        ]
        out["curves"][precision] = {"seconds": seconds, "status": result.status, "curve": curve}
        last = curve[-1]
        print(f"{precision}: {last['mean']:.0f} ± {last['std']:.0f} at {last['steps']} steps")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
