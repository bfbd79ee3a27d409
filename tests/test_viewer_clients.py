"""The viewer with real clients (issue 13.5, 13.5b, 13.7): one session per websocket
client, each following the run and checkpoint in its URL; the viewer reached through a
real ``flexrl serve --host 0.0.0.0`` on the dashboard's port and token (HTTP and
websocket relayed); and, in Debian's chromium, two tabs with their own state, the
compare layout with colour bars and the difference surface (screenshots under
``test-artifacts/``)."""

from __future__ import annotations

import asyncio
import itertools
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from urllib.parse import quote

import httpx
import msgspec
import numpy as np
import pytest
import viser
import zstandard
from test_viewer import CHROMIUM, CHROMIUM_ARGS, hide_notices, train_into  # tests/ is on sys.path
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from flexrl_app.viewer import FlexViewer, core
from flexrl_app.viewer.follow import parse_follow
from flexrl_app.viewer.scene import MAX_GHOSTS
from flexrl_app.viewer.surfaces import nice_range

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = ROOT / "test-artifacts"
PROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    data = tmp_path_factory.mktemp("viewer-clients")
    return data, train_into(data, "two_cartpoles"), train_into(data, "reacher")


@pytest.fixture(scope="module")
def flex(store):
    v = FlexViewer.from_store(store[0], port=0)  # per client, as flexrl serve runs it
    yield v
    v.close()


def wait(predicate, timeout=60.0, what="condition", session=None):
    """``predicate()`` once true; a timeout says what ``session``'s panel shows."""
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        if time.monotonic() > deadline:
            seen = ""
            if session is not None:
                seen = f"; the panel says {session.gui.status.content!r}, "
                seen += f"last error {session.last_error!r}"
            raise AssertionError(f"timed out waiting for {what}{seen}")
        time.sleep(0.05)
    return value


CAMERA = {  # what viser's browser client sends first: a client counts as connected after it
    "type": "ViewerCameraMessage",
    "wxyz": [1.0, 0.0, 0.0, 0.0],
    "position": [3.0, -3.0, 3.0],
    "fov": 1.0,
    "near": 0.01,
    "far": 1000.0,
    "image_height": 600,
    "image_width": 800,
    "look_at": [0.0, 0.0, 0.0],
    "up_direction": [0.0, 0.0, 1.0],
}


async def viser_client(url: str, **kwargs):
    """A websocket client that speaks enough of viser's protocol to count as a browser:
    its version subprotocol, then a camera message (msgpack, as the browser sends it;
    msgspec and zstandard come with viser)."""
    ws = await connect(url, subprotocols=[PROTOCOL], max_size=None, **kwargs)
    await ws.send(msgspec.msgpack.encode(CAMERA))
    return ws


async def read_for(ws, seconds: float, until: tuple[bytes, ...] = ()) -> bytes:
    """The msgpack payloads a viser websocket sends for ``seconds``, or until every one of
    ``until`` has come, decompressed (each frame: 8 bytes size, 8 bytes compressed size,
    zstd-compressed msgpack, raw buffers; strings in msgpack are plain UTF-8, so the panel's
    texts can be searched for)."""
    got = bytearray()
    unzstd = zstandard.ZstdDecompressor()
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0 and not (
        until and all(text in got for text in until)
    ):
        try:
            frame = await asyncio.wait_for(ws.recv(), timeout=left)
        except TimeoutError:
            break
        size, packed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
        got += unzstd.decompress(frame[16 : 16 + packed], max_output_size=size)
    return bytes(got)


# -- unit: what a URL asks for, slider limits ------------------------------------------
def test_parse_follow():
    assert parse_follow("/") is None
    assert parse_follow("/?run=ab12&checkpoint=stage-0-end&experiment=1") == {
        "run_id": "ab12",
        "checkpoint": "stage-0-end",
        "compare": None,
        "experiment": 1,
        "seed": 0,
    }
    with pytest.raises(ValueError, match=r"checkpoint='\.\./x'"):
        parse_follow("/?run=ab12&checkpoint=../x")


def test_slider_limits_are_round():
    assert nice_range(-2.4871530, 2.4871530) == (-2.5, 2.5, 0.02)
    assert nice_range(-40.3, 38.2) == (-40.5, 38.5, 0.5)
    lo, hi, step = nice_range(-0.0137, 0.0123)
    assert lo <= -0.0137 and hi >= 0.0123 and (hi - lo) / step <= 260


# -- real websocket clients -----------------------------------------------------------
def test_each_client_has_its_own_session_following_its_url(flex, store):
    """Two websocket clients asking for two runs get two sessions with their own replays,
    GUI handles and frames; a closed client's session goes (issue 13.5)."""
    _, cartpoles, reacher = store
    base = f"ws://127.0.0.1:{flex.port}"

    async def scenario():
        a = await viser_client(f"{base}/?run={cartpoles}&checkpoint=latest")
        b = await viser_client(f"{base}/?run={reacher}&checkpoint=stage-0-end")
        try:
            sa, sb = await asyncio.to_thread(flex.wait_for_session, 2)
            await asyncio.to_thread(wait, lambda: sa.replays and sb.replays, 60, "loads")
            assert sa.replays[0].run_id == cartpoles and sb.replays[0].run_id == reacher
            assert sb.replays[0].checkpoint.tag == "stage-0-end"
            assert sa.gui.timeline is not sb.gui.timeline  # per-client handles
            await asyncio.to_thread(sa.set_frame, 17)
            assert sa.frame == 17 and sb.frame == 0 and sb.gui.timeline.value == 0
            await a.close()
            await asyncio.to_thread(wait, lambda: len(flex.sessions) == 1, 10, "a's session to go")
            assert list(flex.sessions.values()) == [sb]
        finally:
            await a.close()
            await b.close()

    asyncio.run(scenario())
    wait(lambda: not flex.sessions, 10, "every session to close")


def test_following_the_dashboard_updates_the_session_in_place(flex, store):
    """Issue 21.5: the dashboard's selection moves (``follow_tab``, what ``POST
    /api/viewer/follow`` calls): the same client's session loads it in place, keeping the
    compare mode, playback position, playing, ghosts and, on the same run, the camera;
    a page's iframe that reconnects is shown the newest selection, not its URL's."""
    _, cartpoles, reacher = store
    base = f"ws://127.0.0.1:{flex.port}"
    tags = [c.tag for c in flex.sources.list_checkpoints(cartpoles)]
    other = next(t for t in tags if t not in ("latest", "stage-0-end"))

    def loaded(s, first) -> bool:  # the status is the last thing a load writes
        return s.replays is not first and "Loading" not in s.gui.status.content

    async def scenario():
        url = f"{base}/?run={cartpoles}&checkpoint=latest&compare=stage-0-end&tab=page-1"
        ws = await viser_client(url)
        try:
            (s,) = await asyncio.to_thread(flex.wait_for_session, 1)
            await asyncio.to_thread(wait, lambda: len(s.replays) == 2, 60, "the load", s)
            assert flex.tab_session("page-1") is s
            await asyncio.to_thread(s.set_ghosts, True, 5)
            await asyncio.to_thread(s.set_frame, 17)
            s.client.camera.position = (4.0, -6.0, 2.5)  # the user turned the camera
            camera = np.array(s.client.camera.position)
            first = s.replays
            signs = s.loading.shown

            assert await asyncio.to_thread(flex.follow_tab, "page-1", cartpoles, other)
            assert s.loading.shown == signs + 1  # the browser told at once (issue 41 §2)
            await asyncio.to_thread(
                wait, lambda: loaded(s, first) and len(s.replays) == 2, 60, "the follow"
            )
            assert s.loading.handle is None  # and the sign gone with the new replay on screen
            assert sorted(r.checkpoint.tag for r in s.replays) == sorted(["stage-0-end", other])
            assert s.replays[s.primary].checkpoint.tag == other and s.gui.compare.value
            assert s.last_error is None, s.last_error
            assert s.frame == 17 and not s.playing  # the same step shown
            assert s.replay_scene.ghost_handles and s.gui.ghosts.value
            assert np.allclose(s.client.camera.position, camera)  # the same run: kept
            assert list(flex.sessions.values()) == [s]  # the same client, no reload

            second = s.replays
            await asyncio.to_thread(s.play)  # playing, it goes on playing
            await asyncio.to_thread(flex.follow_tab, "page-1", reacher, "latest")
            await asyncio.to_thread(wait, lambda: loaded(s, second), 60, "the other run")
            assert s.replays[0].run_id == reacher
            assert [r.checkpoint.tag for r in s.replays] == ["stage-0-end", "latest"]
            assert s.replay_scene.ghost_handles and s.playing
            assert not flex.follow_tab("no-such-page", reacher)  # no session: remembered only
        finally:
            await ws.close()
        # the page's iframe reconnects with its first URL: it is shown the newest selection
        # (the old session may not be gone yet: the new one is another)
        old, ws = s, await viser_client(url)
        try:
            (s,) = await asyncio.to_thread(
                wait, lambda: [x for x in flex.sessions.values() if x is not old], 30, "it"
            )
            await asyncio.to_thread(wait, lambda: len(s.replays) == 2, 60, "the reload", s)
            assert s.replays[0].run_id == reacher and s.client_id != old.client_id
        finally:
            await ws.close()

    asyncio.run(scenario())
    wait(lambda: not flex.sessions, 10, "every session to close")


def test_a_client_gone_while_its_session_is_built_leaves_none(flex, store, monkeypatch):
    """viser runs connect and disconnect callbacks side by side in its thread pool: a
    client that closes while its session is still being built (here: held in its first
    run listing) must not leave the session behind once it is built. On CI such a
    session outlived a closed client, and the next tests' ``wait_for_session`` handed
    them it instead of their own."""
    _, cartpoles, _ = store
    building, release, built = threading.Event(), threading.Event(), []
    list_runs = flex.sources.list_runs

    def held_list_runs():
        building.set()
        release.wait(30)
        return list_runs()

    class Recorded(core.ViewerSession):
        def __init__(self, *args, **kwargs) -> None:
            built.append(self)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(flex.sources, "list_runs", held_list_runs)
    monkeypatch.setattr(core, "ViewerSession", Recorded)

    async def scenario():
        ws = await viser_client(f"ws://127.0.0.1:{flex.port}/?run={cartpoles}&tab=page-gone")
        try:
            await asyncio.to_thread(wait, building.is_set, 30, "the session to be built")
        finally:
            await ws.close()
        await asyncio.to_thread(wait, lambda: not flex.server.get_clients(), 10, "the close")

    try:
        asyncio.run(scenario())
        time.sleep(0.5)  # viser's disconnect callbacks have run meanwhile
    finally:
        release.set()
    (session,) = built
    wait(lambda: session._mail.mail.closed or flex.sessions, 30, "the session to be built")
    assert not flex.sessions and flex.tab_session("page-gone") is None
    assert session._mail.mail.closed  # its worker stopped


def test_bad_follow_url_is_reported_in_the_panel(flex):
    async def scenario():
        ws = await viser_client(f"ws://127.0.0.1:{flex.port}/?run=nosuchrun")
        try:
            (s,) = await asyncio.to_thread(flex.wait_for_session, 1)
            await asyncio.to_thread(
                wait,
                lambda: "no run" in s.gui.status.content and "nosuchrun" in s.gui.status.content,
                30,
                "the error",
                s,
            )
            assert not s.replays
        finally:
            await ws.close()

    asyncio.run(scenario())
    wait(lambda: not flex.sessions, 10, "the session to close")


def test_ghosts_are_capped_and_say_so(flex, store):
    _, cartpoles, _ = store

    async def scenario():
        ws = await viser_client(f"ws://127.0.0.1:{flex.port}/?run={cartpoles}&compare=stage-0-end")
        try:
            (s,) = await asyncio.to_thread(flex.wait_for_session, 1)
            await asyncio.to_thread(wait, lambda: len(s.replays) == 2, 60, "the load", s)
            await asyncio.to_thread(s.set_ghosts, True, 1)  # 41 frames each, every step
            scene = s.replay_scene
            handle = next(iter(scene.ghost_handles.values()))
            assert handle.batched_positions.shape[0] == MAX_GHOSTS
            assert f"{MAX_GHOSTS} of 41 snapshots" in s.gui.ghost_note.content
        finally:
            await ws.close()

    asyncio.run(scenario())
    wait(lambda: not flex.sessions, 10, "the session to close")


def test_difference_surface_is_later_minus_earlier(flex, store):
    """Issue 13.7, viewer side: final − end of stage 0 on the same grid, actor and
    critic, each checkpoint at its own stage; drawn in its own plot beside the two."""
    _, cartpoles, _ = store

    async def scenario():
        ws = await viser_client(
            f"ws://127.0.0.1:{flex.port}/?run={cartpoles}&checkpoint=latest&compare=stage-0-end"
        )
        try:
            (s,) = await asyncio.to_thread(flex.wait_for_session, 1)
            await asyncio.to_thread(wait, lambda: len(s.replays) == 2, 60, "the load", s)
            early, late = await asyncio.to_thread(
                s.show_surface, "actor", "cart2/pole_cos", "cart2/pole_sin", "cart2/force",
                grid=11, difference=True,
            )  # fmt: skip
            d = s.difference
            assert d is not None and d.z_name == "Δ cart2/force"
            np.testing.assert_array_equal(d.z, late.z - early.z)
            assert np.all(early.z == 0.0)  # stage 0 does not control cart 2 (Table 2)
            plot = s.panel.diff_plot
            assert plot.frame.visible and plot.labels["title"].text.startswith("latest")
            lo, hi = plot.z_range
            assert lo == -hi and hi == pytest.approx(np.abs(d.z).max())
            # the colour bar is ticked with the plot's scale
            assert plot.labels["c1"].text == f"{hi:.3g}"
            # no two surface boxes overlap: one column each
            xs = sorted(float(p.frame.position[0]) for p in s.panel.all_plots())
            assert all(b - a >= plot.size * 1.2 for a, b in itertools.pairwise(xs))
            q_early, q_late = await asyncio.to_thread(s.show_surface, "critic", output="policy")
            np.testing.assert_allclose(s.difference.z, q_late.z - q_early.z)
            await asyncio.to_thread(s.show_surface, difference=False)
            assert s.difference is None and not plot.frame.visible
        finally:
            await ws.close()

    asyncio.run(scenario())
    wait(lambda: not flex.sessions, 10, "the session to close")


# -- through the dashboard's port and token ------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def outside_address() -> str | None:
    """An address of this machine that is not loopback (what a remote browser uses)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # no packet is sent: only picks the interface
            address = s.getsockname()[0]
        except OSError:
            return None
    return None if address.startswith("127.") else address


@pytest.fixture(scope="module")
def public_server(store):
    data = store[0]
    port, viewer_port = free_port(), free_port()
    log = open(data / f"serve-{port}.log", "w")  # noqa: SIM115 (closed below)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "FLEXRL_TOKEN": "s3cret-token"}
    cmd = [sys.executable, "-m", "flexrl_app.serve", "--host", "0.0.0.0", "--port", str(port)]
    cmd += ["--viewer-port", str(viewer_port), "--data", str(data)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)
    host = outside_address() or "127.0.0.1"
    url = f"http://{host}:{port}"
    try:
        wait(
            lambda: proc.poll() is not None or _up(url),
            90,
            "the server to start",
        )
        assert proc.poll() is None, (data / f"serve-{port}.log").read_text()
        yield url, viewer_port, "s3cret-token"
    finally:
        proc.send_signal(2)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


def _up(url: str) -> bool:
    try:
        return httpx.get(url + "/api/health", timeout=2).status_code in (200, 401)
    except httpx.TransportError:
        return False


@pytest.mark.slow  # a real `flexrl serve` subprocess: ~25 s to start on 2 busy cores
def test_viewer_through_the_dashboards_port_and_token(public_server, store):
    """Issue 13.5b: the API and the viewer behind one address and one token; the viewer
    itself stays on loopback."""
    url, viewer_port, token = public_server
    _, cartpoles, _ = store
    assert httpx.get(url + "/viewer/", timeout=10).status_code == 401
    assert httpx.get(url + "/viewer/?token=wrong", timeout=10).status_code == 401
    page = httpx.get(url + f"/viewer/?token={token}", timeout=30)
    assert page.status_code == 200 and "viser" in page.text.lower()
    assert page.cookies.get("flexrl_viewer_token") == token  # for what the page loads next
    host = url.split("//")[1].split(":")[0]
    if host != "127.0.0.1":  # the viewer's own port is not reachable from outside
        with pytest.raises(httpx.TransportError):
            httpx.get(f"http://{host}:{viewer_port}/", timeout=3)
    ws_url = url.replace("http", "ws") + "/viewer/ws"

    async def scenario():
        with pytest.raises(InvalidStatus, match="403"):  # no token: refused at the handshake
            await viser_client(ws_url)
        with pytest.raises(InvalidStatus, match="403"):
            await viser_client(ws_url + "?token=wrong")
        ws = await viser_client(f"{ws_url}?token={token}&run={cartpoles}&checkpoint=stage-0-end")
        try:
            assert ws.subprotocol == PROTOCOL
            wanted = (cartpoles.encode(), b"end of stage 0", b"return so far")
            got = await read_for(ws, 120.0, until=wanted)
        finally:
            await ws.close()
        # the relayed stream carries this client's panel: its run and checkpoint loaded
        assert cartpoles.encode() in got and b"end of stage 0" in got
        assert b"return so far" in got  # the readout of a loaded replay

    asyncio.run(scenario())


# -- the real browser -------------------------------------------------------------------
_VIEW_3D = "document.querySelectorAll('canvas').forEach(c => c.parentElement.style.display = '%s')"
"""Hide (``"none"``) or show (``""``) a viser page's 3D view. Idle, a viser page still draws
about 4 frames a second, in software WebGL a whole core (measured on a 2-core EPYC:
chromium's GPU process at 100 % beside one idle tab, 0 % with its 3D view hidden); its
panel, the DOM, goes on following the server meanwhile."""


LOOK = os.environ.get("FLEXRL_LOOK") == "1"
"""Also the screenshots no assertion reads, for a person to look at (``FLEXRL_LOOK=1``): in
software WebGL each costs seconds of both cores."""


def _shot(page, path: Path) -> np.ndarray:
    from PIL import Image

    page.bring_to_front()  # a background tab draws no frames
    hide_notices(page)
    time.sleep(2)
    page.screenshot(path=str(path), timeout=120_000)  # software WebGL: slow
    return np.asarray(Image.open(path).convert("RGB")).astype(float)


@pytest.mark.slow
@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed")
def test_a_tab_and_the_dashboard_iframe_in_chromium(public_server, store):
    """Through the public address, two browser clients at once: a viewer tab on the
    cartpoles (compare mode: colour bars, surfaces side by side, carts on the first
    frame), and the dashboard's viewer tab, which follows the inspected run (the reacher)
    while the first tab keeps its own. Screenshots: test-artifacts/viewer-tab.png (its
    pixels asserted), and with ``FLEXRL_LOOK=1`` viewer-dashboard.png and
    viewer-dashboard-followed.png."""
    from playwright.sync_api import sync_playwright

    url, _, token = public_server
    _, cartpoles, reacher = store
    ARTIFACTS.mkdir(exist_ok=True)
    host = url.split("//")[1]
    ws = f"ws://{host}/viewer/ws?token={token}&run={cartpoles}&compare=stage-0-end"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            tab = browser.new_page(viewport={"width": 960, "height": 600})
            tab.goto(f"{url}/viewer/?token={token}&websocket={quote(ws, safe='')}")
            tab.get_by_text("return so far").first.wait_for(timeout=120_000)
            tab.get_by_text("end of stage 0").first.wait_for(timeout=30_000)
            time.sleep(5)  # swiftshader renders the meshes in software
            image = _shot(tab, ARTIFACTS / "viewer-tab.png")
            assert image[:, : int(image.shape[1] * 0.7)].std() > 10  # a scene is drawn
            # the first frame shows the carts: their wood colour left of the surfaces
            copies = image[:, : int(image.shape[1] * 0.25)]
            wood = (copies[..., 0] > 170) & (copies[..., 1] > 130) & (copies[..., 2] < 140)
            assert wood.sum() > 50, "no cart drawn on the first frame"
            tab.evaluate(_VIEW_3D % "none")  # a whole core to the dashboard's page meanwhile

            dash = browser.new_page(viewport={"width": 1100, "height": 700})
            dash.goto(f"{url}/?token={token}")
            dash.locator(f"#runs li:has-text('{reacher}')").first.click()
            dash.locator(".tabs [data-tab=viewer]").click()
            frame = dash.frame_locator("#viewer-frame")
            frame.get_by_text("return so far").first.wait_for(timeout=120_000)
            src = dash.locator("#viewer-frame").get_attribute("src")
            assert src.startswith("/viewer/?") and f"run%3D{reacher}" in src
            # a page busy drawing in software WebGL answers slowly (both cores may be at it)
            assert reacher in frame.locator("body").inner_text(timeout=120_000)
            if LOOK:
                time.sleep(4)
                _shot(dash, ARTIFACTS / "viewer-dashboard.png")
            in_frame = "document.querySelector('#viewer-frame').contentWindow.eval(%r)"
            dash.evaluate(in_frame % (_VIEW_3D % "none"))  # its core to the server meanwhile
            # the dashboard inspects another run: the same iframe document (not reloaded)
            # shows it, its viewer session updated in place (issue 21.5)
            dash.evaluate("document.querySelector('#viewer-frame').contentWindow.__kept = 1")
            dash.locator(f"#runs li:has-text('{cartpoles}')").first.click()
            dash.wait_for_function(
                "document.querySelector('#viewer-frame').dataset.followed === 'true'",
                timeout=30_000,
            )
            status = re.compile(rf"Run\s+{cartpoles}\s*, experiment")  # the panel's status
            wait(
                lambda: status.search(frame.locator("body").inner_text(timeout=120_000)),
                150,
                "the iframe to follow the cartpoles",
            )
            assert dash.locator("#viewer-frame").get_attribute("src") == src
            kept = "document.querySelector('#viewer-frame').contentWindow.__kept"
            assert dash.evaluate(kept) == 1
            if LOOK:
                dash.evaluate(in_frame % (_VIEW_3D % ""))
                time.sleep(3)  # the followed run's scene drawn again in software
                _shot(dash, ARTIFACTS / "viewer-dashboard-followed.png")
            # the other client kept its own run and its compare view
            tab.evaluate(_VIEW_3D % "")  # shown again: its scene's labels in the text too
            text = tab.locator("body").inner_text(timeout=120_000)
            assert cartpoles in text and reacher not in text.split("Refresh runs")[0]
            assert "end of stage 0" in text and "latest" in text
        finally:
            browser.close()
