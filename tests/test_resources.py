"""Runs too large for the machine are refused before anything is allocated or stored."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from flexrl_core import ExperimentConfig, RunStore, train
from flexrl_core.cli import main
from flexrl_core.resources import TooLargeError, check_fits, estimate_memory

# The config a fuzzer sent to the API: 256 experiments x 10^6 evaluation starts of a
# MuJoCo task. (eval_starts is now capped at 10^5; 10^5 is still terabytes.)
HUGE = dict(task="two_cartpoles", experiments=256, eval_starts=100_000, episodes=1, episode_steps=5)


def test_a_huge_run_is_refused_naming_the_fields_and_the_budget():
    with pytest.raises(TooLargeError) as err:
        check_fits(ExperimentConfig(**HUGE), budget=8 * 2**30)
    msg = str(err.value)
    assert "eval_starts" in msg and "experiments" in msg and "8.0 GiB" in msg
    assert err.value.estimate.total > 10 * 2**40  # 256 * 10^5 MuJoCo instances


@pytest.mark.parametrize(
    ("field", "value"),
    [("buffer_size", 100_000_000), ("actor_hidden", 16_384), ("critic_hidden", 16_384)],
)
def test_each_large_field_is_named(field, value):
    config = ExperimentConfig(task="two_cartpoles", experiments=16, **{field: value})
    with pytest.raises(TooLargeError) as err:
        check_fits(config, budget=4 * 2**30)
    assert field in err.value.fields


def test_train_refuses_before_storing_anything(tmp_path):
    with pytest.raises(TooLargeError):
        train(ExperimentConfig(**HUGE), data_dir=tmp_path)
    with RunStore(tmp_path) as store:
        assert store.list_runs() == []


def test_cli_exits_2_and_creates_no_run(tmp_path, capsys):
    code = main(
        ["--data", str(tmp_path), "train", "--preset", "two-cartpoles-ddpg-quick",
         "--set", "experiments=256", "--set", "eval_starts=100000"]
    )  # fmt: skip
    assert code == 2
    assert "eval_starts" in capsys.readouterr().err
    with RunStore(tmp_path) as store:
        assert store.list_runs() == []


MEASURE = """
import json, sys, numpy as np
from flexrl_core.config import ExperimentConfig
from flexrl_core.trainers.ddpg import DDPGTrainer
def rss(): return int(open('/proc/self/statm').read().split()[1]) * 4096
config = ExperimentConfig.model_validate_json(sys.argv[1])
# first use of torch, MuJoCo and dm_control costs ~200 MB once per process (a server pays
# it once; the budget is taken from the memory available at check time): pay it first
small = DDPGTrainer(config.with_overrides(experiments=1, buffer_size=64, eval_starts=1))
small.enter_stage(0)
small.run_episode(learn=True)
small.evaluate_now(0)
before = rss()
trainer = DDPGTrainer(config)
trainer.replay.states.fill_(1.0); trainer.replay.next_states.fill_(1.0)  # touch every page
trainer.replay.actions.fill_(1.0); trainer.replay.rewards.fill_(1.0)
trainer.enter_stage(0)
trainer.run_episode(learn=True)
trainer.evaluate_now(0)
print(json.dumps(rss() - before))
"""


@pytest.mark.parametrize(
    "config",
    [
        dict(task="two_cartpoles", experiments=4, buffer_size=300_000, eval_starts=25,
             episode_steps=80, batch_size=64),
        dict(task="pendulum", experiments=8, buffer_size=200_000, actor_hidden=400,
             critic_hidden=600, episode_steps=80, batch_size=256),
    ],
)  # fmt: skip
def test_the_estimate_bounds_what_a_run_really_allocates(config):
    """Oracle: the resident memory a real DDPGTrainer adds, in a process that has trained a
    tiny run already, once its replay is filled, an episode is trained and an evaluation
    is run. The estimate must cover it, and not by
    more than 4x plus the fixed per-run allowance."""
    cfg = ExperimentConfig(torch_threads=1, **config)
    out = subprocess.run(
        [sys.executable, "-c", MEASURE, cfg.model_dump_json()],
        capture_output=True, text=True, check=True, timeout=300,
    )  # fmt: skip
    measured = json.loads(out.stdout.strip().splitlines()[-1])
    estimate = estimate_memory(cfg)
    assert estimate.total >= measured, (estimate.parts, measured)
    assert estimate.total - estimate.parts["base"] <= 4 * measured + 2**20
