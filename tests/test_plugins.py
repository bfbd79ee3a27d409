"""A task of the user's own (issue 38 §2): the worked example in examples/ registers
``example/point2d`` through the ``flexrl.tasks`` entry point (``make install`` installs it
as a user installs theirs) and trains; a plugin that fails to import is named with its
error while everything else still loads."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from flexrl_core.config import ExperimentConfig
from flexrl_core.runs import train
from flexrl_core.tasks import make_task, task_names, task_spec
from flexrl_core.tasks.plugins import GROUP, failures

BIN = Path(sys.executable).parent


def test_the_example_plugin_is_found_through_its_entry_point():
    from importlib.metadata import entry_points

    assert "point2d" in {ep.name for ep in entry_points(group=GROUP)}
    assert "example/point2d" in task_names()
    assert failures() == []
    spec = task_spec("example/point2d")
    assert spec.observation_names == ("x/pos", "x/vel", "y/pos", "y/vel")
    task = make_task("example/point2d", 2)
    obs = task.reset([np.random.default_rng(0), np.random.default_rng(1)])
    result = task.step(np.ones((2, 2)))
    assert (result.observation[:, 1] > 0).all() and (result.observation[:, 3] > 0).all()
    assert "point2d" in task.model_xml() and obs.shape == (2, 4)


def test_the_example_task_trains_with_a_curriculum_over_its_names(tmp_path):
    config = ExperimentConfig(
        task="example/point2d", experiments=2, episodes=3, episode_steps=40, batch_size=16,
        eval_interval=3, eval_starts=2, torch_threads=1,
        curriculum=[
            {"start_episode": 0, "states": ["x/*"], "actions": ["x/force"]},
            {"start_episode": 2, "states": ["*"], "actions": ["*"]},
        ],
    )  # fmt: skip
    result = train(config, data_dir=tmp_path)
    assert result.status == "finished" and result.episodes == 3, result.error
    assert np.isfinite(result.evaluations[-1].returns).all()


def test_a_plugin_that_fails_to_import_is_named_and_the_others_still_load(tmp_path):
    """A package whose entry point names a module that does not exist, installed beside
    the example: ``flexrl tasks`` names it and its error, and lists every other task."""
    dist = tmp_path / "broken_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{GROUP}]\nbroken = no_such_module_for_flexrl\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    proc = subprocess.run(
        [BIN / "flexrl", "tasks"], env=env, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert "task plugin 'broken' (no_such_module_for_flexrl) failed to load" in proc.stderr
    assert "ModuleNotFoundError" in proc.stderr
    listed = {line.split()[0] for line in proc.stdout.splitlines() if line.strip()}
    assert {"example/point2d", "two_cartpoles", "dmc/walker-walk"} <= listed
