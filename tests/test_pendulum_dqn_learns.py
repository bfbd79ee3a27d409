"""It learns: DQN as Table A-4 sets it (preset ``pendulum-dqn``) swings the (θ, θ̇) pendulum
up from rest and balances it (Example 2.4). A file of its own so that ``--dist loadfile``
can run it beside the other learning runs."""

from __future__ import annotations

import pytest
from test_pendulum import upright_share_from_rest  # tests/ is on sys.path

from flexrl_core import preset, train
from flexrl_core.agents.dqn import DQNAgent


@pytest.mark.slow
def test_dqn_swings_up_and_balances_from_rest_within_30_episodes() -> None:
    """Example 2.4: "after about 100 episodes the agent has found a policy that swings the
    pendulum up and keeps it balanced". With the preset's copy every 100 updates every seed
    balances from rest by episode 30 (measured: all three at 30 and 100); this asserts it at
    30. Not fewer: re-measured at 20 episodes (issue 23), seeds 0 and 2 balance (share 1.0)
    and seed 1 does not yet (share 0.0). On a 2-core AVX2 EPYC (issue 23, seeds 0-5) all
    six balance at 20 and 25 and seed 3 no longer does at 30 (0.61): which seed is late
    depends on the machine's floating point, so the episodes keep their margin. Before
    training no seed is ever upright."""
    config = preset("pendulum-dqn").with_overrides(
        experiments=3, episodes=30, eval_interval=30, eval_starts=2, torch_threads=1
    )
    assert (upright_share_from_rest(DQNAgent(config), 200) == 0).all()
    share = upright_share_from_rest(train(config).agent, 200)
    assert (share >= 0.9).all(), share
