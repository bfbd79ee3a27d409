"""dm_control's suite by name (issue 38 §1): every suite task is ``dmc/<domain>-<task>``,
its shipped spec is what the installed dm_control builds, and it steps as dm_control's own
environment does, from the same state with the same actions."""

from __future__ import annotations

import numpy as np
import pytest

from flexrl_core.config import ExperimentConfig
from flexrl_core.tasks import dmc_suite, make_task, task_names, task_spec
from flexrl_core.tasks.dmc_suite import build_spec, catalog, flat_observation, spec_of

STEPS = 10


def test_every_suite_task_is_registered_and_its_catalog_entry_is_what_dm_control_builds():
    """The shipped catalog (``python -m flexrl_core.tasks.dmc_suite`` writes it) against
    the installed dm_control, task by task: a dm_control upgrade that renames an entry or
    changes an episode fails here, naming the task."""
    names = [dmc_suite.task_name(d, t) for d, t in dmc_suite.suite_tasks()]
    assert len(names) >= 50
    assert set(names) <= set(task_names())
    assert set(catalog()) == set(names)
    for name in names:
        live = build_spec(*dmc_suite.split_name(name))
        assert spec_of(name) == live, f"{name}: regenerate the catalog"


@pytest.mark.parametrize("domain_task", dmc_suite.suite_tasks(), ids="-".join)
def test_steps_equal_dm_controls_own_environment(domain_task: tuple[str, str]) -> None:
    """From the same start (the instance's generator seeds dm_control's RandomState, and
    the reference environment's with the same seed) and the same random actions, observations
    and rewards agree within 1e-6; the state is copied over first, so the physics is the
    same even where a start is drawn elsewhere."""
    domain, task = domain_task
    name = dmc_suite.task_name(domain, task)
    spec = task_spec(name)
    ours = make_task(name, 1)
    seed = dmc_suite.start_seed(np.random.default_rng(11))
    obs = ours.reset([np.random.default_rng(11)])
    ref = dmc_suite.load(domain, task)  # built alike (LQR draws its model when built)
    ref.task._random = np.random.RandomState(seed)  # the start's seed, as an instance's
    ref_obs = flat_observation(ref.reset().observation)
    assert obs.shape == (1, spec.n_observations)
    np.testing.assert_allclose(obs[0], ref_obs, atol=1e-6, err_msg=f"{name}: start")
    ref.physics.set_state(ours.physics[0].get_state())
    rng = np.random.default_rng(0)
    low, high = np.asarray(spec.action_low), np.asarray(spec.action_high)
    for t in range(STEPS):
        a = rng.uniform(low, high)
        result = ours.step(a[None])
        ts = ref.step(a)
        np.testing.assert_allclose(
            result.observation[0], flat_observation(ts.observation), atol=1e-6,
            err_msg=f"{name}: observation at step {t}",
        )  # fmt: skip
        assert result.reward[0] == pytest.approx(ts.reward, abs=1e-6), f"{name} step {t}"
        np.testing.assert_allclose(result.components.sum(axis=1), result.reward)


def test_instances_draw_their_own_starts_and_step_together():
    task = make_task("dmc/walker-walk", 3)
    a = task.reset([np.random.default_rng(s) for s in (0, 1, 0)])
    assert np.array_equal(a[0], a[2]) and not np.array_equal(a[0], a[1])
    result = task.step(np.zeros((3, task.spec.n_actions)))
    np.testing.assert_array_equal(result.observation[0], result.observation[2])


def test_entries_are_named_from_the_model():
    """walker's orientations per body, its velocities per joint, with units; actions by
    actuator, the action spec's bounds."""
    spec = task_spec("dmc/walker-walk")
    assert spec.observation_names[:2] == ("orientations/torso_xx", "orientations/torso_xz")
    assert "velocity/right_hip" in spec.observation_names
    assert spec.units["velocity/right_hip"] == "rad/s"
    assert spec.units["velocity/rootx"] == "m/s"  # a slide
    assert spec.action_names[:3] == ("right_hip", "right_knee", "right_ankle")
    assert (spec.action_low, spec.action_high) == ((-1.0,) * 6, (1.0,) * 6)
    assert (spec.control_timestep, spec.episode_steps) == (0.025, 1000)
    cartpole = task_spec("dmc/cartpole-swingup")
    assert cartpole.observation_names[0] == "position/slider"
    assert cartpole.units["position/slider"] == "m"


def test_a_curriculum_over_the_suite_tasks_names_trains():
    """walker-walk: every state and only the right leg's actions in stage 0, then all."""
    from flexrl_core import train

    cfg = ExperimentConfig(
        task="dmc/walker-walk",
        experiments=1,
        episodes=2,
        episode_steps=30,
        batch_size=16,
        eval_interval=2,
        eval_starts=1,
        torch_threads=1,
        curriculum=[
            {"start_episode": 0, "states": ["*"], "actions": ["right_*"]},
            {"start_episode": 1, "states": ["*"], "actions": ["*"]},
        ],
    )
    stages = cfg.build_curriculum().stages
    assert stages[0].action_mask.tolist() == [1, 1, 1, 0, 0, 0]
    result = train(cfg)
    assert result.status == "finished" and result.episodes == 2
    assert all(np.isfinite(e.returns).all() for e in result.evaluations)


def test_memory_admission_counts_a_humanoid_larger_than_a_cartpole():
    from flexrl_core.resources import estimate_memory

    small = estimate_memory(ExperimentConfig(task="dmc/cartpole-swingup", experiments=5))
    big = estimate_memory(ExperimentConfig(task="dmc/humanoid-run", experiments=5))
    assert big.total > small.total
    assert task_spec("dmc/humanoid-run").instance_bytes > 10 * 2**20


def test_an_unknown_name_lists_the_tasks_and_the_families():
    with pytest.raises(ValueError) as err:
        task_spec("dmc/walker-fly")
    msg = str(err.value)
    assert "dmc/walker-walk" in msg  # the close matches
    assert f"dmc/<domain>-<task>: {len(dmc_suite.suite_tasks())} tasks" in msg
    assert "two_cartpoles" in msg
