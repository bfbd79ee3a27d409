"""Coupling index and critic calibration (issue 21 §1, §2): against hand-set networks
whose answers are known (an action that reads one group only, a critic that is a known
function, a critic that outputs exactly the Monte-Carlo return), against closed forms
of the discounted return, and over HTTP (404 / 409 / 422, and the library's numbers)."""

from __future__ import annotations

import math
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
from flexrl_core.diagnostics import (
    Visits,
    calibration_stats,
    coupling_index,
    critic_calibration,
    discounted_returns,
    state_groups,
    tail_horizon,
    visit,
)
from flexrl_core.inspection import rollout_for
from flexrl_core.runs import load_agent

SMALL = dict(
    actor_hidden=8,
    critic_hidden=8,
    critic_column_hidden=8,
    batch_size=8,
    device="cpu",
)
# twin pendulums: p1/cos p1/sin p2/cos p2/sin p1/ang_vel p2/ang_vel; actions p1, p2 torque
P1_VEL, P1_COS, P2_COS, P2_SIN = 4, 0, 2, 3


def twin_agent(gamma: float = 0.99, experiments: int = 2) -> DDPGAgent:
    cfg = ExperimentConfig(
        task="twin_pendulums", experiments=experiments, episodes=4, episode_steps=20,
        curriculum=TWIN_CURRICULUM, gamma=gamma, **SMALL,
    )  # fmt: skip
    return DDPGAgent(cfg, device=torch.device("cpu"))


@torch.no_grad()
def wire(net, learner: int, paths: list[tuple[int, int, int, float]], n_layers: int) -> None:
    """Zero learner ``learner``'s weights of a ColumnMLP, then route input ``i`` through
    hidden unit ``out`` of column ``c`` (identity between the ``n_layers`` hidden layers)
    to output slot ``out`` with first-layer weight ``w``: paths of (c, i, out, w). Inputs
    of one output meet in one unit: out = g(Σ w_i s_i), g piecewise linear."""
    for w in net.weights:
        w[learner].zero_()
    for b in net.biases:
        b[learner].zero_()
    for c, i, out, w in paths:
        u = out
        net.weights[0][learner, c, i, u] = w
        for layer in range(1, n_layers):
            net.weights[layer][learner, c, u, u] = 1.0
        net.weights[n_layers][learner, c, u, out] = 1.0


def random_states(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, 6)).astype(np.float32)


# -- coupling: the actor ----------------------------------------------------------------
def test_an_action_that_reads_one_group_couples_to_that_group_only():
    """Action 0 reads p1/cos and p1/ang_vel (group 0, sub-task p1), action 1 reads p2/sin
    (group 1): after the row normalisation its own group's cell is 1, the other 0."""
    agent = twin_agent()
    agent.set_stage(1)  # everything open
    net = agent.learners.actor.net  # one column per action: column a drives slot 0
    wire(net, 1, [(0, P1_COS, 0, 0.5), (0, P1_VEL, 0, 0.5), (1, P2_SIN, 0, 1.0)], 3)
    states = random_states(300)
    for by in ("curriculum", "subtasks"):
        c = coupling_index(agent, 1, states, by)
        assert c.groups == (["stage 0", "stage 1"] if by == "curriculum" else ["p1", "p2"])
        np.testing.assert_array_equal(c.matrix, [[1.0, 0.0], [0.0, 1.0]])
    entries = coupling_index(agent, 1, states, "entries")
    assert entries.groups[P1_COS] == "p1/cos"
    expected = np.zeros((2, 6))
    expected[0, [P1_COS, P1_VEL]] = 0.5  # equal weights: equal derivatives
    expected[1, P2_SIN] = 1.0
    np.testing.assert_allclose(entries.matrix, expected, rtol=1e-6, atol=0)


def test_a_closed_entry_counts_zero_by_construction():
    """Stage 0 does not observe p2/cos nor control p2: action 0's weight from p2/cos does
    not count (the mask zeroes its input), and action 1's row is 0 and marked closed."""
    agent = twin_agent()
    agent.set_stage(0)
    wire(agent.learners.actor.net, 0, [(0, P1_VEL, 0, 1.0), (0, P2_COS, 0, 3.0)], 3)
    c = coupling_index(agent, 0, random_states(200))
    assert c.open_actions == [True, False]
    np.testing.assert_array_equal(c.matrix, [[1.0, 0.0], [0.0, 0.0]])
    assert c.raw[1].sum() == 0.0


def test_actor_coupling_equals_finite_differences_of_the_agents_own_actions():
    """The raw cells against central differences of ``DDPGAgent.act`` (numpy, task units
    divided by the action scale): autograd on the batched networks is the derivative."""
    agent = twin_agent()
    agent.set_stage(1)
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for w in agent.learners.actor.net.weights:
            w.copy_(torch.randn(w.shape, generator=gen) * 0.4)
    states = random_states(64, seed=1)
    c = coupling_index(agent, 1, states, "entries")
    scale = float(agent.spec.action_high[0])  # symmetric bounds: normalised x scale
    eps = 1e-3  # small against the kinks, large against float32 rounding
    fd = np.zeros((2, 6))
    batch = np.zeros((2, len(states), 6), np.float32)
    for i in range(6):
        up, down = states.copy(), states.copy()
        up[:, i] += eps
        down[:, i] -= eps
        batch[1] = up
        a_up = agent.act(batch)[1]
        batch[1] = down
        a_down = agent.act(batch)[1]
        fd[:, i] = np.abs((a_up - a_down) / (2 * eps) / scale).mean(axis=0)
    np.testing.assert_allclose(c.raw, fd, rtol=0.03, atol=1e-4)


# -- coupling: the critic ---------------------------------------------------------------
def test_a_critic_of_known_cross_terms_couples_each_action_to_its_own_state():
    """Q = (1 − α³)(|a0 − s4| + |a1 − s3|) (two hidden units per term, identity through the
    leaky layers), π = 0: the secant slope in a_j over ±h is −(1 − α³) s/h where |s| < h,
    so every state with |s| < h adds (1 − α³)/h to cell (j, group of s) and nothing else."""
    agent = twin_agent()
    agent.set_stage(1)
    for w in agent.learners.actor.net.weights:  # π(s) = tanh(0) = 0
        w.data.zero_()
    S = 6
    critic = agent.learners.critic.net
    with torch.no_grad():
        for w in critic.weights:
            w[1].zero_()
        for b in critic.biases:
            b[1].zero_()
        pairs = [(0, P1_VEL), (1, P1_VEL), (2, P2_SIN), (3, P2_SIN)]
        for u, s in pairs:
            sign = 1.0 if u % 2 == 0 else -1.0
            a = S + (0 if u < 2 else 1)
            critic.weights[0][1, 0, a, u] = sign
            critic.weights[0][1, 0, s, u] = -sign
            for layer in (1, 2):
                critic.weights[layer][1, 0, u, u] = 1.0
            critic.weights[3][1, 0, u, 0] = 1.0
    states = random_states(100, seed=2) * 3
    h = 0.1
    near = np.random.default_rng(5).uniform(-0.9 * h, 0.9 * h, size=(100, 2))
    states[:50, P1_VEL] = near[:50, 0]  # half the states near each kink
    states[50:, P2_SIN] = near[50:, 1]
    states[:50, P2_SIN] = 5.0
    states[50:, P1_VEL] = 5.0
    c = coupling_index(agent, 1, states, "curriculum", "critic", action_step=h)
    np.testing.assert_array_equal(c.matrix, [[1.0, 0.0], [0.0, 1.0]])
    alpha = agent.config.leaky_slope
    np.testing.assert_allclose(np.diag(c.raw), 0.5 * (1 - alpha**3) / h, rtol=1e-4)


def test_groups_name_every_state_entry_once():
    agent = twin_agent()
    for by in ("curriculum", "subtasks", "entries"):
        members = sorted(i for _, idx in state_groups(agent, by) for i in idx)
        assert members == list(range(6))
    pendulum = DDPGAgent(ExperimentConfig(task="pendulum", experiments=1, **SMALL))
    with pytest.raises(ValueError, match="no sub-tasks"):
        state_groups(pendulum, "subtasks")


# -- calibration ------------------------------------------------------------------------
def test_discounted_returns_equal_their_closed_forms():
    gamma, T = 0.9, 40
    r = np.random.default_rng(0).normal(size=(3, T))
    explicit = np.array([[sum(gamma ** (k - t) * r[n, k] for k in range(t, T)) for t in range(T)]
                         for n in range(3)])  # fmt: skip
    np.testing.assert_allclose(discounted_returns(r, gamma), explicit, rtol=1e-12)
    const = discounted_returns(np.full((1, T), 2.0), gamma)[0]
    t = np.arange(T)
    np.testing.assert_allclose(const, 2.0 * (1 - gamma ** (T - t)) / (1 - gamma), rtol=1e-12)
    tail = discounted_returns(np.full((1, T), 2.0), gamma, np.array([20.0]))[0]
    np.testing.assert_allclose(tail, 20.0, rtol=1e-12)  # r / (1 − γ) bootstraps to itself
    for g, tol in ((0.99, 0.05), (0.9, 0.05), (0.5, 0.25)):
        H = tail_horizon(g, tol)
        assert g**H <= tol < g ** (H - 1)
    assert tail_horizon(0.99, 0.05) == 299


def constant_critic(agent: DDPGAgent, learner: int, value: float) -> None:
    with torch.no_grad():
        for w in agent.learners.critic.net.weights:
            w[learner].zero_()
        for b in agent.learners.critic.net.biases:
            b[learner].zero_()
        agent.learners.critic.net.biases[-1][learner] = value


def fake_visits(agent: DDPGAgent, experiment: int, rewards: np.ndarray, states=None) -> Visits:
    n, T = rewards.shape
    if states is None:
        states = np.random.default_rng(1).normal(size=(n, T + 1, 6))
    return Visits(experiment, agent.stage, tuple(range(n)), states, np.zeros((n, T, 2)), rewards)


def test_a_critic_at_r_over_one_minus_gamma_against_a_constant_reward():
    """Constant reward r: G_t = r(1 − γ^(T−t))/(1 − γ). With Q ≡ r/(1 − γ), ``drop`` keeps
    t ≤ T − H and finds mean(Q − G) = r/(1 − γ) · mean γ^(T−t) over those; ``bootstrap``
    fills the tail with Q(s_T) and finds Q = G exactly."""
    gamma, r, T = 0.9, 0.5, 60
    agent = twin_agent(gamma)
    agent.set_stage(1)
    value = r / (1 - gamma)
    constant_critic(agent, 1, value)
    visits = fake_visits(agent, 1, np.full((2, T), r))
    drop = critic_calibration(agent, visits, "drop", tail_tol=0.05)
    H = 29  # ceil(log 0.05 / log 0.9)
    assert drop.horizon == H
    kept = np.arange(T - H + 1)  # T − t ≥ H
    assert drop.states == 2 * len(kept)
    assert drop.bias == pytest.approx(value * np.mean(gamma ** (T - kept)), rel=1e-5)
    g = r * (1 - gamma ** (T - kept)) / (1 - gamma)
    assert drop.ratio == pytest.approx(value / g.mean(), rel=1e-5)
    assert drop.pearson is None  # Q is constant
    boot = critic_calibration(agent, visits, "bootstrap")
    assert boot.states == 2 * T
    assert boot.bias == pytest.approx(0.0, abs=1e-5) and boot.ratio == pytest.approx(1.0)
    assert set(drop.points[:, 1].astype(int)) <= set(kept.tolist())


def test_a_critic_that_outputs_the_monte_carlo_return_is_calibrated():
    """Q(s) = s4 (one unit, identity through the layers, s4 > 0) and visits whose s4 is
    the true return, the tail bootstrapped from s_T's own value: Pearson 1, bias 0."""
    gamma, T = 0.95, 30
    agent = twin_agent(gamma)
    agent.set_stage(1)
    wire(agent.learners.critic.net, 0, [(0, P1_VEL, 0, 1.0)], 3)
    rewards = np.random.default_rng(2).uniform(0.1, 1.0, size=(3, T))
    v_last = np.array([4.0, 6.0, 8.0])
    t, k = np.arange(T)[:, None], np.arange(T)[None, :]
    weights = np.where(k >= t, gamma ** (k - t).astype(float), 0.0)  # (t, k): γ^(k−t), k ≥ t
    explicit = rewards @ weights.T + gamma ** (T - np.arange(T)) * v_last[:, None]  # (3, T)
    states = np.random.default_rng(3).normal(size=(3, T + 1, 6))
    states[:, :T, P1_VEL] = explicit
    states[:, T, P1_VEL] = v_last
    c = critic_calibration(agent, fake_visits(agent, 0, rewards, states), "bootstrap", max_points=7)
    assert c.pearson == pytest.approx(1.0, abs=1e-6)
    assert c.bias == pytest.approx(0.0, abs=1e-4) and c.ratio == pytest.approx(1.0, rel=1e-5)
    assert c.points.shape == (7, 4)
    i, t = c.points[:, 0].astype(int), c.points[:, 1].astype(int)
    np.testing.assert_allclose(c.points[:, 2], explicit[i, t], rtol=1e-5)  # Q
    np.testing.assert_allclose(c.points[:, 3], explicit[i, t], rtol=1e-12)  # G


def test_calibration_stats_of_known_pairs():
    g = np.arange(10.0)
    assert calibration_stats(2 * g + 1, g) == pytest.approx(
        (1.0, 10.0 / 4.5, 5.5, math.sqrt(np.mean((g + 1) ** 2)))
    )
    assert calibration_stats(np.zeros(0), np.zeros(0)) == (None, None, None, None)


def test_batched_visits_are_the_rollout_views_episodes():
    agent = twin_agent()
    agent.set_stage(1)
    v = visit(agent, 1, [0, 4], steps=15)
    for k, seed in enumerate((0, 4)):
        r = rollout_for(agent, 1, seed, 15)
        np.testing.assert_allclose(v.states[k], r.states, atol=1e-5)
        np.testing.assert_allclose(v.rewards[k], r.rewards, atol=1e-5)


# -- over HTTP --------------------------------------------------------------------------
TWIN_RUN = dict(task="twin_pendulums", experiments=2, episodes=4, episode_steps=20,
                eval_starts=2, eval_interval=2, curriculum=TWIN_CURRICULUM, **SMALL)  # fmt: skip
DQN_RUN = dict(task="pendulum", algorithm="dqn", experiments=1, episodes=2, episode_steps=10,
               eval_starts=1, eval_interval=1, batch_size=8, device="cpu")  # fmt: skip


def _finished(c: TestClient, config: dict) -> dict:
    r = c.post("/api/runs", json={"config": config})
    assert r.status_code == 201, r.text
    deadline = time.monotonic() + 120
    while (run := c.get(f"/api/runs/{r.json()['id']}").json())["status"] != "finished":
        assert run["status"] in ("queued", "running") and time.monotonic() < deadline, run
        time.sleep(0.05)
    return run


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    data = tmp_path_factory.mktemp("coupling-data")
    settings = Settings(data_dir=data, viewer_port=None, trusted_hosts=None)
    with TestClient(create_app(settings)) as c:
        yield c, _finished(c, TWIN_RUN), _finished(c, DQN_RUN), data


def test_coupling_over_http_is_the_librarys_on_the_checkpoints_rollouts(runs):
    client, twin, _, data = runs
    base = f"/api/runs/{twin['id']}/checkpoints"
    r = client.get(f"{base}/latest/coupling", params={"experiment": 1, "starts": 2})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["groups"] == ["stage 0", "stage 1"] and body["stage"] == 1
    assert body["seeds"] == [0, 1] and body["states"] == 2 * 21
    agent = load_agent(data, twin["id"], "latest", device="cpu")
    states = visit(agent, 1, [0, 1]).states.reshape(-1, 6)
    np.testing.assert_allclose(body["index"], coupling_index(agent, 1, states).matrix, atol=1e-6)
    for row, is_open in zip(body["index"], body["open_actions"], strict=True):
        assert sum(row) == pytest.approx(1.0) or sum(row) == 0.0
        assert is_open
    critic = client.get(f"{base}/stage-0-end/coupling",
                        params={"network": "critic", "groups": "entries"}).json()  # fmt: skip
    assert critic["stage"] == 0 and critic["open_actions"] == [True, False]
    assert critic["index"][1] == [0.0] * 6  # p2's torque is closed in stage 0
    assert critic["groups"][P2_COS] == "p2/cos" and critic["index"][0][P2_COS] == 0.0


def test_calibration_over_http_drops_short_episodes_and_bootstraps_on_request(runs):
    client, twin, _, data = runs
    url = f"/api/runs/{twin['id']}/checkpoints/latest/calibration"
    drop = client.get(url).json()
    assert drop["states"] == 0 and drop["horizon"] == 299 and drop["pearson"] is None
    assert "tail=bootstrap" in drop["note"] and drop["points"] == []
    boot = client.get(url, params={"tail": "bootstrap", "max_points": 25, "experiment": 1})
    assert boot.status_code == 200, boot.text
    b = boot.json()
    assert b["states"] == 3 * 20 and len(b["points"]) == 25 and b["steps"] == 20
    agent = load_agent(data, twin["id"], "latest", device="cpu")
    lib = critic_calibration(agent, visit(agent, 1, [0, 1, 2]), "bootstrap")
    assert b["bias"] == pytest.approx(lib.bias, rel=1e-5, abs=1e-6)
    assert b["mean_q"] == pytest.approx(lib.mean_q, rel=1e-5, abs=1e-6)


def test_inspection_errors_name_what_is_wrong(runs):
    client, twin, dqn, _ = runs
    base = f"/api/runs/{twin['id']}/checkpoints"
    for view in ("coupling", "calibration"):
        assert client.get(f"/api/runs/nope/checkpoints/latest/{view}").status_code == 404
        assert client.get(f"{base}/stage-9-end/{view}").status_code == 404
        missing = client.get(f"{base}/latest/{view}", params={"experiment": 2})
        assert missing.status_code == 404 and "no experiment 2" in missing.json()["detail"]
        assert client.get(f"{base}/latest/{view}", params={"starts": 0}).status_code == 422
        ch2 = client.get(f"/api/runs/{dqn['id']}/checkpoints/latest/{view}")
        assert ch2.status_code == 409 and "'dqn'" in ch2.json()["detail"]
    for param, value in (("groups", "carts"), ("network", "value"), ("weighting", "x")):
        bad = client.get(f"{base}/latest/coupling", params={param: value})
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", param]
    bad = client.get(f"{base}/latest/calibration", params={"tail": "cut"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "tail"]


def test_openapi_documents_the_inspection_views(runs):
    paths = runs[0].get("/openapi.json").json()["paths"]
    for view in ("coupling", "calibration"):
        get = paths[f"/api/runs/{{run_id}}/checkpoints/{{tag}}/{view}"]["get"]
        assert {"200", "404", "409", "422"} <= set(get["responses"])


def test_the_coupling_curve_is_each_checkpoints_own_index_and_is_cached(runs):
    """Issue 21 §1, the curve over checkpoints: one entry per stored checkpoint, oldest
    first, each equal to that checkpoint's own /coupling; asked again, served from the
    cache (nothing recomputed); errors as for one checkpoint."""
    client, twin, dqn, _ = runs
    params = {"experiment": 1, "starts": 2}
    r = client.get(f"/api/runs/{twin['id']}/coupling", params=params)
    assert r.status_code == 200, r.text
    body = r.json()
    tags = [c["tag"] for c in client.get(f"/api/runs/{twin['id']}/checkpoints").json()]
    assert [c["tag"] for c in body["checkpoints"]] == tags and len(tags) >= 2
    episodes = [c["episode"] for c in body["checkpoints"]]
    assert episodes == sorted(episodes)
    for c, k in zip(body["checkpoints"], body["coupling"], strict=True):
        one = client.get(f"/api/runs/{twin['id']}/checkpoints/{c['tag']}/coupling", params=params)
        assert k["checkpoint"] == c["tag"] and k["stage"] == c["stage"]
        np.testing.assert_allclose(k["index"], one.json()["index"], atol=1e-9)
    again = client.get(f"/api/runs/{twin['id']}/coupling", params=params).json()
    assert again["coupling"] == body["coupling"] and again["ms"] < 50  # cached
    assert (
        client.get(f"/api/runs/{twin['id']}/coupling", params={"experiment": 2}).status_code == 404
    )
    assert client.get(f"/api/runs/{dqn['id']}/coupling").status_code == 409
    assert client.get("/api/runs/nope/coupling").status_code == 404
