"""Page load (issue 41 §16): from opening the dashboard to its first learning curve drawn.

Target: the first curve drawn <= 2 s after opening the page, on loopback with a warm server
(6-9 s were measured under load, with plotly.min.js, 4.8 MB, sent uncompressed and
uncached). Measured with a real server (``python -m flexrl_app.serve``, one torch thread)
over a real run store (``viewer_ready.make_store``: a TwoCartpoles run of E = 15, with
curves written for its 100 episodes) in Debian's headless Chromium:

- ``cold``: a fresh browser context each time (no HTTP cache): the page, its modules,
  plotly (gzip) and the run's metrics;
- ``cached``: the same context again (plotly and the versioned assets from the cache:
  ``Cache-Control: immutable``).

Each time is the browser's own clock, from navigation start to the frame after ``#curve``
has drawn the run's points (``dataset.points``). The server is warmed first by one load.
Prints a table with the CPU and writes ``benchmarks/results/page_load.json``.

    .venv/bin/python benchmarks/page_load.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from page_inspection import CHROMIUM, FLAGS, serve
from viewer_ready import make_store

from flexrl_core.events import EpisodeEnd, Evaluation
from flexrl_core.resources import cpu_model
from flexrl_core.store import RunStore
from flexrl_core.tasks import task_spec

RESULTS = Path(__file__).resolve().parent / "results" / "page_load.json"

DRAWN = """async () => {  // navigation start to the frame that shows the curve
    const plot = () => document.querySelector('#curve');
    const drawn = () => plot() && Number(plot().dataset.points) > 0;
    while (!drawn()) await new Promise((r) => setTimeout(r, 5));
    await new Promise((r) => requestAnimationFrame(() => r()));
    return performance.now();
}"""


def write_curves(data: Path, run_id: str, episodes: int = 100) -> None:
    """A training return per episode and an evaluation every 5, recorded as training
    records them (``flexrl_core.events``), stage 1 from episode 50."""
    rng = np.random.default_rng(0)
    with RunStore(data) as store:
        run = store.get_run(run_id)
        E, C = run.experiments, len(task_spec(run.task).reward_components)
        for episode in range(episodes):
            stage = int(episode >= 50)
            returns = rng.normal(episode, 5.0, E).tolist()
            components = [[r / C] * C for r in returns]  # each reward component's share
            store.record(run_id, EpisodeEnd(episode, stage, returns, components))
            if episode % 5 == 4:
                store.record(run_id, Evaluation(episode, stage, returns, [1.0] * E, components))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    rows: dict[str, list[float]] = {"cold": [], "cached": []}
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp)
        run_id = make_store(data, 15)
        write_curves(data, run_id)
        proc, url = serve(data)
        page_url = f"{url}/?plot={run_id}&run={run_id}&tab=curves"
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
                warm = browser.new_page()
                warm.goto(page_url)
                warm.evaluate(DRAWN)  # the server's first answers (its caches, the store)
                warm.close()
                for _ in range(args.repeats):
                    context = browser.new_context(viewport={"width": 1440, "height": 900})
                    page = context.new_page()
                    for name in ("cold", "cached"):
                        page.goto(page_url)
                        rows[name].append(page.evaluate(DRAWN) / 1e3)
                    context.close()
                browser.close()
        finally:
            proc.terminate()
            proc.wait(30)
    table = {
        k: {"median": float(np.median(v)), "max": float(np.max(v)), "n": len(v)}
        for k, v in rows.items()
    }
    print(f"{cpu_model()}; first curve drawn after opening the page")
    for name, row in table.items():
        print(
            f"{name:8s} median {row['median']:6.2f} s   max {row['max']:6.2f} s   (n = {row['n']})"
        )
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {"cpu": cpu_model(), "measured_at": time.time(), "seconds": table, "raw": rows},
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
