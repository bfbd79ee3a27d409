"""End to end: a real ``flexrl serve`` (uvicorn in a subprocess, a temp data folder, free
127.0.0.1 ports) driven over HTTP and by Debian's chromium through Playwright.

The browser test launches a quick preset from the page, sees the learning curve grow while
the job trains, cancels it, checks the stored status, then draws a rollout and a surface
and finds the 3D viewer embedded. It saves ``test-artifacts/dashboard.png``.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from flexrl_core.store import RunStore

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
# A quick run typed into the form: tiny networks, short episodes, frequent evaluations.
QUICK_FORM = {
    "episodes": "400",
    "episode_steps": "30",
    "actor_hidden": "16",
    "critic_hidden": "16",
    "batch_size": "16",
    "eval_interval": "2",
    "eval_starts": "2",
}
TINY = dict(
    task="pendulum", experiments=2, episode_steps=20, actor_hidden=8, critic_hidden=8,
    batch_size=8, eval_starts=2, eval_interval=2, device="cpu",
)  # fmt: skip


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``python -m flexrl_app.serve`` in a subprocess (what ``flexrl serve`` runs)."""

    def __init__(self, data: Path, viewer: bool = False) -> None:
        self.data = data
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.viewer_port = free_port() if viewer else None
        cmd = [
            sys.executable,
            "-m",
            "flexrl_app.serve",
            "--port",
            str(self.port),
            "--data",
            str(data),
        ]
        cmd += ["--viewer-port", str(self.viewer_port)] if viewer else ["--no-viewer"]
        self.log = open(data / f"server-{self.port}.log", "w")  # noqa: SIM115 (closed in stop)
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        self.proc = subprocess.Popen(
            cmd, cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT, env=env
        )
        deadline = time.monotonic() + 90
        while True:
            try:
                if httpx.get(self.url + "/api/health", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"server did not start:\n{self.output()}")
            time.sleep(0.2)

    def api(self, method: str, path: str, **kw) -> httpx.Response:
        return httpx.request(method, self.url + path, timeout=30, **kw)

    def output(self) -> str:
        if not self.log.closed:
            self.log.flush()
        return (self.data / f"server-{self.port}.log").read_text()

    def stop(self, sig: int = signal.SIGINT, timeout: float = 60) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                raise AssertionError(f"server ignored {sig}:\n{self.output()}") from None
        self.log.close()
        return self.proc.returncode


def wait_for(predicate, timeout: float = 60, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


@pytest.fixture
def server(tmp_path):
    srv = Server(tmp_path, viewer=True)
    yield srv
    srv.stop()


def test_dashboard_launch_watch_cancel_and_inspect(server):
    from playwright.sync_api import expect, sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed (make chromium)")
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1440, "height": 900})
            problems: list[str] = []
            page.on("pageerror", lambda e: problems.append(f"page error: {e}"))

            def on_console(message) -> None:
                # the 422 of the deliberately invalid field below is expected
                if message.type == "error" and "status of 422" not in message.text:
                    problems.append(f"console: {message.text}")

            page.on("console", on_console)
            requests: list[str] = []  # everything the page asks for: offline means loopback
            page.on("request", lambda r: requests.append(r.url))
            page.goto(server.url)

            # launch form, built from the API's schema and presets
            page.wait_for_selector("#preset option[value='pendulum-quick']", state="attached")
            page.select_option("#preset", "pendulum-quick")
            expect(page.locator("#task")).to_have_value("pendulum")
            # invalid input is shown at the field, not as a raw error
            page.fill('[data-field="episodes"]', "0")
            expect(page.locator('[data-error-for="episodes"]')).to_contain_text("greater than")
            expect(page.locator('[data-field="episodes"]')).to_have_class(re.compile("invalid"))
            for field, value in QUICK_FORM.items():
                page.fill(f'[data-field="{field}"]', value)
            expect(page.locator('[data-error-for="episodes"]')).to_be_empty()
            page.click("#launch")

            # the run trains; its learning curve grows while it does
            card = page.locator(".run").first
            expect(card.locator(".status")).to_have_text("running", timeout=60_000)
            run_id = card.get_attribute("data-run")
            expect(page.locator("#tab-curves")).to_be_visible()
            points = "Number(document.querySelector('#curve').dataset.points)"
            page.wait_for_function(f"{points} >= 5", timeout=60_000)
            seen = page.evaluate(points)
            page.wait_for_function(f"n => {points} > n", arg=seen, timeout=60_000)
            assert server.api("GET", f"/api/runs/{run_id}").json()["status"] == "running"
            traces = page.evaluate("document.querySelector('#curve').data.length")
            assert traces >= 3  # band (lower, upper) and the mean
            expect(card).to_contain_text("ETA")
            expect(page.locator("#health")).to_contain_text("1 training")
            page.screenshot(path=str(ARTIFACTS / "dashboard.png"))

            # cancel from the page; the store says cancelled, with what it recorded
            card.get_by_role("button", name="Cancel").click()
            expect(card.locator(".status")).to_have_text("cancelled", timeout=30_000)
            with RunStore(server.data) as store:
                stored = store.get_run(run_id)
                assert stored.status == "cancelled"
                assert 0 < stored.episodes_done < 400
                assert store.checkpoint(run_id, "latest").episode == stored.episodes_done - 1
            expect(card.get_by_role("button", name="Resume")).to_be_visible()

            # a rollout from a checkpoint: one panel per state, actions, rewards
            page.click("[data-tab='rollout']")
            page.wait_for_selector("#ro-checkpoint option[value='latest']", state="attached")
            page.click("#ro-go")
            page.wait_for_function(
                "document.querySelector('#ro-states').data?.length === 3", timeout=30_000
            )
            expect(page.locator("#ro-status")).to_contain_text("return")

            # a policy surface, redrawn as a slider moves
            page.click("[data-tab='surfaces']")
            draws = "Number(document.querySelector('#sf-plot').dataset.draws)"
            page.wait_for_function(f"{draws} >= 1", timeout=30_000)
            before = page.evaluate(draws)
            slider = page.locator("#sf-sliders input[type=range]").first
            for _ in range(5):
                slider.press("ArrowRight")
            page.wait_for_function(f"n => {draws} > n", arg=before, timeout=30_000)
            assert page.evaluate(f"{draws}") <= before + 5  # debounced: at most one per move
            expect(page.locator("#sf-info")).to_contain_text("ms on the server")

            # the 3D viewer, embedded through this server's /viewer proxy (issue 13.5b),
            # told to show the inspected run (tests/test_viewer_clients.py goes further)
            viewer_url = server.api("GET", "/api/viewer").json()["url"]
            assert viewer_url == f"http://127.0.0.1:{server.viewer_port}"
            page.click("[data-tab='viewer']")
            expect(page.locator("#viewer-frame")).to_have_attribute(
                "src", re.compile(r"^/viewer/\?.*websocket=.*%2Fviewer%2Fws")
            )

            # the API docs render from this server's own assets (issue 12.4)
            docs = browser.new_page()
            docs.on("pageerror", lambda e: problems.append(f"docs page error: {e}"))
            docs.on("request", lambda r: requests.append(r.url))
            docs.goto(f"{server.url}/docs")
            docs.wait_for_selector(".swagger-ui .opblock", timeout=30_000)
            expect(docs.locator(".swagger-ui .title").first).to_contain_text("flexrl dashboard")
            expect(docs.locator(".opblock-summary-path").first).to_be_visible()
            docs.screenshot(path=str(ARTIFACTS / "docs.png"))
            docs.goto(f"{server.url}/redoc")
            docs.wait_for_selector("h1", timeout=30_000)
            expect(docs.locator("h1").first).to_contain_text("flexrl dashboard")
            docs.close()
            local = (server.url, viewer_url, "data:", "blob:")
            remote = sorted({u for u in requests if not u.startswith(local)})
            assert not remote, f"requests left 127.0.0.1: {remote}"
            assert any("/assets/docs/swagger-ui-bundle.js" in u for u in requests)
            assert not problems, problems
        finally:
            browser.close()


def sse_events(response: httpx.Response, count: int) -> list[dict]:
    """The first ``count`` events of a live stream (then the connection is dropped)."""
    events, current = [], {}
    for line in response.iter_lines():
        if not line:
            if current:
                events.append(current)
                current = {}
                if len(events) >= count:
                    break
            continue
        if line.startswith(":"):
            continue
        key, _, value = line.partition(": ")
        current[key] = json.loads(value) if key == "data" else value
    return events


def test_live_stream_resume_shutdown_restart_and_crash(tmp_path):
    srv = Server(tmp_path)
    try:
        run = srv.api("POST", "/api/runs", json={"config": {**TINY, "episodes": 2000}}).json()
        url = f"/api/runs/{run['id']}/stream"
        # a live stream, dropped after a few events, resumes where it left off
        with httpx.stream("GET", srv.url + url, timeout=60) as r:
            first = sse_events(r, 8)
        last = int(first[-1]["id"])
        with httpx.stream(
            "GET", srv.url + url, headers={"Last-Event-ID": str(last)}, timeout=60
        ) as r:
            resumed = sse_events(r, 3)
        assert [int(e["id"]) for e in resumed] == [last + 1, last + 2, last + 3]
        wait_for(lambda: srv.api("GET", f"/api/runs/{run['id']}").json()["episodes_done"] >= 3)

        # Ctrl-C: the job stops at an episode boundary and is marked interrupted
        assert srv.stop(signal.SIGINT) == 0, srv.output()
        with RunStore(tmp_path) as store:
            stopped = store.get_run(run["id"])
            assert stopped.status == "interrupted", stopped
        done = stopped.episodes_done
    finally:
        srv.stop()

    srv = Server(tmp_path)
    try:
        shown = srv.api("GET", f"/api/runs/{run['id']}").json()
        assert shown["status"] == "interrupted" and shown["resumable"] is True
        assert srv.api("POST", f"/api/runs/{run['id']}/resume").status_code == 202
        wait_for(
            lambda: srv.api("GET", f"/api/runs/{run['id']}").json()["episodes_done"] > done + 2,
            what="the resumed run to train on",
        )
        # a second run waits in the queue (one job at a time) when the server crashes
        waiting = srv.api("POST", "/api/runs", json={"config": {**TINY, "episodes": 3}}).json()
        assert srv.api("GET", f"/api/runs/{waiting['id']}").json()["job"] == "queued"
        srv.stop(signal.SIGKILL)  # a crash: nobody marks the runs
    finally:
        srv.stop()
    with RunStore(tmp_path) as store:  # opening the store reaps it
        assert store.get_run(run["id"]).status == "interrupted"
        started = [e.data for e in store.events_after(run["id"]) if e.kind == "started"]
        assert started[0]["start_episode"] == 0 and started[1]["start_episode"] == done

    with RunStore(tmp_path) as store:
        assert store.get_run(waiting["id"]).status == "queued"  # stranded by the crash
    srv = Server(tmp_path)  # a fresh server lists the first as resumable ...
    try:
        assert srv.api("GET", f"/api/runs/{run['id']}").json()["resumable"] is True
        # ... and picks the stranded queued run up by itself (issue 12.5)
        wait_for(
            lambda: srv.api("GET", f"/api/runs/{waiting['id']}").json()["status"] == "finished",
            what="the queued run to be picked up and trained",
        )
    finally:
        assert srv.stop() == 0
