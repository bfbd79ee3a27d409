"""A server bound for remote use (issue 21 §5, §6): the access token never reaches a log
line, a traceback or an error body; the page tells a rejected token from a missing one
and from a server it cannot reach; the start message names addresses a remote browser can
use.

The leak test runs a real ``flexrl serve --host 0.0.0.0 --log-level debug`` (every Python
logger at DEBUG: uvicorn's access and error logs, the viewer relay's httpx and websockets
clients, viser's websockets server, ours), drives every route that carries the token
(header, ``?token=``, the viewer's cookie) and searches the process's whole output for the
token. All traffic goes to 127.0.0.1. The browser test saves
``test-artifacts/token-rejected.png``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import re
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import quote, quote_plus, urlencode

import httpx
import pytest
from test_viewer import CHROMIUM, CHROMIUM_ARGS  # tests/ is on sys.path
from test_viewer_clients import PROTOCOL, read_for, viser_client
from websockets.exceptions import InvalidStatus

from flexrl_app.redact import TokenFilter, redacting
from flexrl_app.serve import _announce, reachable_hosts
from flexrl_app.settings import Settings

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = ROOT / "test-artifacts"
TINY = dict(
    task="pendulum", experiments=2, episodes=6, episode_steps=20, actor_hidden=8,
    critic_hidden=8, batch_size=8, eval_starts=2, eval_interval=2, device="cpu",
)  # fmt: skip


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def forms(token: str) -> set[str]:
    """The token as it may appear: raw, URL-encoded once (a query) or twice (a websocket
    URL inside the viewer page's query), with ``%20`` or ``+`` for spaces."""
    once = {token, quote(token, safe=""), quote_plus(token)}
    return once | {quote(t, safe="") for t in once} | {quote_plus(t) for t in once}


def wait(predicate, timeout: float = 90, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)
    return value


class RemoteServer:
    """``flexrl serve --host 0.0.0.0`` (the code's remote mode: a token on every call),
    its token from ``$FLEXRL_TOKEN``, stdout and stderr into one file; reached at
    127.0.0.1 only."""

    def __init__(self, data: Path) -> None:
        self.token = "tok-" + secrets.token_urlsafe(18)
        self.port, self.viewer_port = free_port(), free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = data / f"serve-{self.port}.log"
        self.log = open(self.log_path, "w")  # noqa: SIM115 (closed in stop)
        cmd = [sys.executable, "-m", "flexrl_app.serve", "--host", "0.0.0.0"]
        cmd += ["--port", str(self.port), "--viewer-port", str(self.viewer_port)]
        cmd += ["--data", str(data), "--log-level", "debug"]
        env = {**os.environ, "OMP_NUM_THREADS": "1", "FLEXRL_TOKEN": self.token}
        self.proc = subprocess.Popen(
            cmd, cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT, env=env
        )
        wait(lambda: self.proc.poll() is not None or self._up(), 120, "the server to start")
        assert self.proc.poll() is None, self.output()

    def _up(self) -> bool:
        try:
            return httpx.get(self.url + "/api/health", timeout=2).status_code == 401
        except httpx.TransportError:
            return False

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    def get(self, path: str, **kw) -> httpx.Response:
        return httpx.get(self.url + path, timeout=60, **kw)

    def output(self) -> str:
        if not self.log.closed:
            self.log.flush()
        return self.log_path.read_text(errors="replace")

    def assert_no_token(self) -> None:
        text = self.output()
        for form in forms(self.token):
            where = text.find(form)
            assert where < 0, (
                f"the token is in the server's output: …{text[where - 300 : where + 100]}…"
            )

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


@pytest.fixture(scope="module")
def remote(tmp_path_factory):
    server = RemoteServer(tmp_path_factory.mktemp("remote"))
    try:
        yield server
    finally:
        server.stop()
    server.assert_no_token()  # nor in what shutting down wrote


def sse_events(response: httpx.Response) -> list[dict]:
    """A live stream's events up to its ``end`` event (the run finished)."""
    events, current = [], {}
    for line in response.iter_lines():
        if not line:
            if current:
                events.append(current)
                if current.get("event") == "end":
                    break
                current = {}
            continue
        if not line.startswith(":"):
            key, _, value = line.partition(": ")
            current[key] = json.loads(value) if key == "data" else value
    return events


# -- the token in no log, traceback or error body ----------------------------------------
@pytest.mark.slow  # a real `flexrl serve` subprocess, a short run trained by it
def test_the_token_reaches_no_log_line_nor_error_body(remote):
    token, auth = remote.token, remote.auth
    bodies: list[str] = []

    def keep(response: httpx.Response) -> httpx.Response:
        bodies.append(f"{response.request.url.path} {response.status_code} {response.text}")
        return response

    # the API with the header, and with ?token= as EventSource and the studies tab send it
    assert keep(remote.get("/api/health")).status_code == 401  # no token
    bad = {"Authorization": "Bearer not-the-token"}
    assert keep(remote.get("/api/runs", headers=bad)).status_code == 401
    assert keep(remote.get("/api/health", headers=auth)).json()["auth_required"] is True
    created = httpx.post(remote.url + "/api/runs", json={"config": TINY}, headers=auth, timeout=60)
    assert keep(created).status_code == 201, created.text
    run = created.json()["id"]
    assert keep(remote.get(f"/api/runs/{run}", params={"token": token})).status_code == 200
    assert keep(remote.get("/api/studies", params={"token": token})).status_code == 200
    assert keep(remote.get("/api/runs/no-such-run", params={"token": token})).status_code == 404
    stream = f"/api/runs/{run}/stream"
    assert keep(remote.get(stream, params={"after": "x", "token": token})).status_code == 422
    # the live stream, token in its query (EventSource cannot send a header), to the end
    with httpx.stream("GET", remote.url + stream, params={"token": token}, timeout=120) as response:
        assert response.status_code == 200
        events = sse_events(response)
    assert events[-1]["event"] == "end" and len(events) > 3
    tags = [c["tag"] for c in remote.get(f"/api/runs/{run}/checkpoints", headers=auth).json()]
    assert keep(remote.get(f"/api/runs/{run}/metrics", headers=auth)).status_code == 200

    # the viewer page as the dashboard's iframe asks for it (static/js/viewer.js): the
    # token in its query and, encoded once more, in the websocket URL it names
    ws = f"ws://127.0.0.1:{remote.port}/viewer/ws?" + urlencode(
        {"token": token, "run": run, "checkpoint": tags[0]}
    )
    query = urlencode({"token": token, "websocket": ws})
    assert keep(remote.get(f"/viewer/?token={quote(token)}&bad=1")).status_code == 200
    moved = remote.get(f"/viewer?{query}")
    assert moved.status_code == 307 and moved.headers["location"].startswith("/viewer/?")
    page = keep(remote.get(f"/viewer/?{query}"))
    assert page.status_code == 200 and "viser" in page.text.lower()
    cookie = page.cookies.get("flexrl_viewer_token")
    assert cookie == token  # what the page fetches next carries no query
    assert keep(remote.get("/viewer/", cookies={"flexrl_viewer_token": cookie})).status_code == 200
    assert (
        keep(remote.get("/viewer/nope.js", cookies={"flexrl_viewer_token": cookie})).status_code
        == 404
    )
    assert keep(remote.get("/viewer/?token=wrong-token")).status_code == 401
    # /docs and the schema are not gated (they hold no data); fetched all the same
    for path in ("/docs", "/redoc", "/openapi.json", "/"):
        assert keep(remote.get(path, params={"token": token})).status_code == 200

    # the websocket relay: token in the query, in the cookie, in the header
    async def relay() -> bytes:
        got = b""
        for extra in (
            {},
            {"additional_headers": {"Cookie": f"flexrl_viewer_token={token}"}},
            {"additional_headers": auth},
        ):
            url = ws if not extra else ws.replace(f"token={token}&", "")
            client = await viser_client(url, **extra)
            try:
                assert client.subprotocol == PROTOCOL
                part = await read_for(client, 60.0, until=(run.encode(),))
                assert run.encode() in part  # each way in: viser got the run and loaded it
                got += part
            finally:
                await client.close()
        with pytest.raises(InvalidStatus, match="403"):
            await viser_client(ws.replace(token, "wrong-token"))
        return got

    got = asyncio.run(relay())
    assert run.encode() in got  # viser got the run (and no token) and loaded it
    time.sleep(2)  # the viewer's sessions close, the relay logs their end

    for body in bodies:
        assert all(form not in body for form in forms(token)), body
    remote.assert_no_token()
    text = remote.output()
    # the routes were logged, at DEBUG, each with the token taken out
    assert re.search(r'"GET /api/studies\?token=\*\*\* HTTP/1.1" 200', text), text[-3000:]
    assert re.search(r'"WebSocket /viewer/ws\?token=\*\*\*&run=', text)
    assert "HTTP Request: GET http://127.0.0.1:" in text  # the relay's httpx client
    assert re.search(r"(?i)< cookie: flexrl_viewer_token=\*\*\*$", text, re.M)  # at DEBUG
    assert re.search(r"(?i)< authorization: bearer \*\*\*$", text, re.M)


# -- the page: a rejected token, a missing one, no server --------------------------------
@pytest.mark.slow
@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed")
def test_the_page_tells_a_rejected_token_from_a_missing_one_and_from_no_server(remote):
    """A wrong token: "token rejected" (not "server unreachable"), the banner asks for the
    right one; no token: asked for one; the right one entered: the dashboard, its viewer
    and studies tabs (the token in their URLs, never in the log); the server gone: "server
    unreachable". Screenshot: test-artifacts/token-rejected.png."""
    from playwright.sync_api import expect, sync_playwright

    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            wrong = browser.new_page(viewport={"width": 1280, "height": 640})
            wrong.goto(f"{remote.url}/?token=not-the-token")
            expect(wrong.locator("#auth-banner")).to_be_visible(timeout=30_000)
            expect(wrong.locator("#auth-message")).to_contain_text("Token rejected")
            expect(wrong.locator("#auth-message")).to_contain_text("HTTP 401")
            expect(wrong.locator("#health")).to_have_text("token rejected")
            assert "not-the-token" not in wrong.url  # taken out of the address bar
            wrong.screenshot(path=str(ARTIFACTS / "token-rejected.png"))

            page = browser.new_page(viewport={"width": 1280, "height": 640})  # no token yet
            page.goto(f"{remote.url}/")
            expect(page.locator("#auth-banner")).to_be_visible(timeout=30_000)
            expect(page.locator("#auth-message")).to_contain_text("needs its access token")
            expect(page.locator("#auth-message")).not_to_contain_text("rejected")
            expect(page.locator("#health")).to_have_text("access token needed")
            page.screenshot(path=str(ARTIFACTS / "token-missing.png"))

            page.fill("#auth-token", remote.token)
            page.click("#auth-save")  # reloads with it
            expect(page.locator("#health")).to_contain_text("training", timeout=30_000)
            expect(page.locator("#auth-banner")).to_be_hidden()
            page.locator(".tabs [data-tab=studies]").click()
            expect(page.locator("#study-note")).to_contain_text("No study", timeout=30_000)
            page.locator(".tabs [data-tab=viewer]").click()  # its iframe: the relay
            frame = page.frame_locator("#viewer-frame")
            frame.get_by_text("flexrl viewer").first.wait_for(timeout=120_000)
            src = page.locator("#viewer-frame").get_attribute("src")
            assert src.startswith("/viewer/?token=")

            page.route("**/api/**", lambda route: route.abort())  # as if the server went
            expect(page.locator("#health")).to_contain_text("server unreachable", timeout=30_000)
            expect(page.locator("#auth-banner")).to_be_hidden()
        finally:
            browser.close()
    time.sleep(2)  # the viewer's websocket closes, the relay logs its end
    remote.assert_no_token()


def test_a_refusal_says_whether_a_token_was_missing_or_wrong_and_never_repeats_it(tmp_path):
    from fastapi.testclient import TestClient

    from flexrl_app.main import create_app

    settings = Settings(data_dir=tmp_path, viewer_port=None, trusted_hosts=None, token="right-1")
    with TestClient(create_app(settings)) as client:
        missing = client.get("/api/runs")
        assert missing.status_code == 401 and "needs its access token" in missing.text
        for where in (
            {"params": {"token": "guess-42"}},
            {"headers": {"Authorization": "Bearer guess-42"}},
        ):
            for path in ("/api/runs", "/viewer/"):
                wrong = client.get(path, **where)
                assert wrong.status_code == 401 and "token rejected" in wrong.json()["detail"]
                assert "guess-42" not in wrong.text and "right-1" not in wrong.text


# -- the start message ---------------------------------------------------------------------
def test_the_start_message_names_remote_addresses_and_the_token_rule(tmp_path, capsys, monkeypatch):
    class App:
        class state:  # noqa: N801 (stands in for app.state)
            viewer = None

    local = Settings(data_dir=tmp_path, port=8123)
    _announce(local, App, None)
    out = capsys.readouterr().out
    assert "http://127.0.0.1:8123/" in out and "token" not in out

    monkeypatch.setenv("FLEXRL_TOKEN", "from-the-env-42")
    public = Settings(data_dir=tmp_path, host="0.0.0.0", port=8123, token="from-the-env-42")
    _announce(public, App, None)
    out = capsys.readouterr().out
    assert "from-the-env-42" not in out  # the user holds it already: never echoed
    assert "FLEXRL_TOKEN" in out and "needs the access token" in out
    assert "http://127.0.0.1:8123/ (this machine)" in out
    hosts = reachable_hosts()
    assert socket.gethostname() in hosts and not any(h.startswith("127.") for h in hosts)
    for host in hosts:
        assert f"http://{host}:8123/" in out

    monkeypatch.delenv("FLEXRL_TOKEN")
    fresh = Settings(data_dir=tmp_path, host="0.0.0.0", port=8123, token="fresh-one-43")
    _announce(fresh, App, None)
    out = capsys.readouterr().out
    assert "http://127.0.0.1:8123/?token=fresh-one-43" in out  # the only way to learn it
    assert "needs the access token" in out
    one = Settings(data_dir=tmp_path, host="192.168.7.9", port=8123, token="fresh-one-43")
    _announce(one, App, None)
    out = capsys.readouterr().out
    assert "http://192.168.7.9:8123/?token=fresh-one-43" in out and "elsewhere" not in out


# -- the filter on its own ---------------------------------------------------------------------
class Keep(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []
        self.lines: list[str] = []
        self.setFormatter(logging.Formatter("%(name)s %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)
        self.lines.append(self.format(record))


@pytest.mark.parametrize("token", ["plain-Token_123", "with spaces/+&=;%"])
def test_the_filter_takes_every_form_of_the_token_out(token):
    access, error = logging.getLogger("uvicorn.access"), logging.getLogger("uvicorn.error")
    keep = Keep()
    levels = {log: log.level for log in (access, error)}
    for log in levels:
        log.addHandler(keep)
        log.setLevel(logging.DEBUG)
    ws = f"ws://h/viewer/ws?token={quote(token, safe='')}&run=r"
    page = f"/viewer/?{urlencode({'token': token, 'websocket': ws})}"
    try:
        with redacting(token):
            # uvicorn's access formatter reads the five arguments: they stay five
            access.info('%s - "%s %s HTTP/%s" %d', "127.0.0.1:5", "GET", page, "1.1", 200)
            error.debug("< %s: %s", "Cookie", f"flexrl_viewer_token={token}")
            error.info("%r", RuntimeError(f"no answer from {ws}"))
            try:
                raise ValueError(f"bad url {ws}")
            except ValueError:
                error.exception("Exception in ASGI application")
            error.info("a wrong one: ?token=guess-1&run=2 and Bearer guess-2")
        assert not any(isinstance(f, TokenFilter) for f in access.filters)  # removed after
        access.info("after: %s", token)  # no server, no filter
    finally:
        for log, level in levels.items():
            log.removeHandler(keep)
            log.setLevel(level)
    assert len(keep.records) == 6 and len(keep.records[0].args) == 5
    text = "\n".join(keep.lines[:5])
    assert all(form not in text for form in forms(token)), text
    assert "bad url" in text and "Traceback" in text
    assert "guess-1" not in text and "guess-2" not in text and "run=2" in text
    assert "&run=r" in text or "%26run%3Dr" in text  # the rest of the URL stays
    assert keep.lines[5].endswith(token)
