"""Issue 38 in Debian's chromium, on a real ``flexrl serve`` with its 3D viewer: a
dm_control walker-walk curriculum run launched from the form replays in the viewer, and a
Stable-Baselines3 SAC uploaded in the Runs panel is inspected (surface, viewer) like a
run of flexrl's own. Screenshots: test-artifacts/import-walker-viewer.png,
import-sac-card.png, import-sac-surfaces.png, import-sac-viewer.png."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from test_e2e_dashboard import ARTIFACTS, Server, wait_for  # tests/ is on sys.path
from test_viewer import CHROMIUM, CHROMIUM_ARGS, hide_notices

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed"),
]


@pytest.fixture(scope="module")
def sac_zip(tmp_path_factory) -> Path:
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    from flexrl_core.tasks.gym import TaskEnv

    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("sb3") / "sac-cartpole.zip"
    model = sb3.SAC("MlpPolicy", TaskEnv("cartpole"), seed=0, device="cpu", learning_starts=50,
                    policy_kwargs=dict(net_arch=[32, 32]))  # fmt: skip
    model.learn(120)
    model.save(path)
    return path


def _viewer_shows(page, run_id: str, shot: Path) -> None:
    frame = page.frame_locator("#viewer-frame")
    frame.get_by_text("return so far").first.wait_for(timeout=120_000)
    wait_for(
        lambda: run_id in frame.locator("body").inner_text(timeout=120_000),
        150,
        f"the viewer to show run {run_id}",
    )
    hide_notices(page)
    time.sleep(4)  # software WebGL draws the scene
    page.screenshot(path=str(shot), timeout=120_000)


def test_a_suite_task_launched_and_an_sb3_policy_uploaded_from_the_page(tmp_path, sac_zip):
    from playwright.sync_api import expect, sync_playwright

    ARTIFACTS.mkdir(exist_ok=True)
    srv = Server(tmp_path, viewer=True)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 820})
            problems: list[str] = []
            page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            try:
                page.goto(f"{srv.url}/?tab=launch")
                page.wait_for_selector("#task option[value='dmc/walker-walk']", state="attached")
                page.select_option("#task", "dmc/walker-walk")
                for field, value in {"episodes": "2", "episode_steps": "40", "actor_hidden": "16",
                                     "critic_hidden": "16", "batch_size": "16",
                                     "eval_interval": "1", "eval_starts": "1"}.items():  # fmt: skip
                    page.fill(f'[data-field="{field}"]', value)
                page.check("#use-curriculum")  # two stages: the task's first sub-task first
                page.wait_for_selector('#curriculum tr[data-stage="1"]')
                page.click("#launch")
                runs = lambda: srv.api("GET", "/api/runs").json()  # noqa: E731
                walker = wait_for(lambda: runs() and runs()[0], 60, "the run to be created")
                assert walker["task"] == "dmc/walker-walk" and len(walker["stages"]) == 2
                wait_for(
                    lambda: (
                        srv.api("GET", f"/api/runs/{walker['id']}").json()["status"] == "finished"
                    ),
                    300,
                    "the walker run to finish",
                )
                page.locator(f'.run[data-run="{walker["id"]}"] .run-name').click()
                page.click("[data-tab='viewer']")
                _viewer_shows(page, walker["id"], ARTIFACTS / "import-walker-viewer.png")

                # the SAC, uploaded in the Runs panel
                page.click("#import-toggle")
                page.set_input_files("#import-file", str(sac_zip))
                page.select_option("#import-task", "cartpole")
                page.click("#import-submit")
                expect(page.locator("#import-status")).to_contain_text(
                    "imported as run", timeout=60_000
                )
                imported = next(r for r in runs() if r["status"] == "imported")
                card = page.locator(f'.run[data-run="{imported["id"]}"]')
                expect(card).to_contain_text("imported from sac-cartpole.zip (sb3-sac, Q-networks)")
                expect(card.locator(".status")).to_have_text("imported")
                page.screenshot(path=str(ARTIFACTS / "import-sac-card.png"))
                page.click("[data-tab='surfaces']")
                draws = "Number(document.querySelector('#sf-plot').dataset.draws)"
                page.wait_for_function(f"{draws} >= 1", timeout=60_000)
                expect(page.locator("#sf-checkpoint")).to_contain_text("imported policy")
                page.screenshot(path=str(ARTIFACTS / "import-sac-surfaces.png"))
                page.click("[data-tab='viewer']")
                _viewer_shows(page, imported["id"], ARTIFACTS / "import-sac-viewer.png")

                # a file that is not a policy: refused in the panel, nothing stored
                junk = tmp_path / "notes.zip"
                junk.write_bytes(b"not a zip")
                page.set_input_files("#import-file", str(junk))
                page.click("#import-submit")
                expect(page.locator("#import-status")).to_contain_text("not a zip file")
                assert len(runs()) == 2
                assert not problems, problems
            finally:
                browser.close()
    finally:
        srv.stop()
