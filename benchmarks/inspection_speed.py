"""Server time of the coupling index and the critic calibration of one checkpoint.

Target (tracker issue 21): both views of one checkpoint at E = 15 within 1 s of server
time. Measured at the thesis's network sizes (Table 4: actor 3 x 100 per column, critic
3 x 200) on TwoCartpoles with the Table 2 curriculum in its second stage, E = 15, with
what the routes do for a first request (``app/routes/checkpoints.py``):

- ``rollouts``: ``visit``, the experiment's deterministic episodes from ``--starts``
  start seeds (1000 steps each, batched), which the routes then cache per checkpoint;
- ``coupling actor`` / ``coupling critic``: ``coupling_index`` over those states;
- ``calibration``: ``critic_calibration`` (tail ``drop``) over them.

The first request pays all four; later ones only their own view. The weights are the
untrained ones (the cost does not depend on them). Prints the figures with the CPU.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/inspection_speed.py [--starts 3]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.diagnostics import coupling_index, critic_calibration, visit
from flexrl_core.presets import preset
from flexrl_core.resources import cpu_model

NAMES = ("rollouts", "coupling actor", "coupling critic", "calibration")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--starts", type=int, default=3)
    ap.add_argument("--experiments", type=int, default=15)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    config = preset("two-cartpoles-flexible").with_overrides(
        experiments=a.experiments, device="cpu"
    )
    agent = DDPGAgent(config, device=torch.device("cpu"))
    agent.set_stage(1)
    views: dict[int, DDPGAgent] = {}
    times: dict[str, list[float]] = {}

    for repeat in range(a.repeats + 1):  # the first builds the experiment's view: not timed
        t0 = time.perf_counter()
        v = visit(agent, 3, range(a.starts), views=views)
        s = v.states.reshape(-1, v.states.shape[-1])
        t1 = time.perf_counter()
        coupling_index(agent, 3, s, views=views)
        t2 = time.perf_counter()
        coupling_index(agent, 3, s, network="critic", views=views)
        t3 = time.perf_counter()
        critic_calibration(agent, v, views=views)
        t4 = time.perf_counter()
        if repeat == 0:
            continue
        for name, dt in zip(NAMES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
            times.setdefault(name, []).append(dt)
    print(f"CPU: {cpu_model()}; torch threads {a.threads}; E = {a.experiments}; "
          f"{a.starts} rollouts x {v.rewards.shape[1]} steps ({len(s)} states); "
          f"load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    total = 0.0
    for name, ts in times.items():
        best = float(np.median(ts))
        total += best
        print(f"  {name:16s} {best * 1e3:8.1f} ms (median of {len(ts)})")
    print(f"  {'first request':16s} {total * 1e3:8.1f} ms  (target: <= 1000 ms)")


if __name__ == "__main__":
    main()
