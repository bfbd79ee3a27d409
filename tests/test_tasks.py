"""Tasks: invariants over every registered task, dm_control reference checks, the Reacher.

Three groups, each on real MuJoCo: invariants every task must keep (parametrised over the
built-in tasks and two suite tasks, like dm_control's ``suite_test.py``); reference checks
that the cartpole
tasks are dm_control's cartpole (same physics, observations, rewards, timing); and the
flexible Reacher's stages and reward (thesis §5 Fig. 6, Table 1, eq. 13).
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np
import pytest

from flexrl_core.tasks import builtin_task_names, make_task, task_spec
from flexrl_core.tasks.base import Task

# the built-in tasks and two of dm_control's suite (tests/test_dmc_suite.py checks every
# suite task against dm_control itself, step by step)
DMC_SAMPLES = ["dmc/cartpole-swingup", "dmc/walker-walk"]
ALL_TASKS = builtin_task_names() + DMC_SAMPLES
BUILT_IN = [n for n in ALL_TASKS if n != "twin_pendulums"]  # not the tests' own task
CARTPOLE_TASKS = ["cartpole", "two_cartpoles", "two_cartpoles_sparse"]
STEPS = 60


class Rollout(NamedTuple):
    obs: np.ndarray  # (T + 1, N, S)
    rewards: np.ndarray  # (T, N)
    components: np.ndarray  # (T, N, C)
    qpos: np.ndarray  # (T + 1, N, nq)
    bodies: np.ndarray | None  # (T + 1, N, nbody, 3) for tasks that expose body_positions


def random_actions(task: Task, seeds: list[int], t: int) -> np.ndarray:
    """(N, A) uniform actions; instance i's depend only on its seed and the step."""
    spec = task.spec
    return np.stack(
        [np.random.default_rng([s, t, 7]).uniform(spec.action_low, spec.action_high) for s in seeds]
    )


def rollout(name: str, seeds: list[int], steps: int = STEPS, task: Task | None = None) -> Rollout:
    task = task or make_task(name, len(seeds))
    bodies_fn = getattr(task, "body_positions", None)
    obs = [task.reset([np.random.default_rng(s) for s in seeds])]
    qpos = [task.qpos()]
    bodies = [bodies_fn()] if bodies_fn else []
    rewards, components = [], []
    for t in range(steps):
        result = task.step(random_actions(task, seeds, t))
        obs.append(result.observation)
        rewards.append(result.reward)
        components.append(result.components)
        qpos.append(task.qpos())
        if bodies_fn:
            bodies.append(bodies_fn())
    return Rollout(
        np.array(obs),
        np.array(rewards),
        np.array(components),
        np.array(qpos),
        np.array(bodies) if bodies_fn else None,
    )


# ---------------------------------------------------------------- invariants, every task


@pytest.mark.parametrize("name", ALL_TASKS)
def test_spec_names_are_unique_and_match_the_arrays(name: str) -> None:
    task = make_task(name, 2)
    spec = task.spec
    entries = spec.entry_names()
    assert len(set(entries)) == len(entries), "observation and action names must be unique"
    assert len(set(spec.reward_components)) == len(spec.reward_components)
    assert len(spec.action_low) == len(spec.action_high) == spec.n_actions
    assert all(lo < hi for lo, hi in zip(spec.action_low, spec.action_high, strict=True))
    for bounds in (spec.observation_low, spec.observation_high):
        assert bounds is None or len(bounds) == spec.n_observations
    for component, patterns in spec.subtasks.items():
        assert component in spec.reward_components
        assert all(spec.match(p) for p in patterns), f"{component}: a pattern matches nothing"
    obs = task.reset([np.random.default_rng(0), np.random.default_rng(1)])
    assert obs.shape == (2, spec.n_observations)
    result = task.step(np.zeros((2, spec.n_actions)))
    assert result.observation.shape == (2, spec.n_observations)
    assert result.reward.shape == (2,)
    assert result.components.shape == (2, len(spec.reward_components))
    assert spec.episode_steps > 0 and spec.control_timestep > 0


@pytest.mark.parametrize("name", ALL_TASKS)
def test_reward_in_range_and_components_sum_to_it(name: str) -> None:
    spec = make_task(name).spec
    r = rollout(name, [0, 1, 2])
    lo, hi = spec.reward_range
    assert np.all(r.rewards >= lo) and np.all(r.rewards <= hi)
    np.testing.assert_allclose(r.components.sum(axis=2), r.rewards, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(r.obs))


@pytest.mark.parametrize("name", ALL_TASKS)
def test_observations_within_declared_bounds(name: str) -> None:
    spec = make_task(name).spec
    obs = rollout(name, [3, 4]).obs
    if spec.observation_low is not None:
        assert np.all(obs >= np.asarray(spec.observation_low))
    if spec.observation_high is not None:
        assert np.all(obs <= np.asarray(spec.observation_high))


@pytest.mark.parametrize("name", ALL_TASKS)
def test_actions_beyond_the_spec_bounds_act_as_the_bounds(name: str) -> None:
    spec = task_spec(name)
    low, high = np.asarray(spec.action_low), np.asarray(spec.action_high)
    results = []
    for scale in (1.0, 10.0):
        task = make_task(name, 2)
        task.reset([np.random.default_rng(0), np.random.default_rng(1)])
        for _ in range(10):
            results.append(task.step(np.stack([low, high]) * scale).observation)
    bounded, beyond = np.array(results[:10]), np.array(results[10:])
    np.testing.assert_array_equal(bounded, beyond)
    assert np.all(np.isfinite(bounded))


@pytest.mark.parametrize("name", ALL_TASKS)
def test_same_seeds_same_trajectory_different_seeds_differ(name: str) -> None:
    a, b = rollout(name, [5, 6]), rollout(name, [5, 6])
    for x, y in zip(a[:4], b[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    c = rollout(name, [7, 8])
    assert not np.array_equal(a.obs[0], c.obs[0]), "different seeds gave the same start"
    assert not np.array_equal(a.qpos, c.qpos)


@pytest.mark.parametrize("name", ALL_TASKS)
def test_an_instance_does_not_depend_on_its_neighbours(name: str) -> None:
    alone = rollout(name, [11], steps=20)
    batch = rollout(name, [3, 11, 4], steps=20)
    np.testing.assert_array_equal(alone.obs[:, 0], batch.obs[:, 1])
    np.testing.assert_array_equal(alone.rewards[:, 0], batch.rewards[:, 1])


@pytest.mark.parametrize("name", ALL_TASKS)
def test_qpos_shape_is_stable(name: str) -> None:
    task = make_task(name, 3)
    r = rollout(name, [0, 1, 2], steps=10, task=task)
    assert r.qpos.ndim == 3 and r.qpos.shape[1] == 3  # (T + 1, N, nq): one shape throughout
    task.reset([np.random.default_rng(9)] * 3)
    assert task.qpos().shape == r.qpos.shape[1:]
    if task.spec.uses_mujoco:
        assert r.qpos.shape[2] == mujoco.MjModel.from_xml_string(task.model_xml()).nq


@pytest.mark.parametrize("name", ALL_TASKS)
def test_full_masks_stage_hook_keeps_the_task_working(name: str) -> None:
    """The trainer calls ``set_stage`` before every stage, normal DDPG included."""
    task = make_task(name, 2)
    spec = task.spec
    before = rollout(name, [1, 2], steps=5, task=task)
    task.set_stage(0, np.ones(spec.n_observations), np.ones(spec.n_actions))
    after = rollout(name, [1, 2], steps=5, task=task)
    np.testing.assert_array_equal(before.obs, after.obs)


@pytest.mark.parametrize("name", BUILT_IN)
def test_every_entry_declares_its_unit(name: str) -> None:
    """The units live in the task's spec (the dashboard has no table of its own)."""
    spec = task_spec(name)
    assert set(spec.units) == set(spec.entry_names()), set(spec.units) ^ set(spec.entry_names())
    for a, lo, hi in zip(spec.action_names, spec.action_low, spec.action_high, strict=True):
        if (lo, hi) == (-1.0, 1.0):
            assert spec.units[a] == "normalised", a  # a motor signal, scaled by its gear


@pytest.mark.parametrize("name", BUILT_IN)
def test_a_task_without_mujoco_declares_a_drawing_of_its_qpos(name: str) -> None:
    spec = task_spec(name)
    if spec.uses_mujoco:
        assert spec.drawing_xml is None  # it replays its own model
        return
    model = mujoco.MjModel.from_xml_string(spec.drawing_xml)
    task = make_task(name, 2)
    task.reset([np.random.default_rng(s) for s in range(2)])
    assert task.qpos().shape == (2, model.nq)


@pytest.mark.parametrize("name", [n for n in ALL_TASKS if task_spec(n).uses_mujoco])
def test_model_xml_replays_recorded_qpos(name: str) -> None:
    task = make_task(name, 2)
    assert hasattr(task, "body_positions"), f"{name}: no body_positions to check a replay by"
    r = rollout(name, [0, 1], steps=30, task=task)
    model = mujoco.MjModel.from_xml_string(task.model_xml())  # self-contained MJCF
    data = mujoco.MjData(model)
    for t in range(0, len(r.qpos), 5):
        for i in range(2):
            data.qpos[:] = r.qpos[t, i]
            mujoco.mj_forward(model, data)
            np.testing.assert_allclose(data.xpos, r.bodies[t, i], rtol=0, atol=1e-12)
    assert np.ptp(r.bodies[:, 0], axis=0).max() > 1e-3, "nothing moved: the check proved nothing"


# ------------------------------------------------------- dm_control's cartpole, reference


@pytest.fixture(scope="module")
def dm_suite():
    from dm_control import suite

    return suite


def dm_env(suite, task: str):
    env = suite.load("cartpole", task, task_kwargs={"random": 0})
    env.reset()
    return env


def dm_set_state(env, qpos: np.ndarray, qvel: np.ndarray) -> None:
    with env.physics.reset_context():
        env.physics.data.qpos[:] = qpos
        env.physics.data.qvel[:] = qvel


def dm_observation(timestep) -> np.ndarray:
    return np.concatenate([timestep.observation["position"], timestep.observation["velocity"]])


@pytest.mark.parametrize("name", CARTPOLE_TASKS)
def test_cartpole_timing_equals_dm_control(dm_suite, name: str) -> None:
    env = dm_suite.load("cartpole", "swingup")
    timestep, steps = env.reset(), 0
    while not timestep.last():
        timestep = env.step([0.0])
        steps += 1
    spec = make_task(name).spec
    assert spec.episode_steps == steps == 1000
    assert spec.control_timestep == pytest.approx(env.control_timestep())


def test_cartpole_equals_dm_control_swingup_along_a_trajectory(dm_suite) -> None:
    env = dm_env(dm_suite, "swingup")
    task = make_task("cartpole")
    ours = task.reset([np.random.default_rng(3)])
    qvel = ours[0, 3:]  # the observation ends with qvel
    dm_set_state(env, task.qpos()[0], qvel)
    rng = np.random.default_rng(1)
    for _ in range(150):
        action = rng.uniform(-1, 1, size=1)
        timestep = env.step(action)
        result = task.step(action[None])
        np.testing.assert_allclose(result.observation[0], dm_observation(timestep), atol=1e-12)
        assert result.reward[0] == pytest.approx(timestep.reward, abs=1e-12)
        assert result.components[0, 0] == result.reward[0]
    assert abs(task.qpos()[0, 1] - np.pi) > 0.1, "the pole barely moved"


def test_cartpole_start_states_are_dm_control_swingup() -> None:
    task = make_task("cartpole", 400)
    obs = task.reset([np.random.default_rng(s) for s in range(400)])
    qpos, qvel = task.qpos(), obs[:, 3:]
    # dm_control: slider 0.01·N(0,1), hinge π + 0.01·N(0,1), qvel 0.01·N(0,1)
    for values, centre in ((qpos[:, 0], 0.0), (qpos[:, 1], np.pi), (qvel.ravel(), 0.0)):
        assert abs(values.mean() - centre) < 0.003
        assert 0.008 < values.std() < 0.012


@pytest.mark.parametrize("name", ["two_cartpoles", "two_cartpoles_sparse"])
def test_each_cart_of_two_cartpoles_is_dm_controls_cartpole(dm_suite, name: str) -> None:
    """Same physics per cart (no coupling between them) and 2 × component = dm_control reward."""
    dm_task = "swingup_sparse" if name.endswith("sparse") else "swingup"
    envs = [dm_env(dm_suite, dm_task), dm_env(dm_suite, dm_task)]
    task = make_task(name)
    obs = task.reset([np.random.default_rng(4)])
    qpos, qvel = task.qpos()[0], obs[0, 6:]
    for k, env in enumerate(envs):
        dm_set_state(env, qpos[2 * k : 2 * k + 2], qvel[2 * k : 2 * k + 2])
    rng = np.random.default_rng(2)
    for _ in range(100):
        action = rng.uniform(-1, 1, size=2)
        result = task.step(action[None])
        for k, env in enumerate(envs):
            timestep = env.step(action[k : k + 1])
            dm_obs = dm_observation(timestep)
            np.testing.assert_allclose(
                result.observation[0, 3 * k : 3 * k + 3], dm_obs[:3], atol=1e-12
            )
            np.testing.assert_allclose(
                result.observation[0, 6 + 2 * k : 8 + 2 * k], dm_obs[3:], atol=1e-12
            )
            assert 2 * result.components[0, k] == pytest.approx(timestep.reward, abs=1e-12)


# states (x, θ, ẋ, θ̇) around and across the sparse reward's bounds (thesis eq. 7-1)
CART_STATES = np.array(
    [
        [0.0, 0.0, 0.0, 0.0],  # upright, centred: sparse 1
        [0.2, 0.05, 0.1, -0.1],  # inside both bounds (cos 0.05 = 0.99875)
        [-0.2, -0.06, 0.0, 0.2],  # inside
        [0.3, 0.0, 0.0, 0.0],  # cart outside ±0.25
        [0.0, 0.15, 0.0, 0.0],  # pole outside cos ≥ 0.995
        [1.0, 2.0, -1.0, 3.0],  # far away, moving
        [0.0, np.pi, 0.0, 0.0],  # hanging
        [-1.5, -1.0, 2.0, -6.0],  # fast
    ]
)


@pytest.mark.parametrize("name", ["two_cartpoles", "two_cartpoles_sparse"])
def test_two_cartpoles_reward_equals_dm_control_for_set_states(dm_suite, name: str) -> None:
    sparse = name.endswith("sparse")
    env = dm_env(dm_suite, "swingup_sparse" if sparse else "swingup")
    n = len(CART_STATES)
    cart2 = np.roll(CART_STATES, 1, axis=0)  # the previous state for the second cart
    actions = np.random.default_rng(0).uniform(-1, 1, size=(n, 2))
    task = make_task(name, n)
    qpos = np.concatenate([CART_STATES[:, :2], cart2[:, :2]], axis=1)
    qvel = np.concatenate([CART_STATES[:, 2:], cart2[:, 2:]], axis=1)
    task.set_state(qpos, qvel)
    result = task.step(actions)
    expected = np.zeros((n, 2))
    for i in range(n):
        for k, states in enumerate((CART_STATES, cart2)):
            dm_set_state(env, states[i, :2], states[i, 2:])
            expected[i, k] = env.step(actions[i, k : k + 1]).reward
    np.testing.assert_allclose(2 * result.components, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.reward, expected.mean(axis=1), rtol=0, atol=1e-12)
    if sparse:  # the states straddle the bounds, so both outcomes occur
        assert set(np.unique(expected)) == {0.0, 1.0}
        assert result.reward.max() == 1.0
    else:
        assert expected.min() < 0.1 < 0.9 < expected.max()


def test_two_cartpoles_entry_order_is_thesis_table_2() -> None:
    spec = make_task("two_cartpoles").spec
    assert spec.observation_names == (
        "cart1/x",
        "cart1/pole_cos",
        "cart1/pole_sin",
        "cart2/x",
        "cart2/pole_cos",
        "cart2/pole_sin",
        "cart1/x_vel",
        "cart1/pole_ang_vel",
        "cart2/x_vel",
        "cart2/pole_ang_vel",
    )
    assert spec.action_names == ("cart1/force", "cart2/force")
    assert spec.reward_components == ("cart1", "cart2")
    # Table 2's stage-0 row selects exactly cart 1's entries
    stage0 = np.array([1, 1, 1, 0, 0, 0, 1, 1, 0, 0, 1, 0], dtype=bool)
    assert [n for n, on in zip(spec.entry_names(), stage0, strict=True) if on] == spec.match(
        "cart1/*"
    )


def test_two_cartpoles_share_one_scene_without_overlap() -> None:
    task = make_task("two_cartpoles")
    model = mujoco.MjModel.from_xml_string(task.model_xml())
    assert model.nq == 4 and model.nu == 2
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    task.reset([np.random.default_rng(0)])
    bodies = task.body_positions()[0]
    cart1, cart2 = bodies[model.body("cart1/cart").id], bodies[model.body("cart2/cart").id]
    # rails are 4 m long and the slider range ±1.8 m: lanes must be further apart than that
    assert cart2[0] - cart1[0] > 2 * 1.8 + 2 * 0.2


# ------------------------------------------------------------------- the flexible Reacher

REACHER_STAGE0 = (np.array([1, 1, 1, 1, 0, 0, 0, 0.0]), np.array([1, 0.0]))  # Table 3
REACHER_STAGE1 = (np.ones(8), np.ones(2))


def reacher(stage: tuple[np.ndarray, np.ndarray], n: int = 1):
    task = make_task("reacher", n)
    task.set_stage(0, *stage)
    return task


REWARD_RADIUS = 0.16  # m, eq. 13; the Reacher's tip-to-target offsets are in this unit


def eq13(dist: np.ndarray) -> np.ndarray:
    return np.where(dist <= 0.16, 1 - dist / 0.16, 0.0)


def test_reacher_model_follows_table_1() -> None:
    two = mujoco.MjModel.from_xml_string(reacher(REACHER_STAGE1).model_xml())
    one = mujoco.MjModel.from_xml_string(reacher(REACHER_STAGE0).model_xml())
    assert two.body("inner").mass[0] == pytest.approx(0.1)
    assert two.body("outer").mass[0] == pytest.approx(0.1)
    data = mujoco.MjData(two)
    mujoco.mj_forward(two, data)  # all joints at 0: the arm stretched along x
    assert data.site("inner/tip").xpos[0] == pytest.approx(0.16)
    assert data.site("outer/tip").xpos[0] == pytest.approx(0.24)
    # stage 0 (Fig. 6 left): the outer link does not exist
    assert one.nbody == two.nbody - 1 and one.njnt == two.njnt - 1 and one.nu == 1
    with pytest.raises(KeyError):
        one.body("outer")


def test_reacher_stage_follows_the_outer_torque_mask() -> None:
    task = make_task("reacher")
    assert task.n_links == 2  # normal DDPG: everything controlled
    task.set_stage(0, *REACHER_STAGE0)
    assert task.n_links == 1 and "outer" not in mujoco.MjModel.from_xml_string(
        task.model_xml()
    ).names.decode().split("\x00")
    with pytest.raises(RuntimeError, match="reset"):
        task.step(np.zeros((1, 2)))
    task.set_stage(1, *REACHER_STAGE1)
    assert task.n_links == 2


@pytest.mark.parametrize("stage", [REACHER_STAGE0, REACHER_STAGE1], ids=["one_link", "two_links"])
def test_reacher_reward_is_eq_13_on_the_outermost_tip(stage) -> None:
    task = reacher(stage, 5)
    r = rollout("reacher", [0, 1, 2, 3, 4], steps=80, task=task)
    outermost = slice(1, 3) if task.n_links == 1 else slice(5, 7)
    dist = np.linalg.norm(r.obs[1:, :, outermost], axis=2) * REWARD_RADIUS  # obs in radii
    np.testing.assert_allclose(r.rewards, eq13(dist), rtol=0, atol=1e-12)
    assert r.rewards.max() > 0.3, "no rollout came near the target: the check proved little"
    if task.n_links == 1:
        assert np.all(r.obs[:, :, 4:] == 0.0), "absent outer link must read 0"
    else:
        assert np.all(np.abs(r.obs[1:, :, 4:]).max(axis=(0, 1)) > 0)


@pytest.mark.parametrize(
    ("stage", "tip"), [(REACHER_STAGE0, 0.16), (REACHER_STAGE1, 0.24)], ids=["one", "two"]
)
def test_reacher_reward_at_known_distances(stage, tip: float) -> None:
    offsets = np.array([0.0, 0.04, 0.08, 0.12, 0.16, 0.2])
    task = reacher(stage, len(offsets))
    nq = mujoco.MjModel.from_xml_string(task.model_xml()).nq
    qpos = np.zeros((len(offsets), nq))  # arm stretched along x, tip at (tip, 0)
    qpos[:, -2] = tip  # target_x, target_y are the last two coordinates
    qpos[:, -1] = offsets
    task.set_state(qpos, np.zeros((len(offsets), nq)))
    expected = [1.0, 0.75, 0.5, 0.25, 0.0, 0.0]
    np.testing.assert_allclose(task.reward(), expected, atol=1e-12)
    result = task.step(np.zeros((len(offsets), 2)))  # no torque, no gravity: nothing moves
    np.testing.assert_allclose(result.reward, expected, atol=1e-12)


def test_reacher_observation_matches_the_replayed_model() -> None:
    """tip_dx/tip_dy are target − tip of the MJCF's own sites in units of eq. 13's reward
    radius, angles are the joints."""
    task = reacher(REACHER_STAGE1, 3)
    r = rollout("reacher", [0, 1, 2], steps=40, task=task)
    model = mujoco.MjModel.from_xml_string(task.model_xml())
    data = mujoco.MjData(model)
    for t in (0, 20, 40):
        for i in range(3):
            data.qpos[:] = r.qpos[t, i]
            mujoco.mj_forward(model, data)
            target = data.body("target").xpos[:2]
            for k, link in enumerate(("inner", "outer")):
                tip = data.site(f"{link}/tip").xpos[:2]
                np.testing.assert_allclose(
                    r.obs[t, i, 4 * k + 1 : 4 * k + 3] * REWARD_RADIUS, target - tip, atol=1e-12
                )
            angle = data.joint("shoulder").qpos[0]
            assert np.cos(r.obs[t, i, 0]) == pytest.approx(np.cos(angle))
            assert r.obs[t, i, 4] == pytest.approx(data.joint("wrist").qpos[0])


def test_reacher_start_distribution_follows_table_1() -> None:
    n = 400
    task = reacher(REACHER_STAGE1, n)
    task.reset([np.random.default_rng(s) for s in range(n)])
    target = task.target_position()
    radius = np.linalg.norm(target, axis=1)
    assert radius.min() >= 0.08 and radius.max() <= 0.24
    assert radius.min() < 0.09 and radius.max() > 0.23  # the whole range is used
    angle = np.arctan2(target[:, 1], target[:, 0])
    assert np.histogram(angle, bins=4, range=(-np.pi, np.pi))[0].min() > n / 8
    shoulder, wrist = task.joint_angles().T
    assert np.histogram(shoulder, bins=4, range=(-np.pi, np.pi))[0].min() > n / 8
    assert np.abs(wrist).max() <= np.deg2rad(160) and np.abs(wrist).max() > np.deg2rad(150)
    assert np.all(task.joint_velocities() == 0.0)


def test_reacher_one_seed_same_target_in_both_stages() -> None:
    one, two = reacher(REACHER_STAGE0), reacher(REACHER_STAGE1)
    one.reset([np.random.default_rng(42)])
    two.reset([np.random.default_rng(42)])
    np.testing.assert_array_equal(one.target_position(), two.target_position())
    np.testing.assert_array_equal(one.joint_angles()[:, 0], two.joint_angles()[:, 0])


def test_reacher_is_horizontal_and_the_target_stays_put() -> None:
    task = reacher(REACHER_STAGE1, 4)
    task.reset([np.random.default_rng(s) for s in range(4)])
    start = task.qpos()
    for _ in range(50):  # no torque: gravity must not move the arm (thesis Fig. 6)
        task.step(np.zeros((4, 2)))
    np.testing.assert_array_equal(task.qpos(), start)
    target = task.target_position().copy()
    rng = np.random.default_rng(0)
    for _ in range(50):
        task.step(rng.uniform(-1, 1, size=(4, 2)))
    np.testing.assert_array_equal(task.target_position(), target)
    assert np.abs(task.qpos() - start).max() > 0.1, "full torque must move the arm"
