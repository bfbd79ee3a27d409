"""Exact resume (issue 24): a run stopped anywhere continues bit for bit, and a fault of
the machine (a full disk) leaves it resumable instead of failed.

The oracle is always an uninterrupted run of the same config and seeds: every stored
training and evaluation number and every final weight must be *equal*, not close."""

import errno
import json
import signal
import sqlite3
import time

import numpy as np
import pytest
import torch
from test_cli import TINY_SET, flexrl, start_flexrl, wait_for

from flexrl_core import RunStore
from flexrl_core.config import ExperimentConfig
from flexrl_core.faults import EnvironmentFaultError, environment_fault
from flexrl_core.runs import load_agent, train
from flexrl_core.store import CheckpointError, files
from flexrl_core.trainers import make_trainer

SMALL = dict(actor_hidden=16, critic_hidden=24, critic_column_hidden=12, batch_size=16)

# TwoCartpoles (real MuJoCo), thesis Table 2 with the switch at episode 4 of 8
CLI_CONFIG = """
task = "two_cartpoles"
episodes = 8
episode_steps = 40
experiments = 2
eval_interval = 2
seed = 7
[[curriculum]]
start_episode = 0
states = ["cart1/*"]
actions = ["cart1/force"]
[[curriculum]]
start_episode = 4
"""


def stored_numbers(data, run_id):
    """Every metric row and the latest weights of a run."""
    with RunStore(data) as store:
        rows = [
            (m.kind, m.episode, m.stage, m.experiment, m.value, m.std, m.components, m.critic_loss)
            for m in store.metrics(run_id)
        ]
        status = store.get_run(run_id).status
    weights = load_agent(data, run_id, "latest").learners.state_dict()
    return status, sorted(rows), weights


def assert_same_weights(a, b):
    for key in ("actor", "critic", "actor_target", "critic_target"):
        for name in a[key]:
            assert torch.equal(a[key][name], b[key][name]), f"{key}.{name} differs"
    assert a["updates"] == b["updates"]


def train_cli(data, config, *extra):
    proc = flexrl("train", "--config", config, *TINY_SET, "--json", *extra, data=data, check=0)
    return json.loads(proc.stdout.strip().splitlines()[-1])["run_id"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run every interrupted one is compared with."""
    data = tmp_path_factory.mktemp("reference")
    config = data / "run.toml"
    config.write_text(CLI_CONFIG)
    run_id = train_cli(data, config)
    return config, stored_numbers(data, run_id)


@pytest.mark.parametrize("kill_after", [2, 5], ids=["in stage 0", "after the switch (episode 4)"])
def test_a_killed_flexrl_train_resumes_bit_for_bit(tmp_path, reference, kill_after):
    config, (_, ref_rows, ref_weights) = reference
    proc = start_flexrl("train", "--config", config, *TINY_SET, "--json", data=tmp_path)
    try:

        def checkpointed():
            with RunStore(tmp_path) as store:
                runs = store.list_runs()
                if runs and any(
                    c.tag == "latest" and c.episode >= kill_after - 1
                    for c in store.checkpoints(runs[0].id)
                ):
                    return runs[0].id
            return None

        run_id = wait_for(checkpointed, timeout=120, every=0.02)
        time.sleep(0.15)  # into the next episode: the kill lands mid-episode
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    with RunStore(tmp_path) as store:
        run = store.get_run(run_id)
        assert run.status == "interrupted", run.status
        assert run.episodes_done < 8, "the kill came too late to test anything"
    resumed = flexrl("resume", run_id, "--json", data=tmp_path, check=0, timeout=300)
    assert "bit for bit" in resumed.stderr
    status, rows, weights = stored_numbers(tmp_path, run_id)
    assert status == "finished"
    assert rows == ref_rows  # every training and evaluation number, exactly
    assert_same_weights(weights, ref_weights)
    with RunStore(tmp_path) as store:
        resumed_events = [e for e in store.events_after(run_id) if e.kind == "resumed"]
        assert resumed_events and all(e.data["exact"] for e in resumed_events)


# -- in-process: every method with state beyond the networks -------------------------------
def twin(**kw):
    from conftest import TWIN_CURRICULUM

    base = dict(
        task="twin_pendulums",
        curriculum=[dict(s) for s in TWIN_CURRICULUM],
        episodes=5,
        episode_steps=30,
        experiments=2,
        eval_interval=2,
        eval_starts=2,
        **SMALL,
    )
    return ExperimentConfig(**{**base, **kw})


CASES = {
    "flexible": twin(),
    "keep replay, mixed batches": twin(replay_at_switch="mix"),
    "kickstarting": twin(distill_weight=0.5, distill_decay_episodes=2.0),
    "lower noise on learned actions": twin(noise_sigmas=[[0.3, 0.3], [0.1, 0.3]]),
    "decentralized": twin(algorithm="decentralized", curriculum=None),
    # issue 39: twin critics, TD3's smoothing noise and SAC's samples and α from generators
    # a checkpoint carries
    "flexible td3": twin(algorithm="td3", td3={"policy_delay": 2}),
    "flexible sac": twin(algorithm="sac"),
    "decentralized sac": twin(algorithm="sac", sac={"decentralized": True}, curriculum=None),
    "dqn (chapter 2)": ExperimentConfig(
        task="pendulum",
        algorithm="dqn",
        episodes=4,
        episode_steps=40,
        experiments=2,
        eval_interval=2,
        eval_starts=2,
        batch_size=16,
    ),
}


def run_through(config, stop_after=None, state=None):
    """Train ``config`` (from ``state``); with ``stop_after`` return the state after that
    many episodes instead of finishing. The events, for comparison."""
    trainer = make_trainer(config)
    if state is not None:
        trainer.load_state_dict(state)
    events, saved = [], {}

    class Stop:
        def is_set(self):
            return stop_after is not None and trainer.episode >= stop_after

    def after(tr, evaluation):
        if stop_after is not None and tr.episode == stop_after:
            saved["state"] = files.decode_state(files.encode_state(tr.state_dict()))

    trainer.run(events.append, Stop(), after)
    return [e for e in events if e.kind in ("episode", "evaluation")], saved.get("state"), trainer


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("stop_after", [1, 3])
def test_resumed_from_latest_every_method_continues_exactly(case, stop_after):
    config = CASES[case]
    whole, _, done = run_through(config)
    first, state, _ = run_through(config, stop_after=stop_after)
    assert state is not None and "resume" in state
    rest, _, resumed = run_through(config, state=state)
    assert [e.to_dict() for e in first + rest] == [e.to_dict() for e in whole]
    a, b = done.agent.learners.state_dict(), resumed.agent.learners.state_dict()
    flat_a = {k: v for k, v in a.items() if isinstance(v, dict)}
    for part, tensors in flat_a.items():
        for name, value in tensors.items():
            if torch.is_tensor(value):
                assert torch.equal(value, b[part][name]), f"{case}: {part}.{name}"
    _same_adam(a, b, case)


def _same_adam(a: dict, b: dict, what: str) -> None:
    """Both learner states' Adam moments and step counts, entry by entry (every optimiser
    state among them: DDPG's actor and critic, DQN's one)."""
    opts = [k for k, v in a.items() if isinstance(v, dict) and "param_groups" in v]
    assert opts, f"{what}: no optimiser state"
    for opt in opts:
        sa, sb = a[opt]["state"], b[opt]["state"]
        assert set(sa) == set(sb), f"{what}: {opt} has state for other parameters"
        for i in sa:
            for key in ("step", "exp_avg", "exp_avg_sq"):
                assert torch.equal(sa[i][key], sb[i][key]), f"{what}: {opt}[{i}].{key}"


@pytest.mark.parametrize("case", ["flexible", "kickstarting", "decentralized", "dqn (chapter 2)"])
def test_a_checkpoint_written_through_torch_optim_resumes_exactly(case, monkeypatch):
    """Runs stored before flexrl had its own Adam (``flexrl_core/optim.py``) resume bit for
    bit: the run trained and checkpointed with ``torch.optim.Adam(fused=True)``, as the
    code did until December 2026, continues under ``FusedAdam`` exactly as it would have
    continued under torch.optim."""
    import flexrl_core.agents.ddpg as ddpg
    import flexrl_core.agents.dqn as dqn

    config = CASES[case]
    with monkeypatch.context() as m:
        m.setattr(
            ddpg,
            "FusedAdam",
            lambda params, lr, segments=None: torch.optim.Adam(params, lr, fused=True),
        )
        m.setattr(dqn, "Adam", lambda params, lr: torch.optim.Adam(params, lr))  # unfused
        whole, _, done = run_through(config)
        first, state, _ = run_through(config, stop_after=3)
    rest, _, resumed = run_through(config, state=state)

    def optimiser(trainer):
        learners = trainer.agent.learners
        return learners.opt if hasattr(learners, "opt") else learners.actor_opt

    assert isinstance(optimiser(done), torch.optim.Optimizer)  # the old path wrote it
    assert not isinstance(optimiser(resumed), torch.optim.Optimizer)  # flexrl's continued
    a, b = done.agent.learners.state_dict(), resumed.agent.learners.state_dict()
    assert [e.to_dict() for e in first + rest] == [e.to_dict() for e in whole]
    for part, tensors in a.items():
        if isinstance(tensors, dict) and "param_groups" not in tensors:  # the networks
            for name, value in tensors.items():
                if torch.is_tensor(value):
                    assert torch.equal(value, b[part][name]), f"{case}: {part}.{name}"
    _same_adam(a, b, case)


def test_a_checkpoint_without_its_replay_resumes_with_warm_up_and_says_so(tmp_path, caplog):
    """Evaluation and stage-end checkpoints are written without the replay memory; a
    resume from one (the latest damaged) re-enters the stage, records exact=False and
    warns, naming the damaged checkpoints and what it resumes from."""
    config = twin(episodes=4)
    run_id = train(config, data_dir=tmp_path).run_id
    with RunStore(tmp_path) as store:
        cks = {c.tag: c for c in store.checkpoints(run_id)}
        latest, lean = cks["latest"], cks["stage-1-end"]  # both after episode 3
        assert latest.episode == lean.episode == 3
        assert latest.path != lean.path and latest.size > lean.size
        assert "resume" in store.load_checkpoint(latest)
        assert "resume" not in store.load_checkpoint(lean)
        # stop it after episode 2, with the resume point damaged
        store.set_status(run_id, "cancelled")
    with RunStore(tmp_path) as store:
        for c in store.checkpoints(run_id):
            if c.episode >= 2:
                c.path.write_bytes(b"damaged")
    with caplog.at_level("WARNING", logger="flexrl"):
        train(None, data_dir=tmp_path, run_id=run_id)
    with RunStore(tmp_path) as store:
        resumed = [e for e in store.events_after(run_id) if e.kind == "resumed"][-1]
        assert resumed.data["exact"] is False and resumed.data["from_episode"] == 2
    (warning,) = [r.getMessage() for r in caplog.records if r.name == "flexrl"]
    assert f"run {run_id}: checkpoints latest (episode 4)" in warning and "damaged" in warning
    assert "; resuming from " in warning and warning.count("(episode 2)") == 1, warning
    assert "no replay memory" in warning, warning


def test_a_run_whose_checkpoints_are_all_damaged_is_not_started_over(tmp_path):
    """Resuming it would train from episode 0 and drop its stored episodes: refused, the
    run and its numbers left as they were."""
    config = twin(episodes=4)
    run_id = train(config, data_dir=tmp_path).run_id
    with RunStore(tmp_path) as store:
        store.set_status(run_id, "cancelled")
        before = list(store.metrics(run_id))
        for c in store.checkpoints(run_id):
            c.path.write_bytes(b"damaged")
    with pytest.raises(CheckpointError, match=r"every checkpoint is damaged.*drop its 4 stored"):
        train(None, data_dir=tmp_path, run_id=run_id)
    with RunStore(tmp_path) as store:
        assert store.get_run(run_id).status == "cancelled"
        assert before and list(store.metrics(run_id)) == before


def test_keep_resume_keeps_older_resume_points(tmp_path):
    run_id = train(twin(episodes=5), data_dir=tmp_path, keep_resume=3).run_id
    with RunStore(tmp_path) as store:
        tags = {c.tag: c.episode for c in store.checkpoints(run_id)}
    assert tags["latest"] == 4
    assert {t: e for t, e in tags.items() if t.startswith("resume-")} == {
        "resume-3": 3,
        "resume-4": 4,
    }


# -- faults of the machine ---------------------------------------------------------------
def test_faults_of_the_machine_are_told_from_faults_of_the_run():
    assert "disk is full" in environment_fault(OSError(errno.ENOSPC, "No space left on device"))
    assert "disk is full" in environment_fault(sqlite3.OperationalError("database or disk is full"))
    wrapped = RuntimeError("while saving")
    wrapped.__cause__ = OSError(errno.EIO, "Input/output error")
    assert "I/O error" in environment_fault(wrapped)
    assert environment_fault(ValueError("a bug")) is None
    assert environment_fault(OSError(errno.ENOENT, "missing")) is None


def test_a_full_disk_mid_checkpoint_leaves_the_run_resumable_and_exact(tmp_path, monkeypatch):
    config = twin(episodes=5)
    reference = train(config)
    writes = {"n": 0}
    real_write_all = files.write_all

    def fill_the_disk(f, data):  # the 4th checkpoint write fails part-way
        writes["n"] += 1
        if writes["n"] == 4:
            f.write(data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write_all(f, data)

    monkeypatch.setattr(files, "write_all", fill_the_disk)
    with pytest.raises(EnvironmentFaultError, match="disk is full"):
        train(config, data_dir=tmp_path)
    with RunStore(tmp_path) as store:
        (run,) = store.list_runs()
        assert run.status == "interrupted"
        assert "disk is full" in run.error and f"flexrl resume {run.id}" in run.error
        leftovers = list(store.checkpoint_dir(run.id).glob("*" + files.TEMP_SUFFIX))
        assert leftovers == []
        assert "failed" not in [e.data.get("status") for e in store.events_after(run.id)]
    monkeypatch.setattr(files, "write_all", real_write_all)  # space freed
    result = train(None, data_dir=tmp_path, run_id=run.id)
    assert result.status == "finished"
    with RunStore(tmp_path) as store:
        evals = [(e.episode, e.mean) for e in store.evaluations(run.id)]
    expected = [(e.episode, float(np.mean(e.returns))) for e in reference.evaluations]
    assert [e for e, _ in evals] == [e for e, _ in expected]
    np.testing.assert_allclose([m for _, m in evals], [m for _, m in expected], rtol=1e-12)


def test_a_full_database_leaves_the_run_resumable(tmp_path, monkeypatch):
    config = twin(episodes=4)
    real_record = RunStore.record
    calls = {"n": 0}

    def record(self, run_id, event):
        if event.kind == "evaluation":
            calls["n"] += 1
            if calls["n"] == 2:
                raise sqlite3.OperationalError("database or disk is full")
        return real_record(self, run_id, event)

    monkeypatch.setattr(RunStore, "record", record)
    with pytest.raises(EnvironmentFaultError):
        train(config, data_dir=tmp_path)
    monkeypatch.setattr(RunStore, "record", real_record)
    with RunStore(tmp_path) as store:
        (run,) = store.list_runs()
        assert run.status == "interrupted" and "flexrl resume" in run.error
    assert train(None, data_dir=tmp_path, run_id=run.id).status == "finished"


def test_a_diverged_run_stays_final(tmp_path, monkeypatch):
    from flexrl_core.store import StoreError
    from flexrl_core.trainers.ddpg import DDPGTrainer
    from flexrl_core.training import DivergedError

    def nan_in_episode_1(self, episode, critic_loss, returns):
        if episode == 1:
            raise DivergedError(episode, 0, "critic loss")

    monkeypatch.setattr(DDPGTrainer, "check_finite", nan_in_episode_1)
    result = train(twin(episodes=3), data_dir=tmp_path)
    assert result.status == "diverged"
    with pytest.raises(StoreError, match="diverged"):
        train(None, data_dir=tmp_path, run_id=result.run_id)
