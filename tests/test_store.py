"""The run store on real SQLite files and real checkpoint files (flexrl_core/store.py)."""

import hashlib
import json
import sqlite3
import subprocess
import sys
import threading

import numpy as np
import pytest
import torch

from flexrl_core import ExperimentConfig, RunStore, load_agent, make_task, train
from flexrl_core.evaluation import evaluate
from flexrl_core.events import EpisodeEnd, Evaluation, RunEnded, RunStarted, StageSwitch
from flexrl_core.store import (
    DB_NAME,
    EVAL_CHECKPOINTS_KEPT,
    SCHEMA_VERSION,
    CheckpointError,
    StoreError,
    UnknownRunError,
)

TINY = dict(
    actor_hidden=8,
    critic_hidden=8,
    critic_column_hidden=8,
    batch_size=8,
    eval_starts=2,
    torch_threads=1,
)


def tiny_config(**kw) -> ExperimentConfig:
    base = dict(task="pendulum", episodes=4, experiments=2, episode_steps=20, eval_interval=2)
    return ExperimentConfig(**{**base, **TINY, **kw})


def sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_runs_metrics_and_events_roundtrip(tmp_path):
    store = RunStore(tmp_path)
    run = store.create_run(tiny_config(), name="roundtrip")
    assert run.status == "queued" and run.name == "roundtrip"
    store.start_run(run.id)
    store.record(run.id, RunStarted(experiments=2, episodes=4, stages=[0]))
    store.record(
        run.id,
        EpisodeEnd(0, 0, returns=[1.5, 2.5], components=[[1.5], [2.5]], critic_loss=[0.1, 0.2]),
    )
    store.record(run.id, StageSwitch(episode=1, stage=1))
    store.record(
        run.id,
        Evaluation(1, 1, returns=[3.0, 5.0], returns_std=[1.0, 0.0], components=[[3.0], [5.0]]),
    )
    store.record(run.id, RunEnded("finished", 2))
    store.close()

    again = RunStore(tmp_path)  # a fresh connection reads what the first committed
    got = again.get_run(run.id[:5])  # a unique prefix works as an id
    assert got.id == run.id and got.status == "finished" and got.episodes_done == 1
    assert got.experiment_config() == tiny_config()
    train_rows = again.metrics(run.id, "train")
    assert [(m.episode, m.stage, m.experiment, m.value, m.critic_loss) for m in train_rows] == [
        (0, 0, 0, 1.5, 0.1),
        (0, 0, 1, 2.5, 0.2),
    ]
    assert train_rows[0].std is None
    eval_rows = again.metrics(run.id, "eval")
    assert [(m.stage, m.value, m.std, m.components) for m in eval_rows] == [
        (1, 3.0, 1.0, (3.0,)),
        (1, 5.0, 0.0, (5.0,)),
    ]
    summary = again.latest_evaluation(run.id)
    assert summary.mean == 4.0
    assert summary.std == pytest.approx(np.sqrt((1.0 + 1.0 + 0.0 + 1.0) / 2))  # pooled
    events = again.events_after(run.id, 0)
    seqs = [e.seq for e in events]
    assert seqs == list(range(1, len(events) + 1))
    kinds = [e.kind for e in events]
    assert kinds[-5:] == ["started", "episode", "stage", "evaluation", "ended"]
    # a stream resumes after the last sequence number it saw
    tail = again.events_after(run.id, events[-3].seq)
    assert [e.kind for e in tail] == ["evaluation", "ended"]
    assert tail[0].data["returns"] == [3.0, 5.0]
    with pytest.raises(UnknownRunError, match="no run 'nope'"):
        again.get_run("nope")
    again.close()


def test_wal_mode_and_schema_version(tmp_path):
    with RunStore(tmp_path) as store:
        assert store.journal_mode == "wal"
        assert store.schema_version() == SCHEMA_VERSION
    raw = sqlite3.connect(tmp_path / DB_NAME)
    assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"  # kept in the file
    assert raw.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    raw.close()


def test_newer_schema_is_refused_and_left_untouched(tmp_path):
    with RunStore(tmp_path) as store:
        store.create_run(tiny_config())
    raw = sqlite3.connect(tmp_path / DB_NAME)
    raw.execute("PRAGMA journal_mode = DELETE")  # fold the WAL in, so the file is all of it
    raw.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    raw.close()
    before = sha(tmp_path / DB_NAME)
    with pytest.raises(StoreError, match="newer flexrl"):
        RunStore(tmp_path)
    assert sha(tmp_path / DB_NAME) == before


@pytest.mark.parametrize("damage", ["garbage", "foreign", "torn"])
def test_corrupt_or_foreign_database_is_refused_and_left_untouched(tmp_path, damage):
    db = tmp_path / DB_NAME
    if damage == "garbage":
        db.write_bytes(b"this is not sqlite at all " * 200)
    elif damage == "foreign":
        raw = sqlite3.connect(db)
        raw.execute("CREATE TABLE notes (x)")
        raw.commit()
        raw.close()
    else:  # a real flexrl database with a page overwritten in the middle
        with RunStore(tmp_path) as store:
            for _ in range(30):
                store.create_run(tiny_config())
        raw = sqlite3.connect(db)
        raw.execute("PRAGMA journal_mode = DELETE")
        raw.close()
        data = bytearray(db.read_bytes())
        page = 4096
        assert len(data) >= 3 * page
        data[page : 3 * page] = b"\xff" * (2 * page)
        db.write_bytes(bytes(data))
    before = sha(db)
    with pytest.raises(StoreError, match="left untouched"):
        RunStore(tmp_path)
    assert sha(db) == before


def test_checkpoints_atomic_verified_and_pruned(tmp_path):
    store = RunStore(tmp_path)
    run = store.create_run(tiny_config())
    folder = store.checkpoint_dir(run.id)
    for ep in range(5):
        store.save_checkpoint(
            run.id,
            {"episode": ep + 1, "w": torch.arange(3.0) * ep},
            ep,
            0,
            [f"eval-{ep}", "latest"],
        )
    store.save_checkpoint(run.id, {"episode": 6, "w": 1}, 5, 0, ["stage-0-end", "latest"])
    tags = sorted(r.tag for r in store.checkpoints(run.id))
    kept_evals = [f"eval-{ep}" for ep in range(5)][-EVAL_CHECKPOINTS_KEPT:]
    assert tags == sorted([*kept_evals, "latest", "stage-0-end"])
    # pruned evaluation checkpoints lost their files; one file may carry several tags
    assert len(list(folder.glob("*.pt"))) == EVAL_CHECKPOINTS_KEPT + 1

    # a crash between writing and renaming leaves a temp file; a crash between renaming
    # and recording leaves an unrecorded file: neither is ever read as a checkpoint
    (folder / ".ep000099-dead.pt.partial").write_bytes(b"half a checkp")
    (folder / "ep000099-dead.pt").write_bytes(b"not recorded")
    store.close()
    store = RunStore(tmp_path)
    assert store.checkpoint(run.id).episode == 5  # the newest recorded one
    assert store.checkpoint(run.id, "latest").tag == "latest"
    with pytest.raises(CheckpointError, match="has no checkpoint 'eval-0'"):
        store.checkpoint(run.id, "eval-0")

    # a truncated file is detected on load, and resuming falls back to an older good one
    newest = store.checkpoint(run.id, "stage-0-end")
    assert store.load_checkpoint(newest)["w"] == 1
    newest.path.write_bytes(newest.path.read_bytes()[: newest.size // 2])
    with pytest.raises(CheckpointError, match="damaged"):
        store.load_checkpoint(newest)
    record, state = store.latest_good_checkpoint(run.id)
    assert record.episode == 4 and state["episode"] == 5
    store.close()


def test_dead_running_run_is_marked_interrupted_live_one_is_not(tmp_path):
    store = RunStore(tmp_path)
    live = store.create_run(tiny_config(), name="live")
    store.start_run(live.id)  # claimed by this (live) process
    dead = store.create_run(tiny_config(), name="dead")
    store.start_run(dead.id)
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    with sqlite3.connect(tmp_path / DB_NAME) as raw:
        raw.execute("UPDATE runs SET pid = ? WHERE id = ?", (gone.pid, dead.id))
    store.close()
    with RunStore(tmp_path) as again:
        assert again.get_run(dead.id).status == "interrupted"
        assert "resume" in again.get_run(dead.id).error
        assert again.get_run(live.id).status == "running"
        with pytest.raises(StoreError, match="already running"):
            again.start_run(live.id)
        assert again.events_after(dead.id)[-1].data["status"] == "interrupted"


def test_threads_write_and_read_one_store(tmp_path):
    """The web job manager's pattern: a training thread writes, an API thread polls."""
    store = RunStore(tmp_path)
    run = store.create_run(tiny_config())
    n = 60
    seen: list[int] = []
    errors: list[BaseException] = []

    def writer():
        try:
            for ep in range(n):
                store.record(run.id, EpisodeEnd(ep, 0, [float(ep), 0.0], [[float(ep)], [0.0]]))
        except BaseException as exc:
            errors.append(exc)

    def reader():
        try:
            last = 0
            while len(seen) < n:
                for e in store.events_after(run.id, last):
                    if e.kind == "episode":
                        seen.append(e.data["episode"])
                    last = e.seq
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=writer), threading.Thread(target=reader)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors
    assert seen == list(range(n))
    assert len(store.metrics(run.id, "train")) == 2 * n
    store.close()


def test_train_into_store_and_load_agent_matches_the_trained_agent(tmp_path, twin_curriculum):
    cfg = ExperimentConfig(
        task="twin_pendulums", curriculum=twin_curriculum, episodes=4, experiments=2, **TINY
    )
    result = train(cfg, data_dir=tmp_path, name="twin")
    assert result.status == "finished" and result.run_id
    with RunStore(tmp_path) as store:
        run = store.get_run(result.run_id)
        assert run.status == "finished" and run.episodes_done == 4 and run.name == "twin"
        tags = {r.tag for r in store.checkpoints(run.id)}
        assert {"stage-0-end", "stage-1-end", "latest"} <= tags
        evals = store.evaluations(run.id)
        assert [e.episode for e in evals] == [ev.episode for ev in result.evaluations]
        assert evals[-1].returns == tuple(result.final_evaluation().returns)

    agent = load_agent(tmp_path, result.run_id)  # the newest checkpoint: the final weights
    trained = result.agent
    assert agent.stage == trained.stage == 1
    rng = np.random.default_rng(3)
    states = rng.normal(size=(2, 16, 6))
    actions = rng.uniform(-5, 5, size=(2, 16, 2))
    np.testing.assert_array_equal(agent.act(states), trained.act(states))
    np.testing.assert_array_equal(agent.q_value(states, actions), trained.q_value(states, actions))
    # the same evaluation protocol gives the same returns with either agent
    steps = cfg.episode_length()

    def rollout(a):
        task = make_task("twin_pendulums", 2 * 3)
        rngs = [np.random.default_rng(i) for i in range(6)]
        return evaluate(a, task, rngs, steps).returns

    np.testing.assert_array_equal(rollout(agent), rollout(trained))

    # the stage-0 checkpoint comes back with stage 0's masks: pole 2's torque stays zero
    first = load_agent(tmp_path, result.run_id, checkpoint="stage-0-end")
    assert first.stage == 0
    assert np.all(first.act(states)[..., 1] == 0.0)
    assert not np.array_equal(first.act(states)[..., 0], agent.act(states)[..., 0])


def test_cancelled_run_resumes_from_its_checkpoint(tmp_path):
    stop = threading.Event()

    def on_event(event):
        if event.kind == "episode" and event.episode == 2:
            stop.set()

    cfg = tiny_config(episodes=6)
    first = train(cfg, data_dir=tmp_path, on_event=on_event, stop=stop)
    assert first.status == "cancelled" and first.episodes == 3
    with RunStore(tmp_path) as store:
        assert store.get_run(first.run_id).status == "cancelled"
        assert store.checkpoint(first.run_id, "latest").episode == 2

    events = []
    second = train(None, data_dir=tmp_path, run_id=first.run_id, on_event=events.append)
    assert second.status == "finished" and second.run_id == first.run_id
    assert events[0].kind == "started" and events[0].start_episode == 3
    assert [e.episode for e in events if e.kind == "episode"] == [3, 4, 5]
    with RunStore(tmp_path) as store:
        rows = store.metrics(first.run_id, "train")
        assert [m.episode for m in rows] == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5]
        assert store.get_run(first.run_id).status == "finished"
        kinds = [e.kind for e in store.events_after(first.run_id)]
        assert "resumed" in kinds
    with pytest.raises(StoreError, match="is finished"):
        train(None, data_dir=tmp_path, run_id=first.run_id)
    with pytest.raises(ValueError, match="another config"):
        train(tiny_config(episodes=7), data_dir=tmp_path, run_id=first.run_id)


def test_runs_table_columns_are_the_run_record_fields(tmp_path):
    """RunRecord is the one declaration of a run: the table holds each of its fields."""
    from dataclasses import fields

    from flexrl_core.store import RunRecord

    with RunStore(tmp_path) as store:
        conn = sqlite3.connect(store.db_path)
        columns = {row[1] for row in conn.execute("PRAGMA table_info(runs)")}
        conn.close()
    assert {f.name for f in fields(RunRecord)} <= columns


def test_a_version_1_database_is_migrated_and_keeps_its_runs(tmp_path):
    """A data folder written before studies existed (schema v1) opens, gains the study
    column, and its runs and metrics are all still there."""
    from flexrl_core.store.schema import MIGRATIONS

    conn = sqlite3.connect(tmp_path / DB_NAME)
    for statement in MIGRATIONS[0].split(";"):
        if statement.strip():
            conn.execute(statement)
    conn.execute(
        "INSERT INTO runs (id, name, config, task, experiments, episodes, status,"
        " created_at, updated_at) VALUES ('abcd0001', 'old', ?, 'pendulum', 2, 4,"
        " 'finished', 1.0, 2.0)",
        (tiny_config().model_dump_json(),),
    )
    conn.execute(
        "INSERT INTO metrics VALUES ('abcd0001', 'eval', 1, 0, 0, 7.0, 1.0, '[7.0]', NULL)"
    )
    conn.execute("PRAGMA user_version = 1")
    conn.commit()
    conn.close()

    with RunStore(tmp_path) as store:
        assert store.schema_version() == SCHEMA_VERSION > 1
        run = store.get_run("abcd0001")
        assert (run.name, run.status, run.study) == ("old", "finished", None)
        assert store.evaluations(run.id)[0].returns == (7.0,)
        # the migrated table takes study runs like a new one
        tagged = store.create_run(tiny_config(), name="new", study="fig7-x")
        assert [r.id for r in store.list_runs(study="fig7-x")] == [tagged.id]


def test_a_version_2_database_is_rebuilt_for_imported_runs_and_loses_nothing(tmp_path):
    """v3 rebuilds the runs table (SQLite cannot alter its CHECK) to take status
    'imported'. Foreign keys cascade on delete, so a careless rebuild (DROP TABLE runs with
    them on) would delete every metric, event and checkpoint row: all are still there."""
    from flexrl_core.store.schema import MIGRATIONS

    conn = sqlite3.connect(tmp_path / DB_NAME)
    conn.execute("PRAGMA foreign_keys = ON")
    for migration in MIGRATIONS[:2]:
        for statement in migration.split(";"):
            if statement.strip():
                conn.execute(statement)
    conn.execute(
        "INSERT INTO runs (id, name, config, task, experiments, episodes, status,"
        " created_at, updated_at, study) VALUES ('abcd0002', 'old', ?, 'pendulum', 1, 4,"
        " 'finished', 1.0, 2.0, 'fig7-x')",
        (tiny_config().model_dump_json(),),
    )
    with pytest.raises(sqlite3.IntegrityError):  # v2's CHECK refuses the new status
        conn.execute("UPDATE runs SET status = 'imported' WHERE id = 'abcd0002'")
    conn.execute(
        "INSERT INTO metrics VALUES ('abcd0002', 'eval', 1, 0, 0, 7.0, 1.0, '[7.0]', NULL)"
    )
    conn.execute("INSERT INTO events VALUES ('abcd0002', 1, 'started', '{}', 1.0)")
    conn.execute(
        "INSERT INTO checkpoints VALUES ('abcd0002', 'latest', 3, 0, 'x.pt', 1, 'ab', 1.0)"
    )
    conn.execute("PRAGMA user_version = 2")
    conn.commit()
    conn.close()

    with RunStore(tmp_path) as store:
        assert store.schema_version() == SCHEMA_VERSION >= 3
        run = store.get_run("abcd0002")
        assert (run.name, run.status, run.study) == ("old", "finished", "fig7-x")
        assert store.evaluations(run.id)[0].returns == (7.0,)
        db = sqlite3.connect(store.db_path)
        counts = [
            db.execute(f"SELECT count(*) FROM {t} WHERE run_id = 'abcd0002'").fetchone()[0]
            for t in ("metrics", "events", "checkpoints")
        ]
        assert counts == [1, 1, 1]
        assert db.execute("PRAGMA foreign_key_check").fetchall() == []
        db.close()
        store.set_status(run.id, "imported")
        assert store.get_run(run.id).status == "imported"
        store.delete_run(run.id)  # the cascade still works on the rebuilt table
        db = sqlite3.connect(store.db_path)
        db.execute("PRAGMA foreign_keys = ON")
        assert db.execute("SELECT count(*) FROM metrics").fetchone()[0] == 0
        db.close()


def test_study_runs_are_tagged_and_listed_by_study(tmp_path):
    a = train(tiny_config(episodes=1), data_dir=tmp_path, study="s1", name="a")
    b = train(tiny_config(episodes=1), data_dir=tmp_path, name="b")
    with RunStore(tmp_path) as store:
        assert store.get_run(a.run_id).study == "s1"
        assert store.get_run(b.run_id).study is None
        assert [r.id for r in store.list_runs(study="s1")] == [a.run_id]
        assert {r.id for r in store.list_runs(status="finished")} == {a.run_id, b.run_id}
        assert store.list_runs(status="finished", study="s2") == []
        assert store.get_run(a.run_id).to_dict()["study"] == "s1"


def test_stores_opened_at_once_on_a_new_folder_all_open(tmp_path):
    """Runs trained together open one new store from several threads at once (as workers
    of a study may from several processes) and write to it at once: one creates the
    schema, none may see it half-made ("an SQLite database but not a flexrl one"), and the
    switch to WAL, which SQLite refuses at once while another connection writes ("database
    is locked"), waits its turn."""
    config = ExperimentConfig(task="pendulum", episodes=2, episode_steps=10, experiments=1)
    for trial in range(40):
        folder = tmp_path / str(trial)
        errors: list[Exception] = []
        go = threading.Barrier(6)

        def open_store(folder=folder, errors=errors, go=go):
            go.wait()
            try:
                with RunStore(folder) as store:
                    for _ in range(3):
                        store.create_run(config)
                with RunStore(folder) as store:
                    store.list_runs()
            except Exception as exc:
                errors.append(exc)

        threads = [threading.Thread(target=open_store) for _ in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, f"trial {trial}: {errors[0]}"
        with RunStore(folder) as store:
            assert len(store.list_runs()) == 18 and store.journal_mode == "wal"


def test_tags_and_a_note_are_stored_checked_and_kept_by_export(tmp_path):
    """Issue 41 §3: a run's tags and note live in the store, are checked, and come back in
    every record (flexrl export's JSON holds run.to_dict())."""
    result = train(tiny_config(episodes=1), data_dir=tmp_path)
    with RunStore(tmp_path) as store:
        run = store.annotate(result.run_id, ["baseline", "baseline", " seed-0 "], "first try")
        assert run.tags == ("baseline", "seed-0") and run.note == "first try"
        assert store.get_run(run.id).to_dict()["tags"] == ["baseline", "seed-0"]
        assert store.annotate(run.id, note="second").tags == ("baseline", "seed-0")
        with pytest.raises(ValueError, match="no spaces"):
            store.annotate(run.id, ["two words"])
        with pytest.raises(ValueError, match="at most 20"):
            store.annotate(run.id, [f"t{i}" for i in range(21)])
        assert store.get_run(run.id).note == "second"  # a refused change changed nothing
    out = subprocess.run(
        [sys.executable, "-m", "flexrl_core.cli", "--data", str(tmp_path), "export",
         result.run_id, "--format", "json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert json.loads(out.stdout)["run"]["tags"] == ["baseline", "seed-0"]
