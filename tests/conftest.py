"""Shared fixtures. ``twin_pendulums`` is a fast, MuJoCo-free analogue of TwoCartpoles for
engine tests: two independent copies of the thesis's pendulum, reward 0.5 r1 + 0.5 r2,
named in TwoCartpoles' style (positions of both first, then velocities), so curricula,
decentralized agents and masks can be tested in milliseconds."""

from __future__ import annotations

import json
import os

# One intra-op thread per process, set before torch is imported, inherited by the CLI
# subprocesses the tests start. The networks here gain nothing from a second thread on
# two cores, and several processes each spinning two OpenMP threads slowed the suite
# thirtyfold (measured: tests/test_engine.py 7.5 s alone, 238 s beside another run).
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pytest

from flexrl_core.tasks import task_names
from flexrl_core.tasks.base import StepResult, Task, TaskSpec, register
from flexrl_core.tasks.pendulum import Pendulum

# The order xdist hands files out in (``--dist loadfile --no-loadscope-reorder``, the
# Makefile's): the longest files first, by their measured time (longest-processing-time
# first, so no long file starts last and runs alone), then the others by number of tests,
# as xdist's own reorder would. With that reorder a file of one test goes last, so the A6
# learning run (100 s) started at the end and ran alone while the other worker idled
# (issue 23; a 2-core AVX2 EPYC). Within a file the order is the file's own. Without
# ``--no-loadscope-reorder`` xdist sorts by test count again, which is only slower.
LONGEST_FIRST = (  # seconds of one worker, measured (2-core AVX2 EPYC, 23 Dec 2026)
    "test_search.py",  # 348
    "test_studies.py",  # 177
    "test_e2e_dashboard.py",  # 118
    "test_viewer_clients.py",  # 109
    "test_e2e_page.py",  # 94
    "test_pendulum_a6_learns.py",  # 94
    "test_batched_studies.py",  # 68
    "test_fuzz_api.py",  # 67
    "test_e2e_import.py",  # 45 (24 Dec)
    "test_td3_sac.py",  # 37 (24 Dec)
    "test_cli.py",  # 66
    "test_reacher_learning.py",  # 61
    "test_pendulum_dqn_learns.py",  # 61
    "test_dmc_suite.py",  # 60
    "test_viewer.py",  # 60
    "test_study_workers.py",  # 58
    "test_resume.py",  # 57
    "test_remote_token.py",  # 52
    "test_batched.py",  # 51
    "test_policy_import.py",  # 30 (24 Dec)
    "test_load.py",  # 48
    "test_tabular.py",  # 37
    "test_study_api.py",  # 30
    "test_e2e_studies.py",  # 29
    "test_maze.py",  # 23
    "test_api.py",  # 21
    "test_jobs.py",  # 15
    "test_engine.py",  # 15
    "test_learning.py",  # 13
    "test_resources.py",  # 11
    "test_tasks.py",  # 10
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    counts = Counter(item.path.name for item in items)

    def key(item: pytest.Item) -> tuple[int, int, str]:
        name = item.path.name
        first = LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)
        return first, -counts[name], name

    items.sort(key=key)  # stable: a file's tests keep their order


TWIN_SPEC = TaskSpec(
    name="twin_pendulums",
    description="test task: two independent pendulums",
    observation_names=("p1/cos", "p1/sin", "p2/cos", "p2/sin", "p1/ang_vel", "p2/ang_vel"),
    action_names=("p1/torque", "p2/torque"),
    action_low=(-5.0, -5.0),
    action_high=(5.0, 5.0),
    reward_components=("p1", "p2"),
    episode_steps=40,
    control_timestep=0.05,
    subtasks={"p1": ("p1/*",), "p2": ("p2/*",)},
    uses_mujoco=False,
)


class TwinPendulums(Task):
    spec = TWIN_SPEC

    def __init__(self, num_instances: int = 1, spec: TaskSpec | None = None) -> None:
        super().__init__(num_instances, spec)
        self.poles = [Pendulum(num_instances), Pendulum(num_instances)]
        self.sent_actions: list[np.ndarray] = []  # every action the task received
        self.given_components: list[np.ndarray] = []  # every (N, 2) reward split it returned

    def _obs(self, o1: np.ndarray, o2: np.ndarray) -> np.ndarray:
        return np.concatenate([o1[:, :2], o2[:, :2], o1[:, 2:], o2[:, 2:]], axis=1)

    def reset(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        self._check_rngs(rngs)
        return self._obs(self.poles[0].reset(rngs), self.poles[1].reset(rngs))

    def step(self, actions: np.ndarray) -> StepResult:
        self.sent_actions.append(actions.copy())
        r1 = self.poles[0].step(actions[:, :1])
        r2 = self.poles[1].step(actions[:, 1:])
        comps = np.stack([0.5 * r1.reward, 0.5 * r2.reward], axis=1)
        self.given_components.append(comps)
        return StepResult(self._obs(r1.observation, r2.observation), comps.sum(1), comps)

    def qpos(self) -> np.ndarray:
        return np.concatenate([p.qpos() for p in self.poles], axis=1)


if "twin_pendulums" not in task_names():
    register("twin_pendulums", TWIN_SPEC)(TwinPendulums)

# Thesis Table 2 written for the twin pendulums: stage 0 observes/controls pole 1 only.
TWIN_CURRICULUM = [
    {"start_episode": 0, "states": [1, 1, 0, 0, 1, 0], "actions": [1, 0]},
    {"start_episode": 2, "states": ["*"], "actions": ["*"]},
]


@pytest.fixture
def twin_curriculum() -> list[dict]:
    return [dict(s) for s in TWIN_CURRICULUM]


# Test files that start a local Ray run side by side on the suite's two workers: every
# local Ray is started with ``address="local"`` (the tests' fixtures and
# ``ray_backend.connect_ray``), a new cluster of its own. Ray's default joined a cluster
# already running on the machine, and one's shutdown then broke the other's trials (seen as
# two failures when test_search.py and test_studies.py ran side by side); they took turns
# under a file lock until that was mended at its cause.


def tune_trial_progress(trials: Iterable[Path]) -> list[tuple[int, int]]:
    """(checkpoints written, worker pid) of each of Tune's trial folders ``trials``: the
    trials' own progress (the driver's store lags them by several episodes on a loaded
    machine) and the pid their latest result names; a trial yet to report is left out."""
    out = []
    for trial in trials:
        numbers = [int(c.name.rsplit("_", 1)[1]) for c in trial.glob("checkpoint_*")]
        try:
            lines = (trial / "result.json").read_text().splitlines()
            pid = json.loads(lines[-1])["pid"]
        except (OSError, IndexError, KeyError, ValueError):
            continue
        out.append((max(numbers, default=-1) + 1, pid))
    return out


def own_ray_trial_pids() -> list[int]:
    """Ray Tune trial processes (``ray::ImplicitFunc``) under this test process only (its
    raylet's workers): a search running beside the suite has trials of its own, and a test
    that killed one of those left its own trials unkilled."""
    children: dict[int, list[int]] = {}
    titles: dict[int, bytes] = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            ppid = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
            titles[int(proc.name)] = (proc / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(proc.name))
    todo, mine = [os.getpid()], []
    while todo:
        pid = todo.pop()
        for c in children.get(pid, []):
            todo.append(c)
            if titles.get(c, b"").startswith(b"ray::ImplicitFunc"):
                mine.append(c)
    return mine
