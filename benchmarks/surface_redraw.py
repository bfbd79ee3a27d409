"""Surface redraw time: a 41 x 41 actor / critic surface, computed and drawn in the viewer.

Target (tracker issue 6): a 41 x 41 grid redraws within 100 ms on a 2-core CPU. Measured
at the thesis's network sizes (Table 4: actor 3 x 100 per column, critic 3 x 200) on
TwoCartpoles with the Table 2 curriculum in its second stage, E = 15 experiments, for:

- ``compute``: ``actor_surface`` / ``critic_surface`` (Q(s, π(s))) alone;
- ``act, all E``: what the actor surface would cost without ``experiment_view``, the
  grid evaluated for all E experiments by ``DDPGAgent.act``;
- ``draw``: ``SurfacePlot.draw`` alone (height-field GLB, grid lines, labels, messages);
- ``redraw``: ``FlexViewer.show_surface`` end to end — posted to the viewer's worker,
  computed, drawn, answered — for one checkpoint and for two side by side (compare).

Each at torch's intra-op thread counts 1 and 2. No browser is connected, so the websocket
send itself is not in the numbers. Prints a table and writes
``benchmarks/results/surface_redraw.json``.

    .venv/bin/python benchmarks/surface_redraw.py [--repeats 30] [--experiments 15]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from flexrl_app.agents import LoadedAgent
from flexrl_app.viewer import CheckpointChoice, FlexViewer, RunChoice
from flexrl_app.viewer.surface_plot import SurfacePlot
from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.config import ExperimentConfig
from flexrl_core.inspection import actor_surface, critic_surface, rollout_for

RESULTS = Path(__file__).resolve().parent / "results" / "surface_redraw.json"
GRID = 41
TABLE_2 = [  # thesis Table 2: cart 1 first, then both
    {"start_episode": 0, "states": ["cart1/*"], "actions": ["cart1/force"]},
    {"start_episode": 50},
]
X, Y = "cart1/pole_cos", "cart1/pole_sin"


def thesis_agent(experiments: int, seed: int) -> DDPGAgent:
    config = ExperimentConfig(
        task="two_cartpoles",
        curriculum=TABLE_2,
        episodes=100,
        experiments=experiments,
        seed=seed,
        device="cpu",
    )  # Table 4's network sizes are the config's defaults
    agent = DDPGAgent(config)
    with torch.no_grad():  # weights as after some training: every input matters
        gen = torch.Generator().manual_seed(seed)
        for module in (agent.learners.actor, agent.learners.critic):
            for p in module.parameters():
                p.add_(torch.randn(p.shape, generator=gen) * 0.05)
    agent.set_stage(1)
    return agent


def timed(fn: Callable[[], object], repeats: int, warmup: int = 3) -> dict[str, float]:
    for _ in range(warmup):
        fn()
    ms = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        ms.append((time.perf_counter() - start) * 1e3)
    return {
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "max_ms": float(np.max(ms)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--experiments", type=int, default=15)
    args = parser.parse_args()
    E = args.experiments
    agents = {"stage-0-end": thesis_agent(E, 0), "latest": thesis_agent(E, 0)}
    agents["stage-0-end"].set_stage(0)
    choices = [
        CheckpointChoice("stage-0-end", "end of stage 0", 0, 49),
        CheckpointChoice("latest", "latest", 1, 99),
    ]
    loaded = {tag: LoadedAgent(a) for tag, a in agents.items()}
    flex = FlexViewer(
        lambda: [RunChoice("bench", "bench", E)],
        lambda run: choices,
        lambda run, tag: loaded[tag],
        lambda agent, e, seed: rollout_for(agent, e, seed, steps=200),
        port=0,
        per_client=False,  # the shared view, driven by its methods (no browser)
    )
    viewer = flex.shared
    results = []

    def record(case: str, threads: int, fn: Callable[[], object]) -> None:
        row = {"case": case, "torch_threads": threads, **timed(fn, args.repeats)}
        results.append(row)
        print(
            f"{case:22s} threads={threads}  median {row['median_ms']:6.1f} ms  "
            f"p90 {row['p90_ms']:6.1f} ms"
        )

    try:
        agent, views = agents["latest"], loaded["latest"].views  # views kept, as the cache does
        plot = SurfacePlot(flex.server, "/bench_plot", np.array([0.0, -5.0, 0.0]), 2.0)
        surface = actor_surface(agent, 3, X, Y, "cart2/force", grid=GRID)
        every_experiment = np.zeros((E, GRID * GRID, agent.spec.n_observations), np.float32)
        for threads in (1, 2):
            torch.set_num_threads(threads)
            record(
                "compute actor",
                threads,
                lambda: actor_surface(agent, 3, X, Y, "cart2/force", grid=GRID, views=views),
            )
            record(
                "compute critic",
                threads,
                lambda: critic_surface(agent, 3, X, Y, grid=GRID, views=views),
            )
            record("act, all E (no view)", threads, lambda: agent.act(every_experiment))
            record("draw", threads, lambda: plot.draw(surface, (-1.0, 1.0), "bench"))
            for compare in (None, "stage-0-end"):
                viewer.load("bench", experiment=3, checkpoint="latest", compare=compare)
                n = 2 if compare else 1
                record(
                    f"redraw actor, {n} shown",
                    threads,
                    lambda: viewer.show_surface("actor", X, Y, "cart2/force", grid=GRID),
                )
                record(
                    f"redraw critic, {n} shown",
                    threads,
                    lambda: viewer.show_surface("critic", X, Y, "policy", grid=GRID),
                )
    finally:
        flex.close()
    meta = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_1min_at_end": os.getloadavg()[0],
        "experiments": E,
        "grid": [GRID, GRID],
        "task": "two_cartpoles (Table 2 curriculum, stage 1)",
        "networks": "actor 2 columns x 3 x 100, critic 3 x 200 (Table 4)",
        "repeats": args.repeats,
        "target_ms": 100,
    }
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps({"meta": meta, "results": results}, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
