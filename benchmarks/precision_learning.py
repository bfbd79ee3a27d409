"""Does bf16 learn as well as fp32? dm_control cartpole swing-up, E experiments, both precisions.

Normal DDPG at Table 4's settings (the ExperimentConfig defaults) on the ``cartpole`` task,
``--episodes`` episodes of 1000 steps, evaluated every ``--eval-interval`` episodes from 10
random starts; the same seeds for both precisions. Writes the two evaluation curves (mean
and standard deviation over experiments of each experiment's mean return, and every
experiment's return) to ``--out``, with the verdict of issue 24 §4 once both are there.

The verdict (:func:`parity`): bf16 may stand in for fp32 where the 95 % Welch interval of
(bf16's mean final return - fp32's) lies inside ±10 % of fp32's mean. The final return is
each experiment's last evaluation. Welch's interval, not a paired one, because one seed's
two runs part ways at the first rounding that differs (the paired interval is reported
beside it). Decided before the 30-seed run was looked at.

    nice -n 19 .venv/bin/python benchmarks/precision_learning.py --episodes 100 --experiments 30
    # each precision in a process of its own, then:
    .venv/bin/python benchmarks/precision_learning.py --merge fp32.json bf16.json --out F.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from flexrl_core.config import ExperimentConfig
from flexrl_core.resources import cpu_flags, cpu_model
from flexrl_core.runs import train
from flexrl_core.studies.stats import difference_ci, interval_estimate, mean
from flexrl_core.studies.verdicts import INCONCLUSIVE, NOT_REPRODUCED, REPRODUCED, equivalence

MARGIN = 0.10  # issue 24 §4: within ±10 % of the fp32 mean


def parity(fp32: list[float], bf16: list[float], margin: float = MARGIN) -> dict:
    """Issue 24 §4's test on the experiments' final returns, the studies' ``similar`` rule
    (``verdicts.equivalence``) with m = margin·mean(fp32): ``within`` where the 95 % Welch
    interval of mean(bf16) - mean(fp32) lies inside ±m; ``outside`` where it lies wholly
    beyond one end; ``inconclusive`` otherwise."""
    a, b = np.asarray(bf16, dtype=float), np.asarray(fp32, dtype=float)
    if len(a) < 2 or len(b) < 2:
        raise ValueError("parity needs at least 2 experiments of each precision")
    d = difference_ci(a, b)  # Welch's t for the mean
    bound = margin * float(b.mean())
    words = {REPRODUCED: "within", NOT_REPRODUCED: "outside", INCONCLUSIVE: "inconclusive"}
    ia, ib = interval_estimate(a, mean), interval_estimate(b, mean)
    out = {
        "experiments": {"fp32": len(b), "bf16": len(a)},
        "fp32_mean": ib.point,
        "bf16_mean": ia.point,
        "fp32_ci": [ib.low, ib.high],
        "bf16_ci": [ia.low, ia.high],
        "difference": d.point,
        "difference_ci": [d.low, d.high],
        "margin": [-bound, bound],
        "verdict": words[equivalence(d, bound)],
        "interval": "Welch's t, 95 %",
    }
    if len(a) == len(b):  # the same seeds: the paired interval, for reference
        paired = interval_estimate(a - b, mean)
        out["paired_difference_ci"] = [paired.low, paired.high]
    return out


def with_parity(out: dict) -> dict:
    """``out`` with its verdict, once it holds both precisions' curves."""
    finals = {p: c["curve"][-1]["returns"] for p, c in out["curves"].items()}
    if {"fp32", "bf16"} <= finals.keys():
        out["parity"] = parity(finals["fp32"], finals["bf16"])
    return out


def merge(files: list[Path]) -> dict:
    """One result from one file per precision (or several), with the verdict."""
    out: dict = {"task": "cartpole", "curves": {}}
    for f in files:
        part = json.loads(f.read_text())
        out["task"] = part.get("task", out["task"])
        out["curves"].update(part["curves"])
        if "machine" in part:
            out["machine"] = part["machine"]
    out["experiments"] = max(len(c["curve"][-1]["returns"]) for c in out["curves"].values())
    return with_parity(out)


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
    parser.add_argument(
        "--merge", nargs="+", type=Path, help="only combine these result files into --out"
    )
    parser.add_argument(
        "--measured-here",
        action="store_true",
        help="with --merge: the files were measured on this machine (its CPU is recorded)",
    )
    args = parser.parse_args()
    machine = {
        "cpu": cpu_model(),
        "bf16_flags": sorted(f for f in cpu_flags() if "bf16" in f or f.startswith("amx")),
    }
    if args.merge:
        out = merge(args.merge)
        if args.measured_here:
            out["machine"] = machine
        args.out.write_text(json.dumps(out, indent=2) + "\n")
        if "parity" in out:
            print(json.dumps(out["parity"], indent=2))
        print(f"wrote {args.out}")
        return
    out: dict = {"task": "cartpole", "experiments": args.experiments, "curves": {}}
    out["machine"] = machine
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
        with_parity(out)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
