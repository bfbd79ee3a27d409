"""Viewer replay ready time: from a browser's connection to the replay on screen.

Targets: issue 21.5, a replay ready in <= 5 s (16-20 s were measured on an idle machine);
issue 41 §2, following the dashboard to a checkpoint not loaded yet <= 2 s at p90 (17.4 s
on the Reacher, ~11 s on TwoCartpoles were seen), the dashboard's 500-step TwoCartpoles
rollout <= 2 s (8.3 s) and its Compare with the filmstrip <= 4 s (15.9 s).
Measured on TwoCartpoles at the thesis's network sizes (Table 4) and episode length (1000
steps), E = 15 experiments, six checkpoints of one run in a real run store, for:

- the parts, each cold (a fresh agent cache and rollout cache): ``load agent`` (checkpoint
  file to a CPU agent), ``rollout`` (the recorded 1000-step episode), ``scene``
  (``ReplayScene``: models, meshes, first frame), ``surface`` (the 41 x 41 surface drawn);
- ``ready``: end to end through a websocket client that speaks viser's protocol and names
  the run in its URL, as the dashboard's iframe does, until the panel's readout ("return
  so far") arrives: cold (first view of the checkpoint), warm (a second browser tab, the
  rollout cached), ``whole episode in`` (after the cold ready: the preview's 1000-step
  episode recorded in the background and swapped in), and *follow*: the same client
  switched to the other checkpoint in place (``FlexViewer.follow_tab``), as the dashboard
  does when its selection moves (cold: five checkpoints never shown, one after the
  other; warm: one shown before);
- the dashboard's own views through a real server started fresh (``python -m
  flexrl_app.serve``, one torch thread): the Rollout tab's 500-step episode (cold: the
  first request also loads the checkpoint; then another experiment of the loaded agent),
  and the Compare tab's two episodes, then their filmstrip (``compare with filmstrip``
  is the two together, as the page asks them).

The browser's own work (viser's page, WebGL) is not in these numbers. Prints a table and
writes ``benchmarks/results/viewer_ready.json``.

    .venv/bin/python benchmarks/viewer_ready.py [--experiments 15] [--repeats 3]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import torch
import viser
import zstandard
from websockets.asyncio.client import connect

from flexrl_app.agents import AgentCache
from flexrl_app.viewer import FlexViewer
from flexrl_app.viewer.scene import ReplayScene
from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.config import ExperimentConfig
from flexrl_core.inspection import rollout_for
from flexrl_core.store import RunStore

RESULTS = Path(__file__).resolve().parent / "results" / "viewer_ready.json"
TABLE_2 = [  # thesis Table 2: cart 1 first, then both
    {"start_episode": 0, "states": ["cart1/*"], "actions": ["cart1/force"]},
    {"start_episode": 50},
]
CAMERA = {  # the first message viser's browser client sends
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


FOLLOWED = ["snap-59", "snap-69", "snap-79", "snap-89"]  # more stage-1 ones (not eval-N:
# the store keeps the newest three of those)


def make_store(data: Path, experiments: int, more: bool = False) -> str:
    """A run with two stored checkpoints (end of stage 0, latest), weights perturbed; with
    ``more`` also the :data:`FOLLOWED` ones, for the follow times' p90."""
    config = ExperimentConfig(
        task="two_cartpoles", curriculum=TABLE_2, episodes=100, experiments=experiments
    )
    with RunStore(data) as store:
        run = store.create_run(config, name="viewer bench")
        gen = torch.Generator().manual_seed(0)
        stored = [(0, 49, ["stage-0-end"]), (1, 99, ["latest"])]
        if more:
            stored += [(1, int(tag.split("-")[1]), [tag]) for tag in FOLLOWED]
        for stage, episode, tags in stored:
            agent = DDPGAgent(config.with_overrides(device="cpu"))
            with torch.no_grad():
                for module in (agent.learners.actor, agent.learners.critic):
                    for p in module.parameters():
                        p.add_(torch.randn(p.shape, generator=gen) * 0.05)
            store.save_checkpoint(
                run.id, {"learners": agent.learners.state_dict()}, episode, stage, tags
            )
        return run.id


async def ready_seconds(url: str, needle: bytes, timeout: float = 120.0) -> tuple[float, object]:
    """Seconds from connecting until ``needle`` is in the decoded stream; the socket."""
    unzstd = zstandard.ZstdDecompressor()
    start = time.perf_counter()
    ws = await connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None)
    await ws.send(msgspec.msgpack.encode(CAMERA))
    return await read_until(ws, needle, start, unzstd, timeout), ws


async def read_until(ws, needle: bytes, start: float, unzstd, timeout: float) -> float:
    got = bytearray()
    while needle not in got:
        left = timeout - (time.perf_counter() - start)
        if left <= 0:
            raise TimeoutError(f"no {needle!r} within {timeout} s")
        frame = await asyncio.wait_for(ws.recv(), timeout=left)
        size, packed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
        got += unzstd.decompress(frame[16 : 16 + packed], max_output_size=size)
        got = got[-200_000:]
    return time.perf_counter() - start


def parts(data: Path, run_id: str) -> dict[str, float]:
    """Each part of a cold load, on its own."""
    out = {}
    with RunStore(data) as store:
        cache = AgentCache(store)
        t = time.perf_counter()
        loaded = cache.get(run_id, "latest")
        out["load agent"] = time.perf_counter() - t
        t = time.perf_counter()
        rollout = rollout_for(loaded.agent, 3, 0)
        out["rollout"] = time.perf_counter() - t
        server = viser.ViserServer(port=0, verbose=False)
        try:
            t = time.perf_counter()
            ReplayScene(server, [rollout], ["latest"])
            out["scene"] = time.perf_counter() - t
        finally:
            server.stop()
    return out


def whole_in(session, timeout: float) -> float:
    """Seconds until the whole episode replaced the preview in ``session``."""
    start = time.perf_counter()
    while not session.replays or len(session.replays[0].rollout.rewards) < 1000:
        if time.perf_counter() - start > timeout:
            raise TimeoutError("the whole episode did not arrive")
        time.sleep(0.01)
    return time.perf_counter() - start


def shown(session, tag: str, timeout: float) -> None:
    """Wait until ``session`` shows checkpoint ``tag`` (its status written last)."""
    start = time.perf_counter()
    while not (
        session.replays
        and session.replays[session.primary].checkpoint.tag == tag
        and "Loading" not in session.gui.status.content
    ):
        if time.perf_counter() - start > timeout:
            raise TimeoutError(f"{tag} not shown")
        time.sleep(0.01)


async def end_to_end(data: Path, run_id: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    viewer = FlexViewer.from_store(data, port=0)
    try:
        base = f"ws://127.0.0.1:{viewer.port}/?run={run_id}&experiment=3&tab=bench"
        out["ready, cold"], ws = await ready_seconds(
            base + "&checkpoint=stage-0-end", b"return so far"
        )
        out["ready, 2nd tab"], ws2 = await ready_seconds(
            base.replace("tab=bench", "tab=other") + "&checkpoint=stage-0-end", b"return so far"
        )
        await ws2.close()
        session = viewer.tab_session("bench")
        assert session is not None
        out["whole episode in"] = await asyncio.to_thread(whole_in, session, 120.0)
        # issue 41 §2: following to a checkpoint never shown <= 2 s at p90 (5 per repeat)
        for tag in ["latest", *FOLLOWED, "stage-0-end"]:
            name = "follow, cold" if tag != "stage-0-end" else "follow, warm"
            start = time.perf_counter()
            viewer.follow_tab("bench", run_id=run_id, checkpoint=tag, experiment=3)
            await asyncio.to_thread(shown, session, tag, 120.0)
            out.setdefault(name, []).append(time.perf_counter() - start)
        assert session.surface_ms is not None
        out["surface (ms)"] = session.surface_ms
        await ws.close()
    finally:
        viewer.close()
    return out


def dashboard(data: Path, run_id: str) -> dict[str, float]:
    """Issue 41 §2 through a real server (a fresh one: the agent cold), as the page asks:
    the Rollout tab's 500-step episode, then the Compare tab's two episodes and their
    filmstrip (``compare.js``: the compare, then the filmstrip of the same two)."""
    import httpx
    from page_inspection import serve  # it imports this module: not at the top

    proc, url = serve(data)
    out = {}
    base = f"{url}/api/runs/{run_id}"
    try:
        with httpx.Client(timeout=300) as c:
            for name, e in (("rollout 500, cold", 3), ("rollout 500, agent loaded", 4)):
                t = time.perf_counter()
                c.get(
                    f"{base}/checkpoints/latest/rollout?experiment={e}&steps=500"
                ).raise_for_status()
                out[name] = time.perf_counter() - t
            t = time.perf_counter()
            c.get(f"{base}/compare?a=stage-0-end&b=latest&experiment=5").raise_for_status()
            out["compare"] = time.perf_counter() - t
            c.get(
                f"{base}/filmstrip.png?tag=stage-0-end&tag=latest&experiment=5&every=10"
            ).raise_for_status()
            out["compare with filmstrip"] = time.perf_counter() - t
    finally:
        proc.terminate()
        proc.wait(30)
    return out


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def gemm_ms() -> float:
    """The yardstick (STYLE 16): a 512 x 512 float32 GEMM, 1 torch thread, median ms."""
    a = torch.randn(512, 512)
    times = []
    for _ in range(20):
        t = time.perf_counter()
        a @ a
        times.append((time.perf_counter() - t) * 1e3)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--experiments", type=int, default=15)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows: dict[str, list[float]] = {}
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            data = Path(tmp)
            run_id = make_store(data, args.experiments, more=True)
            for name, value in {
                **parts(data, run_id),
                **asyncio.run(end_to_end(data, run_id)),
                **dashboard(data, run_id),
            }.items():
                rows.setdefault(name, []).extend(value if isinstance(value, list) else [value])
    table = {
        k: {
            "median": float(np.median(v)),
            "p90": float(np.percentile(v, 90)),
            "max": float(np.max(v)),
            "n": len(v),
        }
        for k, v in rows.items()
    }
    print(f"{cpu_name()}, {os.cpu_count()} cores; yardstick GEMM 512: {gemm_ms():.2f} ms")
    for name, row in table.items():
        unit = "" if name.endswith("(ms)") else " s"
        print(
            f"{name:26s} median {row['median']:7.2f}{unit}   p90 {row['p90']:7.2f}{unit}"
            f"   max {row['max']:7.2f}{unit}   (n = {row['n']})"
        )
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {
                "cpu": cpu_name(),
                "cores": os.cpu_count(),
                "gemm_512_ms": gemm_ms(),
                "experiments": args.experiments,
                "repeats": args.repeats,
                "seconds": table,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
