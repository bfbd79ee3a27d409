"""Task stepping speed: instance-steps per second under a random policy, per task.

The trainer steps E experiment instances (and E × 10 evaluation starts, e.g. 150) every
control step (thesis ch. 8), so both 1 and 150 instances are measured. dm_control's own
``Environment`` stepping the cartpole swing-up is measured beside them as the reference the
tasks replace in the hot loop. Prints a table and writes
``benchmarks/results/tasks_stepping.json``.

    .venv/bin/python benchmarks/tasks_stepping.py [--seconds 1.0]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import mujoco
import numpy as np

from flexrl_core.tasks import make_task, task_names

RESULTS = Path(__file__).resolve().parent / "results" / "tasks_stepping.json"
INSTANCES = (1, 150)


def measure_task(name: str, n: int, seconds: float) -> dict[str, float]:
    """Steps a fresh ``n``-instance task with uniform random actions for about ``seconds``."""
    task = make_task(name, n)
    spec = task.spec
    rng = np.random.default_rng(0)
    task.reset([np.random.default_rng(i) for i in range(n)])
    actions = rng.uniform(spec.action_low, spec.action_high, size=(256, n, spec.n_actions))
    steps, t = 0, 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(50):  # check the clock every 50 control steps
            task.step(actions[steps % len(actions)])
            steps += 1
            t += 1
            if t == spec.episode_steps:  # episodes end by time limit only
                task.reset([np.random.default_rng(steps + i) for i in range(n)])
                t = 0
    elapsed = time.perf_counter() - start
    return {
        "instance_steps_per_s": steps * n / elapsed,
        "control_step_ms": elapsed / steps * 1e3,
    }


def measure_dm_control(seconds: float) -> dict[str, float]:
    from dm_control import suite

    env = suite.load("cartpole", "swingup", task_kwargs={"random": 0})
    env.reset()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(256, 1))
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(50):
            if env.step(actions[steps % len(actions)]).last():
                env.reset()
            steps += 1
    elapsed = time.perf_counter() - start
    return {"instance_steps_per_s": steps / elapsed, "control_step_ms": elapsed / steps * 1e3}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    args = parser.parse_args()

    rows = []
    for name in task_names():
        for n in INSTANCES:
            rows.append({"task": name, "instances": n, **measure_task(name, n, args.seconds)})
    rows.append(
        {
            "task": "dm_control cartpole swingup (reference)",
            "instances": 1,
            **measure_dm_control(args.seconds),
        }
    )

    print(f"{'task':42s} {'N':>4s} {'instance-steps/s':>17s} {'ms / control step':>18s}")
    for r in rows:
        print(
            f"{r['task']:42s} {r['instances']:4d} {r['instance_steps_per_s']:17,.0f} "
            f"{r['control_step_ms']:18.3f}"
        )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "machine": platform.machine(),
        "processor": platform.processor(),
        "seconds_per_measurement": args.seconds,
    }
    RESULTS.write_text(json.dumps({"meta": meta, "results": rows}, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
