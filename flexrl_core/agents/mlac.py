"""Model Learning Actor Critic (thesis §2-4-5, Alg. 8, Example 2.5, Table A-5; Grondman
2015) with normalised radial basis functions, for E experiments as arrays.

Features: ``rbf_per_dim`` Gaussians per dimension on a grid over the state scaled to
[−1, 1] (θ / π, θ̇ / ``_OMEGA_MAX``; the action as a ∈ [−1, 1]), normalised to sum to one
(eq. 2-38). Table A-5's width W = 4/11 is read as exp(−((x − c) / W)²) in those scaled
units, where the centres lie 2/11 apart: the thesis does not say which scale W is in.
A normalised product of Gaussians is the product of each dimension's normalised ones, so
φ(s) = φ_θ ⊗ φ_θ̇ and φ(s, a) = φ_θ ⊗ φ_θ̇ ⊗ φ_a.

- critic V(s) = wᵀφ(s), TD(λ) with accumulating traces: z ← λγ z + φ(s), w += α_c δ z;
- actor π(s) = tanh(ϑᵀφ(s)) in normalised units (the thesis's torque limit by a tanh);
- model s' ≈ M(s, a) = W_Mᵀ φ(s, a), w_M += α_M (s' − M(s, a)) φ(s, a) (Alg. 8);
- actor: ϑ += α_a γ ∇_x V(s')ᵀ ∇_a M(s, a) (1 − π(s)²) φ(s).

Departure: Alg. 8's actor step also has ∇_a ρ(s, a), the reward's own gradient; the
reward here is a function of the next state (unknown to the learner, which has no reward
model), so that term is dropped: next to γ∇V it is about (1 − γ) of the signal.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from flexrl_core.config import ExperimentConfig

_OMEGA_MAX = 10.0  # rad/s: the θ̇ scaled to [−1, 1] (swing-ups stay within about ±9)


def _rbf(x: np.ndarray, centres: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Normalised Gaussians of scalars x (...,) at ``centres`` (K,): φ (..., K) and dφ/dx."""
    d = (x[..., None] - centres) / width
    g = np.exp(-(d**2))
    total = g.sum(axis=-1, keepdims=True)
    phi = g / total
    dg = g * (-2.0 * d / width)
    dphi = (dg - phi * dg.sum(axis=-1, keepdims=True)) / total
    return phi, dphi


class MLACLearners:
    def __init__(self, config: ExperimentConfig) -> None:
        spec = config.task_spec()
        if spec.observation_names != ("pole/angle", "pole/ang_vel"):
            raise ValueError(f"MLAC here learns the (θ, θ̇) pendulum, not {spec.name!r}")
        E, K = config.experiments, config.rbf_per_dim
        self.E, self.K = E, K
        self.gamma, self.lam = config.gamma, config.trace_lambda
        self.alpha_actor, self.alpha_critic = config.actor_lr, config.critic_lr
        self.alpha_model = config.model_lr
        self.width = config.rbf_width
        self.centres = np.linspace(-1.0, 1.0, K)
        self.scale = np.array([np.pi, _OMEGA_MAX])
        self.critic = np.zeros((E, K * K))  # w
        self.actor = np.zeros((E, K * K))  # ϑ
        self.model = np.zeros((E, K * K * K, 2))  # W_M: predicts s' / scale
        self.traces = np.zeros((E, K * K))
        self._rows = np.arange(E)

    # -- features -------------------------------------------------------------------------
    def features(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States (..., 2) -> φ(s) (..., K²) and ∂φ/∂x (..., 2, K²) w.r.t. the scaled state."""
        x = s / self.scale
        p0, d0 = _rbf(x[..., 0], self.centres, self.width)
        p1, d1 = _rbf(x[..., 1], self.centres, self.width)
        phi = (p0[..., :, None] * p1[..., None, :]).reshape(*s.shape[:-1], -1)
        dphi = np.stack(
            [
                (d0[..., :, None] * p1[..., None, :]).reshape(*s.shape[:-1], -1),
                (p0[..., :, None] * d1[..., None, :]).reshape(*s.shape[:-1], -1),
            ],
            axis=-2,
        )
        return phi, dphi

    def model_features(self, phi_s: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """φ(s, a) (..., K³) and ∂φ(s, a)/∂a from φ(s) (..., K²) and actions a (...,)."""
        pa, da = _rbf(a, self.centres, self.width)
        phi = (phi_s[..., :, None] * pa[..., None, :]).reshape(*a.shape, -1)
        dphi = (phi_s[..., :, None] * da[..., None, :]).reshape(*a.shape, -1)
        return phi, dphi

    # -- the functions ----------------------------------------------------------------------
    def policy(self, phi_s: np.ndarray) -> np.ndarray:
        """π in normalised units: φ(s) (E, N, K²) -> (E, N)."""
        out: np.ndarray = np.tanh(np.einsum("enk,ek->en", phi_s, self.actor))
        return out

    def value(self, phi_s: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.einsum("enk,ek->en", phi_s, self.critic)
        return out

    def predict(self, phi_sa: np.ndarray) -> np.ndarray:
        """The model's next state, scaled: φ(s, a) (E, N, K³) -> (E, N, 2)."""
        out: np.ndarray = np.einsum("enk,ekd->end", phi_sa, self.model)
        return out

    # -- one step of Alg. 8 ---------------------------------------------------------------
    def begin_episode(self) -> None:
        self.traces[:] = 0.0

    def update(self, s: np.ndarray, a: np.ndarray, r: np.ndarray, s2: np.ndarray) -> np.ndarray:
        """One transition per experiment: s, s2 (E, 2), a (E,) normalised, r (E,).
        Returns the squared TD error (E,)."""
        phi, _ = self.features(s)  # (E, K²)
        phi2, dphi2 = self.features(s2)  # (E, K²), (E, 2, K²)
        delta = r + self.gamma * (phi2 * self.critic).sum(1) - (phi * self.critic).sum(1)
        # actor: γ ∇_x V(s')ᵀ ∇_a M(s, a), through the tanh, along φ(s)
        phi_sa, dphi_sa = self.model_features(phi, a)  # (E, K³) each
        dv_dx = np.einsum("edk,ek->ed", dphi2, self.critic)  # (E, 2) w.r.t. scaled s'
        dm_da = np.einsum("ek,ekd->ed", dphi_sa, self.model)  # (E, 2) scaled s' per a
        pi = np.tanh((phi * self.actor).sum(1))  # (E,)
        grad = self.gamma * (dv_dx * dm_da).sum(1) * (1.0 - pi**2)  # (E,)
        self.actor += self.alpha_actor * grad[:, None] * phi
        # model: toward the observed next state (scaled)
        err = s2 / self.scale - np.einsum("ek,ekd->ed", phi_sa, self.model)  # (E, 2)
        self.model += self.alpha_model * phi_sa[:, :, None] * err[:, None, :]
        # critic: TD(λ), accumulating traces (the thesis's Alg. 8 writes θ_M; it means θ_V)
        self.traces *= self.lam * self.gamma
        self.traces += phi
        self.critic += self.alpha_critic * delta[:, None] * self.traces
        return delta**2  # type: ignore[no-any-return]

    # -- checkpoints ----------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {k: torch.from_numpy(getattr(self, k).copy()) for k in ("critic", "actor", "model")}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for k in ("critic", "actor", "model"):
            value, target = state[k].numpy(), getattr(self, k)
            if value.shape != target.shape:
                raise RuntimeError(f"{k}: shape {value.shape}, expected {target.shape}")
            target[:] = value


class MLACAgent:
    """The experiment-level MLAC agent: ``act`` (π(s) in N·m) and ``q_value`` on (E, N,
    dim) arrays. Q(s, a) is the model's look-ahead γ V(M(s, a)) (Fig. 2-19's Q-values
    "for maximum positive torque"), without the immediate reward the learner does not
    model."""

    def __init__(self, config: ExperimentConfig) -> None:
        self.config = config
        self.spec = config.task_spec()
        self.E = config.experiments
        self.device = torch.device("cpu")
        self.curriculum = config.build_curriculum()
        self.learners = MLACLearners(config)
        self.stage = 0
        self.u_max = float(self.spec.action_high[0])

    def stage_masks(self, stage: int) -> tuple[np.ndarray, np.ndarray]:
        st = self.curriculum.stages[stage]
        return st.state_mask, st.action_mask

    def set_stage(self, stage: int) -> None:
        self.stage = stage

    def experiment_view(self, experiment: int) -> MLACAgent:
        if self.E == 1:
            return self
        config = self.config.with_overrides(experiments=1, seed=self.config.seed + experiment)
        view = MLACAgent(config)
        for k in ("critic", "actor", "model"):
            getattr(view.learners, k)[:] = getattr(self.learners, k)[experiment : experiment + 1]
        return view

    def act(self, states: np.ndarray) -> np.ndarray:
        phi, _ = self.learners.features(self._check(states))
        out: np.ndarray = self.learners.policy(phi)[..., None] * self.u_max
        return out

    def q_value(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        L = self.learners
        phi, _ = L.features(self._check(states))
        a = np.clip(np.asarray(actions, dtype=np.float64)[..., 0] / self.u_max, -1.0, 1.0)
        phi_sa, _ = L.model_features(phi, a)
        s2 = L.predict(phi_sa) * L.scale
        phi2, _ = L.features(s2)
        out: np.ndarray = L.gamma * L.value(phi2)
        return out

    def _check(self, states: np.ndarray) -> np.ndarray:
        arr = np.asarray(states, dtype=np.float64)
        if arr.ndim != 3 or arr.shape[0] != self.E or arr.shape[2] != 2:
            raise ValueError(f"states must be shaped (E={self.E}, N, 2), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError("states contain NaN or inf")
        return arr
