"""The critic's calibration at every evaluation (issue 21 §2: "record it at every
evaluation as a curve, so that overestimation is seen as it starts"): what an evaluation
visited, the per-experiment figures against the single-checkpoint measurement of
``diagnostics.critic_calibration`` (one experiment at a time, through its own view), and
the curve over HTTP and in the CSV."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
from conftest import TWIN_CURRICULUM  # tests/ is on sys.path (rootdir conftest)
from fastapi.testclient import TestClient

from flexrl_app.main import create_app
from flexrl_app.settings import Settings
from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.config import ExperimentConfig
from flexrl_core.diagnostics import Visits, critic_calibration, evaluation_calibration
from flexrl_core.evaluation import evaluate
from flexrl_core.tasks import make_task

SMALL = dict(actor_hidden=8, critic_hidden=8, critic_column_hidden=8, batch_size=8, device="cpu")
STARTS, T = 3, 40  # γ = 0.9: H = 29 steps left, so t = 0 .. 11 of each episode count


def agent_and_task(gamma: float = 0.9, experiments: int = 2):
    cfg = ExperimentConfig(
        task="twin_pendulums", experiments=experiments, episodes=4, episode_steps=T,
        curriculum=TWIN_CURRICULUM, gamma=gamma, **SMALL,
    )  # fmt: skip
    agent = DDPGAgent(cfg, device=torch.device("cpu"))
    agent.set_stage(1)
    return agent, make_task("twin_pendulums", experiments * STARTS)


def starts(experiments: int) -> list[np.random.Generator]:
    return [np.random.default_rng(100 + i) for i in range(experiments * STARTS)]


def test_an_evaluation_records_what_it_visited():
    agent, task = agent_and_task()
    plain = evaluate(agent, task, starts(2), T)
    result = evaluate(agent, task, starts(2), T, record=True)
    v = result.visits
    assert plain.visits is None and v is not None
    assert v.states.shape == (2, STARTS, T + 1, 6) and v.actions.shape == (2, STARTS, T, 2)
    np.testing.assert_array_equal(result.returns, plain.returns)  # recording changes nothing
    np.testing.assert_allclose(v.rewards.sum(axis=-1), result.returns, rtol=1e-12)
    mask = agent.stage_masks(1)[0]
    first = agent.act(v.states[:, :, 0] * mask)  # the policy's action on the first state
    np.testing.assert_array_equal(v.actions[:, :, 0], first)


def test_each_experiments_figures_are_the_checkpoint_measurement_of_that_experiment():
    """Experiments have their own initial weights, so a mix-up of experiments, starts or
    steps in the batched pass changes the figures."""
    agent, task = agent_and_task()
    v = evaluate(agent, task, starts(2), T, record=True).visits
    ratios, pearsons = evaluation_calibration(agent, v)
    assert len(ratios) == len(pearsons) == 2
    assert ratios[0] != pytest.approx(ratios[1])
    for e in range(2):
        alone = Visits(e, 1, tuple(range(STARTS)), v.states[e], v.actions[e], v.rewards[e])
        c = critic_calibration(agent, alone, "drop", max_points=0)
        assert c.states == STARTS * (T - 29 + 1)
        assert ratios[e] == pytest.approx(c.ratio, rel=1e-6)
        assert pearsons[e] == pytest.approx(c.pearson, rel=1e-6, abs=1e-9)


def test_episodes_shorter_than_the_discount_horizon_give_none():
    agent, task = agent_and_task(gamma=0.99)  # H = 299 > 40 steps
    v = evaluate(agent, task, starts(2), T, record=True).visits
    assert evaluation_calibration(agent, v) == ([None, None], [None, None])


# -- the curve, over HTTP ----------------------------------------------------------------
def test_the_eval_curve_carries_the_calibration_of_every_evaluation(tmp_path):
    config = dict(
        task="twin_pendulums", experiments=2, episodes=4, episode_steps=T, eval_starts=2,
        eval_interval=2, gamma=0.9, curriculum=TWIN_CURRICULUM, **SMALL,
    )  # fmt: skip
    settings = Settings(data_dir=tmp_path, viewer_port=None, trusted_hosts=None)
    with TestClient(create_app(settings)) as c:
        run_id = c.post("/api/runs", json={"config": config}).json()["id"]
        deadline = time.monotonic() + 120
        while c.get(f"/api/runs/{run_id}").json()["status"] != "finished":
            assert time.monotonic() < deadline
            time.sleep(0.05)
        points = c.get(f"/api/runs/{run_id}/metrics").json()["points"]
        assert [p["episode"] for p in points] == [1, 3]
        for p in points:
            assert p["q_ratio"]["mean"] is not None and p["q_pearson"]["mean"] is not None
            assert -1.0 <= p["q_pearson"]["min"] <= p["q_pearson"]["max"] <= 1.0
        train = c.get(f"/api/runs/{run_id}/metrics", params={"kind": "train"}).json()
        assert all(p["q_ratio"] is None for p in train["points"])  # evaluations only
        csv = c.get(f"/api/runs/{run_id}/metrics.csv").text.splitlines()
        header = csv[0].split(",")
        column = header.index("q_ratio_mean")
        assert float(csv[1].split(",")[column]) == pytest.approx(points[0]["q_ratio"]["mean"])
