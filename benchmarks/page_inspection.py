"""The inspection views' performance goals of issue 21, measured through the product itself.

Targets (tracker issue 21, "Performance"):

- the coupling index and the critic's calibration of one checkpoint at E = 15 within 1 s of
  server time, for a first request;
- a surface redraw after a slider move within 150 ms in the browser.

Both on TwoCartpoles at the thesis's network sizes (Table 4) and episode length (1000 steps),
E = 15 experiments, with the Table 2 curriculum in its second stage: a real run store with
two checkpoints (``viewer_ready.make_store``), a real server (``python -m flexrl_app.serve``
in a subprocess, one torch thread, as ``flexrl serve`` runs) and Debian's headless Chromium.

- ``first request``: ``GET …/coupling`` (actor), ``GET …/coupling?network=critic`` and
  ``GET …/calibration`` one after the other for an experiment whose rollouts are not cached
  yet, timed at the client over loopback (so server time plus a loopback round trip per
  request), ``--settle`` seconds after the server answered its health check (default 0: the
  worst case, a request at once).
  The first experiment also pays the checkpoint's load from disk; each later one
  (experiments 1, 2, …) finds the agent cached, as a user moving through experiments does.
- ``redraw``: in the Surfaces tab, one move of a fixed state's slider until the new surface is
  drawn (``#sf-plot``'s draw counter moves, then the next animation frame), in the
  browser's own clock: the request (``POST …/surface``, 41 x 41), the JSON, Plotly's
  redraw of the heat map, the frame that shows it (the poll adds up to ~4 ms). Median of
  ``--repeats`` moves, each after the last one was drawn.

Prints a table with the CPU and writes ``benchmarks/results/page_inspection.json``.

    .venv/bin/python benchmarks/page_inspection.py [--experiments 15] [--repeats 15]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
from viewer_ready import make_store

from flexrl_core.resources import cpu_model

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "page_inspection.json"
CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]

MOVE = """async () => {  // one slider move to the surface drawn, in the browser's clock
    const input = document.querySelector('#sf-sliders input[type=range]');
    const plot = document.querySelector('#sf-plot');
    const n = Number(plot.dataset.draws), t = performance.now();
    const lo = Number(input.min), hi = Number(input.max);
    const high = Number(input.value) > (lo + hi) / 2;
    input.value = String(lo + (hi - lo) * (high ? 0.3 : 0.7));
    input.dispatchEvent(new Event('input', { bubbles: true }));
    while (Number(plot.dataset.draws) === n) await new Promise((r) => setTimeout(r, 1));
    await new Promise((r) => requestAnimationFrame(() => r()));  // the frame painted
    return performance.now() - t;
}"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve(data: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "flexrl_app.serve", "--port", str(port), "--data", str(data),
           "--no-viewer"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    log = open(data / "server.log", "w")  # noqa: SIM115 (lives as long as the server)
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)
    deadline = time.monotonic() + 90
    while True:
        try:
            if httpx.get(url + "/api/health", timeout=2).status_code == 200:
                return proc, url
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError((data / "server.log").read_text())
        time.sleep(0.2)


def first_requests(url: str, run_id: str, experiments: int) -> list[dict[str, float]]:
    """Each experiment's three views, cold, in seconds (experiment 0 also loads the file)."""
    base = f"{url}/api/runs/{run_id}/checkpoints/latest"
    out = []
    with httpx.Client(timeout=120) as c:
        for e in range(experiments):
            row = {}
            for name, path in (
                ("coupling actor", f"/coupling?experiment={e}"),
                ("coupling critic", f"/coupling?experiment={e}&network=critic"),
                ("calibration", f"/calibration?experiment={e}"),
            ):
                t = time.perf_counter()
                r = c.get(base + path)
                row[name] = time.perf_counter() - t
                r.raise_for_status()
            row["total"] = sum(row.values())
            out.append(row)
    return out


def redraws(url: str, run_id: str, repeats: int) -> list[float]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1440, "height": 900})
            page.goto(f"{url}/?plot={run_id}&run={run_id}&tab=surfaces")
            page.wait_for_function(
                "Number(document.querySelector('#sf-plot').dataset.draws) >= 1", timeout=120_000
            )
            page.wait_for_selector("#sf-sliders input[type=range]")
            for _ in range(3):  # warm: the page's first draws, the server's agent cache
                page.evaluate(MOVE)
            return [page.evaluate(MOVE) / 1e3 for _ in range(repeats)]
        finally:
            browser.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--experiments", type=int, default=15)
    ap.add_argument("--cold", type=int, default=4, help="experiments measured cold")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--settle", type=float, default=0.0, help="seconds after start-up")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp)
        run_id = make_store(data, a.experiments)
        proc, url = serve(data)
        time.sleep(a.settle)
        try:
            cold = first_requests(url, run_id, a.cold)
            moves = redraws(url, run_id, a.repeats)
        finally:
            proc.terminate()
            proc.wait(30)
    load = os.getloadavg()[0]
    later = [row["total"] for row in cold[1:]]
    result = {
        "cpu": cpu_model(),
        "machine": platform.machine(),
        "load_average": load,
        "experiments": a.experiments,
        "settle_s": a.settle,
        "first_request_s": {k: round(v, 4) for k, v in cold[0].items()},
        "first_request_cached_agent_s": round(float(np.median(later)), 4) if later else None,
        "redraw_s": {
            "median": round(float(np.median(moves)), 4),
            "p90": round(float(np.quantile(moves, 0.9)), 4),
            "all": [round(m, 4) for m in moves],
        },
        "targets_s": {"first_request": 1.0, "redraw": 0.15},
    }
    print(f"CPU: {result['cpu']}; server on 1 torch thread; E = {a.experiments}; "
          f"load average {load:.1f}")  # fmt: skip
    for name, v in cold[0].items():
        print(f"  first request, {name:16s} {v * 1e3:8.1f} ms  (with the checkpoint's load)")
    if later:
        print(f"  first request, agent cached    {np.median(later) * 1e3:8.1f} ms  "
              f"(median of {len(later)} experiments; target <= 1000 ms)")  # fmt: skip
    print(f"  surface redraw after a slider move: median {np.median(moves) * 1e3:.0f} ms, "
          f"p90 {np.quantile(moves, 0.9) * 1e3:.0f} ms  (target <= 150 ms)")  # fmt: skip
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
