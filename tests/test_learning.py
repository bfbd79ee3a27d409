"""It learns: normal DDPG swings up and balances the thesis's pendulum (Example 2.6).

A real training run, not a timed test. Threshold: from the pendulum's random starts a
swing-up-and-balance policy scores 175-190 per 200-step episode (1 per step once at rest
upright); a passive, constant-torque or spinning policy scores 20-60. We ask that at least
two of three seeds reach 140 and that they improved on their first evaluation.

Settings are thesis-like (Table 4 networks, batch, τ, γ, OU noise) except the learning
rates, 1e-3 instead of 1e-4, so that it fits a CI budget: at 1e-4 it takes well over 60
episodes (measured; thesis Example 2.6 reports about 60 with its own, unstated, reward).
"""

import numpy as np
import pytest

from flexrl_core.config import ExperimentConfig
from flexrl_core.runs import train

BALANCED = 140.0


@pytest.mark.slow
def test_ddpg_learns_pendulum_swing_up():
    config = ExperimentConfig(
        task="pendulum",
        experiments=3,
        seed=1,
        episodes=30,
        actor_lr=1e-3,
        critic_lr=1e-3,
        eval_interval=5,
        eval_starts=10,
    )
    result = train(config)
    assert result.status == "finished"
    first = np.array(result.evaluations[0].returns)
    final = np.array(result.final_evaluation().returns)
    learned = final >= BALANCED
    assert learned.sum() >= 2, f"final evaluation returns {final.round(1)}"
    assert np.all(final[learned] > first[learned] + 50)
