"""Load (issue 12.6), on loopback only, bounded in time: a real ``flexrl serve`` in a
subprocess while a job trains. 20 Server-Sent-Event clients follow the run; nothing may
stall, the server's memory stays flat and API calls keep p99 <= 200 ms meanwhile. Then
two writers on one data folder, a CLI run and a server job, both finish: never
"database is locked". Each test prints its figures (``pytest -s`` shows them).

``FLEXRL_LOAD_S`` sets how long the clients follow (default 25 s; the issue asks for
minutes, which is the same test run longer).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from test_e2e_dashboard import TINY, Server, wait_for  # tests/ is on sys.path

from flexrl_core.store import RunStore

pytestmark = pytest.mark.slow

CLIENTS = 20
FOLLOW_S = float(os.environ.get("FLEXRL_LOAD_S", "25"))
STALL_S = 10.0  # a client that hears nothing for this long has stalled (episodes: ~0.1 s)
P99_MS = 200.0
RSS_GROWTH_MB = 50.0


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for pid {pid}")


def follow(url: str, stop: threading.Event, out: dict) -> None:
    """One SSE client: count events and the longest silence until ``stop``."""
    events, longest, last = 0, 0.0, time.monotonic()
    try:
        timeout = httpx.Timeout(10.0, read=STALL_S)
        with httpx.stream("GET", url, timeout=timeout) as r:
            assert r.status_code == 200
            for line in r.iter_lines():
                now = time.monotonic()
                if line.startswith("id: "):
                    events += 1
                    longest, last = max(longest, now - last), now
                if stop.is_set():
                    break
    except Exception as exc:  # a read timeout is a stall; reported by the test
        out["error"] = f"{type(exc).__name__}: {exc}"
    out["events"], out["longest_gap_s"] = events, longest


def test_twenty_live_streams_while_a_job_trains(tmp_path):
    srv = Server(tmp_path)
    try:
        config = {**TINY, "episodes": 100_000, "eval_interval": 5}
        run = srv.api("POST", "/api/runs", json={"config": config}).json()
        wait_for(lambda: srv.api("GET", f"/api/runs/{run['id']}").json()["episodes_done"] >= 2)
        stop = threading.Event()
        results = [{} for _ in range(CLIENTS)]
        stream = f"{srv.url}/api/runs/{run['id']}/stream"
        clients = [
            threading.Thread(target=follow, args=(stream, stop, out), daemon=True)
            for out in results
        ]
        for c in clients:
            c.start()
        time.sleep(3)  # every client connected and caught up: memory from here on
        rss_before = rss_mb(srv.proc.pid)
        paths = [
            "/api/health",
            "/api/runs",
            f"/api/runs/{run['id']}",
            f"/api/runs/{run['id']}/metrics",
            f"/api/runs/{run['id']}/checkpoints",
        ]
        latencies: list[float] = []
        deadline = time.monotonic() + FOLLOW_S
        with httpx.Client(base_url=srv.url, timeout=30) as api:
            while time.monotonic() < deadline:
                for path in paths:
                    t0 = time.perf_counter()
                    assert api.get(path).status_code == 200, path
                    latencies.append((time.perf_counter() - t0) * 1e3)
                time.sleep(0.05)
        rss_after = rss_mb(srv.proc.pid)
        stop.set()
        for c in clients:
            c.join(STALL_S + 5)
        status = srv.api("GET", f"/api/runs/{run['id']}").json()
        srv.api("POST", f"/api/runs/{run['id']}/cancel")
    finally:
        srv.stop()
    p50, p99 = np.percentile(latencies, [50, 99])
    events = [r.get("events", 0) for r in results]
    gaps = [r.get("longest_gap_s", np.inf) for r in results]
    print(
        f"\n{CLIENTS} SSE clients for {FOLLOW_S:.0f} s: events per client "
        f"{min(events)}-{max(events)}, longest silence {max(gaps):.2f} s; "
        f"{len(latencies)} API calls p50 {p50:.0f} ms p99 {p99:.0f} ms; server RSS "
        f"{rss_before:.0f} -> {rss_after:.0f} MB; the job trained to episode "
        f"{status['episodes_done']}"
    )
    assert not [r["error"] for r in results if "error" in r]
    assert status["status"] == "running"  # the job trained on throughout
    assert min(events) >= 10 and max(gaps) < STALL_S  # every client kept hearing
    assert p99 <= P99_MS, f"API p99 {p99:.0f} ms"
    assert rss_after - rss_before < RSS_GROWTH_MB, (rss_before, rss_after)


def test_a_cli_run_and_a_server_job_write_one_data_folder(tmp_path):
    """SQLite in WAL mode with a busy timeout: the two writers wait for each other."""
    srv = Server(tmp_path)
    try:
        job = srv.api("POST", "/api/runs", json={"config": {**TINY, "episodes": 40}}).json()
        sets = [
            f"{k}={v}"
            for k, v in {**TINY, "episodes": 40, "task": '"pendulum"', "device": '"cpu"'}.items()
        ]
        cmd = [sys.executable, "-m", "flexrl_core.cli", "--data", str(tmp_path), "train"]
        cmd += ["--preset", "pendulum-quick"] + [a for s in sets for a in ("--set", s)]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        cli = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
        assert cli.returncode == 0, cli.stderr[-2000:]
        wait_for(
            lambda: srv.api("GET", f"/api/runs/{job['id']}").json()["status"] == "finished",
            timeout=180,
            what="the server's job",
        )
        log = srv.output()
    finally:
        srv.stop()
    assert "locked" not in cli.stderr + cli.stdout and "locked" not in log
    with RunStore(tmp_path) as store:
        runs = store.list_runs()
        assert len(runs) == 2 and all(r.status == "finished" for r in runs), runs
        assert all(r.episodes_done == 40 for r in runs)
