"""It learns: DDPG as Table A-6 sets it (preset ``pendulum-ddpg-a6``) swings the (θ, θ̇)
pendulum up from rest and balances it (Example 2.6). A file of its own so that
``--dist loadfile`` can run it beside the other learning runs."""

from __future__ import annotations

import pytest
from test_pendulum import upright_share_from_rest  # tests/ is on sys.path

from flexrl_core import preset, train
from flexrl_core.agents.ddpg import DDPGAgent


@pytest.mark.slow
def test_ddpg_a6_swings_up_and_balances_from_rest_within_30_episodes() -> None:
    """Example 2.6: "after about 60 episodes the agent has found a policy that swings the
    pendulum up and keeps it balanced". With Table A-6's learning rates read as swapped
    (actor 1e-4, critic 1e-3; see presets.py) every seed balances from rest by episode 30:
    re-measured for issue 23 with these settings, shares upright 1.0, 0.97 and 1.0 against
    the 0.9 asked (40 episodes before; 30 costs a quarter less). As printed, one seed of
    three never swings up. 10 s episodes here (the preset's are 15 s) to halve the test's
    cost. Not fewer episodes, nor narrower nets (the networks are what Table A-6 sets):
    re-measured at 25 episodes (issue 23, 2-core AVX2 EPYC, seeds 0-4), shares 1.0, 1.0,
    0.5, 1.0, 0.61; at 20, 1.0, 0.48, 0.41, 1.0, 0.13. Before training no seed is ever
    upright, which is also what a learner that never moves its actor (actor_lr 0) would be
    asserted on."""
    config = preset("pendulum-ddpg-a6").with_overrides(
        experiments=3, episodes=30, episode_steps=200, eval_interval=30, eval_starts=2,
        torch_threads=1,
    )  # fmt: skip
    assert (upright_share_from_rest(DDPGAgent(config), 200) == 0).all()
    share = upright_share_from_rest(train(config).agent, 200)
    assert (share >= 0.9).all(), share
