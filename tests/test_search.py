"""Curriculum search (issue 22): a malformed search file names its field; sampling is
seeded and the held-out seeds are disjoint from every trial's; a tiny search on a local
Ray runs its trials as ordinary runs, re-runs the best on held-out seeds as a study and
writes its report and summary (served by the API); a SIGKILLed trial resumes exactly, and
so does a search whose whole driver (``flexrl search``) was SIGKILLed."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import own_ray_trial_pids, tune_trial_progress  # tests/ on sys.path
from test_e2e_dashboard import (  # tests/ on sys.path
    ARTIFACTS,
    CHROMIUM,
    CHROMIUM_FLAGS,
    Server,
    wait_for,
)

from flexrl_core import train
from flexrl_core.config import parse_config
from flexrl_core.search import SearchError, SearchRunner, load_search, search_from_dict
from flexrl_core.search.runner import heldout_backend
from flexrl_core.search.spec import heldout_study, sample_points, trial_seeds
from flexrl_core.store import RunStore
from flexrl_core.studies.ray_backend import RayBackend
from flexrl_core.studies.spec import expand
from flexrl_core.studies.turns import ProcessBackend, usable_cores

BIN = Path(sys.executable).parent

TINY = """
kind = "search"
name = "tiny"
preset = "reacher-flexible-50"
normal = "reacher-ddpg"
trials = @trials
overrides = {actor_hidden = 16, critic_hidden = 32, batch_size = 16}  # smoke-sized networks

[space]
switch = {randint = [1, @switch_max]}
noise = {choice = ["none", [[0.3, 0.3], [0.1, 0.3]]]}
replay_at_switch = {choice = ["clear", "keep"]}
distill_weight = {uniform = [0.0, 5.0]}

[asha]
grace_period = @grace
reduction_factor = 2

[scales.smoke]
seeds = 2
heldout_seeds = 2
episodes = @episodes
episode_steps = @steps
eval_interval = 2
eval_starts = 2
flexible_switch = 2
note = "a test of the machinery"
"""


def tiny(tmp_path: Path, trials=2, episodes=4, steps=10, switch_max=3, grace=2) -> Path:
    path = tmp_path / "tiny.toml"
    text = TINY
    for key, value in dict(
        trials=trials, episodes=episodes, steps=steps, switch_max=switch_max, grace=grace
    ).items():
        text = text.replace(f"@{key}", str(value))
    path.write_text(text)
    return path


def _data(tmp_path: Path, **kw) -> dict:
    import tomllib

    return tomllib.loads(tiny(tmp_path, **kw).read_text())


# -- definitions --------------------------------------------------------------------------
BAD_SPACE = [  # (space key, its distribution, what the error must say)
    ("switch", {"normal": [5, 50]}, "space.switch: unknown distribution 'normal'"),
    ("switch", {"randint": [5.5, 9]}, "space.switch: randint needs integer"),
    ("switch", {"randint": [9, 5]}, "space.switch: randint needs low < high"),
    ("critic_lr", {"loguniform": [0, 1]}, "space.critic_lr: loguniform needs low > 0"),
    ("colour", {"choice": [1, 2]}, "space.colour: not a config field"),
    ("noise", [0.3, 0.1], "space.noise: must be one Tune distribution"),
]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        *((lambda d, k=k, v=v: d["space"].update({k: v}), m) for k, v, m in BAD_SPACE),
        (lambda d: d.pop("kind"), 'kind = "search"'),
        (lambda d: d.update(budget=3), "unknown key(s) budget"),
        (lambda d: d["scales"]["smoke"].update(seed=3), "scales.smoke: unknown key(s) seed"),
    ],
)
def test_malformed_search_files_name_the_field(tmp_path, change, message):
    data = _data(tmp_path)
    change(data)
    with pytest.raises(SearchError) as err:
        search_from_dict(data, "tiny.toml")
    assert message in str(err.value)


def test_a_switch_range_outside_the_runs_episodes_is_refused(tmp_path):
    search = load_search(tiny(tmp_path, episodes=4, switch_max=50))
    with pytest.raises(SearchError) as err:
        SearchRunner(search, "smoke", tmp_path / "data")
    msg = str(err.value)
    assert "space.switch" in msg and "1..50" in msg and "1..3" in msg
    with pytest.raises(SearchError, match="defines no scale 'medium'"):
        SearchRunner(load_search(tiny(tmp_path)), "medium", tmp_path / "data")
    bad = _data(tmp_path)
    bad["space"]["replay_at_switch"] = {"choice": ["clear", "sometimes"]}
    with pytest.raises(SearchError, match=r"space.replay_at_switch = 'sometimes'"):
        SearchRunner(search_from_dict(bad), "smoke", tmp_path / "data")


def test_sampling_is_seeded_and_heldout_seeds_are_disjoint(tmp_path):
    search = load_search(tiny(tmp_path, trials=4))
    a, b, c = (sample_points(search, 4, s) for s in (0, 0, 1))
    assert a == b and a != c  # --seed fixes the searcher
    assert all(1 <= p["switch"] <= 3 for p in a)  # randint's upper end is inclusive here
    runner = SearchRunner(search, "smoke", tmp_path / "data", seed=3)
    trial_sets = [set(s) for s in runner.record["trial_seeds"]]
    held = set(runner.record["heldout_seeds"])
    assert len(held) == 2 and all(len(s) == 2 for s in trial_sets)
    assert not held & set().union(*trial_sets)  # never a seed a trial used
    assert len(set().union(*trial_sets)) == 8  # trials do not share seeds either
    assert trial_seeds(search, "smoke", 3)[0] == min(min(s) for s in trial_sets)
    study = heldout_study(search, "smoke", a[0], runner.heldout_first)
    for config in expand(study, "smoke").values():  # all three variants on those seeds
        assert set(range(config.seed, config.seed + config.experiments)) == held


def test_an_asha_rung_before_the_latest_switch_is_named_and_the_default_avoids_it(tmp_path):
    """The Reacher search at the horizon set its first rung (20) before its latest switch
    (50): trials still in stage 0 met it at objective 0 and went on or stopped by arrival
    order. Such a rung is said when the trials start; the default grace period (the
    latest switch plus one evaluation interval) and any later one are not."""
    early = SearchRunner(
        load_search(tiny(tmp_path, episodes=12, switch_max=8, grace=6)), "smoke", tmp_path / "a"
    )
    warning = early.early_rung_warning()
    assert warning and "grace_period 6" in warning and "latest switch (8)" in warning
    assert "at least 10" in warning  # 8 + the evaluation interval, 2
    data = _data(tmp_path, episodes=12, switch_max=8)
    del data["asha"]["grace_period"]
    default = SearchRunner(search_from_dict(data), "smoke", tmp_path / "b")
    assert default.asha()["grace_period"] == 10 and default.early_rung_warning() is None
    late = load_search(tiny(tmp_path, episodes=12, switch_max=8, grace=10))
    assert SearchRunner(late, "smoke", tmp_path / "c").early_rung_warning() is None
    logged: list[str] = []
    runner = SearchRunner(load_search(tiny(tmp_path, episodes=12, switch_max=8, grace=6)),
                          "smoke", tmp_path / "d", log=logged.append)  # fmt: skip
    runner.run_trials = lambda *a, **k: None  # type: ignore[method-assign]  # no Ray here
    with pytest.raises(KeyboardInterrupt):  # the trials "ended" unfinished, as on Ctrl-C
        runner.run()
    assert any("ASHA's first rung" in line for line in logged), logged


# -- on a local Ray -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def tiny_search(local_ray, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("search")
    search = load_search(tiny(tmp))
    runner = SearchRunner(search, "smoke", tmp / "data", seed=0)
    return runner, runner.run("auto")  # the held-out study on this machine's worker processes


@pytest.mark.slow
def test_tiny_search_completes_and_writes_its_report(tiny_search):
    runner, out = tiny_search
    assert out.status == "finished"
    summary = json.loads((out.folder / "summary.json").read_text())
    assert (out.folder / "report.html").read_text().count("Held-out comparison") == 1
    assert len(summary["trials"]) == 2
    with RunStore(runner.data_dir) as store:
        tagged = {r.id: r for r in store.list_runs(study=out.search_id)}
        for t in summary["trials"]:  # every trial is an ordinary, tagged run
            run = tagged[t["run_id"]]
            assert run.name == f"{out.search_id}/trial-{t['trial']}"
            config = parse_config(run.config)
            assert list(range(config.seed, config.seed + config.experiments)) == t["seeds"]
            assert config.curriculum[1].start_episode == t["params"]["switch"]
            assert run.status in ("finished", "cancelled") and t["objective"] is not None
            assert store.metrics(run.id, "eval")
        held = summary["heldout"]
        assert held["disjoint"] and held["seeds"] == runner.record["heldout_seeds"]
        heldout_runs = {v["name"]: v["run_id"] for v in held["variants"]}
        assert set(heldout_runs) == {"normal", "flexible", "best"}
        best = parse_config(store.get_run(heldout_runs["best"]).config)
        assert best.curriculum[1].start_episode == summary["best"]["params"]["switch"]
        for run_id in heldout_runs.values():  # held-out runs: the held-out seeds only
            config = parse_config(store.get_run(run_id).config)
            assert set(range(config.seed, config.seed + config.experiments)) == set(held["seeds"])
    ratio = {v["name"]: v["episodes_to_threshold_ratio"] for v in held["variants"]}
    assert ratio["normal"]["point"] == 1.0 and "high" in ratio["best"]
    assert held["goal"]["verdict"] in ("reached", "not reached", "inconclusive")
    assert (out.folder / "summary.md").read_text().startswith("# Curriculum search")
    study = json.loads((runner.data_dir / "studies" / held["study_id"] / "study.json").read_text())
    assert [s["backend"] for s in study["sessions"]] == ["processes"]  # not Ray: see below


def test_the_heldout_study_trains_on_this_machines_workers_unless_ray_is_a_cluster(monkeypatch):
    """On this machine, worker processes in turns (3 runs on 2 cores: no core idles while the
    third trains; Ray would run two, then one alone); on a cluster, Ray's trials."""
    pytest.importorskip("ray")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    here = heldout_backend("auto", False, 3)
    assert isinstance(here, ProcessBackend) and here.balance
    assert here.workers == min(3, usable_cores())
    assert heldout_backend("auto", True, 3) is None
    assert isinstance(heldout_backend("10.0.0.5:6379", False, 3), RayBackend)
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.5:6379")
    assert isinstance(heldout_backend("auto", False, 3), RayBackend)


@pytest.mark.slow
def test_search_api_lists_and_serves_a_search(tiny_search):
    from fastapi import FastAPI
    from fastapi.testclient import TestClient

    from flexrl_app.routes import search as search_routes
    from flexrl_app.settings import Settings

    runner, out = tiny_search
    app = FastAPI()
    app.state.settings = Settings(data_dir=runner.data_dir, viewer_port=None, trusted_hosts=None)
    app.include_router(search_routes.router)
    with TestClient(app) as client:
        listed = client.get("/api/searches").json()
        assert [s["search_id"] for s in listed] == [out.search_id]
        one = client.get(f"/api/searches/{out.search_id}").json()
        assert [t["run_id"] for t in one["trials"]] == [t["run_id"] for t in out.summary["trials"]]
        assert one["heldout"]["study_id"] == out.summary["heldout"]["study_id"]
        missing = client.get("/api/searches/nope")
        assert missing.status_code == 404 and "no search 'nope'" in missing.json()["detail"]


@pytest.mark.slow
def test_a_running_search_shows_each_trials_objective_so_far(tiny_search, tmp_path):
    """While a search runs, a trial that has not ended has no objective yet (the trials
    file may hold a stale one: the driver writes every trial's latest result whenever one
    starts or ends); the API reads its progress from its run, and the objective so far it
    computes from the stored evaluations is the one the trial reported to Tune. Here: the
    tiny search's folder as a driver killed before its trials' ends were recorded leaves
    it (runs interrupted, trials file without their ends)."""
    from fastapi import FastAPI
    from fastapi.testclient import TestClient

    from flexrl_app.routes import search as search_routes
    from flexrl_app.settings import Settings
    from flexrl_core.search.records import TRIALS_FILE

    runner, out = tiny_search
    data = tmp_path / "data"
    shutil.copytree(runner.data_dir, data)
    folder = data / "searches" / out.search_id
    (folder / "summary.json").unlink()
    record = json.loads((folder / "search.json").read_text())
    record.update(status="running", phase="trials")
    (folder / "search.json").write_text(json.dumps(record))
    recorded = json.loads((folder / TRIALS_FILE).read_text())
    reported = {int(k): v["objective"] for k, v in recorded.items()}  # Tune's, from the trials
    assert all(v is not None for v in reported.values())
    for entry in recorded.values():
        entry.update(objective=-1.0, stopped=None)  # the value of an earlier result
    (folder / TRIALS_FILE).write_text(json.dumps(recorded))
    with RunStore(data) as store:
        for entry in recorded.values():
            store.set_status(entry["run_id"], "interrupted", "its driver died")
    app = FastAPI()
    app.state.settings = Settings(data_dir=data, viewer_port=None, trusted_hosts=None)
    app.include_router(search_routes.router)
    with TestClient(app) as client, RunStore(data) as store:
        trials = client.get(f"/api/searches/{out.search_id}").json()["trials"]
        assert len(trials) == len(reported)
        for t in trials:
            assert t.get("objective") is None
            assert t["objective_so_far"] == pytest.approx(reported[t["trial"]], rel=1e-9)
            run = store.get_run(t["run_id"])
            assert (t["episodes"], t["run_status"]) == (run.episodes_done, "interrupted")
        ended = recorded["0"]
        ended["stopped"] = "asha"  # the driver recorded trial 0's end: its objective stands
        ended["objective"] = reported[0]
        (folder / TRIALS_FILE).write_text(json.dumps(recorded))
        # trial 1's run finished, its end not yet in the trials file (the driver died
        # between the two): its objective is its last, from the store, not the stale one
        store.set_status(recorded["1"]["run_id"], "finished")
        first, second = client.get(f"/api/searches/{out.search_id}").json()["trials"]
        assert first["objective"] == reported[0] and "objective_so_far" not in first
        assert second["objective"] == pytest.approx(reported[1], rel=1e-9)
        assert "objective_so_far" not in second and second["run_status"] == "finished"
        # the summary a search writes reads its trials the same way
        summarized = SearchRunner(runner.search, "smoke", data, seed=0).trials()
        assert summarized[1]["objective"] == pytest.approx(reported[1], rel=1e-9)
        store.set_status(recorded["1"]["run_id"], "interrupted", "its driver died")
    # the terminal's view of the same: `flexrl searches` and `flexrl searches ID`
    code, text = _searches_command(data)
    assert code == 0 and "running (trials)  1/2 ended, 2 started" in text  # trial 0 ended
    code, text = _searches_command(data, out.search_id)
    rows = {int(line.split()[0]): line for line in text.splitlines()[2:] if line[:1].isdigit()}
    assert code == 0 and sorted(rows) == sorted(reported)
    assert f"{reported[0]:.4g}" in rows[0] and "stopped early (ASHA)" in rows[0]
    for i in sorted(reported)[1:]:
        assert f"{reported[i]:.4g} so far" in rows[i] and "interrupted" in rows[i]


def _searches_command(data: Path, *argv: str) -> tuple[int, str]:
    """``flexrl searches ARGV`` as the CLI parses and runs it: (exit code, stdout + stderr)."""
    import io
    from contextlib import redirect_stderr, redirect_stdout

    from flexrl_core.cli import build_parser

    args = build_parser().parse_args(["--data", str(data), "searches", *argv])
    args.data_dir = data
    buffer = io.StringIO()
    with redirect_stdout(buffer), redirect_stderr(buffer):
        code = args.func(args)
    return code, buffer.getvalue()


@pytest.mark.slow
def test_searches_command_lists_shows_and_names_what_is_missing(tiny_search, tmp_path):
    runner, out = tiny_search
    code, text = _searches_command(runner.data_dir)
    assert code == 0 and out.search_id in text and "finished  2/2 ended, 2 started" in text
    best = out.summary["best"]
    assert f"trial {best['trial']} ({best['objective']:.4g})" in text
    code, text = _searches_command(runner.data_dir, "--json", out.search_id)
    shown = json.loads(text)
    assert code == 0 and [t["run_id"] for t in shown["trials"]] == [
        t["run_id"] for t in out.summary["trials"]
    ]
    code, text = _searches_command(runner.data_dir, out.search_id)
    assert code == 0 and all(t["run_id"] in text for t in out.summary["trials"])
    held = out.summary["heldout"]
    assert f"held-out study {held['study_id']}" in text and f"its report: {held['report']}" in text
    code, text = _searches_command(runner.data_dir, "nope")
    assert code == 1 and f"no search 'nope' in the data folder (searches: {out.search_id})" in text
    code, text = _searches_command(tmp_path)
    assert code == 0 and "no curriculum search in" in text


@pytest.mark.slow
def test_a_sigkilled_trial_resumes_exactly(local_ray, tmp_path):
    """A trial's worker is SIGKILLed mid-run: Tune retries it from its last checkpoint, the
    run continues in the store, and every trial's numbers equal a plain run of its config."""
    search = load_search(tiny(tmp_path, episodes=10, steps=10, switch_max=4, grace=10))
    runner = SearchRunner(search, "smoke", tmp_path / "data", seed=1)
    killed: list[int] = []

    def kill_one() -> None:
        deadline = time.time() + 150
        while time.time() < deadline and not killed:
            time.sleep(0.05)
            mine = own_ray_trial_pids()
            trials = (runner.folder / "ray" / runner.search_id).glob("trial-*")
            for done, pid in tune_trial_progress(trials):
                # mid-run only: one killed as it reports its last episode is not retried
                if 2 <= done <= 5 and pid in mine:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    break

    killer = threading.Thread(target=kill_one, daemon=True)
    killer.start()
    runner.run_trials("auto")
    killer.join(timeout=1)
    assert killed, "no trial was killed: the test did not exercise the retry"
    resumed = 0
    with RunStore(runner.data_dir) as store:
        for t in runner.trials():
            assert t["run_status"] == "finished" and t["episodes"] == 10
            starts = [e.data["start_episode"] for e in store.events_after(t["run_id"])
                      if e.kind == "started"]  # fmt: skip
            if len(starts) > 1:
                resumed += 1
                assert starts[0] == 0 and 0 < starts[-1] < 10
                assert "resumed" in [e.kind for e in store.events_after(t["run_id"])]
            plain = tmp_path / f"plain-{t['trial']}"
            config = parse_config(runner.configs[t["trial"]])
            train(config, data_dir=plain)
            with RunStore(plain) as p:
                (ref,) = p.list_runs()
                mine = [
                    (m.kind, m.episode, m.experiment, m.value) for m in store.metrics(t["run_id"])
                ]
                theirs = [(m.kind, m.episode, m.experiment, m.value) for m in p.metrics(ref.id)]
            assert mine == theirs  # exact, across the kill
    assert resumed == 1


def _descendants(root: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                ppid = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(proc.name))
    todo, out = [root], set()
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _titles(pids: list[int]) -> list[str]:
    out = []
    for pid in pids:
        try:
            out.append(f"{pid}: {(Path('/proc') / str(pid) / 'cmdline').read_bytes()[:120]!r}")
        except OSError:
            out.append(f"{pid}: gone")
    return out


def _idle_agent(pid: int) -> bool:
    try:
        title = (Path("/proc") / str(pid) / "cmdline").read_bytes()
    except OSError:
        return False
    return title.startswith((b"ray::DashboardAgent", b"ray::RuntimeEnvAgent"))


def _alive(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
def test_a_sigkilled_search_driver_resumes_where_it_stopped(local_ray, tmp_path):
    """``flexrl search`` itself is SIGKILLed while its trials train (its local Ray with it:
    none of its processes outlives it). The same search started again (``SearchRunner.run``,
    what the command runs; here on the test's Ray, with the three tiny held-out runs in
    process, to spare two Ray start-ups) restores Tune's experiment: the trials go on from
    their checkpoints, none starts over from episode 0, every trial's numbers equal a plain
    run of its config, and the held-out study runs to its report. The same again from a
    copy of the killed search's folder whose Tune experiment state is truncated, as a kill
    during Tune's write leaves it (seen in the suite): the unfinished trials go on from the
    store's checkpoints under a new Tune experiment, to the same numbers."""
    # ASHA stops none; 12 episodes leave a wide window to kill in on a fast machine
    path = tiny(tmp_path, episodes=12, steps=10, switch_max=4, grace=14)
    data = tmp_path / "data"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("RAY_ADDRESS", None)
    cmd = [BIN / "flexrl", "--data", data, "search", path, "--seed", "3", "--quiet"]
    driver = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    family: set[int] = set()
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and driver.poll() is None:
            time.sleep(0.1)
            family |= _descendants(driver.pid)
            # killed mid-run once Tune's own records of both trials exist (their
            # result.json, which the driver writes, and checkpoints): killed by the store's
            # count alone, a trial whose result.json was not written yet could not be
            # restored ("both result.json and progress.csv were not found") and started
            # over from 0 (seen twice on a loaded machine). One trial may already have
            # ended (a trial started late under load: the other ran all 12 episodes
            # first, and a kill only once both were mid-run never came): the other is cut
            progress = tune_trial_progress(data.glob("searches/*/ray/*/trial-*"))
            done = [d for d, _ in progress]
            if len(done) == 2 and min(done) >= 2 and any(d < 9 for d in done):
                break
        assert driver.poll() is None, driver.stderr.read().decode()[-3000:]
        family |= _descendants(driver.pid)
        driver.kill()
        driver.wait(30)
        # the driver's Ray (its raylet, GCS, trial workers) shares its fate; only Ray's two
        # idle agents (dashboard, runtime env) linger, a minute or two, with no raylet left
        # to serve: they train nothing and write nothing
        wait_until = time.monotonic() + 60
        while (left := [p for p in family if _alive(p) and not _idle_agent(p)]) and (
            time.monotonic() < wait_until
        ):
            time.sleep(0.2)
        assert not left, f"processes of the killed search outlived it: {_titles(left)}"
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
        driver.stderr.close()

    broken = tmp_path / "broken"
    shutil.copytree(data, broken)
    (state,) = (broken / "searches").glob("*/ray/*/experiment_state-*.json")
    state.write_text("")  # what a SIGKILL mid-write left
    plain: dict[int, list[tuple]] = {}
    for folder in (data, broken):
        runner = SearchRunner(load_search(path), "smoke", folder, seed=3)
        assert runner.record["status"] == "running" and runner.record["phase"] == "trials"
        out = runner.run("auto", heldout_in_process=True)
        assert out.status == "finished" and (out.folder / "report.html").exists()
        assert len(runner.record["sessions"]) == 2  # one run of the search across two sessions
        # the killed session's time counted to its trials' last stored event, not dropped
        closed = runner.record["wall_s"]  # the second session's alone
        assert out.summary["sessions_killed"] == 1 and out.summary["wall_s"] > closed
        assert "1 session killed" in (out.folder / "report.html").read_text()
        resumed = 0
        with RunStore(folder) as store:
            trials = runner.trials()
            assert len(trials) == 2
            for t in trials:
                assert t["run_status"] == "finished" and t["episodes"] == 12
                starts = [e.data["start_episode"] for e in store.events_after(t["run_id"])
                          if e.kind == "started"]  # fmt: skip
                assert starts[0] == 0 and all(s > 0 for s in starts[1:]), starts
                resumed += len(starts) > 1
                if t["trial"] not in plain:
                    alone = tmp_path / f"plain-{t['trial']}"
                    train(parse_config(runner.configs[t["trial"]]), data_dir=alone)
                    with RunStore(alone) as p:
                        (ref,) = p.list_runs()
                        plain[t["trial"]] = [
                            (m.kind, m.episode, m.experiment, m.value) for m in p.metrics(ref.id)
                        ]
                mine = [
                    (m.kind, m.episode, m.experiment, m.value) for m in store.metrics(t["run_id"])
                ]
                assert mine == plain[t["trial"]]  # exact, across the driver's death
            assert len(store.list_runs(study=runner.search_id)) == 2  # no trial run twice
        assert resumed >= 1  # at least one trial was cut and went on from a checkpoint
    assert list((broken / "searches").glob("*/ray/*.unreadable-*"))  # the state kept aside


def test_the_budget_counts_the_trials_recorded_before_the_driver_started(tmp_path):
    """Tune restores its stopper as it was pickled when the search began; a trial that ended
    before the driver died never reports again. The budget still counts its steps, read
    from the trials file."""
    pytest.importorskip("ray")
    from ray import cloudpickle

    from flexrl_core.search.records import TRIALS_FILE
    from flexrl_core.search.trial import make_stopper

    ended = {"run_id": "r0", "stopped": None, "experiment_steps": 900}
    (tmp_path / TRIALS_FILE).write_text(json.dumps({"0": ended}))
    stopper = cloudpickle.loads(cloudpickle.dumps(make_stopper(1000, tmp_path)))
    assert stopper("t1", {"trial": 1, "experiment_steps": 60}) is False
    assert not stopper.stop_all()  # 960 of 1000
    stopper("t1", {"trial": 1, "experiment_steps": 100})
    assert stopper.stop_all()  # 1000: trial 0's 900, which never reported here, counted
    assert make_stopper(None, tmp_path)("t1", {"trial": 1}) is False


def test_a_checkpoint_deleted_before_a_restore_is_forgotten_before_tune_trips_on_it(tmp_path):
    """Ray's own checkpoint manager, left listing a checkpoint already gone from disk (as a
    driver killed between deleting it and saving Tune's state leaves it), fails on the next
    checkpoint (Tune logs an ERROR and skips its bookkeeping). Forgotten first, as the
    search's callback does when a trial's actor starts, the next checkpoints register and
    the oldest are deleted as ``num_to_keep`` says."""
    pytest.importorskip("ray")
    from types import SimpleNamespace

    from ray.train import Checkpoint, CheckpointConfig
    from ray.train._internal.checkpoint_manager import _CheckpointManager
    from ray.train._internal.session import _TrainingResult

    from flexrl_core.search.trial import forget_deleted_checkpoints

    def left_by_a_killed_driver() -> tuple[_CheckpointManager, list[_TrainingResult]]:
        manager = _CheckpointManager(CheckpointConfig(num_to_keep=2))
        made = []
        for i in range(4):
            folder = tmp_path / f"run-{id(manager)}" / f"checkpoint_00000{i}"
            folder.mkdir(parents=True)
            made.append(_TrainingResult(Checkpoint(str(folder)), {}))
        manager.register_checkpoint(made[0])
        manager.register_checkpoint(made[1])
        shutil.rmtree(made[0].checkpoint.path)  # deleted; the state still lists it
        return manager, made

    manager, made = left_by_a_killed_driver()
    with pytest.raises(FileNotFoundError, match="checkpoint_000000"):
        manager.register_checkpoint(made[2])  # what Tune trips on, unmended

    manager, made = left_by_a_killed_driver()
    trial = SimpleNamespace(run_metadata=SimpleNamespace(checkpoint_manager=manager))
    assert forget_deleted_checkpoints(trial) == ["checkpoint_000000"]
    assert forget_deleted_checkpoints(trial) == []  # nothing else is touched
    manager.register_checkpoint(made[2])
    manager.register_checkpoint(made[3])  # checkpoint_000001 deleted: two kept
    assert [Path(r.checkpoint.path).exists() for r in made] == [False, False, True, True]
    assert manager.latest_checkpoint_result is made[3]
    assert forget_deleted_checkpoints(SimpleNamespace()) == []  # not a Tune trial: left alone


def test_a_trial_run_created_before_a_driver_died_is_taken_up_not_made_twice(tmp_path):
    """The driver creates a trial's run in the store, then records it in the trials file;
    killed in between (seen in the suite, under load), the next driver finds the run by its
    name and uses it."""
    pytest.importorskip("ray")
    from types import SimpleNamespace

    from flexrl_core.search.records import read_trials
    from flexrl_core.search.trial import make_callback

    search = load_search(tiny(tmp_path))
    runner = SearchRunner(search, "smoke", tmp_path / "data", seed=0)
    sid = runner.search_id
    with RunStore(tmp_path / "data") as store:
        made = store.create_run(parse_config(runner.configs[0]), name=f"{sid}/trial-0", study=sid)
    callback = make_callback(tmp_path / "data", runner.folder, sid, runner.configs, None)
    trial = SimpleNamespace(config={"trial": 0})
    assert callback._run(trial) == made.id
    assert read_trials(runner.folder)["0"]["run_id"] == made.id
    other = callback._run(SimpleNamespace(config={"trial": 1}))  # never made: made now
    with RunStore(tmp_path / "data") as store:
        assert {r.id for r in store.list_runs(study=sid)} == {made.id, other}


def test_a_trial_that_diverged_is_said_so_not_called_stopped_by_asha(tmp_path):
    """A trial whose run diverged ends before its last episode by itself; the driver's
    callback records that (not "stopped early by ASHA", as it did), the run keeps its
    status, the trial is over, and ``flexrl searches`` says so."""
    pytest.importorskip("ray")
    from types import SimpleNamespace

    from flexrl_core.events import RunEnded
    from flexrl_core.search.records import ended, read_trials
    from flexrl_core.search.trial import make_callback

    search = load_search(tiny(tmp_path))
    runner = SearchRunner(search, "smoke", tmp_path / "data", seed=0)
    runner.save()  # as the search does when it starts
    sid, data = runner.search_id, tmp_path / "data"
    callback = make_callback(data, runner.folder, sid, runner.configs, None)
    trial = SimpleNamespace(config={"trial": 0})
    run_id = callback._run(trial)
    with RunStore(tmp_path / "data") as store:
        store.start_run(run_id)
        store.record(run_id, RunEnded("diverged", 1, "NaN in the critic's loss at episode 1"))
    callback.on_trial_complete(0, [], trial)
    entry = read_trials(runner.folder)["0"]
    with RunStore(tmp_path / "data") as store:
        status = store.get_run(run_id).status
    assert entry["stopped"] == "diverged" and status == "diverged" and ended(entry, status)
    code, text = _searches_command(tmp_path / "data", runner.search_id)
    (row,) = [line for line in text.splitlines() if line.startswith("0 ")]
    assert code == 0 and "diverged" in row and "ASHA" not in row


def test_a_trial_phase_cut_short_is_not_taken_for_over(tmp_path, monkeypatch):
    """On SIGINT Tune ends ``fit()`` quietly with its trials stopped mid-run (seen with
    ``flexrl search`` at the horizon). The search must then stop as interrupted, its phase
    still "trials", not go on to the held-out runs with trials that never ended; a record
    that says "heldout" with trials unended (written before this check) goes back to them.
    Here ``run_trials`` returns at once, as Tune's ``fit()`` did after the SIGINT."""
    from flexrl_core.search.records import TRIALS_FILE

    runner = SearchRunner(load_search(tiny(tmp_path)), "smoke", tmp_path / "data", seed=0)
    calls: list[str] = []
    monkeypatch.setattr(runner, "run_trials", lambda address: calls.append(address))
    with pytest.raises(KeyboardInterrupt, match="trials interrupted"):
        runner.run("auto", heldout_in_process=True)
    assert calls == ["auto"]
    assert runner.record["phase"] == "trials" and runner.record["status"] == "interrupted"
    assert not runner.trials_complete()

    with RunStore(tmp_path / "data") as store:
        made = [store.create_run(parse_config(c), name=f"trial-{i}", study=runner.search_id)
                for i, c in enumerate(runner.configs)]  # fmt: skip
        store.set_status(made[0].id, "cancelled", "stopped early by ASHA")
    record = {str(i): {"run_id": r.id, "stopped": None, "experiment_steps": 50}
              for i, r in enumerate(made)}  # fmt: skip
    record["0"]["stopped"] = "asha"
    (runner.folder / TRIALS_FILE).write_text(json.dumps(record))
    assert not runner.trials_complete()  # trial 1 neither finished nor stopped
    runner.record["phase"] = "heldout"  # as the version before this check wrote it
    with pytest.raises(KeyboardInterrupt):
        runner.run("auto", heldout_in_process=True)
    assert calls == ["auto", "auto"] and runner.record["phase"] == "trials"
    runner.budget = 100  # both trials' 50 steps: the budget is spent, the phase over
    assert runner.trials_complete()


def test_search_command_refuses_a_bad_file_with_the_field_named(tmp_path, capsys):
    import argparse

    from flexrl_core.commands import EXIT_USAGE
    from flexrl_core.search.commands import add_search

    bad = tmp_path / "bad.toml"
    text = tiny(tmp_path).read_text().replace("randint = [1, 3]", "randint = [1, 40]")  # 4 episodes
    bad.write_text(text)
    parser = argparse.ArgumentParser(prog="flexrl")
    add_search(parser.add_subparsers())  # as flexrl_core/cli.py's COMMANDS registers it
    args = parser.parse_args(["search", str(bad), "--seed", "2"])
    args.data_dir = tmp_path / "data"
    assert args.func(args) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "flexrl search: error: space.switch: range 1..40" in err
    assert not (tmp_path / "data").exists()  # refused before anything ran


# -- in the browser (issue 22 §4) ---------------------------------------------------------
@pytest.mark.slow
def _overlap(a, b) -> bool:
    """Whether boxes (left, top, right, bottom) overlap."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def test_a_search_plot_opens_its_trials_runs_and_its_heldout_study(tiny_search):
    """A curriculum search in the Studies tab (issue 22 §4), in Debian's chromium: a tiny
    finished search (local Ray, two trials) is listed; its plot, drawn by the page's plotly,
    has one marker per trial in each parameter's panel, the best trial a star of its own;
    clicking a trial's marker opens its run in the Learning curves tab; the held-out
    comparison opens as an ordinary study in the Studies tab's study view. Saves
    ``test-artifacts/search.png``.

    In this file, on its tiny search, so that the search runs once (a local Ray's start
    and two trials: ~45 s on a 2-core EPYC)."""
    from playwright.sync_api import expect, sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed (make chromium)")
    runner, out = tiny_search
    data, summary = runner.data_dir, out.summary
    trials = summary["trials"]
    names = [d["name"] for d in summary["space"]]
    best = summary["best"]["trial"]
    ARTIFACTS.mkdir(exist_ok=True)
    srv = Server(data)
    problems: list[str] = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": 1440, "height": 1100})
            page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
            page.goto(srv.url + "/?tab=studies")
            expect(page.locator("#search-select option")).to_have_count(1, timeout=20_000)
            assert page.locator("#search-select").input_value() == summary["search_id"]
            expect(page.locator("#search-note")).to_contain_text(f"{len(trials)} trials")
            expect(page.locator("#search-plot .scatterlayer .point").first).to_be_visible()
            # one marker per trial in every parameter's panel, the best one a star
            per_axis = page.evaluate(
                """() => { const n = {};
                     for (const t of document.getElementById('search-plot').data)
                       n[t.xaxis] = (n[t.xaxis] || 0) + t.x.length;
                     return n; }"""
            )
            assert sorted(per_axis) == sorted(["x", *(f"x{i + 1}" for i in range(1, len(names)))])
            assert set(per_axis.values()) == {len(trials)}, per_axis
            stars = page.evaluate(
                """() => document.getElementById('search-plot').data
                     .filter((t) => t.marker.symbol === 'star').map((t) => t.customdata)"""
            )
            assert {tuple(c[:2]) for s in stars for c in s} == {(trials[best]["run_id"], best)}
            points = page.locator("#search-plot .scatterlayer .point")
            assert points.count() == len(trials) * len(names)  # drawn, not only in the data
            legend = page.locator("#search-plot .legend .traces")
            assert "best trial" in " ".join(legend.all_text_contents())
            expect(page.locator(f"#search-trials tr[data-trial='{best}']")).to_contain_text("★")
            page.locator("#search-box").scroll_into_view_if_needed()
            page.screenshot(path=str(ARTIFACTS / "search.png"), full_page=True)

            # click the best trial's star: its run, inspected and plotted, in the curves tab
            run_id = trials[best]["run_id"]
            star = page.evaluate(
                """() => { const d = document.getElementById('search-plot').data;
                     return d.findIndex((t) => t.marker.symbol === 'star'); }"""
            )
            marker = page.locator("#search-plot .scatterlayer .trace").nth(star).locator(".point")
            marker.first.click(force=True)
            expect(page.locator("#tab-curves")).to_be_visible()
            expect(page.locator("#current-run")).to_contain_text(run_id, timeout=10_000)
            card = page.locator(f"#runs li[data-run='{run_id}']")
            expect(card).to_have_class(re.compile(r"\bcurrent\b"))
            expect(card.locator("input[type=checkbox]")).to_be_checked()
            assert f"run={run_id}" in page.url and "tab=curves" in page.url
            page.screenshot(path=str(ARTIFACTS / "search-run.png"))

            # the held-out comparison: the study view of the Studies tab
            page.click("#tab-button-studies")

            # the study view above the searches loads on its own and grows the page: scroll
            # the trials into sight until the study picker is out of it (one scroll, made
            # before that load, left the picker in sight: a flaky failure, 24 Dec 2026)
            def picker_out_of_sight() -> bool:
                page.locator("#search-trials").evaluate("e => e.scrollIntoView({block: 'end'})")
                return page.locator("#study-select").evaluate(
                    "e => e.getBoundingClientRect().bottom <= 0"
                )

            wait_for(picker_out_of_sight, 30, "the study picker to scroll out of sight")
            expect(page.locator("#study-select")).not_to_be_in_viewport()
            page.click("#search-heldout")
            expect(page.locator("#study-select")).to_be_in_viewport(timeout=10_000)
            study = summary["heldout"]["study_id"]
            expect(page.locator("#study-select")).to_have_value(study, timeout=10_000)
            expect(page.locator("#study-summary")).to_contain_text("best", timeout=20_000)

            # the report's figure titles clear of the panels' titles (issue 41 §17)
            report = browser.new_page(viewport={"width": 1400, "height": 1800})
            report.goto((out.folder / "report.html").as_uri())
            report.wait_for_selector(".parcoords .axis-title", timeout=20_000)
            boxes = report.evaluate(
                """() => [...document.querySelectorAll('.js-plotly-plot')].slice(0, 2).map((p) => {
                     const box = (e) => { const r = e.getBoundingClientRect();
                       return [r.left, r.top, r.right, r.bottom]; };
                     return { title: box(p.querySelector('.gtitle')),
                              others: [...p.querySelectorAll('.annotation-text, .axis-title')]
                                .map(box) }; })"""
            )
            for plot in boxes:
                assert plot["others"]
                for other in plot["others"]:
                    assert not _overlap(plot["title"], other), (plot["title"], other)
            report.screenshot(path=str(ARTIFACTS / "search-report.png"))
            browser.close()
    finally:
        srv.stop()
    assert not problems, problems
