"""Is the critic learning? Short controlled normal-DDPG runs on the Reacher (issue 10).

Trains normal DDPG (3 experiments batched, ``--episodes`` of ``--steps`` steps, Table 4
unless ``--set`` overrides a field), then rolls the deterministic policy out from 30 fixed
starts per experiment and compares the critic with the truth:

* ``q_mean`` / ``mc_mean``: Q(s_t, π(s_t)) against the discounted Monte-Carlo return from
  s_t (t = 0, 5, ..., 45 of each rollout, so at least 200 steps follow: the truncation
  error is under γ^200 of the value), and their correlation per experiment — the returns
  and the statistics are ``flexrl_core.diagnostics``'s, which the dashboard's calibration
  view (``/api/runs/{id}/checkpoints/{tag}/calibration``) also uses;
* ``gap_actions``: the spread of Q over 16 uniform random actions at fixed states, against
  ``spread_states``, the spread of Q(s, π(s)) over states;
* the policy's mean |a|, its fraction of |a| > 0.99 and the joints' mean |velocity|;
* the final return from those starts against the zero-action policy's from the same ones.

Environment variables patch the task for one run (the thesis leaves these open):
``SUB`` control step = SUB × 0.02 s (MuJoCo substeps), ``INNER_GEAR``, ``OUTER_GEAR``,
``INNER_DAMPING``, ``OUTER_DAMPING``, ``DISTANCE_UNIT`` (class attributes of ``Reacher``).
One JSON line per run is appended to ``--out``.

    OMP_NUM_THREADS=1 nice -n 19 .venv/bin/python benchmarks/reacher_critic.py \\
        --episodes 40 --set gamma=0.95 --name g95 --out /work/data/reacher/exp.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from flexrl_core.tasks import reacher as _reacher
from flexrl_core.tasks.mujoco import MujocoBatch

PATCHES = ("SUB", "INNER_GEAR", "OUTER_GEAR", "INNER_DAMPING", "OUTER_DAMPING", "DISTANCE_UNIT")
SUB = int(os.environ.get("SUB", "1"))
for _k in PATCHES[1:]:
    if _k in os.environ:
        setattr(_reacher.Reacher, "_" + _k, float(os.environ[_k]))
_reacher.Reacher.stage_xml.cache_clear()
_batch_init = MujocoBatch.__init__


def _init(self: MujocoBatch, xml: str, n: int, n_substeps: int = 1) -> None:
    _batch_init(self, xml, n, n_substeps=SUB)


MujocoBatch.__init__ = _init  # type: ignore[method-assign]

from flexrl_core.config import ExperimentConfig  # noqa: E402
from flexrl_core.diagnostics import calibration_stats, discounted_returns  # noqa: E402
from flexrl_core.tasks import make_task  # noqa: E402
from flexrl_core.trainers.ddpg import DDPGTrainer  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--steps", type=int, default=250)
    ap.add_argument("--set", action="append", default=[], help="config override key=json")
    ap.add_argument("--name", default="run")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    over = {k: json.loads(v) for k, v in (s.split("=", 1) for s in a.set)}
    cfg = ExperimentConfig(
        task="reacher",
        experiments=3,
        episodes=a.episodes,
        episode_steps=a.steps,
        eval_interval=10,
        eval_starts=20,
        torch_threads=1,
        **over,
    )
    t0 = time.time()
    tr = DDPGTrainer(cfg)
    evals: list[tuple[int, float, float, list[float]]] = []

    def on_event(e: object) -> None:
        if getattr(e, "kind", None) == "evaluation":
            r = e.returns  # type: ignore[attr-defined]
            evals.append((e.episode, float(np.mean(r)), float(np.std(r)), np.round(r, 1).tolist()))  # type: ignore[attr-defined]

    tr.run(on_event)
    wall = time.time() - t0
    N, E, T, g = 30, 3, a.steps, cfg.gamma
    task = make_task("reacher", E * N)
    rngs = [np.random.default_rng([9, i]) for i in range(E * N)]
    task.reset(rngs)
    zero = np.zeros(E * N)
    for _ in range(T):
        zero += task.step(np.zeros((E * N, 2))).reward
    obs = task.reset(rngs)
    S, A, R = [], [], []
    for _ in range(T):
        act = tr.agent.act(obs.reshape(E, N, -1)).reshape(E * N, -1)
        S.append(obs.reshape(E, N, -1))
        A.append(act.reshape(E, N, -1))
        res = task.step(act)
        obs = res.observation
        R.append(res.reward.reshape(E, N))
    St, At, Rt = np.array(S), np.array(A), np.array(R)  # (T, E, N, .)
    G = np.moveaxis(discounted_returns(np.moveaxis(Rt, 0, -1), g), -1, 0)  # (T, E, N)
    ts = list(range(0, 50, 5))
    q = np.array([tr.agent.q_value(St[t], At[t]) for t in ts])  # (10, E, N)
    mc = G[ts]
    rng = np.random.default_rng(0)
    st = St[10]
    q_rand = np.array([tr.agent.q_value(st, rng.uniform(-1, 1, size=(E, N, 2))) for _ in range(16)])
    q_pi = tr.agent.q_value(st, At[10])
    out = {
        "name": a.name,
        "env": {k: os.environ[k] for k in PATCHES if k in os.environ},
        "over": over,
        "episodes": a.episodes,
        "steps": T,
        "wall": wall,
        "evals": evals,
        "final_eval_30": Rt.sum(0).mean(1).round(1).tolist(),
        "zero": float(zero.mean()),
        "q_mean": q.mean(axis=(0, 2)).round(2).tolist(),
        "mc_mean": mc.mean(axis=(0, 2)).round(2).tolist(),
        "q_mc_corr": [calibration_stats(q[:, e], mc[:, e])[0] for e in range(E)],
        "gap_actions": float(q_rand.std(0).mean()),
        "spread_states": float(q_pi.std(1).mean()),
        "q_pi_minus_rand": float((q_pi - q_rand.mean(0)).mean()),
        "mean_abs_action": float(np.abs(At).mean()),
        "frac_sat": float((np.abs(At) > 0.99).mean()),
        "mean_abs_vel": [float(np.abs(St[..., 3]).mean()), float(np.abs(St[..., 7]).mean())],
    }
    print(json.dumps(out))
    with a.out.open("a") as f:
        f.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
