"""Ornstein–Uhlenbeck exploration noise, one process per learner (thesis Table 4).

``x_{t+1} = x_t + θ (μ − x_t) + σ ε_t`` with ε ~ N(0, 1) (the discrete form of the DDPG
paper, dt = 1), added to the actor's tanh output in normalised action units [-1, 1].
The process is reset to μ at the start of every episode. Each learner's normal draws for a
whole episode come from its own generator in one call, so the per-step cost is one array
slice, and the noise of learner p does not depend on how many learners run beside it.

σ may be one number (Table 4: 0.3 everywhere) or one per action, set between episodes with
:meth:`OUNoise.set_sigma`; :func:`scheduled_sigma` gives the per-action σ of issue 15's
"lower noise on actions already learned" (thesis §9, ch. 11).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


class OUNoise:
    def __init__(
        self,
        P: int,
        n_actions: int,
        rngs: list[np.random.Generator],
        *,
        mu: float,
        sigma: float,
        theta: float,
    ) -> None:
        if len(rngs) != P:
            raise ValueError(f"need one noise generator per learner ({P}), got {len(rngs)}")
        self.P, self.n_actions, self.rngs = P, n_actions, rngs
        self.mu, self.theta = mu, theta
        self.sigma: float | np.ndarray = sigma  # a number, or (A,) one σ per action
        self._x = np.full((P, n_actions), mu)
        self._eps = np.zeros((P, 0, n_actions))
        self._t = 0

    def reset(self, steps: int) -> None:
        """Start a new episode of ``steps`` control steps."""
        self._x = np.full((self.P, self.n_actions), self.mu)
        self._eps = np.stack([rng.standard_normal((steps, self.n_actions)) for rng in self.rngs])
        self._t = 0

    def set_sigma(self, sigma: float | np.ndarray) -> None:
        """σ from the next step on: a number, or (A,) one per action (the same for every
        learner, so batching changes nothing)."""
        if not isinstance(sigma, float):
            sigma = np.asarray(sigma, dtype=np.float64)
            if sigma.shape != (self.n_actions,):
                raise ValueError(
                    f"sigma must be a number or ({self.n_actions},), got {sigma.shape}"
                )
        self.sigma = sigma

    def sample(self) -> np.ndarray:
        """The next noise value, (P, A)."""
        if self._t >= self._eps.shape[1]:
            raise RuntimeError("OU noise used past the episode length given to reset()")
        self._x = self._x + self.theta * (self.mu - self._x) + self.sigma * self._eps[:, self._t]
        self._t += 1
        return self._x


def scheduled_sigma(
    sigmas: Sequence[Sequence[float]],
    action_groups: np.ndarray,
    stage: int,
    episodes_in_stage: int,
    *,
    start_sigma: float,
    schedule: str,
    decay_episodes: int,
) -> np.ndarray:
    """σ per action, (A,), ``episodes_in_stage`` episodes after ``stage`` began.

    ``sigmas[k][g]`` is the σ that actions of group g (the stage that opens them) move to
    in stage k. They start from the previous stage's target (``start_sigma`` in stage 0) and
    get there at once (``constant``), linearly over ``decay_episodes`` (``linear``), or as
    ``target + (start - target)·exp(-t / decay_episodes)`` (``exponential``). An action
    never opened (group -1) keeps ``start_sigma``; it is masked anyway."""
    groups = np.asarray(action_groups)
    out = np.full(groups.shape, float(start_sigma))
    t = max(int(episodes_in_stage), 0)
    if schedule == "constant":
        w = 1.0
    elif schedule == "linear":
        w = min(t / decay_episodes, 1.0)
    elif schedule == "exponential":
        w = 1.0 - math.exp(-t / decay_episodes)
    else:
        raise ValueError(
            f"unknown noise schedule {schedule!r}; use constant, linear or exponential"
        )
    for a, g in enumerate(groups):
        if g < 0:
            continue
        target = float(sigmas[stage][g])
        start = float(sigmas[stage - 1][g]) if stage > 0 else float(start_sigma)
        out[a] = start + (target - start) * w
    return out
