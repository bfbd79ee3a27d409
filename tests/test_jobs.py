"""The dashboard's job manager on a real run store: queueing under ``max_jobs``, cancel
within an episode keeping what was recorded, shutdown marking runs interrupted and resume
continuing them, runs of a crashed process reaped at start, a failing job leaving the
manager working, and the server's torch-thread cap."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from flexrl_app.jobs import JobConflictError, JobManager
from flexrl_core.config import ExperimentConfig
from flexrl_core.store import RunStore
from flexrl_core.tasks.base import StepResult
from flexrl_core.tasks.pendulum import Pendulum

TINY = dict(
    task="pendulum",
    experiments=2,
    episode_steps=20,
    actor_hidden=8,
    critic_hidden=8,
    batch_size=8,
    eval_starts=2,
    eval_interval=2,
    device="cpu",
)


def config(**kw) -> ExperimentConfig:
    return ExperimentConfig(**{**TINY, "episodes": 4, **kw})


def wait_for(predicate, timeout: float = 60.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.fixture
def manager(tmp_path):
    jobs = JobManager(tmp_path, max_jobs=1, torch_threads=1)
    yield jobs
    jobs.shutdown(timeout=30)


def test_jobs_beyond_max_jobs_wait_in_order_and_all_finish(manager):
    a = manager.store.create_run(config(episodes=30))
    b = manager.store.create_run(config())
    manager.submit(a.id)
    manager.submit(b.id)
    assert manager.state(a.id) == "running"
    assert manager.state(b.id) == "queued"
    assert manager.store.get_run(b.id).status == "queued"
    assert manager.counts() == (1, 1)
    with pytest.raises(JobConflictError):
        manager.submit(b.id)  # already queued here
    # only one trains at a time: b starts after a ends
    wait_for(lambda: manager.store.get_run(b.id).status != "queued", what="b to start")
    assert manager.store.get_run(a.id).status == "finished"
    assert manager.wait_idle(60)
    assert manager.store.get_run(b.id).status == "finished"
    assert manager.counts() == (0, 0)


def test_cancel_stops_within_an_episode_and_keeps_what_was_recorded(manager):
    run = manager.store.create_run(config(episodes=400))
    manager.submit(run.id)
    wait_for(lambda: manager.store.get_run(run.id).episodes_done >= 3, what="3 episodes")
    t0 = time.monotonic()
    assert manager.cancel(manager.store.get_run(run.id)) == "stopping"
    assert manager.wait_idle(30)
    assert time.monotonic() - t0 < 5  # one 20-step episode (plus an evaluation) at most
    final = manager.store.get_run(run.id)
    assert final.status == "cancelled"
    assert 3 <= final.episodes_done < 400
    trained = {m.episode for m in manager.store.metrics(run.id, "train")}
    assert trained == set(range(final.episodes_done))  # every finished episode kept
    latest = manager.store.checkpoint(run.id, "latest")
    assert latest.episode == final.episodes_done - 1  # resumable from where it stopped
    with pytest.raises(JobConflictError, match="nothing to cancel"):
        manager.cancel(final)


def test_cancel_a_queued_job_drops_it(manager):
    first = manager.store.create_run(config(episodes=200))
    second = manager.store.create_run(config())
    manager.submit(first.id)
    manager.submit(second.id)
    assert manager.cancel(manager.store.get_run(second.id)) == "dequeued"
    assert manager.state(second.id) is None
    dropped = manager.store.get_run(second.id)
    assert dropped.status == "cancelled" and dropped.episodes_done == 0
    manager.cancel(manager.store.get_run(first.id))
    assert manager.wait_idle(30)
    assert manager.store.get_run(second.id).episodes_done == 0  # never trained


def test_shutdown_marks_interrupted_and_resume_continues_from_the_checkpoint(tmp_path):
    jobs = JobManager(tmp_path, max_jobs=1)
    running = jobs.store.create_run(config(episodes=20))
    waiting = jobs.store.create_run(config())
    jobs.submit(running.id)
    jobs.submit(waiting.id)
    wait_for(lambda: jobs.store.get_run(running.id).episodes_done >= 3, what="3 episodes")
    jobs.shutdown(timeout=30)
    with RunStore(tmp_path) as store:
        stopped = store.get_run(running.id)
        assert stopped.status == "interrupted", stopped
        assert "resume" in stopped.error
        assert store.get_run(waiting.id).status == "interrupted"
        done_before = stopped.episodes_done
    with pytest.raises(JobConflictError, match="shutting down"):
        jobs.submit(waiting.id)

    again = JobManager(tmp_path, max_jobs=2)
    try:
        again.resume(again.store.get_run(running.id))
        again.resume(again.store.get_run(waiting.id))
        assert again.wait_idle(60)
        resumed = again.store.get_run(running.id)
        assert resumed.status == "finished" and resumed.episodes_done == 20
        starts = [e.data for e in again.store.events_after(running.id) if e.kind == "started"]
        assert starts[-1]["start_episode"] == done_before  # continued, not restarted
        assert again.store.get_run(waiting.id).status == "finished"
        with pytest.raises(JobConflictError, match="finished"):
            again.resume(resumed)
    finally:
        again.shutdown()


def test_runs_left_running_by_a_dead_process_become_interrupted(tmp_path):
    with RunStore(tmp_path) as store:
        run = store.create_run(config())
    # another process claims the run and dies without finishing it (as a crash would)
    code = (
        "import sys; from flexrl_core.store import RunStore; "
        "s = RunStore(sys.argv[1]); s.start_run(sys.argv[2]); s.close()"
    )
    subprocess.run([sys.executable, "-c", code, str(tmp_path), run.id], check=True)
    jobs = JobManager(tmp_path)
    try:
        reaped = jobs.store.get_run(run.id)
        assert reaped.status == "interrupted"
        jobs.resume(reaped)  # and the dashboard can pick it up
        assert jobs.wait_idle(60)
        assert jobs.store.get_run(run.id).status == "finished"
    finally:
        jobs.shutdown()


def test_a_failing_job_is_marked_failed_and_the_next_one_still_runs(manager, monkeypatch):
    # the pendulum's physics breaks once, on the 30th step: inside the first job
    calls = {"n": 0}
    step = Pendulum.step

    def exploding(self, actions: np.ndarray) -> StepResult:
        calls["n"] += 1
        if calls["n"] == 30:
            raise FloatingPointError("the physics exploded (on purpose, in a test)")
        return step(self, actions)

    monkeypatch.setattr(Pendulum, "step", exploding)
    bad = manager.store.create_run(config(episodes=10))
    good = manager.store.create_run(config())
    manager.submit(bad.id)
    manager.submit(good.id)
    assert manager.wait_idle(60)
    failed = manager.store.get_run(bad.id)
    assert failed.status == "failed"
    assert "FloatingPointError" in failed.error
    assert manager.store.get_run(good.id).status == "finished"


def test_jobs_train_under_the_servers_thread_cap_whatever_the_run_asks(manager):
    run = manager.store.create_run(config(torch_threads=2))
    manager.submit(run.id)
    assert manager.wait_idle(60)
    assert manager.store.get_run(run.id).status == "finished"
    assert torch.get_num_threads() == 1  # the run's torch_threads=2 was not applied
    # the stored config is the user's own
    assert manager.store.get_run(run.id).config["torch_threads"] == 2


def test_progress_tracker_gives_an_eta_while_running(manager):
    run = manager.store.create_run(config(episodes=200))
    manager.submit(run.id)
    wait_for(lambda: manager.store.get_run(run.id).episodes_done >= 3, what="3 episodes")
    eta = manager.progress.eta_s(manager.store.get_run(run.id))
    assert eta is not None and 0 < eta < 600
    manager.cancel(manager.store.get_run(run.id))
    assert manager.wait_idle(30)
    assert manager.progress.eta_s(manager.store.get_run(run.id)) is None
    seq = manager.progress.last_seq(run.id)
    assert seq == manager.store.events_after(run.id)[-1].seq


def test_a_run_left_queued_by_a_crash_is_picked_up_at_the_next_start(tmp_path):
    """Issue 12.5: a crashed server leaves its queued runs `queued` in the store (no
    shutdown marked them); the next server's job manager trains them, oldest first."""
    with RunStore(tmp_path) as store:
        first = store.create_run(ExperimentConfig(**{**TINY, "episodes": 2}), name="first")
        time.sleep(0.01)
        second = store.create_run(ExperimentConfig(**{**TINY, "episodes": 2}), name="second")
        done = store.create_run(ExperimentConfig(**TINY), name="finished before")
        store.set_status(done.id, "finished")
        assert store.get_run(first.id).status == "queued"
    jobs = JobManager(tmp_path, max_jobs=1)
    try:
        assert jobs.state(first.id) is None  # nothing happens before it is asked
        assert jobs.adopt_queued() == [first.id, second.id]
        assert jobs.adopt_queued() == []  # ours now: not queued twice
        assert jobs.wait_idle(timeout=120)
        for run_id in (first.id, second.id):
            run = jobs.store.get_run(run_id)
            assert run.status == "finished" and run.episodes_done == 2, run
        assert jobs.store.get_run(done.id).episodes_done == 0  # only queued runs
    finally:
        jobs.shutdown(timeout=30)


def test_a_studys_queued_runs_are_neither_adopted_nor_resumed_by_the_server(tmp_path):
    """A study creates all its runs `queued` up front and trains them in turns in its own
    process, across sessions: a server started on that folder leaves them to it (it once
    adopted them as runs stranded by a crash, and trained hours of a study by itself), and
    its resume names the study instead of training one of them alone."""
    from flexrl_app.routes.runs import run_out

    with RunStore(tmp_path) as store:
        member = store.create_run(config(episodes=2), name="fig7/normal", study="fig7-medium-x")
        stranded = store.create_run(config(episodes=2), name="stranded")
        killed = store.create_run(config(episodes=2), name="fig7/flexible", study="fig7-medium-x")
        store.set_status(killed.id, "interrupted")  # its study was killed mid-turn
    jobs = JobManager(tmp_path, max_jobs=1)
    try:
        assert jobs.adopt_queued() == [stranded.id]
        assert jobs.wait_idle(timeout=120)
        assert jobs.store.get_run(member.id).status == "queued"  # left to its study
        assert jobs.store.get_run(member.id).episodes_done == 0
        for run_id in (member.id, killed.id):
            run = jobs.store.get_run(run_id)
            with pytest.raises(JobConflictError, match="belongs to fig7-medium-x; resume that"):
                jobs.resume(run)
            assert jobs.state(run_id) is None
            assert run_out(run, jobs.store, jobs).resumable is False  # no Resume button
        # nor is its cancel the server's: the study would train the run anyway
        with pytest.raises(JobConflictError, match="waiting its turn in fig7-medium-x"):
            jobs.cancel(jobs.store.get_run(member.id))
        assert jobs.store.get_run(member.id).status == "queued"
        assert jobs.store.get_run(killed.id).status == "interrupted"  # untouched
        other = jobs.store.get_run(stranded.id)
        assert other.status == "finished"
        jobs.store.set_status(stranded.id, "cancelled")
        assert run_out(jobs.store.get_run(stranded.id), jobs.store, jobs).resumable is True
    finally:
        jobs.shutdown(timeout=30)


def test_jobs_share_one_memory_budget_and_queue_rather_than_overcommit(tmp_path):
    """Two jobs that each fit the budget but not together run one after the other, even
    with a free slot; a run larger than the budget alone is refused at submit."""
    from flexrl_core.resources import TooLargeError, estimate_memory

    big = config(episodes=6, buffer_size=400_000)  # ~10 MB of replay each
    need = estimate_memory(big).total
    jobs = JobManager(tmp_path, max_jobs=2, torch_threads=1, memory_budget=int(1.5 * need))
    try:
        a, b = jobs.store.create_run(big), jobs.store.create_run(big)
        jobs.submit(a.id)
        jobs.submit(b.id)
        assert (jobs.state(a.id), jobs.state(b.id)) == ("running", "queued")
        wait_for(lambda: jobs.state(b.id) == "running", what="b starts once a has ended")
        assert jobs.store.get_run(a.id).status == "finished"
        assert jobs.wait_idle(timeout=120)
        assert jobs.store.get_run(b.id).status == "finished"

        huge = jobs.store.create_run(config(buffer_size=100_000_000))
        with pytest.raises(TooLargeError, match="buffer_size"):
            jobs.submit(huge.id)
        assert jobs.state(huge.id) is None
    finally:
        jobs.shutdown(timeout=30)
