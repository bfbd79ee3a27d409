"""A curriculum search in the Studies tab (issue 22 §4), in Debian's chromium: a tiny
finished search (local Ray, two trials) is listed; its plot, drawn by the page's plotly,
has one marker per trial in each parameter's panel, the best trial a star of its own;
clicking a trial's marker opens its run in the Learning curves tab; the held-out
comparison opens as an ordinary study in the Studies tab's study view. Saves
``test-artifacts/search.png``."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from test_e2e_dashboard import ARTIFACTS, CHROMIUM, CHROMIUM_FLAGS, Server
from test_search import tiny

from flexrl_core.search import SearchRunner, load_search

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def finished_search(tmp_path_factory):
    ray = pytest.importorskip("ray")
    tmp = tmp_path_factory.mktemp("search-page")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        runner = SearchRunner(load_search(tiny(tmp)), "smoke", tmp / "data", seed=0)
        out = runner.run("auto", heldout_in_process=True)  # no Ray start-ups for 3 tiny runs
    finally:
        ray.shutdown()
    assert out.status == "finished"
    return tmp / "data", out.summary


def test_a_search_plot_opens_its_trials_runs_and_its_heldout_study(finished_search):
    from playwright.sync_api import expect, sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed (make chromium)")
    data, summary = finished_search
    trials = summary["trials"]
    names = [d["name"] for d in summary["space"]]
    best = summary["best"]["trial"]
    ARTIFACTS.mkdir(exist_ok=True)
    srv = Server(data)
    problems: list[str] = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": 1440, "height": 1100})
            page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
            page.goto(srv.url + "/?tab=studies")
            expect(page.locator("#search-select option")).to_have_count(1, timeout=20_000)
            assert page.locator("#search-select").input_value() == summary["search_id"]
            expect(page.locator("#search-note")).to_contain_text(f"{len(trials)} trials")
            expect(page.locator("#search-plot .scatterlayer .point").first).to_be_visible()
            # one marker per trial in every parameter's panel, the best one a star
            per_axis = page.evaluate(
                """() => { const n = {};
                     for (const t of document.getElementById('search-plot').data)
                       n[t.xaxis] = (n[t.xaxis] || 0) + t.x.length;
                     return n; }"""
            )
            assert sorted(per_axis) == sorted(["x", *(f"x{i + 1}" for i in range(1, len(names)))])
            assert set(per_axis.values()) == {len(trials)}, per_axis
            stars = page.evaluate(
                """() => document.getElementById('search-plot').data
                     .filter((t) => t.marker.symbol === 'star').map((t) => t.customdata)"""
            )
            assert {tuple(c) for s in stars for c in s} == {(trials[best]["run_id"], best)}
            points = page.locator("#search-plot .scatterlayer .point")
            assert points.count() == len(trials) * len(names)  # drawn, not only in the data
            legend = page.locator("#search-plot .legend .traces")
            assert "best trial" in " ".join(legend.all_text_contents())
            expect(page.locator(f"#search-trials tr[data-trial='{best}']")).to_contain_text("★")
            page.locator("#search-box").scroll_into_view_if_needed()
            page.screenshot(path=str(ARTIFACTS / "search.png"), full_page=True)

            # click the best trial's star: its run, inspected and plotted, in the curves tab
            run_id = trials[best]["run_id"]
            star = page.evaluate(
                """() => { const d = document.getElementById('search-plot').data;
                     return d.findIndex((t) => t.marker.symbol === 'star'); }"""
            )
            marker = page.locator("#search-plot .scatterlayer .trace").nth(star).locator(".point")
            marker.first.click(force=True)
            expect(page.locator("#tab-curves")).to_be_visible()
            expect(page.locator("#current-run")).to_contain_text(run_id, timeout=10_000)
            card = page.locator(f"#runs li[data-run='{run_id}']")
            expect(card).to_have_class(re.compile(r"\bcurrent\b"))
            expect(card.locator("input[type=checkbox]")).to_be_checked()
            assert f"run={run_id}" in page.url and "tab=curves" in page.url
            page.screenshot(path=str(ARTIFACTS / "search-run.png"))

            # the held-out comparison: the study view of the Studies tab
            page.click("#tab-button-studies")
            page.locator("#search-trials").scroll_into_view_if_needed()
            expect(page.locator("#study-select")).not_to_be_in_viewport()
            page.click("#search-heldout")
            expect(page.locator("#study-select")).to_be_in_viewport(timeout=10_000)
            study = summary["heldout"]["study_id"]
            expect(page.locator("#study-select")).to_have_value(study, timeout=10_000)
            expect(page.locator("#study-summary")).to_contain_text("best", timeout=20_000)
            browser.close()
    finally:
        srv.stop()
    assert not problems, problems
