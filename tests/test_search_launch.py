"""Issue 41 §6: a curriculum search started from the page, on the Ray cluster the server was
told of (``flexrl serve --ray ADDRESS``), its trials shown as they train; bad launches
refused with the field named. The cluster is a real ``ray start --head`` of its own."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from test_e2e_dashboard import ARTIFACTS, CHROMIUM, CHROMIUM_FLAGS, Server  # tests/ on sys.path
from test_search import _descendants, tiny  # tests/ on sys.path

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _trials_under(pid: int) -> set[str]:
    """Command lines of Ray Tune trial processes among ``pid``'s live descendants."""
    out = set()
    for child in _descendants(pid):
        try:
            line = (Path("/proc") / str(child) / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if "ImplicitFunc" in line:
            out.add(line)
    return out


@pytest.fixture(scope="module")
def cluster():
    """A Ray head of its own (``ray start --head --block``, in a session of its own so
    that its processes stop with it, not with ``ray stop``, which would stop every Ray on
    the machine, other tests' too); a short temp dir (Ray's socket paths are limited)."""
    pytest.importorskip("ray")
    temp = tempfile.mkdtemp(prefix="rh", dir="/tmp")
    port = _free_port()
    cmd = [BIN / "ray", "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
           "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={temp}"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("RAY_ADDRESS", None)
    head = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 120
        while True:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert head.poll() is None, head.stderr.read().decode()[-3000:]
            assert time.monotonic() < deadline, "the Ray head did not listen"
            time.sleep(0.5)
        time.sleep(3)  # the raylet registers after the GCS listens
        yield f"127.0.0.1:{port}", head
    finally:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(head.pid, sig)
            except ProcessLookupError:
                break
            try:
                head.wait(20)
                break
            except subprocess.TimeoutExpired:
                continue
        head.stderr.close()
        shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.slow
def test_a_search_launched_from_the_page_trains_on_the_servers_ray_cluster(cluster, tmp_path):
    """Upload a tiny search in the Studies tab of a server started with ``--ray ADDRESS``:
    its trials run as workers of that cluster's raylet (not of a Ray of the server's own),
    the page lists the search and its trials while they train, a second launch meanwhile
    is refused (409), and it finishes with its held-out comparison. Bad launches name the
    field. Saves ``test-artifacts/search-launch.png``."""
    from playwright.sync_api import expect, sync_playwright

    address, head = cluster
    path = tiny(tmp_path)
    data = tmp_path / "data"
    data.mkdir()
    srv = Server(data, extra=("--ray", address))
    problems: list[str] = []
    try:
        # refused before anything starts, each naming its field
        bad = srv.api("POST", "/api/searches", json={"name": "nope"})
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "name"]
        assert "no built-in search 'nope'" in bad.json()["detail"][0]["msg"]
        bad = srv.api("POST", "/api/searches", json={"toml": path.read_text(), "scale": "huge"})
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "scale"]
        bad = srv.api("POST", "/api/searches", json={"toml": "kind = 'search'\nname = "})
        assert bad.status_code == 422 and "not valid TOML" in bad.json()["detail"][0]["msg"]
        builtin = srv.api("GET", "/api/searches/builtin").json()
        assert {b["name"] for b in builtin} == {"search-reacher", "search-twocartpoles"}

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": 1440, "height": 1000})
            page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            page.goto(srv.url + "/?tab=studies")
            page.wait_for_selector("#search-launch-name option[value='search-reacher']",
                                   state="attached", timeout=20_000)  # fmt: skip
            page.select_option("#search-launch-name", "__upload__")
            page.set_input_files("#search-launch-file", str(path))
            page.select_option("#search-launch-scale", "smoke")
            page.fill("#search-launch-seed", "0")
            page.click("#search-launch-go")
            status = page.locator("#search-launch-status")
            expect(status).to_contain_text("launched search", timeout=30_000)
            sid = status.inner_text().split("launched search ")[1].split()[0]
            assert (
                srv.api("POST", "/api/searches", json={"toml": path.read_text()}).status_code == 409
            )

            # the trials train as workers of the cluster's raylet
            on_cluster: set[str] = set()
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:
                on_cluster |= _trials_under(head.pid)
                view = srv.api("GET", f"/api/searches/{sid}").json()
                job = view.get("job") or {}
                if job.get("state") == "ended":  # its child exited (the record says why)
                    break
                time.sleep(0.5)
            assert view["status"] == "finished" and job["returncode"] == 0, job
            assert on_cluster, "no trial ran on the cluster"
            assert len(view["trials"]) == 2 and all(t["run_id"] for t in view["trials"])
            assert view["heldout"]["study_id"]
            expect(page.locator("#search-select")).to_have_value(sid, timeout=30_000)
            expect(page.locator("#search-note")).to_contain_text("finished", timeout=30_000)
            expect(page.locator("#search-plot .scatterlayer .point").first).to_be_visible()
            page.locator("#search-box").scroll_into_view_if_needed()
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "search-launch.png"))
            browser.close()
    finally:
        srv.stop()
    assert not problems, problems
    log = (data / "search-jobs" / f"{sid}.log").read_text()
    assert "Traceback" not in log, log[-3000:]
