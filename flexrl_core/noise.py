"""Ornstein–Uhlenbeck exploration noise, one process per learner (thesis Table 4).

``x_{t+1} = x_t + θ (μ − x_t) + σ ε_t`` with ε ~ N(0, 1) (the discrete form of the DDPG
paper, dt = 1), added to the actor's tanh output in normalised action units [-1, 1].
The process is reset to μ at the start of every episode. Each learner's normal draws for a
whole episode come from its own generator in one call, so the per-step cost is one array
slice, and the noise of learner p does not depend on how many learners run beside it.
"""

from __future__ import annotations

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
        self.mu, self.sigma, self.theta = mu, sigma, theta
        self._x = np.full((P, n_actions), mu)
        self._eps = np.zeros((P, 0, n_actions))
        self._t = 0

    def reset(self, steps: int) -> None:
        """Start a new episode of ``steps`` control steps."""
        self._x = np.full((self.P, self.n_actions), self.mu)
        self._eps = np.stack([rng.standard_normal((steps, self.n_actions)) for rng in self.rngs])
        self._t = 0

    def sample(self) -> np.ndarray:
        """The next noise value, (P, A)."""
        if self._t >= self._eps.shape[1]:
            raise RuntimeError("OU noise used past the episode length given to reset()")
        self._x = self._x + self.theta * (self.mu - self._x) + self.sigma * self._eps[:, self._t]
        self._t += 1
        return self._x
