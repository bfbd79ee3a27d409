"""Gymnasium adapters: ``TaskEnv`` passes gymnasium's checker; the mask wrapper masks.

Real tasks and real MuJoCo throughout. The curricula are the thesis's own tables written as
given (Table 2 for TwoCartpoles, Table 3 for the Reacher).
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import gymnasium
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from flexrl_core.curriculum import Curriculum
from flexrl_core.tasks import builtin_task_names, task_spec
from flexrl_core.tasks.gym import CurriculumMaskWrapper, TaskEnv

TABLE_2 = [  # thesis Appendix A, Table 2 (stage 1 from episode 2 to keep the test short)
    {"start_episode": 0, "states": [1, 1, 1, 0, 0, 0, 1, 1, 0, 0], "actions": [1, 0]},
    {"start_episode": 2, "states": [1] * 10, "actions": [1, 1]},
]
TABLE_3 = [  # thesis Appendix A, Table 3
    {"start_episode": 0, "states": [1, 1, 1, 1, 0, 0, 0, 0], "actions": [1, 0]},
    {"start_episode": 1, "states": [1] * 8, "actions": [1, 1]},
]


def strict_check_env(env: gymnasium.Env) -> None:
    """gymnasium's checker, its warnings made failures, bar two pieces of advice that do not
    apply: velocities are unbounded (as in dm_control's specs) and the pendulum's torque
    range is the thesis's ±5 N·m (Table 2-2)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*observation space (minimum|maximum) value")
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version")
        check_env(env, skip_render_check=True)


@pytest.mark.parametrize("name", [*builtin_task_names(), "dmc/walker-walk"])
def test_task_env_passes_gymnasium_check_env(name: str) -> None:
    env = TaskEnv(name)
    strict_check_env(env)
    assert env.observation_space.dtype == np.float32
    assert env.action_space.shape == (task_spec(name).n_actions,)


def test_reset_seeds_and_continues_the_generator() -> None:
    env, other = TaskEnv("two_cartpoles"), TaskEnv("two_cartpoles")
    first, _ = env.reset(seed=3)
    again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(first, again)
    following, _ = env.reset()  # continues the seeded generator: a new start...
    assert not np.array_equal(following, first)
    other.reset(seed=3)
    np.testing.assert_array_equal(other.reset()[0], following)  # ...the same one each time


def test_step_info_truncation_and_clipping() -> None:
    env = TaskEnv("pendulum")
    spec = task_spec("pendulum")
    env.reset(seed=0)
    flags = []
    for t in range(spec.episode_steps):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert set(info["reward_components"]) == set(spec.reward_components)
        assert sum(info["reward_components"].values()) == pytest.approx(reward)
        assert info["step"] == t + 1
        flags.append((terminated, truncated))
    assert flags[-1] == (False, True)
    assert not any(term or trunc for term, trunc in flags[:-1])
    # actions beyond the bounds act as the bound
    a, b = TaskEnv("cartpole"), TaskEnv("cartpole")
    a.reset(seed=1)
    b.reset(seed=1)
    np.testing.assert_array_equal(a.step(np.array([7.0]))[0], b.step(np.array([1.0]))[0])


def test_step_before_reset_is_refused() -> None:
    with pytest.raises(gymnasium.error.ResetNeeded):
        TaskEnv("cartpole").step(np.zeros(1))


def test_mask_wrapper_table_2_masks_observations_and_actions() -> None:
    spec = task_spec("two_cartpoles")
    wrapped = CurriculumMaskWrapper(TaskEnv("two_cartpoles"), Curriculum(spec, TABLE_2))
    reference = TaskEnv("two_cartpoles")  # the same episode, cart 2's force zeroed by hand
    masked = np.array(TABLE_2[0]["states"]) == 0
    obs, info = wrapped.reset(seed=5)
    reference.reset(seed=5)
    assert info["curriculum_stage"] == 0 and info["curriculum_episode"] == 0
    assert np.all(obs[masked] == 0.0) and np.all(obs[~masked] != 0.0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        action = rng.uniform(-1, 1, size=2).astype(np.float32)
        obs, _, _, _, info = wrapped.step(action)
        reference.step(action * np.array([1.0, 0.0], dtype=np.float32))
        assert np.all(obs[masked] == 0.0)
    # cart 2 got no force: the whole physics state equals the hand-masked reference
    np.testing.assert_array_equal(wrapped.unwrapped.task.qpos(), reference.task.qpos())
    stages = [wrapped.reset()[1]["curriculum_stage"] for _ in range(3)]  # episodes 1, 2, 3
    assert stages == [0, 1, 1]
    obs, *_ = wrapped.step(np.ones(2, dtype=np.float32))
    assert np.all(obs != 0.0), "stage 1 observes everything"


def test_mask_wrapper_table_3_switches_the_reacher_mdp() -> None:
    env = CurriculumMaskWrapper(TaskEnv("reacher"), Curriculum(task_spec("reacher"), TABLE_3))
    task = env.unwrapped.task
    obs, _ = env.reset(seed=0)
    one = mujoco.MjModel.from_xml_string(task.model_xml())
    assert task.n_links == 1 and one.nu == 1  # thesis Fig. 6 left
    assert np.all(env.step(np.ones(2, dtype=np.float32))[0][4:] == 0.0)
    env.reset()
    two = mujoco.MjModel.from_xml_string(task.model_xml())
    assert task.n_links == 2 and two.nu == 2 and two.nbody == one.nbody + 1
    obs, *_ = env.step(np.ones(2, dtype=np.float32))
    assert np.all(obs[4:] != 0.0)


def test_mask_wrapper_on_a_foreign_env_and_jumping_episodes() -> None:
    """Any env whose shapes match the curriculum's task: gymnasium's own Pendulum-v1."""
    curriculum = Curriculum(
        task_spec("pendulum"),
        [
            {"start_episode": 0, "states": ["pole/cos", "pole/sin"], "actions": ["*"]},
            {"start_episode": 5, "states": ["*"], "actions": ["*"]},
        ],
    )
    env = CurriculumMaskWrapper(gymnasium.make("Pendulum-v1"), curriculum)
    obs, info = env.reset(seed=0)
    assert obs[2] == 0.0 and info["curriculum_stage"] == 0
    obs, *_ = env.step(np.array([2.0], dtype=np.float32))
    assert obs[2] == 0.0 and obs[0] != 0.0
    obs, info = env.reset(options={"episode": 5})
    assert info["curriculum_stage"] == 1 and info["curriculum_episode"] == 5
    obs, *_ = env.step(np.array([2.0], dtype=np.float32))
    assert obs[2] != 0.0
    with pytest.raises(ValueError, match="masks 5 observations"):
        CurriculumMaskWrapper(gymnasium.make("Pendulum-v1"), Curriculum.full(task_spec("cartpole")))


def test_masked_env_passes_check_env() -> None:
    # the checker expects reset(seed=s) to repeat itself, so no stage switch during its resets
    late = [TABLE_2[0], {**TABLE_2[1], "start_episode": 1000}]
    env = CurriculumMaskWrapper(
        TaskEnv("two_cartpoles"), Curriculum(task_spec("two_cartpoles"), late)
    )
    strict_check_env(env)
    assert env.stage == 0


_RENDER = """
import numpy as np
from flexrl_core.tasks.gym import TaskEnv
env = TaskEnv("two_cartpoles", render_mode="rgb_array")
env.reset(seed=0)
frame = env.render()
assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8 and frame.std() > 1, frame.shape
print("rendered")
"""


@pytest.mark.slow
def test_rgb_array_render_with_egl() -> None:
    """Rendering needs an OpenGL backend chosen before mujoco is imported: a fresh process."""
    run = subprocess.run(
        [sys.executable, "-c", _RENDER],
        env={**os.environ, "MUJOCO_GL": "egl"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    if run.returncode != 0 and ("EGL" in run.stderr or "OpenGL" in run.stderr):
        pytest.skip(f"no EGL here: {run.stderr.strip().splitlines()[-1]}")
    assert run.returncode == 0, run.stderr
    assert "rendered" in run.stdout


# -- any Gymnasium environment by id (issue 38 §2) -----------------------------------------
def test_a_gymnasium_id_is_a_task_with_its_spaces_bounds_and_time_limit():
    spec = task_spec("gym/Pendulum-v1")
    assert spec.observation_names == ("obs/0", "obs/1", "obs/2")
    assert spec.action_names == ("act/0",) and spec.action_high == (2.0,)
    assert spec.episode_steps == 200 and not spec.uses_mujoco
    from flexrl_core.tasks import make_task

    task = make_task("gym/Pendulum-v1", 2)
    seeds = [np.random.default_rng(5), np.random.default_rng(5)]
    a = task.reset(seeds)
    np.testing.assert_array_equal(a[0], a[1])  # each instance from its own generator
    assert task.model_xml() is None  # the viewer says: no 3D model


def test_a_gymnasium_mujoco_env_trains_and_its_fall_is_a_true_terminal(tmp_path):
    """InvertedDoublePendulum falls under full force within 50 steps: terminated, absorbing;
    its model replays (the viewer's MJCF); a 2-episode run trains on it."""
    from flexrl_core.config import ExperimentConfig
    from flexrl_core.runs import train
    from flexrl_core.tasks import make_task

    task = make_task("gym/InvertedDoublePendulum-v5", 1)
    task.reset([np.random.default_rng(0)])
    for _ in range(50):
        result = task.step(np.ones((1, 1)))
    assert task.terminated()[0] and result.reward[0] == 0.0
    assert "<mujoco" in task.model_xml() and task.qpos().shape == (1, 3)
    cfg = ExperimentConfig(
        task="gym/InvertedDoublePendulum-v5", experiments=1, episodes=2, episode_steps=30,
        batch_size=16, eval_interval=2, eval_starts=1, torch_threads=1,
    )  # fmt: skip
    assert train(cfg, data_dir=tmp_path).status == "finished"


def test_a_gymnasium_id_that_cannot_be_a_task_says_why():
    with pytest.raises(ValueError, match="Discrete"):
        task_spec("gym/CartPole-v1")
    with pytest.raises(ValueError, match="gym/Nope-v0: NameNotFound"):
        task_spec("gym/Nope-v0")
    # gymnasium's "module:id" would import a module named by the caller: refused first
    with pytest.raises(ValueError, match="no 'module:' prefix"):
        task_spec("gym/antigravity:Foo-v0")
    import sys

    assert "antigravity" not in sys.modules
