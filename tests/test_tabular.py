"""Chapter 2's tabular learners on the maze (thesis Examples 2.1-2.3, Tables A-1..A-3)."""

from __future__ import annotations

import numpy as np
import pytest
from test_maze import optimal_return

from flexrl_core import preset, train
from flexrl_core.agents.tabular import TabularLearners
from flexrl_core.config import ExperimentConfig
from flexrl_core.events import Evaluation
from flexrl_core.presets import episodes_to_epsilon
from flexrl_core.runs import load_agent
from flexrl_core.tasks.maze import maze_layout


def greedy_start_returns(agent, steps: int = 100) -> np.ndarray:
    """Undiscounted return of each experiment's greedy policy from the blue square."""
    from flexrl_core.tasks import make_task

    task = make_task("maze", agent.E, start="fixed")
    obs = task.reset([np.random.default_rng(0)] * agent.E)
    total = np.zeros(agent.E)
    for _ in range(steps):
        a = agent.act(obs[:, None])[:, 0]
        r = task.step(a)
        total += r.reward
        obs = r.observation
    return total


def test_thesis_budgets_are_the_episodes_until_epsilon_is_0_1() -> None:
    assert episodes_to_epsilon(0.9996) == 5756
    assert episodes_to_epsilon(0.999) == 2302
    assert episodes_to_epsilon(0.996) == 575
    assert 0.9996**5756 <= 0.1 < 0.9996**5755


class OptimalEverywhere:
    """A stop signal for ``train``: set once a greedy evaluation from the blue square
    gives every experiment the optimal return; records the episode."""

    def __init__(self, best: float) -> None:
        self.best, self.episode = best, None

    def __call__(self, event) -> None:
        if isinstance(event, Evaluation) and min(event.returns) >= self.best:
            self.episode = event.episode if self.episode is None else self.episode

    def is_set(self) -> bool:
        return self.episode is not None


FIRST_OPTIMAL: dict[str, int] = {}


@pytest.mark.parametrize(
    "name", ["maze-sarsa-lambda", "maze-q-learning", "maze-sarsa", "maze-monte-carlo"]
)
def test_each_learner_finds_the_optimal_path_within_the_thesis_budget(name: str) -> None:
    """Greedy evaluation every 50 episodes (one start: the greedy policy from the blue
    square is deterministic up to ties); the run stops once all 3 seeds are optimal."""
    config = preset(name)
    budget = config.episodes
    best = optimal_return()
    probe = OptimalEverywhere(best)
    config = config.with_overrides(
        experiments=3, eval_policy="greedy", eval_starts=1, eval_interval=50
    )
    result = train(config, on_event=probe, stop=probe)
    assert probe.episode is not None and probe.episode < budget, f"not optimal in {budget}"
    np.testing.assert_array_equal(greedy_start_returns(result.agent), best)
    FIRST_OPTIMAL[name] = probe.episode


def test_sarsa_lambda_is_the_fastest_as_section_2_4_7_concludes() -> None:
    """Thesis §2-4-7: "the SARSA(λ) algorithm converged the fastest to the optimal
    policy" (of Monte Carlo, SARSA and SARSA(λ)), on the episodes the test above took."""
    if len(FIRST_OPTIMAL) < 4:
        pytest.skip("needs the four runs of the test above")
    lam = FIRST_OPTIMAL["maze-sarsa-lambda"]
    assert lam < FIRST_OPTIMAL["maze-sarsa"] and lam < FIRST_OPTIMAL["maze-monte-carlo"]


def test_thesis_evaluation_at_the_final_epsilon_stays_below_the_optimum() -> None:
    """Fig. 2-14's caption: "the return never reaches the optimal return since the
    stochastic policy is evaluated up until ϵ is equal to 0.1", while the greedy policy
    is optimal by then."""
    config = preset("maze-sarsa-lambda").with_overrides(experiments=3)
    result = train(config.with_overrides(eval_interval=config.episodes))
    best = optimal_return()
    np.testing.assert_array_equal(greedy_start_returns(result.agent), best)
    final = result.final_evaluation()
    assert final is not None and final.episode == config.episodes - 1
    assert 0.0 < max(final.returns) < best


def batched_equals_one_at_a_time(algorithm: str) -> None:
    base = preset(f"maze-{algorithm.replace('_', '-')}").with_overrides(
        episodes=30, eval_interval=10
    )
    together = train(base.with_overrides(experiments=3, seed=4)).agent.learners.q
    for e in range(3):
        alone = train(base.with_overrides(experiments=1, seed=4 + e)).agent.learners.q
        np.testing.assert_array_equal(together[e], alone[0])


@pytest.mark.parametrize("algorithm", ["monte_carlo", "sarsa", "sarsa_lambda", "q_learning"])
def test_experiments_are_independent(algorithm: str) -> None:
    """E experiments in one array equal E one-experiment runs (seed + e)."""
    batched_equals_one_at_a_time(algorithm)


def learners(algorithm: str, **kw) -> TabularLearners:
    return TabularLearners(ExperimentConfig(task="maze", algorithm=algorithm, **kw))


def test_sarsa_and_q_learning_updates_are_the_formulas() -> None:
    s, a, s2, a2 = np.array([3]), np.array([1]), np.array([4]), np.array([2])
    r, no = np.array([-1.0]), np.array([False])
    for kind in ("sarsa", "q_learning"):
        L = learners(kind, gamma=0.9, alpha=0.5)
        L.q[0, 4] = [1.0, 2.0, 3.0, 10.0]
        L.q[0, 3, 1] = 4.0
        L.td_update(s, a, r, s2, a2, no, np.array([True]))
        nxt = 3.0 if kind == "sarsa" else 10.0
        assert L.q[0, 3, 1] == pytest.approx(4.0 + 0.5 * (-1.0 + 0.9 * nxt - 4.0))
    L = learners("sarsa", gamma=0.9, alpha=0.5)
    L.q[0, 4] = 7.0
    L.td_update(s, a, np.array([100.0]), s2, a2, np.array([True]), np.array([True]))
    assert L.q[0, 3, 1] == pytest.approx(50.0)  # terminal: no bootstrap


def test_sarsa_lambda_traces_carry_the_error_back() -> None:
    L = learners("sarsa_lambda", gamma=0.5, alpha=1.0, trace_lambda=0.5)
    yes, no = np.array([True]), np.array([False])
    L.begin_episode()
    L.td_update(
        np.array([0]), np.array([0]), np.array([0.0]), np.array([1]), np.array([0]), no, yes
    )
    L.td_update(
        np.array([1]), np.array([0]), np.array([8.0]), np.array([2]), np.array([0]), yes, yes
    )
    assert L.q[0, 1, 0] == pytest.approx(8.0)
    assert L.q[0, 0, 0] == pytest.approx(8.0 * 0.25)  # trace λγ = 0.25 a step back


def test_first_visit_monte_carlo_averages_first_visit_returns() -> None:
    L = learners("monte_carlo", gamma=1.0)
    # one episode visiting (s0, a0) twice: first-visit return counts once
    states = np.array([[0], [1], [0], [2]])
    actions = np.zeros((4, 1), dtype=int)
    rewards = np.array([[-1.0], [-1.0], [-1.0], [100.0]])
    L.monte_carlo_update(states, actions, rewards, np.ones((4, 1), dtype=bool))
    assert L.q[0, 0, 0] == 97.0 and L.visits[0, 0, 0] == 1
    L.monte_carlo_update(states[3:], actions[3:], np.array([[0.0]]), np.ones((1, 1), bool))
    L.monte_carlo_update(states[:1], actions[:1], np.array([[-3.0]]), np.ones((1, 1), bool))
    assert L.q[0, 0, 0] == pytest.approx((97.0 - 3.0) / 2)


def test_a_maze_run_is_stored_resumed_bit_for_bit_and_loaded(tmp_path) -> None:
    """No replay memory to lose: a cancelled tabular run resumed from its checkpoint ends
    with exactly the table of an uninterrupted run."""
    config = preset("maze-sarsa").with_overrides(experiments=2, episodes=40, eval_interval=20)
    whole = train(config)

    class StopAt20:
        def __init__(self) -> None:
            self.done = 0

        def __call__(self, event) -> None:
            self.done += type(event).__name__ == "EpisodeEnd"

        def is_set(self) -> bool:
            return self.done >= 20

    stop = StopAt20()
    first = train(config, data_dir=tmp_path, on_event=stop, stop=stop)
    assert first.status == "cancelled" and first.episodes == 20
    resumed = train(None, data_dir=tmp_path, run_id=first.run_id)
    assert resumed.status == "finished" and resumed.episodes == 40
    agent = load_agent(tmp_path, first.run_id)
    np.testing.assert_array_equal(agent.learners.q, whole.agent.learners.q)
    np.testing.assert_array_equal(agent.tables().shape, (2, *maze_layout().walls.shape, 4))


def test_tabular_learners_refuse_continuous_tasks_and_ddpg_the_maze() -> None:
    with pytest.raises(ValueError, match="algorithm 'sarsa'"):
        ExperimentConfig(task="pendulum", algorithm="sarsa")
    with pytest.raises(ValueError, match="algorithm 'ddpg'"):
        ExperimentConfig(task="maze")
    with pytest.raises(ValueError, match="curriculum"):
        ExperimentConfig(task="maze", algorithm="sarsa", curriculum=[{"start_episode": 0}])
