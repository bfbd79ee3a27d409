"""The thesis's pendulum in its (θ, θ̇) form (Example 2.4, Table 2-2) and chapter 2's
learners on it: DQN (Table A-4), DDPG as Table A-6 sets it. Their learning runs (the slow
tests) are tests/test_pendulum_dqn_learns.py and tests/test_pendulum_a6_learns.py: files of
their own, so that ``--dist loadfile`` can give them to different workers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flexrl_core import preset, train
from flexrl_core.agents.dqn import DQNAgent
from flexrl_core.config import ExperimentConfig
from flexrl_core.inspection import actor_surface, critic_surface
from flexrl_core.replay import Batch
from flexrl_core.tasks import make_task, task_spec
from flexrl_core.trainers.ddpg import DDPGTrainer


def rollout(name: str, torques: np.ndarray, seeds: list[int], **kw) -> np.ndarray:
    task = make_task(name, len(seeds), **kw)
    obs = [task.reset([np.random.default_rng(s) for s in seeds])]
    for u in torques:
        obs.append(task.step(np.full((len(seeds), 1), u)).observation)
    return np.array(obs)  # (T + 1, N, S)


def test_theta_form_is_the_same_plant_as_the_cos_sin_form() -> None:
    torques = np.random.default_rng(0).uniform(-5, 5, 80)
    angle = rollout("pendulum_theta", torques, [1, 2])
    trig = rollout("pendulum", torques, [1, 2])
    np.testing.assert_allclose(np.cos(angle[..., 0]), trig[..., 0], atol=1e-12)
    np.testing.assert_allclose(np.sin(angle[..., 0]), trig[..., 1], atol=1e-12)
    np.testing.assert_allclose(angle[..., 1], trig[..., 2], atol=1e-12)
    assert task_spec("pendulum_theta").observation_names == ("pole/angle", "pole/ang_vel")


def test_rk4_at_0_05_s_follows_equations_2_35_and_2_36() -> None:
    """One control step equals a fine integration of eq. 2-35/2-36 (m 1, g 9.8, l 1,
    c 0.1) to RK4's accuracy, and not a plain Euler step."""
    task = make_task("pendulum_theta", 1)
    task.reset([np.random.default_rng(0)])
    task._state[:] = (2.0, -1.5)
    u = 3.0

    def f(x: np.ndarray) -> np.ndarray:
        return np.array([x[1], np.sin(x[0]) * 9.8 + u - 0.1 * x[1]])

    x = np.array([2.0, -1.5])
    for _ in range(5000):  # midpoint steps of 1e-5 s
        x = x + 1e-5 * f(x + 0.5e-5 * f(x))
    got = task.step(np.array([[u]])).observation[0]
    np.testing.assert_allclose(got, x, atol=1e-5)  # RK4: O(dt⁵) a step
    euler = np.array([2.0, -1.5]) + 0.05 * f(np.array([2.0, -1.5]))
    assert np.abs(euler - x).max() > 1e-3


def test_evaluation_starts_at_rest_hanging_down_and_full_torque_cannot_lift_it() -> None:
    """Figs. 2-18, 2-21, 2-24 evaluate "from the initial start position (pendulum in rest
    position)"; u ≤ 5 < m g l = 9.8: constant torque never brings it above horizontal."""
    kw = task_spec("pendulum_theta").evaluation_kwargs
    obs = rollout("pendulum_theta", np.full(200, 5.0), [0, 1, 2], **kw)
    np.testing.assert_array_equal(obs[0], [[-np.pi, 0.0]] * 3)
    assert np.cos(obs[..., 0]).max() < 0.0
    still = rollout("pendulum_theta", np.zeros(50), [0], **kw)
    assert np.abs(np.cos(still[..., 0]) + 1).max() < 1e-12


# -- DQN (Alg. 7, Table A-4) --------------------------------------------------------------
def small_dqn(**kw) -> ExperimentConfig:
    fields = dict(critic_hidden=16, batch_size=8, episode_steps=20, eval_starts=2)
    return preset("pendulum-dqn").with_overrides(**{**fields, **kw})


def test_dqn_target_is_a_copy_renewed_every_10_updates() -> None:
    agent = DQNAgent(small_dqn(experiments=2, target_update_steps=10))  # Table A-4's 10
    L = agent.learners
    g = torch.Generator().manual_seed(0)
    batch = Batch(
        torch.randn(2, 8, 2, generator=g),
        torch.randint(0, 3, (2, 8, 1), generator=g).float(),
        torch.randn(2, 8, generator=g),
        torch.randn(2, 8, 2, generator=g),
        torch.ones(2, 8),
    )
    first = [p.clone() for p in L.target.parameters()]
    for _ in range(9):
        L.update(batch)
    for before, now in zip(first, L.target.parameters(), strict=True):
        assert torch.equal(before, now)  # unchanged for 9 updates
    assert not all(
        torch.equal(a, b) for a, b in zip(L.net.parameters(), L.target.parameters(), strict=True)
    )
    L.update(batch)
    for net, target in zip(L.net.parameters(), L.target.parameters(), strict=True):
        assert torch.equal(net, target)  # the 10th copies


def test_dqn_experiments_are_independent_and_acts_in_three_torques() -> None:
    config = small_dqn(episodes=3, eval_interval=3)
    together = train(config.with_overrides(experiments=2, seed=3)).agent
    states = np.random.default_rng(1).uniform(-3, 3, (1, 30, 2))
    for e in range(2):
        alone = train(config.with_overrides(experiments=1, seed=3 + e)).agent
        np.testing.assert_allclose(
            together.values(np.repeat(states, 2, 0))[e], alone.values(states)[0], atol=1e-5
        )
    assert set(np.unique(together.act(np.repeat(states, 2, 0)))) <= {-5.0, 0.0, 5.0}


def test_dqn_surfaces_over_theta_and_theta_dot() -> None:
    """Figs. 2-16, 2-17: Q of the clockwise torque and the greedy torque over (θ, θ̇)."""
    agent = train(small_dqn(experiments=2, episodes=2, eval_interval=2)).agent
    pi = actor_surface(agent, 1, "pole/angle", "pole/ang_vel", "pole/torque", grid=11)
    assert pi.z.shape == (11, 11) and set(np.unique(pi.z)) <= {-5.0, 0.0, 5.0}
    assert pi.x_values[0] == -np.pi and pi.x_values[-1] == np.pi
    q = critic_surface(
        agent, 1, "pole/angle", "pole/ang_vel", "pole/torque", fixed_actions={"pole/torque": 5}
    )
    states = np.stack(np.meshgrid(q.x_values, q.y_values), axis=-1).reshape(1, -1, 2)
    np.testing.assert_allclose(
        q.z.reshape(-1), agent.values(np.repeat(states, 2, 0))[1, :, 2], rtol=1e-5
    )


def upright_share_from_rest(agent, steps: int) -> np.ndarray:
    """The greedy policy from rest hanging down (the thesis's evaluation start): per
    experiment, the share of the last half of ``steps`` spent upright (cos θ > 0.9, within
    26° of the top)."""
    E = agent.E
    task = make_task("pendulum_theta", E, start="rest")
    obs = task.reset([np.random.default_rng(0)] * E)
    upright = np.zeros((E, steps), dtype=bool)
    for t in range(steps):
        obs = task.step(agent.act(obs[:, None, :])[:, 0]).observation
        upright[:, t] = np.cos(obs[:, 0]) > 0.9
    share: np.ndarray = upright[:, steps // 2 :].mean(axis=1)
    return share


# -- DDPG as Table A-6 sets it -------------------------------------------------------------
def test_ddpg_a6_hard_copies_targets_every_100_updates_and_decays_its_noise() -> None:
    config = preset("pendulum-ddpg-a6").with_overrides(
        experiments=1, actor_hidden=8, critic_hidden=8, batch_size=8, episode_steps=60,
        episodes=3, warmup_episodes=0,
    )  # fmt: skip
    trainer = DDPGTrainer(config)
    L = trainer.agent.learners
    start = [p.clone() for p in L.critic_target.parameters()]
    trainer.run_episode(learn=True)  # 60 steps, 53 updates: no copy yet
    assert L.updates == 53
    assert all(torch.equal(a, b) for a, b in zip(start, L.critic_target.parameters(), strict=True))
    trainer.episode = 1
    trainer.run_episode(learn=True)  # updates 54..113: a copy at 100, then 13 more updates
    assert trainer.noise.sigma == pytest.approx(0.3 * 0.98)
    assert not all(
        torch.equal(a, b) for a, b in zip(start, L.critic_target.parameters(), strict=True)
    )
    trainer.episode = 10
    trainer.run_episode(learn=False)
    assert trainer.noise.sigma == pytest.approx(0.3 * 0.98**10)


# -- MLAC (Alg. 8, Table A-5) --------------------------------------------------------------
def test_mlac_features_are_normalised_rbfs_with_exact_gradients() -> None:
    from flexrl_core.agents.mlac import MLACLearners

    L = MLACLearners(preset("pendulum-mlac").with_overrides(experiments=1))
    s = np.array([[0.7, -3.0], [-2.9, 6.0]])
    phi, dphi = L.features(s)
    assert phi.shape == (2, 144) and dphi.shape == (2, 2, 144)
    np.testing.assert_allclose(phi.sum(axis=1), 1.0)  # eq. 2-38
    h = 1e-6
    for d in range(2):
        step = np.zeros(2)
        step[d] = h * L.scale[d]  # the gradient is w.r.t. the scaled state
        numeric = (L.features(s + step)[0] - L.features(s - step)[0]) / (2 * h)
        np.testing.assert_allclose(dphi[:, d], numeric, atol=1e-6)
    phi_sa, dphi_sa = L.model_features(phi, np.array([0.3, -1.0]))
    assert phi_sa.shape == (2, 12**3)
    np.testing.assert_allclose(phi_sa.sum(axis=1), 1.0)
    up = L.model_features(phi, np.array([0.3 + h, -1.0 + h]))[0]
    down = L.model_features(phi, np.array([0.3 - h, -1.0 - h]))[0]
    np.testing.assert_allclose(dphi_sa, (up - down) / (2 * h), atol=1e-6)


def test_mlac_learns_its_model_and_values_and_keeps_experiments_apart() -> None:
    """20 episodes of Table A-5's MLAC: the process model predicts the next state better
    than at the start, and the critic values upright above hanging down."""
    config = preset("pendulum-mlac").with_overrides(episodes=20, eval_interval=20, eval_starts=1)
    L = train(config.with_overrides(experiments=1, seed=5)).agent.learners
    task = make_task("pendulum_theta", 200)
    rng = np.random.default_rng(0)
    s = task.reset([np.random.default_rng(i) for i in range(200)])
    a = rng.uniform(-1, 1, 200)
    s2 = task.step((a * 5)[:, None]).observation
    phi, _ = L.features(s)
    phi_sa, _ = L.model_features(phi, a)
    for e in range(1):
        pred = phi_sa @ L.model[e] * L.scale
        err = np.abs(pred - s2).mean()
        assert err < 0.8 * np.abs(s2).mean(), err  # an untrained model predicts 0 (measured: 0.68)
    v_up = L.value(L.features(np.zeros((1, 1, 2)))[0])
    v_down = L.value(L.features(np.full((1, 1, 2), [-np.pi, 0.0]))[0])
    assert (v_up > v_down).all()
    short = config.with_overrides(episodes=4, eval_interval=4, episode_steps=50)
    both = train(short.with_overrides(experiments=2, seed=5)).agent.learners
    alone = train(short.with_overrides(experiments=1, seed=6)).agent.learners
    for k in ("critic", "actor", "model"):
        np.testing.assert_allclose(getattr(alone, k)[0], getattr(both, k)[1], rtol=1e-9, atol=1e-12)


def test_ddpg_on_the_theta_pendulum_is_evaluated_from_rest() -> None:
    config = preset("pendulum-ddpg-a6").with_overrides(
        experiments=1, actor_hidden=8, critic_hidden=8
    )
    trainer = DDPGTrainer(config)
    obs = trainer.eval_task.reset([np.random.default_rng(s) for s in range(10)])
    np.testing.assert_array_equal(obs, [[-np.pi, 0.0]] * 10)


def test_behaviour_evaluation_is_refused_for_ddpg_with_the_field_named() -> None:
    """Only chapter 2's learners evaluate their exploring policy; a DDPG config asking for
    it would be evaluated greedily while its report said otherwise."""
    with pytest.raises(ValueError, match="eval_policy 'behaviour' is for chapter 2's learners"):
        preset("pendulum-ddpg-a6").with_overrides(eval_policy="behaviour")
    assert preset("pendulum-dqn").with_overrides(eval_policy="greedy").eval_policy == "greedy"
