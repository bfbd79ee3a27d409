"""The ``flexrl`` command line on a real data folder: training, signals, the server and the
entry point as real subprocesses (``flexrl``); listings and refusals in this process
(``cli``), through the same ``flexrl_core.cli.main`` the entry point calls, without a
second interpreter's ~4 s of imports each (the suite's time, issue 41's CI limit)."""

import csv
import io
import json
import os
import signal
import subprocess
import sys
import time
import tomllib

import pytest

from flexrl_core import RunStore, load_config, preset, presets

# tiny networks and short episodes keep every training command to seconds
TINY_SET = [
    "--set", "actor_hidden=8",
    "--set", "critic_hidden=8",
    "--set", "batch_size=8",
    "--set", "eval_starts=2",
    "--set", "torch_threads=1",
]  # fmt: skip


def flexrl(*args, data=None, timeout=120, check=None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "flexrl_core.cli", *map(str, args)]
    if data is not None:
        cmd += ["--data", str(data)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if check is not None:
        assert proc.returncode == check, proc.stderr
    return proc


def cli(*args, data=None, check=None) -> subprocess.CompletedProcess:
    """``flexrl ARGS`` run by ``flexrl_core.cli.main`` in this process: its exit code (an
    argparse refusal's ``SystemExit`` too), stdout and stderr, as ``flexrl`` returns them.
    An unexpected exception is raised here, failing the test as a traceback would."""
    import contextlib

    from flexrl_core.cli import main

    argv = [*map(str, args)] + (["--data", str(data)] if data is not None else [])
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    proc = subprocess.CompletedProcess(["flexrl", *argv], code, out.getvalue(), err.getvalue())
    if check is not None:
        assert proc.returncode == check, proc.stderr
    return proc


def start_flexrl(*args, data) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "flexrl_core.cli", *map(str, args), "--data", str(data)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def train_tiny(data, *extra) -> dict:
    proc = flexrl(
        "train", "--preset", "pendulum-quick", "--episodes", 4, "--episode-steps", 20,
        *TINY_SET, "--set", "eval_interval=2", "--json", *extra, data=data, check=0,
    )  # fmt: skip
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1, proc.stdout  # stdout holds only the JSON line
    return json.loads(lines[0])


def test_presets_are_listed_with_descriptions():
    proc = cli("presets", check=0)
    lines = dict(line.split(None, 1) for line in proc.stdout.strip().splitlines())
    assert set(lines) == set(presets())
    for name in ("pendulum", "pendulum-quick", "two-cartpoles-flexible", "reacher-flexible-80"):
        assert name in lines
    # the pendulum's and the maze's (chapter 2) run in minutes or seconds: no quick variants
    thesis = [n for n in presets() if not n.startswith(("pendulum", "maze"))]
    for name in thesis:
        assert f"{name}-quick" in presets() or name.endswith("-quick")
        assert any(w in lines[name] for w in ("Fig", "Table", "§")), lines[name]  # cites
    # a preset printed as TOML reads back as the same config
    toml_text = cli("presets", "two-cartpoles-flexible", check=0).stdout
    assert tomllib.loads(toml_text)["curriculum"][1]["start_episode"] == 50


def test_preset_toml_round_trips_through_train_config(tmp_path):
    path = tmp_path / "flexible.toml"
    path.write_text(cli("presets", "reacher-flexible-50", check=0).stdout)
    assert load_config(path) == preset("reacher-flexible-50")


def test_train_json_line_runs_show_and_export(tmp_path):
    out = train_tiny(tmp_path)
    assert set(out) == {"run_id", "status", "episodes", "final_eval_mean", "final_eval_std"}
    assert out["status"] == "finished" and out["episodes"] == 4
    assert isinstance(out["final_eval_mean"], float) and out["final_eval_std"] >= 0
    run_id = out["run_id"]

    runs = json.loads(flexrl("runs", "--json", data=tmp_path, check=0).stdout)
    assert [r["id"] for r in runs] == [run_id]
    assert runs[0]["status"] == "finished" and runs[0]["name"] == "pendulum-quick"
    assert runs[0]["latest_evaluation"]["mean"] == pytest.approx(out["final_eval_mean"])
    table = flexrl("runs", data=tmp_path, check=0).stdout
    assert run_id in table and "finished" in table
    assert "(episode 4)" in table  # its last evaluation, after episode 3 counted from 0

    shown = flexrl("show", run_id, data=tmp_path, check=0).stdout
    assert "stage 0 from episode 0" in shown and "latest" in shown and "episode     3" in shown
    detail = json.loads(flexrl("show", run_id, "--json", data=tmp_path, check=0).stdout)
    assert detail["config"]["episodes"] == 4 and detail["config"]["actor_hidden"] == 8
    assert [e["episode"] for e in detail["evaluations"]] == [1, 3]

    text = flexrl("export", run_id, "--format", "csv", data=tmp_path, check=0).stdout
    rows = list(csv.DictReader(io.StringIO(text)))
    train_rows = [r for r in rows if r["kind"] == "train"]
    eval_rows = [r for r in rows if r["kind"] == "eval"]
    assert len(train_rows) == 4 * 2 and len(eval_rows) == 2 * 2  # episodes (evals) x E
    assert {"episode", "stage", "experiment", "return", "return/upright"} <= set(rows[0])
    assert {r["stage"] for r in rows} == {"0"}
    mean = sum(float(r["return"]) for r in eval_rows if r["episode"] == "4") / 2  # from 1
    assert {r["episode_index"] for r in eval_rows} == {"1", "3"}
    assert mean == pytest.approx(out["final_eval_mean"])

    dumped = json.loads(flexrl("export", run_id, "--format", "json", data=tmp_path, check=0).stdout)
    assert dumped["reward_components"] == ["upright"]
    assert len(dumped["metrics"]) == len(rows)
    assert dumped["metrics"][0].keys() >= {"episode", "stage", "experiment", "return"}
    done = flexrl("resume", run_id, data=tmp_path)  # finished: refused before any banner
    assert done.returncode == 1 and "resuming" not in done.stderr
    assert "is finished; only queued, interrupted, cancelled runs can be resumed" in done.stderr
    typo = flexrl("runs", "--status", "Finished", data=tmp_path)  # said "no runs", exit 0
    assert typo.returncode == 2 and "invalid choice: 'Finished'" in typo.stderr
    nowhere = flexrl("export", run_id, "-o", tmp_path / "no" / "such.csv", data=tmp_path)
    assert nowhere.returncode == 2 and "Traceback" not in nowhere.stderr
    assert "--output" in nowhere.stderr and "No such file or directory" in nowhere.stderr


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["--set", "critic=multi"], ["critic", "'single'", "'multi_column'", "'progressive'"]),
        (["--set", "episodes=-3"], ["episodes", "greater than or equal to 1"]),
        (["--set", "actor_lrr=1e-3"], ["actor_lrr", "did you mean actor_lr"]),
        (["--set", "task=cartpol"], ["unknown task 'cartpol'", "two_cartpoles"]),
        (["--set", "noequals"], ["key=value"]),
        (["--set", "episodes=true"], ["episodes", "a number, not a boolean (got true)"]),
    ],
)
def test_invalid_set_exits_2_naming_the_field(tmp_path, args, names):
    proc = cli("train", "--preset", "pendulum-quick", *args, data=tmp_path)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    for name in names:
        assert name in proc.stderr, proc.stderr
    with RunStore(tmp_path) as store:
        assert store.list_runs() == []  # nothing was created


def test_invalid_toml_exits_2(tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text('task = "pendulum\nepisodes = 3\n')
    proc = cli("train", "--config", broken, data=tmp_path)
    assert (
        proc.returncode == 2 and "not valid TOML" in proc.stderr and "Traceback" not in proc.stderr
    )

    wrong = tmp_path / "wrong.toml"
    wrong.write_text('task = "pendulum"\nalgorithm = "td4"\ncritic_hidden = "big"\n')
    proc = cli("train", "--config", wrong, data=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert (
        "algorithm" in proc.stderr and "'ddpg'" in proc.stderr and "'decentralized'" in proc.stderr
    )
    assert "critic_hidden" in proc.stderr

    extra = tmp_path / "extra.toml"
    extra.write_text('task = "pendulum"\nlearning_rate = 0.1\n')
    proc = cli("train", "--config", extra, data=tmp_path)
    assert proc.returncode == 2 and "learning_rate" in proc.stderr and "actor_lr" in proc.stderr

    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfetask = 1")
    proc = cli("train", "--config", binary, data=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"{binary}: not UTF-8 text" in proc.stderr


def test_a_memory_budget_past_any_machine_is_refused_by_the_parser():
    import argparse

    from flexrl_app.serve import _gib

    assert _gib("1.5") == int(1.5 * 2**30)
    for bad in ("inf", "1e300", "nan", "0", "-1"):
        with pytest.raises(argparse.ArgumentTypeError, match="must be > 0 and <= 1048576 GiB"):
            _gib(bad)


@pytest.mark.parametrize("command", ["show", "resume", "export"])
def test_unknown_run_id_is_a_clear_error(tmp_path, command):
    RunStore(tmp_path).close()
    proc = cli(command, "deadbeef", data=tmp_path)
    assert proc.returncode != 0
    assert "no run 'deadbeef'" in proc.stderr and "Traceback" not in proc.stderr


def test_damaged_store_is_a_clear_error(tmp_path):
    (tmp_path / "flexrl.db").write_bytes(b"\x00garbage" * 100)
    proc = cli("runs", data=tmp_path)
    assert (
        proc.returncode == 1 and "left untouched" in proc.stderr and "Traceback" not in proc.stderr
    )


def wait_for(predicate, timeout=90.0, every=0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    raise AssertionError("timed out waiting")


def progress(data):
    """(run id, episodes committed, newest checkpoint episode) of the only run, if any."""
    with RunStore(data) as store:
        runs = store.list_runs()
        if not runs:
            return None
        cks = store.checkpoints(runs[0].id)
        return runs[0].id, runs[0].episodes_done, max((c.episode for c in cks), default=-1)


LONG_RUN = [
    "train", "--preset", "pendulum-quick", "--episodes", 60, "--episode-steps", 30,
    *TINY_SET, "--set", "eval_interval=5", "--json",
]  # fmt: skip


def test_kill_9_keeps_metrics_and_resume_finishes_from_the_checkpoint(tmp_path):
    proc = start_flexrl(*LONG_RUN, data=tmp_path)
    try:
        run_id, _, _ = wait_for(lambda: (p := progress(tmp_path)) and p[1] >= 6 and p)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    with RunStore(tmp_path) as store:  # opening the store notices the dead process
        run = store.get_run(run_id)
        assert run.status == "interrupted" and "resume" in run.error
        done = run.episodes_done
        assert 6 <= done < 60
        rows = store.metrics(run_id, "train")
        # every committed episode is intact: E rows for each of episodes 0 .. done-1
        assert sorted({m.episode for m in rows}) == list(range(done))
        assert len(rows) == 2 * done
        latest = store.checkpoint(run_id, "latest")
        assert latest.episode >= 0
        last_seq = store.events_after(run_id)[-1].seq

    listed = json.loads(flexrl("runs", "--json", data=tmp_path, check=0).stdout)
    assert listed[0]["status"] == "interrupted"

    resumed = flexrl("resume", run_id[:4], "--json", data=tmp_path, check=0, timeout=300)
    assert "bit for bit" in resumed.stderr
    out = json.loads(resumed.stdout.strip().splitlines()[-1])
    assert out["run_id"] == run_id and out["status"] == "finished" and out["episodes"] == 60
    with RunStore(tmp_path) as store:
        new_events = store.events_after(run_id, last_seq)
        started = next(e for e in new_events if e.kind == "started")
        # the resumed run continues right after the checkpoint's episode
        assert started.data["start_episode"] == latest.episode + 1
        first_trained = next(e for e in new_events if e.kind == "episode")
        assert first_trained.data["episode"] == latest.episode + 1
        rows = store.metrics(run_id, "train")
        assert [m.episode for m in rows] == [ep for ep in range(60) for _ in range(2)]
        assert store.get_run(run_id).status == "finished"


def test_ctrl_c_cancels_cleanly_and_the_run_resumes(tmp_path):
    proc = start_flexrl(*LONG_RUN, data=tmp_path)
    try:
        run_id, _, _ = wait_for(lambda: (p := progress(tmp_path)) and p[1] >= 3 and p)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    out = json.loads(stdout.strip().splitlines()[-1])
    assert out["status"] == "cancelled" and out["run_id"] == run_id
    with RunStore(tmp_path) as store:
        run = store.get_run(run_id)
        assert run.status == "cancelled"
        # it stopped at an episode boundary with a checkpoint of exactly that episode
        assert store.checkpoint(run_id, "latest").episode == run.episodes_done - 1
    resumed = flexrl("resume", run_id, "--json", data=tmp_path, check=0, timeout=300)
    assert json.loads(resumed.stdout.strip().splitlines()[-1])["status"] == "finished"


def test_data_folder_from_environment(tmp_path):
    env = {**os.environ, "FLEXRL_DATA": str(tmp_path / "from-env")}
    proc = subprocess.run(
        [sys.executable, "-m", "flexrl_core.cli", "runs", "--json"],
        capture_output=True, text=True, env=env, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0 and json.loads(proc.stdout) == []
    assert (tmp_path / "from-env" / "flexrl.db").exists()


def test_set_values_are_toml_or_json_literals(tmp_path):
    proc = cli(
        "train", "--preset", "two-cartpoles-flexible-quick", "--dry-run",
        "--experiments", 3, "--seed", 11,
        "--set", "critic=multi_column",  # a bare word is a string
        "--set", "actor_lr=3e-4",
        "--set", "episode_steps=null",  # JSON null: back to the task's own length
        "--set", 'curriculum=[{start_episode = 0, states = ["cart1/*"], actions = [1, 0]},'
        " {start_episode = 7}]",
        data=tmp_path, check=0,
    )  # fmt: skip
    path = tmp_path / "dry.toml"
    path.write_text(proc.stdout)
    got = load_config(path)
    expected = preset("two-cartpoles-flexible-quick").with_overrides(
        experiments=3,
        seed=11,
        critic="multi_column",
        actor_lr=3e-4,
        episode_steps=None,
        curriculum=[
            {"start_episode": 0, "states": ["cart1/*"], "actions": [1, 0]},
            {"start_episode": 7, "states": ["*"], "actions": ["*"]},
        ],
    )
    assert got == expected
    assert not (tmp_path / "flexrl.db").exists()  # a dry run creates no run


def test_a_server_that_cannot_listen_leaves_the_stores_queued_runs_alone(tmp_path):
    """A second ``flexrl serve`` on a taken port (another server's, which keeps its own
    queue) says so and exits 1 before it takes up the store's queued runs: it used to take
    them up, fail to bind, and mark them interrupted on its way out."""
    import socket

    data = tmp_path / "data"
    with RunStore(data) as store:
        queued = store.create_run(preset("pendulum-quick")).id
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        p = flexrl("serve", "--port", port, "--no-viewer", data=data, timeout=120)
    assert p.returncode == 1, p.stderr
    assert f"cannot listen on 127.0.0.1:{port}" in p.stderr and "Traceback" not in p.stderr
    with RunStore(data) as store:
        assert store.get_run(queued).status == "queued"


def test_the_servers_socket_is_tcp_so_its_answers_are_not_held_back():
    """asyncio sets TCP_NODELAY only on sockets whose proto says TCP; a socket made with
    proto 0 held each keep-alive answer ~40 ms (Nagle against delayed ACKs): the API
    fuzzing test took 190 s instead of 68."""
    import socket

    from flexrl_app.serve import listen_socket

    sock = listen_socket("127.0.0.1", 0)
    try:
        assert sock.proto == socket.IPPROTO_TCP and sock.type == socket.SOCK_STREAM
    finally:
        sock.close()


def test_tasks_lists_the_built_in_and_the_suite_tasks_and_names_a_tasks_entries():
    proc = cli("tasks", "--json", check=0)
    names = {t["name"] for t in json.loads(proc.stdout)}
    assert {"quadcopter2d", "two_cartpoles", "dmc/walker-walk", "dmc/humanoid-run"} <= names
    one = cli("tasks", "dmc/walker-walk", check=0).stdout
    assert "velocity/right_hip  [rad/s]" in one and "right_hip" in one
    bad = cli("tasks", "dmc/walker-fly", check=2)
    assert "Did you mean dmc/walker-walk" in bad.stderr
