"""Helmer's planar quadcopter (issue 40): its physics against the rigid-body equations, and
its crash as a true terminal that the learner does not bootstrap through."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flexrl_core.tasks import make_task
from flexrl_core.tasks.quadcopter import (
    ARM,
    GRAVITY,
    INERTIA_YY,
    MASS,
    MOMENT_MAX,
    ROTOR_MAX,
    Quadcopter2D,
)

DT = 0.02  # control step


def still(n: int = 1, z: float = 0.0, theta: float = 0.0) -> Quadcopter2D:
    """n quadcopters at rest at height z above the target, pitched by theta."""
    task = make_task("quadcopter2d", num_instances=n)
    qpos = np.tile([0.0, z, theta], (n, 1))
    task.set_state(qpos, np.zeros((n, 3)))
    return task


def test_free_fall_follows_gravity() -> None:
    """Zero thrust (altitude/thrust = -1): z(t) = -g t²/2 exactly (RK4 is exact for it)."""
    task = still()
    steps = 10
    for _ in range(steps):
        task.step(np.array([[-1.0, 0.0]]))
    t = steps * DT
    np.testing.assert_allclose(task.altitude(), [-GRAVITY * t**2 / 2], rtol=1e-9)
    np.testing.assert_allclose(task.velocities()[:, 1], [-GRAVITY * t], rtol=1e-9)
    np.testing.assert_allclose(task.pitch(), [0.0], atol=1e-12)


def test_hover_thrust_is_m_g() -> None:
    """altitude/thrust = 0 is m·g, split over the rotors: the quadcopter stays put, and the
    reward at the target is the whole 1."""
    assert Quadcopter2D.rotor_thrusts(np.zeros((1, 2))).sum() == pytest.approx(MASS * GRAVITY)
    task = still()
    for _ in range(50):
        result = task.step(np.zeros((1, 2)))
    np.testing.assert_allclose(result.observation, 0.0, atol=1e-12)
    assert result.reward[0] == pytest.approx(1.0)
    assert not task.terminated()[0]


def test_moment_gives_the_angular_acceleration_m_over_i() -> None:
    """pitch/moment = m at hover thrust: θ̈ = m·M_max / I_yy, so θ after t is θ̈t²/2. The
    rotor difference makes that moment about the body's centre: f_back - f_front = M/arm."""
    moment = 0.3
    rotors = Quadcopter2D.rotor_thrusts(np.array([[0.0, moment]]))[0]
    assert (rotors[0] - rotors[1]) * ARM == pytest.approx(moment * MOMENT_MAX)
    task = still()
    task.step(np.array([[0.0, moment]]))
    alpha = moment * MOMENT_MAX / INERTIA_YY
    # one step is short enough that gravity's thrust tilt changes z and x only to 2nd order
    np.testing.assert_allclose(task.pitch(), [alpha * DT**2 / 2], rtol=1e-9)
    np.testing.assert_allclose(task.velocities()[:, 2], [alpha * DT], rtol=1e-9)
    # positive pitch about +y turns the body's z axis towards +x: thrust pushes x forward
    for _ in range(5):
        task.step(np.array([[0.0, 0.0]]))
    assert task.horizontal_position()[0] > 0


def test_rotor_thrusts_stay_within_the_rotors_range() -> None:
    actions = np.array([[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [0.5, 0.0], [3.0, -7.0]])
    rotors = Quadcopter2D.rotor_thrusts(actions)
    assert (rotors >= 0).all() and (rotors <= ROTOR_MAX + 1e-12).all()
    np.testing.assert_allclose(rotors[3], [0.75 * MASS * GRAVITY] * 2)


def test_a_crash_ends_the_episode_as_an_absorbing_terminal() -> None:
    """Falling through the crash bound ends the episode: the instance is terminal, stands
    still and earns nothing until the next reset; its neighbour flies on."""
    task = still(n=2, z=-1.3)
    falls = np.array([[-1.0, 0.0], [0.0, 0.0]])  # instance 0 falls, 1 hovers
    for _ in range(10):
        task.step(falls)
    assert task.terminated().tolist() == [True, False]
    frozen = task.observation()[0].copy()
    result = task.step(falls)
    np.testing.assert_array_equal(result.observation[0], frozen)
    assert result.reward[0] == 0.0 and result.reward[1] > 0.0
    task.reset([np.random.default_rng(0), np.random.default_rng(1)])
    assert not task.terminated().any()


def test_the_learner_does_not_bootstrap_through_a_crash() -> None:
    """DDPG's replay stores not_done = 1 up to each experiment's crash and 0 from it on;
    an untrained actor (near-zero thrust and moment, OU noise) crashes within 250 steps."""
    from flexrl_core.config import ExperimentConfig
    from flexrl_core.trainers.ddpg import DDPGTrainer

    cfg = ExperimentConfig.model_validate(
        {"task": "quadcopter2d", "experiments": 4, "episodes": 1, "torch_threads": 1}
    )
    trainer = DDPGTrainer(cfg)
    trainer.run_episode(learn=False)
    n = len(trainer.replay)
    assert n == 250
    not_done = trainer.replay.not_done[:, :n]  # (P, steps)
    ended = trainer.task.terminated()
    assert ended.any(), "no experiment crashed: the test would not see a terminal"
    for p, crashed in enumerate(ended):
        row = not_done[p]
        if not crashed:
            assert (row == 1).all()
            continue
        first = int(torch.nonzero(row == 0)[0])
        assert (row[:first] == 1).all() and (row[first:] == 0).all()
        # the stored reward is 0 after the crash step: nothing is earned while absorbing
        assert (trainer.replay.rewards[p, first + 1 : n] == 0).all()


def test_the_pitch_is_held_level_until_the_moment_is_controlled() -> None:
    """Stage 0 (altitude alone): starts are level and stay level under any thrust (the
    symmetric rotors give no moment; MuJoCo's sums leave ~1e-14 rad of rounding); the
    altitude start is the one the whole task draws from the same seed."""
    rngs = lambda: [np.random.default_rng(s) for s in range(3)]  # noqa: E731
    full = make_task("quadcopter2d", num_instances=3)
    full_obs = full.reset(rngs())
    task = make_task("quadcopter2d", num_instances=3)
    altitude_only = np.array([1.0, 0.0])
    task.set_stage(0, np.array([1, 1, 0, 0, 0, 0.0]), altitude_only)
    obs = task.reset(rngs())
    np.testing.assert_array_equal(obs[:, 2:4], 0.0)
    np.testing.assert_array_equal(obs[:, :2], full_obs[:, :2])
    assert np.abs(full_obs[:, 2:4]).max() > 0  # the whole task's starts are not level
    for _ in range(100):
        obs = task.step(np.array([[0.3, 0.0], [-0.2, 0.0], [0.1, 0.0]])).observation
    np.testing.assert_allclose(obs[:, 2:4], 0.0, atol=1e-9)  # level to rounding (~1e-14)
    task.set_stage(1, np.ones(6), np.ones(2))
    np.testing.assert_array_equal(task.reset(rngs()), full_obs)


def test_decentralized_ddpg_is_refused_naming_the_sub_task_without_an_action() -> None:
    from flexrl_core.config import ExperimentConfig

    with pytest.raises(ValueError, match="'horizontal' owns no action"):
        ExperimentConfig(task="quadcopter2d", algorithm="decentralized")
