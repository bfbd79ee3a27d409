"""Issue 21 §4 and §5 in the browser: a page that knows each algorithm (the launch form's
fields, the curves' titles, the actor's saturation chart and the surfaces of a maze run)
and the page's nits (a narrow window, stable run colours, keyboard, the header's wording,
aligned x axes, the task's episode length). One server (its data folder named ``data``)
with a finished SARSA maze run and a finished DDPG pendulum run; screenshots under
test-artifacts/.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from test_e2e_dashboard import ARTIFACTS, CHROMIUM, CHROMIUM_FLAGS, TINY, Server, wait_for

pytestmark = pytest.mark.slow

MAZE = {
    "task": "maze", "algorithm": "sarsa", "eval_policy": "behaviour", "alpha": 0.2,
    "experiments": 1, "episodes": 12, "eval_interval": 2, "eval_starts": 2, "device": "cpu",
}  # fmt: skip
# γ = 0.8: 14 steps ahead hold 95 % of the discounted return, so the critic's calibration
# is judged on 7 states of each 20-step evaluation episode (issue 21 §2)
PENDULUM = {**TINY, "experiments": 1, "episodes": 6, "episode_steps": 20, "gamma": 0.8}


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed (make chromium)")
    data = tmp_path_factory.mktemp("page") / "data"  # "data data" in the header, once
    data.mkdir()
    srv = Server(data)
    ids = {}
    try:
        for key, config in (("pend", PENDULUM), ("maze", MAZE)):
            r = srv.api("POST", "/api/runs", json={"config": config, "name": key})
            assert r.status_code == 201, r.text
            ids[key] = r.json()["id"]
        for rid in ids.values():
            wait_for(
                lambda rid=rid: srv.api("GET", f"/api/runs/{rid}").json()["status"] == "finished",
                timeout=180,
                what=f"run {rid} to finish",
            )
        ARTIFACTS.mkdir(exist_ok=True)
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
    page = browser.new_page(viewport={"width": 1440, "height": 900})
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


def visible(page, field: str) -> bool:
    return page.locator(f'#launch-form [data-field="{field}"]').is_visible()


def test_a_maze_run_has_no_actor_chart_and_its_own_title_and_no_surfaces(lab, page):
    """§4: no saturation chart waiting forever, a title from the run's algorithm, its
    eval_policy and the maze's start square; the surfaces tab says it does not apply."""
    from playwright.sync_api import expect

    srv, _, ids = lab
    maze = ids["maze"]
    page.goto(f"{srv.url}/?plot={maze}&run={maze}&tab=curves")
    page.wait_for_function(
        "Number(document.querySelector('#curve').dataset.points) >= 3", timeout=20_000
    )
    expect(page.locator("#curve-saturation")).to_be_hidden()
    expect(page.locator("#curve-calibration")).to_be_hidden()  # no critic of Q either
    expect(page.locator("#curve-saturation-note")).to_contain_text("not applicable to sarsa")
    title = page.evaluate("document.querySelector('#curve').layout.title.text")
    assert "sarsa" in title and "ε-greedy" in title and "start square" in title, title
    assert "deterministic" not in title and "randomised" not in title, title
    page.screenshot(path=str(ARTIFACTS / "page-maze-curves.png"), full_page=True)

    page.click("[data-tab='surfaces']")
    note = page.locator("#sf-not-available")
    expect(note).to_be_visible()
    expect(note).to_contain_text("not available for tabular runs")
    expect(page.locator("#tab-surfaces .surface-layout")).to_be_hidden()
    page.screenshot(path=str(ARTIFACTS / "page-maze-surfaces.png"))
    note.get_by_role("button").click()
    expect(page.locator("#tab-maze")).to_be_visible()

    # a DDPG run keeps its chart and its surfaces
    pend = ids["pend"]
    page.goto(f"{srv.url}/?plot={pend}&run={pend}&tab=curves")
    page.wait_for_function(
        "Number(document.querySelector('#curve-saturation').dataset.points) >= 3",
        timeout=20_000,
    )
    expect(page.locator("#curve-saturation")).to_be_visible()
    title = page.evaluate("document.querySelector('#curve').layout.title.text")
    assert "ddpg: deterministic policy" in title and "randomised starts" in title, title
    # the critic's calibration at each of the 3 evaluations, as the API computed it
    page.wait_for_function(
        "Number(document.querySelector('#curve-calibration').dataset.points) === 3",
        timeout=20_000,
    )
    expect(page.locator("#curve-calibration")).to_be_visible()
    drawn = page.evaluate(
        """() => document.getElementById('curve-calibration').data
             .filter((t) => t.name && t.name.endsWith('mean Q / mean return')).map((t) => t.y)"""
    )
    points = srv.api("GET", f"/api/runs/{pend}/metrics").json()["points"]
    assert drawn == [[p["q_ratio"]["mean"] for p in points]]
    page.locator("#curve-calibration").scroll_into_view_if_needed()
    page.screenshot(path=str(ARTIFACTS / "page-calibration.png"), full_page=True)
    page.click("[data-tab='surfaces']")
    expect(page.locator("#tab-surfaces .surface-layout")).to_be_visible()
    expect(page.locator("#sf-not-available")).to_have_count(0)


def test_the_launch_form_shows_the_fields_the_algorithm_reads(lab, page):
    """§4: a tabular preset shows α and ε, not batch size, OU noise or hidden units; DQN
    and MLAC their own; DDPG its networks and the curriculum. §5: the task description
    gives the preset's episode length."""
    from playwright.sync_api import expect

    srv, _, _ = lab
    page.goto(f"{srv.url}/?tab=launch")
    page.wait_for_selector("#preset option[value='maze-sarsa']", state="attached")
    page.select_option("#preset", "maze-sarsa")
    for field in ("alpha", "epsilon", "exploration_decay", "gamma", "eval_policy", "episodes"):
        assert visible(page, field), field
    for field in ("batch_size", "ou_sigma", "actor_hidden", "critic_hidden", "trace_lambda"):
        assert not visible(page, field), field
    expect(page.locator("#use-curriculum")).to_be_hidden()
    # issue 41 §10: a tabular run's own sources and wording, not DDPG's
    expect(page.locator("#hyper-source")).to_have_text("(defaults: thesis Table A-2)")
    gamma_help = (
        page.locator('#launch-form [data-field="gamma"]').locator("xpath=..").locator(".help")
    )
    expect(gamma_help).to_contain_text("Tables A-1..A-3")
    expect(gamma_help).not_to_contain_text("DDPG")
    expect(page.locator("#task-desc")).to_contain_text("1 action,")
    page.screenshot(path=str(ARTIFACTS / "page-launch-maze.png"), full_page=True)
    page.select_option('[data-field="algorithm"]', "sarsa_lambda")
    assert visible(page, "trace_lambda") and visible(page, "alpha")
    page.select_option('[data-field="algorithm"]', "monte_carlo")
    assert not visible(page, "alpha")  # Monte Carlo averages its returns

    page.select_option("#preset", "pendulum-dqn")
    for field in ("epsilon", "discrete_actions", "critic_hidden", "batch_size"):
        assert visible(page, field), field
    for field in ("actor_hidden", "ou_theta", "alpha"):
        assert not visible(page, field), field
    page.select_option("#preset", "pendulum-mlac")
    for field in ("model_lr", "rbf_per_dim", "actor_lr", "ou_sigma", "trace_lambda"):
        assert visible(page, field), field
    for field in ("batch_size", "actor_hidden", "epsilon"):
        assert not visible(page, field), field

    page.select_option("#preset", "reacher-ddpg-quick")
    for field in ("batch_size", "ou_sigma", "actor_hidden", "critic"):
        assert visible(page, field), field
    for field in ("alpha", "epsilon", "trace_lambda", "eval_policy"):
        assert not visible(page, field), field
    expect(page.locator("#use-curriculum")).to_be_visible()
    expect(page.locator("#task-desc")).to_contain_text("250 steps of")
    page.fill('[data-field="episode_steps"]', "77")
    expect(page.locator("#task-desc")).to_contain_text("77 steps of")

    # issue 39: TD3 and SAC show their own sections; SAC has no OU noise; a TD3 launch
    # sends its section as a table, and a bad value is marked at its input
    page.select_option("#preset", "two-cartpoles-flexible-td3-quick")
    for field in ("td3.policy_delay", "td3.target_noise", "ou_sigma", "ou_theta", "critic"):
        assert visible(page, field), field
    assert not visible(page, "sac.init_alpha")
    expect(page.locator("#use-curriculum")).to_be_checked()
    assert page.input_value('[data-field="ou_theta"]') == "1"
    page.select_option("#preset", "reacher-sac-quick")
    for field in ("sac.init_alpha", "sac.target_entropy_per_action", "batch_size"):
        assert visible(page, field), field
    for field in ("ou_sigma", "ou_theta", "td3.policy_delay", "noise_schedule"):
        assert not visible(page, field), field
    # issue 39 §3: decentralized SAC is SAC with its section's flag, no curriculum
    page.select_option("#preset", "two-cartpoles-decentralized-sac-quick")
    assert visible(page, "sac.decentralized") and not visible(page, "td3.decentralized")
    expect(page.locator('[data-field="sac.decentralized"]')).to_be_checked()
    expect(page.locator("#use-curriculum")).not_to_be_checked()
    expect(page.locator("#use-curriculum")).to_be_hidden()  # no curriculum to tick
    expect(page.locator("#curriculum")).to_contain_text("Decentralized SAC: one learner per")
    page.locator('[data-field="sac.decentralized"]').scroll_into_view_if_needed()
    page.screenshot(path=str(ARTIFACTS / "page-launch-sac-decentralized.png"))
    page.uncheck('[data-field="sac.decentralized"]')
    expect(page.locator("#use-curriculum")).to_be_visible()
    expect(page.locator("#curriculum")).to_contain_text("Normal SAC: one stage")
    page.select_option("#preset", "two-cartpoles-td3-quick")
    expect(page.locator('[data-field="td3.decentralized"]')).not_to_be_checked()
    page.fill('[data-field="td3.policy_delay"]', "0")
    page.click("#launch")
    expect(page.locator('[data-error-for="td3.policy_delay"]')).to_contain_text("greater")
    page.screenshot(path=str(ARTIFACTS / "page-launch-td3.png"), full_page=True)
    page.fill('[data-field="td3.policy_delay"]', "3")
    page.fill('[data-field="episodes"]', "1")
    page.fill('[data-field="episode_steps"]', "20")
    page.fill('[data-field="experiments"]', "1")
    page.click("#launch")
    expect(page.locator("#launch-status")).to_contain_text("launched", timeout=30_000)
    launched = srv.api("GET", "/api/runs").json()[0]
    assert launched["config"]["algorithm"] == "td3"
    assert launched["config"]["td3"]["policy_delay"] == 3
    assert launched["config"]["td3"]["target_noise"] == 0.2  # the section's defaults with it
    # its card names the learner as launched; a decentralized SAC's says so (not "SAC")
    expect(page.locator("#runs")).to_contain_text("two_cartpoles · TD3 · 1 exp.")
    page.click('[data-tab="launch"]')  # a launch shows its curves
    page.select_option("#preset", "two-cartpoles-decentralized-sac-quick")
    for field, value in (("episodes", "1"), ("episode_steps", "20"), ("experiments", "1")):
        page.fill(f'[data-field="{field}"]', value)
    page.fill("#run-name", "split-sac")
    page.click("#launch")
    card = page.locator("#runs li", has_text="split-sac")
    expect(card).to_contain_text("decentralized SAC", timeout=30_000)
    card.screenshot(path=str(ARTIFACTS / "page-card-decentralized-sac.png"))


def test_page_nits_narrow_window_colours_keyboard_header_and_axes(lab, page):
    """§5: the sidebar stacks above the plots at 800 px; a run's colour is the same in
    every session; cards and tabs work from the keyboard; no "data data"; the evaluation
    and saturation plots put episode N at the same pixel."""
    from playwright.sync_api import expect

    srv, browser, ids = lab
    pend, maze = ids["pend"], ids["maze"]
    page.goto(f"{srv.url}/?plot={pend}&run={pend}&tab=curves")
    page.wait_for_function(
        "Number(document.querySelector('#curve-saturation').dataset.points) >= 3",
        timeout=20_000,
    )
    expect(page.locator("#health")).to_contain_text("training")
    assert "data data" not in page.locator("header").inner_text()

    # aligned x axes: the same range, offset and length in both plots
    axis = (
        "(id) => { const a = document.getElementById(id)._fullLayout.xaxis;"
        " return [a.range[0], a.range[1], a._offset, a._length]; }"
    )
    page.wait_for_function(f"(({axis})('curve')[1] > 0)", timeout=10_000)
    assert page.evaluate(f"({axis})('curve')") == page.evaluate(f"({axis})('curve-saturation')")
    assert page.evaluate(f"({axis})('curve')") == page.evaluate(f"({axis})('curve-calibration')")
    page.screenshot(path=str(ARTIFACTS / "page-axes.png"), full_page=True)

    # keyboard: the tabs are a tablist with arrow keys; a card takes focus and Enter
    tab = page.locator("[data-tab='curves']")
    expect(tab).to_have_attribute("aria-controls", "tab-curves")
    tab.focus()
    page.keyboard.press("ArrowRight")
    expect(page.locator("[data-tab='rollout']")).to_have_attribute("aria-selected", "true")
    expect(page.locator("[data-tab='rollout']")).to_be_focused()
    expect(page.locator("#tab-rollout")).to_be_visible()
    page.keyboard.press("ArrowLeft")
    expect(page.locator("#tab-curves")).to_be_visible()
    card = page.locator(f'.run[data-run="{maze}"]')
    card.focus()
    expect(card).to_be_focused()
    page.keyboard.press("Enter")
    expect(page.locator("#current-run")).to_contain_text(maze)
    page.locator(f'.run[data-run="{pend}"]').focus()
    page.keyboard.press(" ")
    expect(page.locator("#current-run")).to_contain_text(pend)

    # colours: the default is derived from the runs, not from the order they were shown
    def colours(order: list[str]) -> dict[str, str]:
        p = browser.new_page()
        try:
            p.goto(srv.url + "/?tab=launch")
            p.wait_for_selector(".run", state="attached")
            return p.evaluate(
                """async (order) => {
                const { colorOf } = await import('/static/js/format.js');
                const { dash } = await import('/static/js/state.js');
                dash.runs = [{ id: 'k' }, { id: 'a' }];  // 'a' and 'k' hash alike (97, 107)
                const out = {};
                for (const id of order) out[id] = colorOf(id);
                return out;
            }""",
                order,
            )
        finally:
            p.close()

    first, second = colours(["a", "k"]), colours(["k", "a"])
    assert first == second and first["a"] != first["k"], (first, second)

    # 800 px: the runs list above, the plots the window's width
    narrow = browser.new_page(viewport={"width": 800, "height": 900})
    try:
        narrow.goto(f"{srv.url}/?plot={pend}&run={pend}&tab=curves")
        narrow.wait_for_function(
            "Number(document.querySelector('#curve').dataset.points) >= 3", timeout=20_000
        )
        width = narrow.evaluate("document.querySelector('#curve').getBoundingClientRect().width")
        assert width > 700, width
        box = "(sel) => document.querySelector(sel).getBoundingClientRect()"
        sidebar = narrow.evaluate(f"({box})('.sidebar').bottom")
        main = narrow.evaluate(f"({box})('.main').top")
        assert sidebar <= main + 1
        narrow.screenshot(path=str(ARTIFACTS / "page-800px.png"), full_page=True)
    finally:
        narrow.close()


def test_reload_keeps_the_maze_tab_unticked_runs_and_a_launch_alone(lab, page):
    """§5 reload: the Maze tab stays the Maze tab; a run the user unticked stays unticked
    (an address with ``plot=`` and no id: nothing ticked); a new launch is shown alone,
    not overlaid on the run that was ticked before, and stays so after a reload."""
    from playwright.sync_api import expect

    srv, _, ids = lab
    pend, maze = ids["pend"], ids["maze"]
    box = lambda rid: page.locator(f'.run[data-run="{rid}"] input[type=checkbox]')  # noqa: E731

    page.goto(f"{srv.url}/?plot={maze}&run={maze}&tab=maze")
    expect(page.locator("#maze-panels canvas").first).to_be_visible(timeout=20_000)
    page.reload()
    expect(page.locator("#maze-panels canvas").first).to_be_visible(timeout=20_000)
    page.wait_for_timeout(3500)  # two polls of the run list: nothing moves the view
    expect(page.locator("#tab-maze")).to_be_visible()
    expect(page.locator("#tab-curves")).to_be_hidden()
    assert "tab=maze" in page.url
    page.screenshot(path=str(ARTIFACTS / "page-reload-maze.png"))

    page.goto(f"{srv.url}/?plot={pend}&run={pend}&tab=curves")
    expect(box(pend)).to_be_checked(timeout=20_000)
    box(pend).uncheck()
    page.wait_for_function("new URLSearchParams(location.search).get('plot') === ''")
    page.reload()
    expect(page.locator("#current-run")).to_contain_text(pend, timeout=20_000)
    page.wait_for_timeout(3500)
    expect(box(pend)).not_to_be_checked()
    page.locator(f'.run[data-run="{maze}"] .run-name').click()  # inspecting ticks nothing
    expect(page.locator("#current-run")).to_contain_text(maze)
    expect(box(maze)).not_to_be_checked()

    page.goto(f"{srv.url}/?plot={pend}&run={pend}&tab=launch")
    expect(box(pend)).to_be_checked(timeout=20_000)
    page.wait_for_selector("#preset option[value='maze-sarsa']", state="attached")
    page.select_option("#preset", "maze-sarsa")
    page.fill('[data-field="episodes"]', "4")
    page.click("#launch")
    expect(page.locator("#launch-status")).to_contain_text("launched run", timeout=20_000)
    new = page.locator("#launch-status").inner_text().split("launched run ")[1].strip()
    try:
        expect(box(new)).to_be_checked(timeout=20_000)
        expect(box(pend)).not_to_be_checked()
        assert f"plot={new}&" in page.url or page.url.endswith(f"plot={new}")
        page.reload()
        expect(box(new)).to_be_checked(timeout=20_000)
        page.wait_for_timeout(2000)
        expect(box(pend)).not_to_be_checked()
        expect(page.locator("#current-run")).to_contain_text(new)
    finally:
        srv.api("POST", f"/api/runs/{new}/cancel")


def test_surfaces_redraw_during_a_drag_keep_axis_titles_and_coupling_curve(lab, page):
    """§5: a slider dragged for 2 s redraws the surface while it moves (a throttle, not a
    debounce that waited for the end), one redraw after a slider move is timed (printed);
    the 3D view leaves room for its axis titles. §1: the coupling index as a curve over
    the run's checkpoints, a point per checkpoint."""
    from playwright.sync_api import expect

    srv, _, ids = lab
    pend = ids["pend"]
    page.goto(f"{srv.url}/?plot={pend}&run={pend}&tab=surfaces")
    plot = page.locator("#sf-plot")
    page.wait_for_function("Number(document.querySelector('#sf-plot').dataset.draws) >= 1")
    # the pendulum's two states are both on the axes: drag the grid's slider
    expect(page.locator("#sf-grid")).to_be_visible()
    before = int(plot.get_attribute("data-draws"))
    during = page.evaluate(
        """async () => {
        const input = document.querySelector('#sf-grid');
        const plot = document.querySelector('#sf-plot');
        const lo = Number(input.min), hi = Number(input.max);
        for (let i = 0; i < 66; i++) {  // 2 s of a drag, an input event every 30 ms
            input.value = String(lo + ((hi - lo) * (i % 33)) / 33);
            input.dispatchEvent(new Event('input', { bubbles: true }));
            await new Promise((r) => setTimeout(r, 30));
        }
        return Number(plot.dataset.draws);
    }"""
    )
    assert during - before >= 3, (before, during)  # redrawn while the slider moved
    page.select_option("#sf-view", "surface")
    page.wait_for_function(
        "document.querySelector('#sf-plot')._fullLayout.scene"
        " && document.querySelector('#sf-plot')._fullLayout.scene.camera.eye.x > 1.5"
    )
    margin = page.evaluate("document.querySelector('#sf-plot')._fullLayout.margin.l")
    assert margin >= 20
    page.wait_for_timeout(1500)
    page.screenshot(path=str(ARTIFACTS / "page-surface-3d.png"))
    page.select_option("#sf-view", "heatmap")
    page.wait_for_timeout(1000)
    one = """async () => {  // one slider move to the surface drawn, in the browser
        const input = document.querySelector('#sf-grid');
        const plot = document.querySelector('#sf-plot');
        const n = Number(plot.dataset.draws), t = performance.now();
        input.value = input.value === '41' ? '31' : '41';
        input.dispatchEvent(new Event('input', { bubbles: true }));
        while (Number(plot.dataset.draws) === n) await new Promise((r) => setTimeout(r, 2));
        return performance.now() - t;
    }"""
    times = sorted(page.evaluate(one) for _ in range(7))
    print(f"surface redraw after a slider move: median {times[3]:.0f} ms, all {times}")
    assert times[3] < 2000
    # the throttle's leading edge: after a pause, a slider move's request leaves at once,
    # not after the throttle's 30 ms (a check timer of 15 ms, set just after the move,
    # runs after a timer of 0 ms and before one of 30 ms, however loaded the page is)
    page.wait_for_timeout(300)
    sent_at_once = page.evaluate(
        """() => new Promise((done) => {
        const input = document.querySelector('#sf-grid');
        const real = window.fetch;
        let sent = false;
        window.fetch = (...args) => {
            if (String(args[0]).endsWith('/surface')) sent = true;
            return real(...args);
        };
        input.value = input.value === '41' ? '31' : '41';
        input.dispatchEvent(new Event('input', { bubbles: true }));
        setTimeout(() => { window.fetch = real; done(sent); }, 15);
    })"""
    )
    assert sent_at_once, "a lone slider move waited for the throttle"

    total = len(srv.api("GET", f"/api/runs/{pend}/checkpoints").json())
    page.click("#cp-compute")
    page.wait_for_function(
        f"Number(document.querySelector('#cp-curve').dataset.points) === {total}",
        timeout=60_000,
    )
    expect(page.locator("#cp-info")).to_contain_text(f"curve over {total} checkpoints")
    page.locator("#cp-curve").scroll_into_view_if_needed()
    page.screenshot(path=str(ARTIFACTS / "page-coupling-curve.png"), full_page=True)


def test_the_filmstrip_says_its_true_spacing_and_shows_every_snapshot_on_one_screen(lab, page):
    """§5: the filmstrip's caption gives the spacing of the snapshots it shows. Issue 41
    §8: every snapshot in one grid that fits the window (it was a strip paged two frames
    at a time), A's frame over B's in each cell, and a click enlarges a cell's frames."""
    from playwright.sync_api import expect

    srv, _, ids = lab
    pend = ids["pend"]
    page.goto(f"{srv.url}/?plot={pend}&run={pend}&tab=rollout")
    page.wait_for_function(
        "document.querySelector('#cmp-b') && document.querySelector('#cmp-b').value"
    )
    page.fill("#cmp-every", "1")
    page.click("#cmp-go")
    caption = page.locator("#cmp-strips figcaption")
    expect(caption).to_contain_text("Snapshots at every step", timeout=120_000)
    grid = page.locator("#cmp-strips .strip-grid")
    steps = grid.get_attribute("data-steps").split(",")
    assert len(steps) >= 15  # 20 steps an episode: one snapshot per step, not thinned
    cells = page.locator("#cmp-strips .strip-cell")
    assert cells.count() == len(steps)
    assert cells.nth(0).locator(".strip-frame").count() == 2  # A over B
    assert cells.nth(1).inner_text() == f"step {steps[1]}"
    box = grid.bounding_box()
    viewport = page.viewport_size
    assert box is not None and box["width"] <= viewport["width"]
    assert box["height"] <= viewport["height"], (box, viewport)  # all on one screen
    assert int(grid.get_attribute("data-columns")) > 2  # a grid, not a column
    frame = cells.nth(3).locator(".strip-frame").first  # its own part of the one image
    position = "f => getComputedStyle(f).backgroundPosition"
    first = cells.nth(0).locator(".strip-frame").first
    assert "px" in frame.evaluate(position) and frame.evaluate(position) != first.evaluate(position)
    cells.nth(3).click()
    zoom = page.locator("#cmp-strips .strip-zoom")
    expect(zoom).to_contain_text(f"step {steps[3]} at full size")
    big = zoom.locator(".strip-frame").first.bounding_box()
    assert big is not None and big["width"] > frame.bounding_box()["width"]
    page.locator("#cmp-strips").scroll_into_view_if_needed()
    page.screenshot(path=str(ARTIFACTS / "page-filmstrip.png"), full_page=False)


def test_issue_41_nits_study_names_dead_server_maze_experiment_and_coupling_labels(lab, page):
    """Issue 41 §9, §12, §13, §14: the maze's experiment 9 of a 1-experiment run is refused
    (not drawn as experiment 0); a study's run reads as its variant; a server that does not
    answer shows a banner; the coupling matrix names its columns by their entries."""
    from playwright.sync_api import expect

    from flexrl_core.config import ExperimentConfig
    from flexrl_core.store import RunStore

    srv, browser, ids = lab
    with RunStore(srv.data) as store:  # a study's run, as a study names it
        run = store.create_run(ExperimentConfig(**PENDULUM), name="fig7-smoke-938cac23/normal",
                               study="fig7-smoke-938cac23")  # fmt: skip
    try:
        page.goto(f"{srv.url}/?run={ids['maze']}&tab=maze")
        page.wait_for_selector(".maze-panel canvas", timeout=30_000)
        page.fill("#maze-experiment", "9")
        page.dispatch_event("#maze-experiment", "change")
        expect(page.locator("#maze-note")).to_contain_text("has experiments 0 to 0")
        expect(page.locator(".maze-panel")).to_have_count(0)
        expect(page.locator("#maze-experiment")).to_have_class(re.compile("invalid"))

        card = page.locator(f'.run[data-run="{run.id}"]')
        expect(card.locator(".run-name")).to_have_text("normal")
        expect(card).to_contain_text("study fig7-smoke-938cac23")

        # §4: Minus takes another run's checkpoint on the same task
        other = srv.api("POST", "/api/runs", json={"config": {**PENDULUM, "episodes": 2, "seed": 5},
                                                   "name": "other"}).json()["id"]  # fmt: skip
        wait_for(lambda: srv.api("GET", f"/api/runs/{other}").json()["status"] == "finished",
                 timeout=120, what="the second pendulum run")  # fmt: skip
        page.goto(f"{srv.url}/?run={ids['pend']}&tab=surfaces")
        page.wait_for_selector("#sf-checkpoint option", state="attached", timeout=30_000)
        option = page.locator(f'#sf-reference option[value="{other}::latest"]')
        expect(option).to_have_count(1, timeout=30_000)
        draws = "Number(document.querySelector('#sf-plot').dataset.draws)"
        page.wait_for_function(f"{draws} >= 1", timeout=30_000)
        before = page.evaluate(draws)
        page.select_option("#sf-reference", f"{other}::latest")
        page.wait_for_function(f"n => {draws} > n", arg=before, timeout=30_000)
        page.wait_for_function(
            "document.querySelector('#sf-plot').layout.title.text.includes('−')", timeout=30_000
        )
        title = page.evaluate("document.querySelector('#sf-plot').layout.title.text")
        assert f"run {other}'s latest" in title, title
        page.screenshot(path=str(ARTIFACTS / "page-minus-another-run.png"))
        page.select_option("#sf-reference", "")
        page.click("#cp-compute")
        page.wait_for_function("Number(document.querySelector('#cp-plot').dataset.draws) >= 1",
                               timeout=60_000)  # fmt: skip
        columns = page.evaluate("document.querySelector('#cp-plot').data[0].x")
        assert columns == ["pole/* (opened in stage 0)"], columns

        # the server gone: a page of its own, whose failed requests are the point
        gone = browser.new_page(viewport={"width": 1100, "height": 700})
        gone.goto(f"{srv.url}/?run={ids['pend']}&tab=curves")
        expect(gone.locator("#server-banner")).to_be_hidden()
        gone.route("**/api/runs", lambda route: route.abort())
        expect(gone.locator("#server-banner")).to_be_visible(timeout=10_000)
        expect(gone.locator("#server-banner")).to_contain_text("does not answer")
        gone.screenshot(path=str(ARTIFACTS / "page-server-gone.png"))
        gone.unroute("**/api/runs")
        expect(gone.locator("#server-banner")).to_be_hidden(timeout=10_000)
        gone.close()
    finally:
        with RunStore(srv.data) as store:
            store.delete_run(run.id)
            for r in store.list_runs():
                if r.name == "other":
                    store.delete_run(r.id)
