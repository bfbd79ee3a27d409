"""The Studies tab in Debian's chromium (issue 21 §3): a malformed TOML study is refused in
the form with the field named; a tiny TOML study launched from the form shows a progress
bar per variant with its estimate, is cancelled and resumed from its buttons, then shows
its verdict, its curves drawn by the page's plotly with the stage switch labelled once
(the embedded report drew one label per variant on top of each other) and its summary
table. Saves ``test-artifacts/studies.png`` and ``studies-running.png``."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_e2e_dashboard import ARTIFACTS, CHROMIUM, CHROMIUM_FLAGS, Server

pytestmark = pytest.mark.slow

# Flexible DDPG on the pendulum (the velocity hidden in stage 0, shown from episode 2) at
# two critic learning rates: both variants switch at the same episode.
TOML = """
name = "tinypage"
title = "pendulum, flexible DDPG at two critic learning rates"
[[variants]]
name = "flexible"
preset = "pendulum-quick"
label = "flexible DDPG"
overrides = { actor_hidden = 8, critic_hidden = 8, batch_size = 8, device = "cpu", curriculum = [
  { start_episode = 0, states = [1, 1, 0], actions = ["*"] },
  { start_episode = 2, states = ["*"], actions = ["*"] } ] }
[[sweeps]]
variant = "flexible"
field = "critic_lr"
values = [1e-3, 3e-4]
[[claims]]
id = "faster-lr"
text = "the larger critic learning rate ends higher"
kind = "greater"
a = "flexible-critic_lr=0.001"
b = "flexible-critic_lr=0.0003"
[scales.medium]
seeds = 2
episodes = 8
episode_steps = 100
eval_interval = 2
eval_starts = 2
"""


def test_launch_a_toml_study_from_the_form_and_read_its_verdicts(tmp_path):
    from playwright.sync_api import expect, sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed (make chromium)")
    ARTIFACTS.mkdir(exist_ok=True)
    srv = Server(tmp_path)
    problems: list[str] = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": 1440, "height": 1100})
            page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            page.on(
                "console",
                lambda msg: (
                    problems.append(msg.text)
                    if msg.type == "error" and "status of 422" not in msg.text
                    else None
                ),
            )
            page.goto(srv.url + "/?tab=studies")
            expect(page.locator("#study-launch-name option[value=fig7]")).to_have_count(1)
            expect(page.locator("#study-note")).to_contain_text("No study")
            # issue 41 §17: no empty dropdowns while there is nothing to choose
            expect(page.locator("#study-select")).to_be_hidden()
            expect(page.locator("#search-select")).to_be_hidden()

            page.select_option("#study-launch-name", "__toml__")
            expect(page.locator("#study-launch-toml")).to_be_visible()
            assert page.locator("#study-launch-scale option").count() == 4  # any scale
            page.fill("#study-launch-toml", "name = [")
            page.click("#study-launch-go")
            status = page.locator("#study-launch-status")
            expect(status).to_contain_text("toml: the study is not valid TOML")
            expect(status).to_have_class("hint error")

            page.fill("#study-launch-toml", TOML)
            page.select_option("#study-launch-scale", "medium")
            page.fill("#study-launch-chunk", "2")
            page.click("#study-launch-go")
            expect(status).to_contain_text("launched tinypage-medium-", timeout=20_000)
            expect(page.locator("#study-select")).to_be_visible(timeout=20_000)
            rows = page.locator("#study-variants tr[data-variant]")
            expect(rows).to_have_count(2, timeout=20_000)
            expect(rows.first).to_contain_text("flexible DDPG, critic_lr 0.001")
            # the engine's estimate, then episodes trained, while it runs
            text = page.locator("#study-progress-text")
            expect(text).to_contain_text("estimated", timeout=90_000)
            page.wait_for_function(
                "() => [...document.querySelectorAll('#study-variants progress')]"
                ".some((p) => p.value > 0)",
                timeout=120_000,
            )
            page.screenshot(path=str(ARTIFACTS / "studies-running.png"), full_page=True)
            # cancel and resume from the buttons: the study stops resumable, then goes on
            page.click("#study-cancel")
            resume = page.locator("#study-resume")
            expect(resume).to_be_visible(timeout=60_000)
            expect(page.locator("#study-progress")).to_have_attribute("data-status", "interrupted")
            expect(page.locator("#study-variants")).to_contain_text("interrupted")
            resume.click()
            expect(page.locator("#study-cancel")).to_be_visible(timeout=30_000)
            # the verdict fills in once both runs are finished
            verdict = page.locator("#study-verdicts tr[data-claim=faster-lr] .verdict")
            done = page.locator("#study-progress[data-status=finished][data-job='']")
            expect(done).to_have_count(1, timeout=180_000)  # the report written, the job ended
            page.wait_for_function(
                "() => { const v = document.querySelector("
                "'#study-verdicts tr[data-claim=faster-lr] .verdict');"
                " return v && v.textContent !== 'pending'; }",
                timeout=30_000,
            )
            page.screenshot(path=str(ARTIFACTS / "studies.png"), full_page=True)
            assert verdict.text_content() in ("reproduced", "not reproduced", "inconclusive")
            expect(page.locator("#study-cancel")).to_be_hidden()
            expect(page.locator("#study-resume")).to_be_hidden()

            # the curves: one band and mean per variant, the switch labelled once
            curves = page.locator("#study-curves")
            expect(curves).to_be_visible()
            n = page.evaluate("document.getElementById('study-curves').data.length")
            assert n == 4, n
            labels = curves.locator(".annotation-text")
            expect(labels).to_have_count(1)
            expect(labels.first).to_have_text(
                "stage switch after episode 2: flexible DDPG, critic_lr 0.001; "
                "flexible DDPG, critic_lr 0.0003"
            )
            legend = curves.locator(".legend .traces")
            assert legend.count() == 2
            boxes = [legend.nth(i).bounding_box() for i in range(2)]
            assert not _overlap(boxes[0], boxes[1]), boxes  # the legend's names apart
            table = page.locator("#study-summary")
            expect(table).to_contain_text("flexible DDPG, critic_lr 0.0003")
            browser.close()
    finally:
        srv.stop()
    assert not problems, problems


def _overlap(a: dict, b: dict) -> bool:
    return not (
        a["x"] + a["width"] <= b["x"]
        or b["x"] + b["width"] <= a["x"]
        or a["y"] + a["height"] <= b["y"]
        or b["y"] + b["height"] <= a["y"]
    )
