"""Task stepping speed: instance-steps per second under a random policy, per task.

The trainer steps E experiment instances (and E × 10 evaluation starts, e.g. 150) every
control step (thesis ch. 8), so both 1 and 150 instances are measured. dm_control's own
``Environment`` stepping the cartpole swing-up is measured beside them as the reference the
tasks replace in the hot loop.

dm_control's suite by name (issue 38 §1): ``dmc/cartpole-swingup``, ``dmc/walker-walk`` and
``dmc/humanoid-run`` at N = 1 and 150 instances against N of dm_control's own environments
stepped in a loop, in the same run; the target is a cost of at most 1.1x (``ratio``, the
flexrl task's best time per control step over that of dm_control's environments returning a
flat observation, as a learner needs it; the dict-returning ones are listed beside). Prints
a table and writes
``benchmarks/results/tasks_stepping.json``.

    .venv/bin/python benchmarks/tasks_stepping.py [--seconds 1.0] [--only-dmc]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import mujoco
import numpy as np

from flexrl_core.resources import cpu_model
from flexrl_core.tasks import builtin_task_names, dmc_suite, make_task

RESULTS = Path(__file__).resolve().parent / "results" / "tasks_stepping.json"
INSTANCES = (1, 150)
DMC = ("dmc/cartpole-swingup", "dmc/walker-walk", "dmc/humanoid-run")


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


def measure_dm_envs(name: str, n: int, seconds: float, flat: bool) -> dict[str, float]:
    """n of dm_control's own environments of a suite task, stepped one after another;
    ``flat``: each returns its observation as one vector (dm_control's own
    ``flat_observation``), as a learner needs it and a flexrl task returns it."""
    from dm_control import suite

    domain, task = dmc_suite.split_name(name)
    kwargs = {"time_limit": float("inf"), "random": 0}
    env_kwargs = {"flat_observation": True} if flat else None
    envs = [
        suite.load(domain, task, task_kwargs=kwargs, environment_kwargs=env_kwargs)
        for _ in range(n)
    ]
    for env in envs:
        env.reset()
    spec = envs[0].action_spec()
    rng = np.random.default_rng(0)
    actions = rng.uniform(spec.minimum, spec.maximum, size=(256, n, *spec.shape))
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(10):
            a = actions[steps % len(actions)]
            for i, env in enumerate(envs):
                env.step(a[i])
            steps += 1
    elapsed = time.perf_counter() - start
    return {"instance_steps_per_s": steps * n / elapsed, "control_step_ms": elapsed / steps * 1e3}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    parser.add_argument("--only-dmc", action="store_true", help="only the suite tasks")
    args = parser.parse_args()

    rows = []
    for name in [] if args.only_dmc else builtin_task_names():
        for n in INSTANCES:
            rows.append({"task": name, "instances": n, **measure_task(name, n, args.seconds)})
    for name in DMC:
        for n in INSTANCES:
            # interleaved, twice, so that a change in the machine's load hits both alike
            ours = [measure_task(name, n, args.seconds / 2) for _ in range(2)]
            flat = [measure_dm_envs(name, n, args.seconds / 2, True) for _ in range(2)]
            raw = measure_dm_envs(name, n, args.seconds / 2, False)
            ms = min(o["control_step_ms"] for o in ours)
            ref = min(f["control_step_ms"] for f in flat)
            best = min(ours, key=lambda o: o["control_step_ms"])
            rows.append({"task": name, "instances": n, **best, "ratio": ms / ref})
            rows.append(
                {
                    "task": f"{name} (dm_control's own, flat)",
                    "instances": n,
                    **min(flat, key=lambda f: f["control_step_ms"]),
                }
            )
            rows.append({"task": f"{name} (dm_control's own, dict)", "instances": n, **raw})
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
            f"{r['control_step_ms']:18.3f}" + (f"  ratio {r['ratio']:.3f}" if "ratio" in r else "")
        )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "machine": platform.machine(),
        "processor": platform.processor(),
        "cpu": cpu_model(),
        "seconds_per_measurement": args.seconds,
    }
    RESULTS.write_text(json.dumps({"meta": meta, "results": rows}, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
