"""It learns: normal DDPG swings up and balances the thesis's pendulum (Example 2.6).

A real training run, not a timed test. Threshold: from the pendulum's random starts a
swing-up-and-balance policy scores 175-190 per 200-step episode (1 per step once at rest
upright); a passive, constant-torque or spinning policy scores 20-60. We ask that at least
three of five seeds reach 140 after 15 episodes and that they improved by more than 50 on
their first evaluation (after 3 episodes, when they still score 40-75).

Settings are thesis-like (Table 4's three hidden layers, leaky ReLU, one actor column per
action, batch, τ, γ, OU noise) except, to fit a CI budget, the learning rates (1e-3 instead
of 1e-4: at 1e-4 it takes well over 60 episodes, measured; thesis Example 2.6 reports about
60 with its own, unstated, reward) and the layers' width: 32 actor / 64 critic units
instead of 100 / 200. The claim, that DDPG as implemented here learns the swing-up, is not
about the width (Table 4's widths learn in tests/test_reacher_learning.py, Table A-6's 400
in tests/test_pendulum_a6_learns.py), and the narrow nets learn faster: with Table 4's
widths 3 of 6 seeds balanced at 30 episodes and 5 of 6 at 40 (this test ran 40, 113 s on
a 2-core AVX2 EPYC); with these, measured for issue 23 on that machine (seeds 1-8,
torch_threads 1), the evaluations at episodes 3 / 9 / 12 / 15 were
  seed    1      2      3      4      5      6      7      8
  ep 3   48.4   71.7   73.2   59.4   42.4   54.3   59.7   43.8
  ep 9   83.4  174.4  178.8  101.7  153.1  134.2  152.5  156.5
  ep 12 146.1  174.3  184.5  187.9  179.0  179.5  145.6  180.6
  ep 15 178.4  185.1  183.2  180.3  181.9  179.6  177.5  181.9
so every seed is there three episodes before the end (5 of 8 at episode 9). The first
evaluation comes after 3 episodes, not 5: by episode 5 the narrow nets have half learned
(seed 3 scored 138 there) and "improved by 50" would measure the wrong thing. With the
actor frozen (actor_lr 1e-12) seeds 1-5 end at 28.5, 42.8, 32.3, 40.7, 43.7: none passes.
"""

import numpy as np
import pytest

from flexrl_core.config import ExperimentConfig
from flexrl_core.runs import train

BALANCED = 140.0


SWING_UP = ExperimentConfig(  # tests/test_precision.py trains it in bf16 too
    task="pendulum",
    experiments=5,
    seed=1,
    episodes=15,
    actor_lr=1e-3,
    critic_lr=1e-3,
    actor_hidden=32,  # Table 4: 100 (see the module docstring)
    critic_hidden=64,  # Table 4: 200
    eval_interval=3,
    eval_starts=10,
    torch_threads=1,
)


def assert_swings_up(config: ExperimentConfig) -> None:
    result = train(config)
    assert result.status == "finished"
    first = np.array(result.evaluations[0].returns)
    final = np.array(result.final_evaluation().returns)
    learned = final >= BALANCED
    assert learned.sum() >= 3, f"final evaluation returns {final.round(1)}"
    assert np.all(final[learned] > first[learned] + 50)


@pytest.mark.slow
def test_ddpg_learns_pendulum_swing_up():
    assert_swings_up(SWING_UP)
