"""Actor and critic surfaces (thesis §9-1, Figs. 5-1, 5-4): reference checks against the
agent's own ``act`` / ``q_value`` on the same grid, invariants, and the errors a user sees."""

import re

import mujoco
import numpy as np
import pytest
import torch

from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.config import ExperimentConfig
from flexrl_core.inspection import (
    DEFAULT_SPAN,
    action_scales,
    actor_surface,
    critic_surface,
    entry_range,
    experiment_view,
    q_bounds,
    rollout_for,
    rollout_ranges,
)
from flexrl_core.tasks import task_spec
from flexrl_core.trainers.ddpg import AGENTS

SMALL = dict(actor_hidden=16, critic_hidden=24, critic_column_hidden=12, batch_size=16)


def twin_agent(curriculum, stage=1, E=3, **kw):
    """Twin pendulums with random (non-zero) weights everywhere, so every input matters."""
    config = ExperimentConfig(
        task="twin_pendulums", curriculum=curriculum, episodes=4, experiments=E, **SMALL, **kw
    )
    agent = DDPGAgent(config, device=torch.device("cpu"))
    gen = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for module in (agent.learners.actor, agent.learners.critic):
            for p in module.parameters():
                p.add_(torch.randn(p.shape, generator=gen) * 0.3)
    agent.set_stage(stage)
    return agent


def grid_states(agent, e, x, y, xs, ys, fixed=None):
    """(E, ny*nx, S) states with experiment e's rows over the grid, the rest zero."""
    spec = agent.spec
    S = spec.n_observations
    base = np.zeros(S)
    for name, v in (fixed or {}).items():
        base[spec.observation_names.index(name)] = v
    X, Y = np.meshgrid(xs, ys)  # (ny, nx)
    states = np.zeros((agent.E, X.size, S), np.float32)
    states[e] = base
    states[e, :, spec.observation_names.index(x)] = X.ravel()
    states[e, :, spec.observation_names.index(y)] = Y.ravel()
    return states


@pytest.mark.parametrize("critic", ["single", "multi_column", "progressive"])
def test_actor_surface_equals_agent_act_on_the_grid(twin_curriculum, critic):
    agent = twin_agent(twin_curriculum, critic=critic)
    fixed = {"p1/ang_vel": 0.7, "p2/cos": -0.3}
    s = actor_surface(
        agent,
        2,
        "p1/cos",
        "p1/sin",
        "p2/torque",
        fixed=fixed,
        grid=(9, 7),
        x_range=(-1, 1),
        y_range=(-0.5, 1),
    )
    assert s.z.shape == (7, 9) and s.x_values.shape == (9,) and s.y_values.shape == (7,)
    np.testing.assert_allclose(s.x_values, np.linspace(-1, 1, 9))
    np.testing.assert_allclose(s.y_values, np.linspace(-0.5, 1, 7))
    states = grid_states(agent, 2, "p1/cos", "p1/sin", s.x_values, s.y_values, fixed)
    want = agent.act(states)[2, :, 1].reshape(7, 9)
    np.testing.assert_allclose(s.z, want, rtol=1e-5, atol=1e-5)
    assert np.ptp(s.z) > 1e-3  # a surface that could fail: it is not flat
    assert s.kind == "actor" and s.z_name == "p2/torque" and s.experiment == 2 and s.stage == 1
    assert s.fixed == {"p2/cos": -0.3, "p2/sin": 0.0, "p1/ang_vel": 0.7, "p2/ang_vel": 0.0}


def test_critic_surface_of_the_policy_equals_q_of_its_own_action(twin_curriculum):
    agent = twin_agent(twin_curriculum)
    s = critic_surface(agent, 1, "p1/sin", "p1/ang_vel", grid=11, fixed_states={"p2/sin": 0.4})
    states = grid_states(agent, 1, "p1/sin", "p1/ang_vel", s.x_values, s.y_values, {"p2/sin": 0.4})
    want = agent.q_value(states, agent.act(states))[1].reshape(11, 11)
    np.testing.assert_allclose(s.z, want, rtol=1e-5, atol=1e-5)
    assert s.z_name == "Q(s, π(s))" and s.kind == "critic"


def test_critic_surface_with_chosen_actions(twin_curriculum):
    agent = twin_agent(twin_curriculum)
    chosen = {"p1/torque": 2.5, "p2/torque": -1.0}
    s = critic_surface(
        agent,
        0,
        "p1/cos",
        "p2/cos",
        action=["p1/torque", "p2/torque"],
        fixed_actions=chosen,
        grid=6,
    )
    states = grid_states(agent, 0, "p1/cos", "p2/cos", s.x_values, s.y_values)
    actions = np.zeros((agent.E, states.shape[1], 2), np.float32)
    actions[0] = [2.5, -1.0]
    np.testing.assert_allclose(s.z, agent.q_value(states, actions)[0].reshape(6, 6), atol=1e-5)
    assert s.z_name == "Q(s, a)"
    assert s.fixed["p1/torque"] == 2.5 and s.fixed["p2/torque"] == -1.0
    # one action held, the other from the policy
    s2 = critic_surface(
        agent, 0, "p1/cos", "p2/cos", action="p2/torque", fixed_actions={"p2/torque": -1.0}, grid=6
    )
    mixed = agent.act(states)
    mixed[0, :, 1] = -1.0
    np.testing.assert_allclose(s2.z, agent.q_value(states, mixed)[0].reshape(6, 6), atol=1e-5)
    assert "p1/torque = π(s)" in s2.z_name


def test_critic_surface_over_an_action_axis(twin_curriculum):
    agent = twin_agent(twin_curriculum)
    s = critic_surface(agent, 2, "p1/sin", "p1/torque", grid=5)
    assert s.y_values[0] == -5.0 and s.y_values[-1] == 5.0  # the action's bounds
    states = grid_states(agent, 2, "p1/sin", "p1/cos", s.x_values, np.zeros(5))
    states[2, :, 0] = 0.0  # p1/cos stays at its default 0; y is the action
    actions = agent.act(states)
    actions[2, :, 0] = np.repeat(s.y_values, 5)
    np.testing.assert_allclose(s.z, agent.q_value(states, actions)[2].reshape(5, 5), atol=1e-5)


@pytest.mark.parametrize(
    "learner",
    [
        dict(algorithm="decentralized"),
        # issue 39 §3: decentralized TD3 and SAC, their Q the sub-agents' min(Q1, Q2) summed
        dict(algorithm="td3", td3={"decentralized": True}),
        dict(algorithm="sac", sac={"decentralized": True}),
    ],
    ids=["ddpg", "td3", "sac"],
)
def test_decentralized_agent_surfaces(learner):
    config = ExperimentConfig(task="twin_pendulums", episodes=2, experiments=2, **learner, **SMALL)
    agent = AGENTS[config.algorithm](config, device=torch.device("cpu"))
    with torch.no_grad():
        for module in agent.learners.inspected_modules().values():  # and TD3's, SAC's twin
            for p in module.parameters():
                p.add_(torch.randn_like(p) * 0.3)
    s = actor_surface(agent, 1, "p1/cos", "p2/cos", "p2/torque", grid=7)
    states = grid_states(agent, 1, "p1/cos", "p2/cos", s.x_values, s.y_values)
    np.testing.assert_allclose(s.z, agent.act(states)[1, :, 1].reshape(7, 7), atol=1e-5)
    q = critic_surface(agent, 1, "p1/cos", "p2/cos", grid=7)
    want = agent.q_value(states, agent.act(states))[1].reshape(7, 7)
    np.testing.assert_allclose(q.z, want, rtol=1e-5, atol=1e-5)


def test_one_batched_call_per_surface(twin_curriculum, monkeypatch):
    """The grid is the batch axis: one ``act`` for the actor, act + q_value for Q(s, π(s))."""
    agent = twin_agent(twin_curriculum)
    calls = []
    act, q_value = DDPGAgent.act, DDPGAgent.q_value
    monkeypatch.setattr(
        DDPGAgent, "act", lambda self, s: calls.append(("act", s.shape)) or act(self, s)
    )
    monkeypatch.setattr(
        DDPGAgent, "q_value", lambda self, s, a: calls.append(("q", s.shape)) or q_value(self, s, a)
    )
    actor_surface(agent, 0, "p1/cos", "p1/sin", "p1/torque", grid=41)
    assert calls == [("act", (1, 41 * 41, 6))]  # one experiment, the whole grid
    calls.clear()
    critic_surface(agent, 0, "p1/cos", "p1/sin", grid=41)
    assert calls == [("act", (1, 1681, 6)), ("q", (1, 1681, 6))]


def test_masked_axis_is_flat_and_reported(twin_curriculum):
    """In stage 0 the twin's pole 2 is unobserved: its policy cannot depend on p2/cos."""
    agent = twin_agent(twin_curriculum, stage=0)
    s = actor_surface(agent, 0, "p1/cos", "p2/cos", "p1/torque", grid=9)
    assert s.unobserved == ("p2/cos",) and s.stage == 0
    np.testing.assert_array_equal(s.z, np.broadcast_to(s.z[:1], s.z.shape))  # flat along y
    assert np.ptp(s.z[0]) > 1e-3  # but not along the observed x
    # and moving a masked fixed entry changes nothing, moving an observed one does
    a = actor_surface(agent, 0, "p1/cos", "p1/sin", "p1/torque", grid=5)
    b = actor_surface(agent, 0, "p1/cos", "p1/sin", "p1/torque", fixed={"p2/sin": 3.0}, grid=5)
    c = actor_surface(agent, 0, "p1/cos", "p1/sin", "p1/torque", fixed={"p1/ang_vel": 3}, grid=5)
    np.testing.assert_array_equal(a.z, b.z)
    assert not np.allclose(a.z, c.z)


def test_experiment_view_follows_the_agent(twin_curriculum):
    agent = twin_agent(twin_curriculum)
    s = np.random.default_rng(0).normal(size=(1, 20, 6)).astype(np.float32)
    full = np.zeros((3, 20, 6), np.float32)
    full[1] = s[0]
    views: dict = {}  # the caller keeps the views (no module-level cache)
    view = experiment_view(agent, 1, views)
    np.testing.assert_allclose(view.act(s)[0], agent.act(full)[1], atol=1e-6)
    assert experiment_view(agent, 1, views) is view and set(views) == {1}  # kept, reused
    fresh = experiment_view(agent, 1)  # without a holder: built afresh, the same function
    assert fresh is not view
    np.testing.assert_allclose(fresh.act(s)[0], agent.act(full)[1], atol=1e-6)
    with torch.no_grad():  # weights move (training goes on): the view moves with them
        for p in agent.learners.actor.parameters():
            p.mul_(1.5)
    view = experiment_view(agent, 1, views)
    np.testing.assert_allclose(view.act(s)[0], agent.act(full)[1], atol=1e-6)
    agent.set_stage(0)
    assert experiment_view(agent, 1, views).stage == 0
    np.testing.assert_allclose(
        experiment_view(agent, 1, views).act(s)[0], agent.act(full)[1], atol=1e-6
    )


def test_default_ranges():
    spec = task_spec("two_cartpoles")
    assert entry_range(spec, "cart1/pole_cos") == (-1.0, 1.0)  # bounded
    assert entry_range(spec, "cart2/x") == (-DEFAULT_SPAN, DEFAULT_SPAN)  # unbounded
    assert entry_range(spec, "cart1/force") == (-1.0, 1.0)  # an action: its bounds
    states = np.zeros((5, spec.n_observations))
    states[:, spec.observation_names.index("cart1/pole_ang_vel")] = [-9, -1, 0, 3, 11]
    lo, hi = entry_range(spec, "cart1/pole_ang_vel", states)
    assert lo == pytest.approx(-11.0) and hi == pytest.approx(13.0)  # span + 10 %
    assert entry_range(spec, "cart1/x", states) == (-DEFAULT_SPAN, DEFAULT_SPAN)
    # the default surface axes use them
    agent = DDPGAgent(
        ExperimentConfig(task="two_cartpoles", episodes=1, **SMALL), torch.device("cpu")
    )
    s = actor_surface(agent, 0, "cart1/x", "cart1/pole_sin", "cart1/force", grid=3)
    assert list(s.x_values) == [-2.0, 0.0, 2.0] and list(s.y_values) == [-1.0, 0.0, 1.0]


def pendulum_agent(E=2):
    config = ExperimentConfig(task="pendulum", episodes=1, experiments=E, **SMALL)
    agent = DDPGAgent(config, device=torch.device("cpu"))
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for module in (agent.learners.actor, agent.learners.critic):
            for p in module.parameters():
                p.add_(torch.randn(p.shape, generator=gen) * 0.3)
    return agent


def test_a_declared_angle_is_one_axis_setting_its_cos_and_sin():
    """Issue 13 item 4: the pendulum declares pole/angle = (pole/cos, pole/sin); an axis
    over it sets both, so the grid holds only states the pole can be in."""
    agent = pendulum_agent()
    assert agent.spec.angles == {"pole/angle": ("pole/cos", "pole/sin")}
    s = actor_surface(agent, 1, "pole/angle", "pole/ang_vel", "pole/torque", grid=(9, 4))
    assert s.x_values[0] == pytest.approx(-np.pi) and s.x_values[-1] == pytest.approx(np.pi)
    T, V = np.meshgrid(s.x_values, s.y_values)
    states = np.zeros((2, T.size, 3), np.float32)
    states[1] = np.stack([np.cos(T.ravel()), np.sin(T.ravel()), V.ravel()], axis=1)
    want = agent.act(states)[1, :, 0].reshape(T.shape)
    np.testing.assert_allclose(s.z, want, rtol=1e-5, atol=1e-6)
    assert np.ptp(s.z) > 1e-3 and s.fixed == {}  # both of the angle's entries are on the axis
    c = critic_surface(agent, 0, "pole/torque", "pole/angle", grid=5)
    A, T = np.meshgrid(c.x_values, c.y_values)
    states = np.zeros((2, T.size, 3), np.float32)
    states[0, :, 0], states[0, :, 1] = np.cos(T.ravel()), np.sin(T.ravel())
    actions = np.zeros((2, T.size, 1), np.float32)
    actions[0, :, 0] = A.ravel()
    want = agent.q_value(states, actions)[0].reshape(T.shape)
    np.testing.assert_allclose(c.z, want, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="set the same entry"):
        actor_surface(agent, 0, "pole/angle", "pole/sin", "pole/torque")


def test_rollout_ranges_span_the_visited_states_within_the_bounds():
    spec = task_spec("cartpole")
    states = np.zeros((4, spec.n_observations))
    names = list(spec.observation_names)
    states[:, names.index("cart/pole_ang_vel")] = [-40, 3, 10, 0]
    states[:, names.index("cart/pole_cos")] = [-1, 1, 0.5, 0]
    states[:, names.index("cart/x")] = 0.3  # constant: a small span around it
    r = rollout_ranges(spec, states)
    assert r["cart/pole_ang_vel"] == pytest.approx((-45.0, 15.0))  # the span + 10 % each side
    assert r["cart/pole_cos"] == (-1.0, 1.0)  # padded, then held within its bounds
    assert r["cart/x"] == pytest.approx((0.25, 0.35))
    assert r["cart/pole_angle"] == pytest.approx((-np.pi, np.pi))


def test_action_scales_are_the_motors_gears():
    # dm_control's cartpole.xml: <motor joint="slider" gear="10"/>, a slide joint: newtons
    assert action_scales("two_cartpoles") == {
        "cart1/force": (10.0, "N"),
        "cart2/force": (10.0, "N"),
    }
    from flexrl_core.tasks.reacher import Reacher

    assert action_scales("reacher") == {
        "inner/torque": (Reacher._INNER_GEAR, "N·m"),
        "outer/torque": (Reacher._OUTER_GEAR, "N·m"),
    }
    assert action_scales("pendulum") == {"pole/torque": (1.0, "N·m")}  # task units already


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(x="p1/nope"), "x entry 'p1/nope' is not an entry"),
        (dict(y="p9/sin"), "y entry 'p9/sin'"),
        (dict(action="p3/torque"), "action 'p3/torque'"),
        (dict(y="p1/cos"), "x and y are both"),
        (dict(experiment=3), "experiment must be in [0, 3)"),
        (dict(experiment=-1), "experiment must be in [0, 3)"),
        (dict(grid=1), "grid must be"),
        (dict(grid=(41, 41, 2)), "grid must be"),
        (dict(grid=1000), "grid must be"),
        (dict(x_range=(1.0, -1.0)), "x_range must be"),
        (dict(y_range=(0.0, float("inf"))), "y_range must be"),
        (dict(fixed={"p1/speed": 1.0}), "fixed: 'p1/speed' is not one of"),
        (dict(fixed={"p1/ang_vel": float("nan")}), "must be finite"),
        (dict(fixed={"p1/ang_vel": "fast"}), "must be a number"),
    ],
)
def test_actor_surface_errors_name_the_problem(twin_curriculum, kwargs, message):
    agent = twin_agent(twin_curriculum)
    args = dict(experiment=0, x="p1/cos", y="p1/sin", action="p1/torque") | kwargs
    with pytest.raises(ValueError, match=re.escape(message)):
        actor_surface(agent, **args)


def test_critic_surface_errors_name_the_problem(twin_curriculum):
    agent = twin_agent(twin_curriculum)
    with pytest.raises(ValueError, match="follow the policy"):
        critic_surface(agent, 0, "p1/cos", "p1/sin", fixed_actions={"p1/torque": 1.0})
    with pytest.raises(ValueError, match="fixed_actions: 'p1/force'"):
        critic_surface(agent, 0, "p1/cos", "p1/sin", "p1/torque", fixed_actions={"p1/force": 1})
    with pytest.raises(ValueError, match="action 'p1/force'"):
        critic_surface(agent, 0, "p1/cos", "p1/sin", action="p1/force")
    with pytest.raises(ValueError, match="fixed_states: 'p1/torque'"):
        critic_surface(agent, 0, "p1/cos", "p1/sin", fixed_states={"p1/torque": 1})


def test_q_bounds_are_the_discounted_reward_range(twin_curriculum):
    agent = twin_agent(twin_curriculum, gamma=0.9)
    assert q_bounds(agent) == pytest.approx((0.0, 10.0))


def test_rollout_for_uses_the_stage_model():
    """The Reacher's stage-0 arm has one link (thesis Fig. 6): the rollout records that model."""
    config = ExperimentConfig(
        task="reacher",
        episodes=4,
        experiments=2,
        episode_steps=15,
        **SMALL,
        curriculum=[
            {"start_episode": 0, "states": ["inner/*"], "actions": ["inner/*"]},
            {"start_episode": 2},
        ],
    )
    agent = DDPGAgent(config, device=torch.device("cpu"))
    r0 = rollout_for(agent, 1, seed=5)
    m0 = mujoco.MjModel.from_xml_string(r0.model_xml)
    assert r0.stage == 0 and r0.experiment == 1 and m0.nq == 3  # shoulder + target x, y
    assert r0.states.shape == (16, 8) and r0.qpos.shape == (16, 3)
    agent.set_stage(1)
    r1 = rollout_for(agent, 1, seed=5)
    assert mujoco.MjModel.from_xml_string(r1.model_xml).nq == 4  # + wrist
    # an independent oracle: MuJoCo stepped directly on the recorded model from the
    # recorded start (the reacher starts at rest), under the recorded actions, which are
    # the policy's own on the recorded states
    model = mujoco.MjModel.from_xml_string(r1.model_xml)
    data = mujoco.MjData(model)
    data.qpos[:] = r1.qpos[0]
    substeps = round(r1.control_timestep / model.opt.timestep)
    for t in range(len(r1.actions)):
        batch = np.zeros((2, 1, 8), np.float32)
        batch[1, 0] = r1.states[t]
        np.testing.assert_allclose(r1.actions[t], agent.act(batch)[1, 0], atol=1e-6)
        data.ctrl[:] = np.clip(r1.actions[t], -1.0, 1.0)
        for _ in range(substeps):
            mujoco.mj_step(model, data)
        np.testing.assert_allclose(r1.qpos[t + 1], data.qpos, atol=1e-9)
    assert np.ptp(r1.qpos[:, 0]) > 0  # the arm moved: the check is not of a still scene
    with pytest.raises(ValueError, match="experiment"):
        rollout_for(agent, 2, seed=0)
