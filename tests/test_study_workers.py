"""A study trained in worker processes (``flexrl study --workers 2``, issue 24 §2) stores the
same numbers as one trained variant after variant in one process: each run is trained
exactly as alone, whichever process trains each turn. A study killed with SIGKILL leaves no
orphan worker training on, and the same command resumes it to the same numbers."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from test_studies import tiny_study
from test_study_turns import stored

from flexrl_core.store import RunStore
from flexrl_core.studies import load_study, run_study
from flexrl_core.studies.runner import StudyRunner
from flexrl_core.studies.spec import StudyError
from flexrl_core.studies.turns import ProcessBackend, default_workers, turn_length


def final_weights(data: Path, run_id: str) -> dict[str, torch.Tensor]:
    with RunStore(data) as store:
        found = store.latest_good_checkpoint(run_id)
    assert found is not None
    return found[1]["learners"]["actor"]


def same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_a_study_in_two_workers_equals_one_trained_in_one_process(tmp_path, monkeypatch):
    """... and logs where its variants stand as it goes (every 10 minutes; here 0.2 s)."""
    study = load_study(tiny_study(tmp_path, episodes=5, steps=20))
    alone = run_study(study, "medium", tmp_path / "alone", torch_threads=1)
    monkeypatch.setattr("flexrl_core.studies.turns.PROGRESS_EVERY_S", 0.2)
    lines: list[str] = []
    pooled = run_study(
        study, "medium", tmp_path / "pooled", torch_threads=1, chunk=2, workers=2, log=lines.append
    )
    assert alone.status == pooled.status == "finished"
    assert sum("in a worker" in line for line in lines) == 6  # 2 variants x 3 turns
    progress = [line for line in lines if re.search(r": base-\S+ [0-5]/5", line)]
    assert progress, lines
    # a variant that trained since its turn began has a rate and what it still needs
    rated = r"base-\S+ [1-4]/5 \([\d.]+ episodes/min, \d+:\d\d:\d\d to go\)"
    assert any(re.search(rated, line) for line in progress), progress
    for variant, run_id in alone.runs.items():
        got = stored(tmp_path / "pooled", pooled.runs[variant])
        assert got and got == stored(tmp_path / "alone", run_id)
        assert same_weights(
            final_weights(tmp_path / "pooled", pooled.runs[variant]),
            final_weights(tmp_path / "alone", run_id),
        )
    record = (pooled.folder / "study.json").read_text()
    assert '"backend": "processes"' in record
    # the workers' CPU time is counted (the parent alone would have spent ~nothing)
    assert pooled.summary["cost"]["cpu_s"] > 0.5 * alone.summary["cost"]["cpu_s"]


def test_workers_are_refused_with_ray_and_below_one(tmp_path):
    study = load_study(tiny_study(tmp_path))
    with pytest.raises(StudyError, match="workers must be >= 1"):
        run_study(study, "medium", tmp_path, workers=0)
    with pytest.raises(StudyError, match="Ray places its own trials"):
        run_study(study, "medium", tmp_path, workers=2, ray="auto")
    with pytest.raises(ValueError, match="workers must be >= 1"):
        ProcessBackend(0)
    assert 1 <= default_workers(3) <= 3 and default_workers(1) == 1


def _children(pid: int) -> set[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return {int(p) for p in out.stdout.split()}


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_killed_study_leaves_no_orphan_and_resumes_to_the_same_numbers(tmp_path):
    toml = tiny_study(tmp_path, episodes=4, steps=100)
    study = load_study(toml)
    alone = run_study(study, "medium", tmp_path / "alone", torch_threads=1)
    data = tmp_path / "killed"
    cmd = [sys.executable, "-m", "flexrl_core.cli", "study", str(toml), "--scale", "medium"]
    cmd += ["--workers", "2", "--torch-threads", "1", "--chunk", "2", "--data", str(data)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    workers: set[int] = set()
    deadline = time.time() + 240
    while time.time() < deadline:  # kill once both workers have trained an episode
        workers |= _children(proc.pid)
        if _episodes(data) >= 2:
            break
        time.sleep(0.2)
    assert _episodes(data) >= 2, "the workers trained nothing in 240 s"
    workers |= _children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    time.sleep(2)
    # the spawn start-up helper (resource tracker) is no trainer; the pool workers died with us
    trainers = [p for p in workers if "resource_tracker" not in _cmdline(p)]
    assert trainers and not [p for p in trainers if _alive(p)], "a worker outlived the study"
    again = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    with RunStore(data) as store:
        runs = {r.name.split("/")[-1]: r.id for r in store.list_runs()}
    for variant, run_id in alone.runs.items():
        assert stored(data, runs[variant]) == stored(tmp_path / "alone", run_id)
    # the killed session still counts in what the study cost: its wall time up to its
    # last sign of life, its CPU time where a turn had recorded it
    (folder,) = (data / "studies").iterdir()
    record = json.loads((folder / "study.json").read_text())
    cost = json.loads((folder / "summary.json").read_text())["cost"]
    assert len(record["sessions"]) == 2 and "ended_at" not in record["sessions"][0]
    assert cost["sessions_killed"] == 1
    assert cost["wall_s"] > record["wall_s"] > 0  # the closed session's, plus the killed one's
    if cost["sessions_cpu_unknown"]:  # killed before its first turn ended: no share claimed
        assert cost["share_of_sgemm"] is None
    else:
        assert cost["cpu_s"] > record["cpu_s"] and cost["share_of_sgemm"] is not None


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text()
    except FileNotFoundError:
        return ""


def _episodes(data: Path) -> int:
    if not (data / "flexrl.db").exists():
        return 0
    try:
        with RunStore(data) as store:
            return sum(1 for r in store.list_runs() if r.episodes_done > 0)
    except Exception:  # the store is being created by the study process
        return 0


def _three_variants(tmp_path: Path, episodes: int) -> Path:
    path = tiny_study(tmp_path, episodes=episodes, steps=10)
    path.write_text(path.read_text().replace("[1e-3, 3e-4]", "[1e-3, 3e-4, 1e-4]"))
    return path


def test_turn_length_is_a_tenth_of_a_run_where_the_variants_outnumber_the_workers(tmp_path):
    runner = StudyRunner(load_study(_three_variants(tmp_path, episodes=25)), "medium", tmp_path)
    with RunStore(tmp_path) as store:
        runner.ensure_runs(store)
    units = [[v] for v in runner.configs]
    assert len(units) == 3
    assert turn_length(runner, units, 2) == 3  # ceil(25 / 10)
    assert turn_length(runner, units, 3) is None  # a worker each: whole runs
    runner.chunk = 7
    assert turn_length(runner, units, 2) == turn_length(runner, units, 3) == 7  # --chunk 7


def test_three_variants_on_two_workers_train_in_turns_to_the_numbers_of_one_process(tmp_path):
    """Without ``--chunk``, more variants than workers train in turns (here 1 episode of 4,
    the free worker taking the variant least far), so that neither worker idles while the
    other trains the last variant alone; the stored numbers are one process's. With
    ``balance=False`` (``--chunk whole``) each run trains to its end in one turn."""
    study = load_study(_three_variants(tmp_path, episodes=4))
    alone = run_study(study, "medium", tmp_path / "alone", torch_threads=1)
    for balance, turns in ((True, 12), (False, 3)):
        lines: list[str] = []
        data = tmp_path / f"pooled-{balance}"
        pooled = run_study(
            study, "medium", data, torch_threads=1, workers=2, balance=balance, log=lines.append
        )
        assert pooled.status == "finished"
        assert sum("in a worker" in line for line in lines) == turns, lines
        said = [line for line in lines if "in turns of 1 episode," in line]
        assert len(said) == balance, lines
        for variant, run_id in alone.runs.items():
            got = stored(data, pooled.runs[variant])
            assert got and got == stored(tmp_path / "alone", run_id), variant


@pytest.mark.parametrize(
    ("text", "parsed"), [("auto", "auto"), ("whole", "whole"), ("3", 3), ("0", None), ("x", None)]
)
def test_the_chunk_option_takes_a_number_auto_or_whole(text, parsed):
    import argparse

    from flexrl_core.studies.commands import _chunk_arg, _turns

    if parsed is None:
        with pytest.raises(argparse.ArgumentTypeError, match="auto, whole or a whole number"):
            _chunk_arg(text)
        return
    assert _chunk_arg(text) == parsed
    # what run_study is given: a number is the turns' length; whole: no turns at all
    want = {"auto": (None, True), "whole": (None, False), 3: (3, True)}[parsed]
    assert tuple(_turns(parsed).values()) == want
