"""Is MLAC's learned process model right where the swing-up needs it? (issue 25 §6)

The thesis's MLAC (Example 2.5, Alg. 8) swings the pendulum up; ours settles at 61-63°
from the bottom with full torque one way. MLAC's actor follows
γ ∇_x V(s')ᵀ ∇_a M(s, a) (``flexrl_core/agents/mlac.py``): a model whose action derivative
∇_a M is wrong where the pendulum swings would explain an actor that pushes one way.

This trains ``pendulum-mlac`` (Table A-5; ``--experiments`` seeds, ``--episodes``
episodes) and then compares, over the states the agent visits (its last training episodes
with exploration, and its greedy episode from rest, the evaluation), the model's
one-step prediction M(s, a) with the true RK4 step of ``flexrl_core/tasks/pendulum.py``:

- the prediction error of θ' and ω' against the error of predicting "no change" (s' = s);
- the action derivative ∂ω'/∂a (what the actor's step uses; ∂θ'/∂a is ~100× smaller):
  the model's (analytic, from the RBF features) against the true one (finite
  difference of RK4), its sign agreement and their ratio;
- the actor's step γ ∇_x V(s')ᵀ ∇_a M with the model's ∇_a M against the same step with the
  true ∇_a s' (sign agreement), and the share of the step that comes from the θ' term (a
  model whose ∂θ'/∂a is spurious, times V's steep slope in θ, could dominate it);
- both per region: near the bottom (|θ| > 150°), the settled band (90°-150° from upright,
  where the policy sits), and the swing region (|θ| < 90°).

Changes nothing in the agent: a measurement. Writes ``docs/reproduction/mlac-model.json``.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/mlac_model.py [--episodes 1500]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from flexrl_core.agents.mlac import MLACLearners
from flexrl_core.presets import preset
from flexrl_core.resources import cpu_model
from flexrl_core.tasks.pendulum import Pendulum
from flexrl_core.trainers.mlac import MLACTrainer

U_MAX = 5.0  # N·m: the task's torque limit; the agent's action a ∈ [−1, 1] is u / U_MAX


def true_step(states: np.ndarray, u: np.ndarray) -> np.ndarray:
    """RK4 next states (N, 2) of the task itself from ``states`` (N, 2) under torques u (N,)."""
    task = Pendulum(len(states), observe="angle")
    task._state = states.astype(np.float64).copy()
    return task.step(u[:, None]).observation


def model_step(L: MLACLearners, e: int, states: np.ndarray, a: np.ndarray) -> tuple[Any, Any]:
    """Experiment ``e``'s model: next states (N, 2) in task units and ∂s'/∂a (N, 2)."""
    phi, _ = L.features(states)
    phi_sa, dphi_sa = L.model_features(phi, a)
    pred = (phi_sa @ L.model[e]) * L.scale
    dpred = (dphi_sa @ L.model[e]) * L.scale
    return pred, dpred


def wrap(x: np.ndarray) -> np.ndarray:
    return (x + np.pi) % (2 * np.pi) - np.pi


def compare(L: MLACLearners, e: int, states: np.ndarray, a: np.ndarray) -> dict[str, Any]:
    pred, dpred = model_step(L, e, states, a)
    true = true_step(states, a * U_MAX)
    h = 1e-3
    d_true = (true_step(states, (a + h) * U_MAX) - true_step(states, (a - h) * U_MAX)) / (2 * h)
    d_true[:, 0] = wrap(d_true[:, 0] * 2 * h) / (2 * h)
    err_theta = np.abs(wrap(pred[:, 0] - true[:, 0]))
    err_omega = np.abs(pred[:, 1] - true[:, 1])
    still_theta = np.abs(wrap(states[:, 0] - true[:, 0]))
    still_omega = np.abs(states[:, 1] - true[:, 1])
    theta_deg = np.degrees(np.abs(states[:, 0]))
    regions = {
        "bottom (|θ| > 150°)": theta_deg > 150,
        "settled band (90°..150°)": (theta_deg >= 90) & (theta_deg <= 150),
        "swing (|θ| < 90°)": theta_deg < 90,
        "all": np.ones(len(states), dtype=bool),
    }
    # the actor's step (mlac.py): γ ∇_x V(s')ᵀ ∇_a M(s, a), in scaled units, with the
    # model's ∇_a M against the same step with the true ∇_a s'
    _, dphi2 = L.features(true)
    dv_dx = dphi2 @ L.critic[e]  # (N, 2) w.r.t. the scaled next state
    dm_model = dpred / L.scale
    dm_true = d_true / L.scale
    theta_term, omega_term = dv_dx[:, 0] * dm_model[:, 0], dv_dx[:, 1] * dm_model[:, 1]
    step_model = theta_term + omega_term
    step_true = (dv_dx * dm_true).sum(1)
    out: dict[str, Any] = {}
    for name, m in regions.items():
        if not m.any():
            out[name] = {"states": 0}
            continue
        sign = np.sign(dpred[m, 1]) == np.sign(d_true[m, 1])
        out[name] = {
            "states": int(m.sum()),
            "rms_error_theta_rad": float(np.sqrt((err_theta[m] ** 2).mean())),
            "rms_error_omega_rad_s": float(np.sqrt((err_omega[m] ** 2).mean())),
            "rms_no_change_theta_rad": float(np.sqrt((still_theta[m] ** 2).mean())),
            "rms_no_change_omega_rad_s": float(np.sqrt((still_omega[m] ** 2).mean())),
            "true_domega_da_mean": float(d_true[m, 1].mean()),
            "model_domega_da_mean": float(dpred[m, 1].mean()),
            "model_domega_da_p10_p90": [
                float(np.percentile(dpred[m, 1], 10)),
                float(np.percentile(dpred[m, 1], 90)),
            ],
            "sign_agreement_domega_da": float(sign.mean()),
            "true_dtheta_da_mean": float(d_true[m, 0].mean()),
            "model_dtheta_da_mean": float(dpred[m, 0].mean()),
            "model_dtheta_da_p10_p90": [
                float(np.percentile(dpred[m, 0], 10)),
                float(np.percentile(dpred[m, 0], 90)),
            ],
            "actor_step_theta_share": float(
                np.abs(theta_term[m]).mean()
                / (np.abs(theta_term[m]).mean() + np.abs(omega_term[m]).mean() + 1e-30)
            ),
            "actor_step_sign_agreement_with_true_model": float(
                (np.sign(step_model[m]) == np.sign(step_true[m])).mean()
            ),
            "actor_step_positive_share_model": float((step_model[m] > 0).mean()),
            "actor_step_positive_share_true": float((step_true[m] > 0).mean()),
        }
    return out


def visited(trainer: MLACTrainer, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """States and behaviour actions (E, N, 2), (E, N) of ``episodes`` more training episodes
    (learning on, as in training) plus the greedy episode from rest."""
    E = trainer.config.experiments
    L, u_max = trainer.learners, trainer.agent.u_max
    states, actions = [], []
    for _ in range(episodes):
        sigma = trainer.exploration(trainer.episode)
        obs = trainer.task.reset(trainer.env_rngs)
        L.begin_episode()
        for _t in range(trainer.steps):
            a = trainer._actions(
                obs, sigma, np.stack([g.standard_normal() for g in trainer.explore_rngs]), 1
            )
            nxt, reward, _ = trainer.task.step((a * u_max)[:, None])
            L.update(obs, a, reward, nxt)
            states.append(obs.copy())
            actions.append(a.copy())
            obs = nxt
        trainer.episode += 1
    rest = Pendulum(E, observe="angle", start="rest")
    obs = rest.reset([np.random.default_rng(0)] * E)
    for _t in range(trainer.steps):
        a = trainer._actions(obs, 0.0, np.zeros(E), 1)
        states.append(obs.copy())
        actions.append(a.copy())
        obs = rest.step((a * u_max)[:, None]).observation
    return np.stack(states, axis=1), np.stack(actions, axis=1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--experiments", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=1500)
    ap.add_argument("--out", default="docs/reproduction/mlac-model.json")
    args = ap.parse_args()
    config = preset("pendulum-mlac").with_overrides(
        experiments=args.experiments, episodes=args.episodes + 20, eval_interval=10**6
    )
    trainer = MLACTrainer(config)
    t0 = time.perf_counter()
    for _ in range(args.episodes):
        trainer.run_episode()
        trainer.episode += 1
    train_s = time.perf_counter() - t0
    states, actions = visited(trainer, 5)
    L = trainer.learners
    per_seed = []
    for e in range(args.experiments):
        s, a = states[e], actions[e]
        rest_theta = np.degrees(np.abs(s[-trainer.steps :, 0]))
        per_seed.append(
            {
                "greedy_from_rest_final_angle_from_bottom_deg": float(180 - rest_theta[-1]),
                "greedy_from_rest_max_angle_from_bottom_deg": float(180 - rest_theta.min()),
                "visited": compare(L, e, s, a),
                # the whole (θ, ω) square the actor's features cover, at a = 0
                "grid": compare(L, e, *_grid()),
            }
        )
        print(json.dumps(per_seed[-1]["visited"]["all"]), flush=True)
    out = {
        "cpu": cpu_model(),
        "preset": "pendulum-mlac",
        "experiments": args.experiments,
        "episodes_trained": args.episodes,
        "train_wall_s": train_s,
        "true_domega_da_note": "∂ω'/∂a of one RK4 step: dt·U_MAX/(m l²) = 0.05·5 = 0.25 rad/s "
        "per unit of normalised action, less a little friction",
        "per_seed": per_seed,
        "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")


def _grid() -> tuple[np.ndarray, np.ndarray]:
    th, om = np.meshgrid(np.linspace(-np.pi, np.pi, 37), np.linspace(-8, 8, 33))
    states = np.stack([th.ravel(), om.ravel()], axis=1)
    return states, np.zeros(len(states))


if __name__ == "__main__":
    main()
