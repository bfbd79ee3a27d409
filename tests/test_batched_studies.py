"""``flexrl study --batch`` (issue 24 §2): the variants that can share one learner set
train together in one unit per turn, and every run stores what it stores alone
(``tests/test_batched.py`` tests the sharing itself)."""

import contextlib
import signal
import sqlite3
import threading

import pytest
from test_cli import flexrl, start_flexrl, wait_for
from test_study_turns import stored

from flexrl_core import RunStore
from flexrl_core.studies import load_study, run_study
from flexrl_core.studies.runner import StudyRunner
from flexrl_core.studies.turns import plan_units

NOISE_STUDY = """
name = "noise"
title = "pendulum at three noise levels and a faster critic"
comparison = "normal DDPG on the pendulum"

[[variants]]
name = "base"
preset = "pendulum-quick"
overrides = {{eval_interval = 2, eval_starts = 2, batch_size = 16}}

[[sweeps]]
variant = "base"
field = "ou_sigma"
values = [0.1, 0.3, 0.6]

[[variants]]
name = "fast-critic"
preset = "pendulum-quick"
overrides = {{eval_interval = 2, eval_starts = 2, batch_size = 16, critic_lr = 3e-3}}

[scales.medium]
seeds = 2
episodes = {episodes}
episode_steps = {steps}
"""


def _noise_study(tmp_path):
    path = tmp_path / "noise.toml"
    # 16 episodes: the Ctrl-C test must find the study still training after its first one
    # (at 5, a quiet AVX-512 machine finished it before the signal arrived; at 8, the
    # whole suite on a 2-core EPYC, a loaded test process saw the first episode late)
    path.write_text(NOISE_STUDY.format(episodes=16, steps=40))
    return path


@pytest.fixture(scope="module")
def unbatched(tmp_path_factory):
    """The noise study trained the ordinary way: the oracle of both batched studies."""
    folder = tmp_path_factory.mktemp("unbatched")
    outcome = run_study(load_study(_noise_study(folder)), "medium", folder, torch_threads=1)
    assert outcome.status == "finished"
    with RunStore(folder) as store:
        return {r.name: stored(folder, r.id) for r in store.list_runs()}


def _by_name(data):
    with RunStore(data) as store:
        return {r.name: stored(data, r.id) for r in store.list_runs()}


def test_plan_units_groups_equal_variants_and_shares_them_out_among_workers(tmp_path):
    runner = StudyRunner(load_study(_noise_study(tmp_path)), "medium", tmp_path, batch=True)
    with RunStore(tmp_path) as store:
        runner.ensure_runs(store)
    todo = list(runner.configs)
    sweep = [v for v in todo if v != "fast-critic"]
    assert len(sweep) == 3
    assert plan_units(runner, todo) == [sweep, ["fast-critic"]]
    # a worker's share is 2 of the 4 variants: the sweep is cut into 2 + 1
    assert plan_units(runner, todo, workers=2) == [sweep[:2], sweep[2:], ["fast-critic"]]
    assert plan_units(runner, todo, workers=4) == [[v] for v in sweep] + [["fast-critic"]]
    runner.batch = False
    assert plan_units(runner, todo) == [[v] for v in todo]


def test_a_batched_study_in_two_workers_stores_what_an_unbatched_one_stores(tmp_path, unbatched):
    study = load_study(_noise_study(tmp_path))
    lines: list[str] = []
    batched = run_study(
        study,
        "medium",
        tmp_path / "batched",
        torch_threads=1,
        chunk=2,
        workers=2,
        batch=True,
        log=lines.append,
    )
    assert batched.status == "finished"
    assert any("together in a worker" in line for line in lines), lines
    got = _by_name(tmp_path / "batched")
    assert got.keys() == unbatched.keys() and len(got) == 4
    for name, numbers in unbatched.items():
        assert numbers and got[name] == numbers, name
    assert batched.summary["cost"]["cpu_s"] > 0
    # again: nothing left to train, the study stays finished
    again = run_study(study, "medium", tmp_path / "batched", torch_threads=1, batch=True)
    assert again.status == "finished"


def test_ctrl_c_leaves_a_batched_study_resumable_to_the_same_numbers(tmp_path, unbatched):
    """SIGINT reaches the thread that computes for the group; every run of the group is
    left interrupted at its latest checkpoint, and the same command finishes the study to
    the numbers of an unbatched one."""
    path = _noise_study(tmp_path)
    data = tmp_path / "batched"
    cmd = ["study", path, "--scale", "medium", "--batch", "--workers", "1", "--torch-threads", "1"]
    proc = start_flexrl(*cmd, data=data)
    said: list[str] = []  # the study's log, read as it comes: it says when the group trains
    reader = threading.Thread(target=lambda: said.extend(proc.stderr), daemon=True)
    reader.start()

    def group() -> list[tuple[str, int]]:
        # read-only, straight from SQLite: opening a RunStore per poll (it reaps and tidies)
        # was slow enough under load that the whole 16-episode study ended unseen
        uri = f"file:{data / 'flexrl.db'}?mode=ro"
        with contextlib.closing(sqlite3.connect(uri, uri=True, timeout=5)) as db:
            query = "SELECT status, episodes_done FROM runs WHERE name LIKE '%ou_sigma%'"
            return db.execute(query).fetchall()

    def training() -> bool:  # the group's runs claimed (or already past it: the test fails)
        rows = group()
        return len(rows) == 3 and all(s != "queued" for s, _ in rows)

    try:
        # SIGINT while the group trains: once its runs are claimed for it, after its first
        # episode if the store shows one within 3 s
        wait_for(lambda: any("together" in line for line in said), timeout=120)
        wait_for(training, timeout=60, every=0.01)
        with contextlib.suppress(AssertionError):
            wait_for(lambda: any(done >= 1 for _, done in group()), timeout=3, every=0.01)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 130, "".join(said)
    finally:
        proc.kill()
    with RunStore(data) as store:
        statuses = {r.name: r.status for r in store.list_runs()}
    sweep = {n: s for n, s in statuses.items() if "ou_sigma" in n}
    assert len(sweep) == 3 and set(sweep.values()) == {"interrupted"}, statuses
    flexrl(*cmd, data=data, check=0, timeout=300)
    assert _by_name(data) == unbatched
