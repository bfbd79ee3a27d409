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
import numpy as np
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

    def __init__(self, data: Path, viewer: bool = False, extra: tuple[str, ...] = ()) -> None:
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
        cmd += list(extra)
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
            # the pendulum's default axes are its angle and angular velocity: every entry
            # is on an axis; with pole/cos on x, pole/sin has a slider of its own
            page.select_option("#sf-x", "pole/cos")
            page.wait_for_function(f"{draws} >= 2", timeout=30_000)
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


# -- issue 13: the dashboard's state, numbering, validation, surfaces, differences --------
# One server and one browser for all of these (module scope); each test a fresh page.
PENDULUM_FLEX = {
    **TINY, "episodes": 8, "episode_steps": 30,
    "curriculum": [
        {"start_episode": 0, "states": [1, 1, 0], "actions": [1]},  # no angular velocity
        {"start_episode": 4, "states": ["*"], "actions": ["*"]},
    ],
}  # fmt: skip
CARTPOLE = {**TINY, "task": "cartpole", "episodes": 2, "episode_steps": 50}
SHOTS = Path(os.environ.get("FLEXRL_SHOTS", str(ARTIFACTS)))


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A server holding a finished two-stage pendulum run and a finished cartpole run,
    and a browser; yields (server, browser, {"flex": id, "cart": id})."""
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed (make chromium)")
    srv = Server(tmp_path_factory.mktemp("lab"))
    ids = {}
    try:
        for key, config in (("flex", PENDULUM_FLEX), ("cart", CARTPOLE)):
            r = srv.api("POST", "/api/runs", json={"config": config, "name": key})
            assert r.status_code == 201, r.text
            ids[key] = r.json()["id"]
        for rid in ids.values():
            wait_for(
                lambda rid=rid: srv.api("GET", f"/api/runs/{rid}").json()["status"] == "finished",
                what=f"run {rid} to finish",
            )
        SHOTS.mkdir(parents=True, exist_ok=True)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            try:
                yield srv, browser, ids
            finally:
                browser.close()
    finally:
        srv.stop()


@pytest.fixture
def page(lab):
    _, browser, _ = lab
    page = browser.new_page(viewport={"width": 1440, "height": 900}, accept_downloads=True)
    problems: list[str] = []
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.on(
        "console",
        lambda m: (
            problems.append(m.text) if m.type == "error" and "status of 422" not in m.text else None
        ),
    )
    yield page
    page.close()
    assert not problems, problems


def card_color(page, run_id: str) -> str:
    return page.evaluate(
        f"document.querySelector('.run[data-run=\"{run_id}\"]').style.getPropertyValue('--run-color')"
    )


def test_reload_keeps_the_view_in_the_address_and_starts_at_the_training_run(lab, page):
    """Item 1: the active run, not the newest queued one, on a fresh page; ticked runs,
    inspected run, tab and colours survive a reload and travel in a link; an empty chart
    says what it waits for."""
    from playwright.sync_api import expect

    srv, _, ids = lab
    long = {**TINY, "episodes": 100_000, "episode_steps": 200}
    active = srv.api("POST", "/api/runs", json={"config": long, "name": "active"}).json()["id"]
    queued = srv.api("POST", "/api/runs", json={"config": long, "name": "queued"}).json()["id"]
    try:
        wait_for(lambda: srv.api("GET", f"/api/runs/{active}").json()["status"] == "running")
        assert srv.api("GET", f"/api/runs/{queued}").json()["status"] == "queued"
        page.goto(srv.url)
        expect(page.locator("#current-run")).to_contain_text(active, timeout=20_000)
        expect(page.locator(f'.run[data-run="{active}"] input[type=checkbox]')).to_be_checked()
        expect(page.locator(f'.run[data-run="{queued}"] input[type=checkbox]')).not_to_be_checked()
        expect(page.locator("#tab-curves")).to_be_visible()
        assert (
            f"run={active}" in page.url
            and f"plot={active}" in page.url
            and "tab=curves" in page.url
        )

        # tick the finished run, inspect it, go to the surfaces: all of it in the address
        flex = ids["flex"]
        page.locator(f'.run[data-run="{flex}"] input[type=checkbox]').check()
        page.locator(f'.run[data-run="{flex}"] .run-name').click()
        page.click("[data-tab='surfaces']")
        expect(page.locator("#current-run")).to_contain_text(flex)
        colors = {rid: card_color(page, rid) for rid in (active, flex)}
        assert colors[active] != colors[flex]
        before = page.url
        assert f"run={flex}" in before and "tab=surfaces" in before
        page.reload()
        expect(page.locator("#tab-surfaces")).to_be_visible(timeout=20_000)
        expect(page.locator("#current-run")).to_contain_text(flex)
        for rid in (active, flex):
            expect(page.locator(f'.run[data-run="{rid}"] input[type=checkbox]')).to_be_checked()
        assert {rid: card_color(page, rid) for rid in (active, flex)} == colors
        assert page.url == before

        # a shared link with its own colour; a queued run's empty chart waits, and says so
        page.goto(f"{srv.url}/?plot={queued}&run={queued}&tab=curves&colors={queued}:123456")
        expect(page.locator("#curve")).to_contain_text("waiting for the first evaluation")
        assert card_color(page, queued) == "#123456"
        page.screenshot(path=str(SHOTS / "waiting.png"))
    finally:
        for rid in (queued, active):
            srv.api("POST", f"/api/runs/{rid}/cancel")
        for rid in (queued, active):
            wait_for(
                lambda rid=rid: (
                    srv.api("GET", f"/api/runs/{rid}").json()["status"] not in ("running", "queued")
                ),
                what="the runs to stop",
            )


def test_curves_cards_and_checkpoint_labels_count_episodes_alike(lab, page):
    """Item 2: the checkpoint after the last episode of stage 0 reads 'episode 4' in the
    label, the stage marker and the curve (4 episodes trained: the stage-1 start is 4)."""
    from playwright.sync_api import expect

    srv, _, ids = lab
    flex = ids["flex"]
    page.goto(f"{srv.url}/?plot={flex}&run={flex}&tab=curves")
    curve = "document.querySelector('#curve')"
    page.wait_for_function(f"Number({curve}.dataset.points) >= 4", timeout=20_000)
    xs = page.evaluate(
        f"{curve}.data.find(t => t.name && t.name.includes('{flex}') && t.mode.includes('lines')).x"
    )
    marker = page.evaluate(f"{curve}.layout.shapes[0].x0")
    card = page.locator(f'.run[data-run="{flex}"]')
    expect(card).to_contain_text("episode 8 / 8")
    expect(card).to_contain_text("(episode 8)")  # its last evaluation
    assert xs[-1] == 8 and marker == 4
    expect(page.locator("#curve-saturation")).to_be_visible()
    assert page.evaluate("Number(document.querySelector('#curve-saturation').dataset.points)") == 8
    # issue 41 §17: the legend below, the curves across the panel (they had 60 % of it)
    for plot in ("#curve", "#curve-saturation", "#curve-calibration"):
        node = f"document.querySelector('{plot}')"
        share = page.evaluate(f"{node}._fullLayout._size.w / {node}.clientWidth")
        assert share > 0.8, (plot, share)
        assert page.evaluate(f"{node}.layout.legend.orientation") == "h"
    page.screenshot(path=str(SHOTS / "curves.png"), full_page=True)
    page.click("[data-tab='rollout']")
    page.wait_for_selector("#ro-checkpoint option[value='stage-0-end']", state="attached")
    labels = page.eval_on_selector_all("#ro-checkpoint option", "os => os.map(o => o.textContent)")
    assert "end of stage 0 (episode 4)" in labels, labels
    assert "evaluation at episode 8 (stage 1)" in labels, labels
    assert "latest (episode 8, stage 1)" in labels, labels
    # every curve as CSV, from the page
    with page.expect_download() as dl:
        page.click("[data-tab='curves']")
        page.click("#curve-csv")
    text = Path(dl.value.path()).read_text()
    assert text.splitlines()[0].startswith("episode,episode_index,stage")
    assert len(text.splitlines()) == 1 + 4  # evaluations after episodes 2, 4, 6, 8
    # every plot as SVG (or PNG) from its mode bar, drawn in the page
    page.hover("#curve")
    with page.expect_download() as dl:
        page.locator("#curve .modebar-btn[data-title='Download plot as SVG']").click()
    assert dl.value.suggested_filename.endswith(".svg")
    expect(page.locator("#curve .modebar-btn[data-title^='Share']")).to_have_count(0)  # no cloud
    assert Path(dl.value.path()).read_text().lstrip().startswith("<svg")


def test_curves_over_steps_and_wall_time_log_and_ema_kept_in_the_address(lab, page):
    """Issue 41 §5: x by episodes, environment steps or wall time; a log y; an EMA beside
    the window, named in the title; all of it in the address, so a reload keeps it."""
    from playwright.sync_api import expect

    srv, _, ids = lab
    flex = ids["flex"]
    page.goto(f"{srv.url}/?plot={flex}&run={flex}&tab=curves&x=steps&ema=0.6")
    curve = "document.querySelector('#curve')"
    page.wait_for_function(f"Number({curve}.dataset.points) >= 4", timeout=20_000)
    mean = (
        f"{curve}.data.find(t => t.name && t.name.includes('{flex}') && t.mode.includes('lines'))"
    )
    xs = page.evaluate(f"{mean}.x")
    assert xs == [30 * e for e in (2, 4, 6, 8)], xs  # episodes of 30 steps
    assert page.evaluate(f"{curve}.layout.xaxis.title.text") == "environment steps of training"
    assert "EMA 0.60" in page.evaluate(f"{curve}.layout.title.text")
    assert page.evaluate(f"{curve}.layout.shapes[0].x0") == 4 * 30  # the switch, in steps
    raw = [p["value"]["mean"] for p in srv.api("GET", f"/api/runs/{flex}/metrics").json()["points"]]
    ys = page.evaluate(f"{mean}.y")
    assert ys[0] == pytest.approx(raw[0]) and ys[1] == pytest.approx(
        (0.6 * 0.4 * raw[0] + 0.4 * raw[1]) / (0.4 * 1.6)
    )
    page.check("#curve-log")
    page.select_option("#curve-x", "wall")
    page.wait_for_function(f"{curve}.layout.xaxis.title.text.startsWith('wall time')")
    assert page.evaluate(f"{curve}.layout.yaxis.type") == "log"
    minutes = page.evaluate(f"{mean}.x")
    assert all(m is not None and m >= 0 for m in minutes) and minutes == sorted(minutes)
    assert "x=wall" in page.url and "log=1" in page.url and "ema=0.6" in page.url
    page.reload()
    expect(page.locator("#curve-x")).to_have_value("wall", timeout=20_000)
    expect(page.locator("#curve-log")).to_be_checked()
    page.wait_for_function(f"Number({curve}.dataset.points) >= 4", timeout=20_000)
    page.screenshot(path=str(SHOTS / "curves-wall-log-ema.png"))


def test_runs_filtered_tagged_compared_by_config_and_exported_together(lab, page):
    """Issue 41 §3: the filter narrows the list by words and fields; tags and a note are
    stored (and come back with the run); the ticked runs' differing fields are tabled;
    every ticked curve downloads at once as CSV and as a self-contained HTML file."""
    from playwright.sync_api import expect

    srv, _, ids = lab
    flex, cart = ids["flex"], ids["cart"]
    page.goto(f"{srv.url}/?plot={flex},{cart}&run={flex}&tab=curves")
    card = page.locator(f'.run[data-run="{flex}"]')
    expect(card).to_be_visible(timeout=20_000)
    card.get_by_role("button", name="Tags & note").click()
    card.locator('[aria-label="tags"]').fill("baseline, pendulum-2stage")
    card.locator('[aria-label="note"]').fill("angular velocity hidden until episode 4")
    card.get_by_role("button", name="Save").click()
    expect(card.locator(".tag")).to_have_count(2)
    expect(card.locator(".run-note")).to_contain_text("angular velocity hidden")
    stored = srv.api("GET", f"/api/runs/{flex}").json()
    assert stored["tags"] == ["baseline", "pendulum-2stage"] and stored["note"].startswith(
        "angular"
    )
    bad = srv.api("PATCH", f"/api/runs/{flex}", json={"tags": ["has space"]})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"][:2] == ["body", "tags"]

    page.fill("#runs-filter", "tag:baseline")
    expect(page.locator(f'.run[data-run="{cart}"]')).to_be_hidden()
    expect(card).to_be_visible()
    page.fill("#runs-filter", "cartpole status:finished")
    expect(card).to_be_hidden()
    expect(page.locator(f'.run[data-run="{cart}"]')).to_be_visible()
    page.fill("#runs-filter", "")

    diff = page.locator("#curve-diff")
    expect(diff).to_be_visible()
    header = page.eval_on_selector_all("#curve-diff-table th", "ths => ths.map(t => t.textContent)")
    assert {"task", "episodes", "curriculum", "tags"} <= set(header), header
    assert "name" not in header and "batch_size" not in header  # the same in both
    page.screenshot(path=str(SHOTS / "runs-compared.png"), full_page=True)
    with page.expect_download() as dl:
        page.click("#curve-csv-all")
    rows = Path(dl.value.path()).read_text().splitlines()
    assert rows[0].startswith("run_id,run_name,episode,episode_index")
    assert {r.split(",")[0] for r in rows[1:]} == {flex, cart}
    with page.expect_download() as dl:
        page.click("#curve-html-all")
    html = Path(dl.value.path()).read_text()
    assert "<script src=" not in html.replace('src=""', "") and "Plotly" in html  # inlined
    assert f"flex ({flex})" in html and f"cart ({cart})" in html


def test_the_form_shows_every_problem_at_once_at_its_field(lab, page):
    """Item 3: experiments = 0 does not hide the stages' problems; each stage's problem is
    under its row, at the input it is about."""
    from playwright.sync_api import expect

    srv, _, _ = lab
    page.goto(f"{srv.url}/?tab=launch")
    page.wait_for_selector("#preset option[value='pendulum-quick']", state="attached")
    page.select_option("#preset", "pendulum-quick")
    page.check("#use-curriculum")
    page.click("text=+ add stage")  # stage 2, a copy of stage 1
    page.fill('[data-field="experiments"]', "0")
    page.uncheck('[aria-label="stage 1 pole/sin"]')  # closes what stage 0 opened
    page.uncheck('[aria-label="stage 2 pole/torque"]')  # controls nothing
    expect(page.locator('[data-error-for="experiments"]')).to_contain_text("greater than")
    row1 = page.locator('#curriculum [data-stage-error="1"]')
    row2 = page.locator('#curriculum [data-stage-error="2"]')
    expect(row1).to_contain_text("closes pole/sin")
    expect(row2).to_contain_text("controls no action")
    expect(page.locator('[aria-label="stage 1 pole/sin"]')).to_have_class(re.compile("invalid"))
    expect(page.locator('[aria-label="stage 2 pole/torque"]')).to_have_class(re.compile("invalid"))
    expect(page.locator('[aria-label="stage 1 pole/cos"]')).not_to_have_class(re.compile("invalid"))
    expect(page.locator('[data-field="experiments"]')).to_have_class(re.compile("invalid"))
    # issue 21.5: a stage that controls nothing and also starts past the run's end shows both
    start2 = page.locator('#curriculum tr[data-stage="2"] input[type=number]')
    start_before = start2.input_value()
    start2.fill("100000")
    expect(row2).to_contain_text("starts at episode 100000")
    expect(row2).to_contain_text("controls no action")
    expect(start2).to_have_class(re.compile("invalid"))
    page.screenshot(path=str(SHOTS / "launch-errors.png"), full_page=True)
    # item 6: the rotated entry names stay below "States observed"; a help text cut at
    # two lines opens whole on a click
    gap = page.evaluate(
        "() => { const g = document.querySelector('#curriculum th.group').getBoundingClientRect();"
        " return Math.min(...[...document.querySelectorAll('#curriculum th.entry')].map(th => {"
        " const r = document.createRange(); r.selectNodeContents(th);"  # the text, not the cell
        " return r.getBoundingClientRect().top; })) - g.bottom; }"
    )
    assert gap >= -1, gap
    cut = page.locator(".field .help").filter(has_text="seed + e").first
    assert cut.evaluate("e => e.scrollHeight > e.clientHeight + 1")  # clamped at two lines
    cut.click()
    assert cut.evaluate("e => e.scrollHeight <= e.clientHeight + 1")
    page.evaluate("window.scrollTo(0, document.body.scrollHeight)")
    page.click("#launch")  # refused, and still every problem shown
    expect(page.locator("#launch-status")).to_contain_text("fix the marked fields")
    # issue 41 §11: the first marked field is scrolled into view
    in_view = (
        "() => { const r = document.querySelector('#launch-form .invalid, #curriculum tr.invalid')"
        ".getBoundingClientRect(); return r.top >= 0 && r.bottom <= innerHeight; }"
    )
    page.wait_for_function(in_view, timeout=5_000)
    expect(row1).to_contain_text("closes pole/sin")
    expect(row2).to_contain_text("controls no action")
    page.fill('[data-field="experiments"]', "1")
    start2.fill(start_before)
    page.check('[aria-label="stage 1 pole/sin"]')
    page.check('[aria-label="stage 2 pole/torque"]')
    expect(row1).to_be_hidden()
    expect(row2).to_be_hidden()
    expect(page.locator('[data-error-for="experiments"]')).to_be_empty()


def test_surface_sliders_ranges_angles_and_units(lab, page):
    """Item 4: ranges from the checkpoint's rollouts (or typed in), one slider for an
    angle's cos and sin, the actor's force in newtons (dm_control's gear 10) or
    normalised."""
    from playwright.sync_api import expect

    srv, _, ids = lab
    cart = ids["cart"]
    bodies: list[dict] = []
    page.on(
        "request",
        lambda r: bodies.append(r.post_data_json) if r.url.endswith("/surface") else None,
    )
    page.goto(f"{srv.url}/?plot={cart}&run={cart}&tab=surfaces")
    draws = "Number(document.querySelector('#sf-plot').dataset.draws)"
    page.wait_for_function(f"{draws} >= 1", timeout=30_000)
    expect(page.locator("#sf-x")).to_have_value("cart/pole_angle")  # one axis for cos and sin
    ranges = srv.api("GET", f"/api/runs/{cart}/checkpoints/latest/ranges").json()["ranges"]
    expect(page.locator("#sf-ranges-note")).to_contain_text("states visited")
    vel = page.locator('#sf-sliders [data-entry="cart/pole_ang_vel"] input[type=range]')
    expect(vel).to_have_attribute("max", str(ranges["cart/pole_ang_vel"][1]))
    # the angle off the axes: one slider, setting cos and sin together
    page.select_option("#sf-x", "cart/x_vel")
    angle = page.locator('#sf-sliders [data-entry="cart/pole_angle"] input[type=range]')
    expect(angle).to_be_visible()
    for entry in ("cart/pole_cos", "cart/pole_sin"):
        expect(page.locator(f'#sf-sliders [data-entry="{entry}"]')).to_have_count(0)

    # the request the move sends (the one answer awaited; under load an earlier request's
    # draw may land after the move): one angle -> its cos and sin together
    def moved(request) -> bool:
        fixed = (
            (request.post_data_json or {}).get("fixed", {})
            if request.url.endswith("/surface")
            else {}
        )
        return "cart/pole_cos" in fixed and abs(fixed["cart/pole_cos"] - 1.0) > 1e-3

    with page.expect_request(moved, timeout=30_000) as sent:
        angle.fill("1.2")
    fixed = sent.value.post_data_json["fixed"]
    theta = float(angle.input_value())  # 1.2 on the slider's steps of 2π / 200
    assert theta == pytest.approx(1.2, abs=np.pi / 200)
    assert fixed["cart/pole_cos"] == pytest.approx(np.cos(theta), abs=1e-6)
    assert fixed["cart/pole_sin"] == pytest.approx(np.sin(theta), abs=1e-6)
    assert sent.value.post_data_json["y_range"] == pytest.approx(ranges["cart/x"])  # y: cart/x
    # a range typed in: the slider follows, a bad one is named at its inputs
    page.click('[data-range-for="cart/pole_ang_vel"]')
    page.fill('[aria-label="cart/pole_ang_vel low"]', "3")
    page.fill('[aria-label="cart/pole_ang_vel high"]', "1")
    page.click('#sf-sliders [data-entry="cart/pole_ang_vel"] button:text("set")')
    expect(page.locator('#sf-sliders [data-entry="cart/pole_ang_vel"] .error')).to_contain_text(
        "low < high"
    )
    page.fill('[aria-label="cart/pole_ang_vel low"]', "-40")
    page.fill('[aria-label="cart/pole_ang_vel high"]', "40")
    page.click('#sf-sliders [data-entry="cart/pole_ang_vel"] button:text("set")')
    expect(vel).to_have_attribute("max", "40")
    expect(vel).to_have_attribute("min", "-40")
    # units: newtons, and the same surface normalised (÷ the gear)
    page.wait_for_function("document.querySelector('#sf-plot').dataset.unit === 'N'")
    newtons = np.array(page.evaluate("document.querySelector('#sf-plot').data[0].z"), dtype=float)
    expect(page.locator("#sf-plot")).to_contain_text("cart/force [N]")
    page.screenshot(path=str(SHOTS / "surfaces-cartpole.png"), full_page=True)
    page.select_option("#sf-units", "normalised")
    page.wait_for_function("document.querySelector('#sf-plot').dataset.unit === 'normalised'")
    unit = np.array(page.evaluate("document.querySelector('#sf-plot').data[0].z"), dtype=float)
    np.testing.assert_allclose(newtons, 10.0 * unit, rtol=1e-9)
    assert np.abs(unit).max() <= 1.0 and np.ptp(unit) > 0


def test_a_difference_surface_from_the_page(lab, page):
    """Item 7: 'Minus' draws this checkpoint's surface minus the reference's, for the
    actor and the critic; the plot is the API's two surfaces subtracted."""
    from playwright.sync_api import expect

    srv, _, ids = lab
    flex = ids["flex"]
    bodies: list[dict] = []
    page.on(
        "request",
        lambda r: bodies.append(r.post_data_json) if r.url.endswith("/surface") else None,
    )
    page.goto(f"{srv.url}/?plot={flex}&run={flex}&tab=surfaces")
    page.wait_for_function("Number(document.querySelector('#sf-plot').dataset.draws) >= 1")
    for kind in ("actor", "critic"):
        page.select_option("#sf-kind", kind)
        if kind == "actor":  # the pendulum's torque is in N·m already: shown as the API's
            expect(page.locator("#sf-units")).to_have_value("task")
        page.select_option("#sf-reference", "stage-0-end")
        page.wait_for_function(
            "k => { const n = document.querySelector('#sf-plot');"
            " return n.dataset.reference === 'stage-0-end' && n.layout.title.text.startsWith(k); }",
            arg=kind.capitalize(),
            timeout=30_000,
        )
        plot = page.evaluate("(() => { const d = document.querySelector('#sf-plot').data[0];"
                             " return {x: d.x, y: d.y, z: d.z}; })()")  # fmt: skip
        shown = np.array(plot["z"], dtype=float)
        # the request this plot answers: its grid (a later redraw may have been asked for)
        drawn = [
            b for b in bodies
            if b.get("reference") == "stage-0-end" and b["kind"] == kind
            and b["x_range"] == pytest.approx([plot["x"][0], plot["x"][-1]])
            and b["y_range"] == pytest.approx([plot["y"][0], plot["y"][-1]])
        ]  # fmt: skip
        assert drawn, bodies
        body = {k: v for k, v in drawn[-1].items() if k != "reference"}
        base = f"/api/runs/{flex}/checkpoints"
        z = [np.array(srv.api("POST", f"{base}/{t}/surface", json=body).json()["z"], dtype=float)
             for t in ("latest", "stage-0-end")]  # fmt: skip
        np.testing.assert_allclose(shown, z[0] - z[1], rtol=1e-6, atol=1e-9)
        assert np.ptp(shown) > 0  # stage 1 changed it
        expect(page.locator("#sf-info")).to_contain_text("minus stage-0-end")
        page.screenshot(path=str(SHOTS / f"difference-{kind}.png"), full_page=True)
        page.select_option("#sf-reference", "")
