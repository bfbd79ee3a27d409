"""The maze task (thesis Examples 2.1-2.3, Fig. 2-5, Table 2-1)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from flexrl_core import preset, train
from flexrl_core.config import ExperimentConfig
from flexrl_core.store import RunStore
from flexrl_core.tasks import make_task, task_spec
from flexrl_core.tasks.maze import GOAL_REWARD, MOVES, STEP_REWARD, maze_layout


def transitions() -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """Next cell and reward of every (open cell, move), by stepping the real task."""
    layout = maze_layout()
    cells = [tuple(map(int, c)) for c in np.argwhere(~layout.walls)]
    index = {c: i for i, c in enumerate(cells)}
    nxt = np.zeros((len(cells), len(MOVES)), dtype=int)
    rew = np.zeros((len(cells), len(MOVES)))
    task = make_task("maze", len(cells))
    for a in range(len(MOVES)):
        task.reset([np.random.default_rng(0)] * len(cells))
        task.place(np.array(cells))
        r = task.step(np.full((len(cells), 1), float(a)))
        nxt[:, a] = [index[tuple(map(int, o))] for o in r.observation]
        rew[:, a] = r.reward
    return nxt, rew, cells


def optimal_return(horizon: int = 100) -> float:
    """Finite-horizon dynamic programming (undiscounted) from the start: the most return
    any policy can collect in a ``horizon``-step episode."""
    nxt, rew, cells = transitions()
    v = np.zeros(len(cells))
    for _ in range(horizon):
        v = (rew + v[nxt]).max(axis=1)
    return float(v[cells.index(maze_layout().start)])


def test_moves_walls_and_rewards_follow_example_2_1() -> None:
    layout = maze_layout()
    task = make_task("maze", 1, start="fixed")
    obs = task.reset([np.random.default_rng(0)])
    assert tuple(obs[0]) == layout.start == (7, 0)
    # left is off the grid and right is a wall: the agent stays; up moves it
    for move, expect in (("left", (7, 0)), ("right", (7, 0)), ("down", (7, 0)), ("up", (6, 0))):
        r = task.step(np.array([[float(MOVES.index(move))]]))
        assert tuple(r.observation[0]) == expect, move
        assert r.reward[0] == STEP_REWARD


def test_goal_pays_100_once_and_is_absorbing() -> None:
    task = make_task("maze", 1)
    task.reset([np.random.default_rng(0)])
    g = maze_layout().goal
    task.place(np.array([(g[0] + 1, g[1])]))  # just below the goal
    r = task.step(np.array([[float(MOVES.index("up"))]]))
    assert r.reward[0] == GOAL_REWARD and task.at_goal[0]
    for move in range(len(MOVES)):
        r = task.step(np.array([[float(move)]]))
        assert r.reward[0] == 0.0 and tuple(r.observation[0]) == g


def test_training_starts_are_random_open_cells_evaluation_starts_on_the_blue_square() -> None:
    layout = maze_layout()
    task = make_task("maze", 200)
    obs = task.reset([np.random.default_rng(s) for s in range(200)]).astype(int)
    assert not layout.walls[obs[:, 0], obs[:, 1]].any()
    assert not (obs == layout.goal).all(axis=1).any()
    assert len({tuple(o) for o in obs}) > 20
    ev = make_task("maze", 3, **task_spec("maze").evaluation_kwargs)
    assert (ev.reset([np.random.default_rng(s) for s in range(3)]) == layout.start).all()


def test_optimal_return_is_the_shortest_path_of_the_layout() -> None:
    # 18 moves: 17 steps at -1, then +100 (the module docstring's layout claim)
    assert optimal_return() == 17 * STEP_REWARD + GOAL_REWARD == 83.0
    # a 10-step episode cannot reach the goal: -1 per step
    assert optimal_return(horizon=10) == -10.0


def test_bad_start_is_refused() -> None:
    with pytest.raises(ValueError, match="start"):
        make_task("maze", 1, start="corner")


# ------------------------------------------------ the dashboard's heat map (Figs. 2-6..2-13)
@pytest.fixture(scope="module")
def maze_run(tmp_path_factory):
    """A stored SARSA(λ) run over its whole budget (Example 2.3), 2 experiments."""
    data = tmp_path_factory.mktemp("maze")
    config = preset("maze-sarsa-lambda").with_overrides(experiments=2, eval_interval=100)
    result = train(config, data_dir=data, checkpoint_every=0)
    return data, result.run_id


def test_maze_route_serves_the_q_table_and_a_greedy_policy_along_the_shortest_path(maze_run):
    from fastapi.testclient import TestClient

    from flexrl_app.main import create_app
    from flexrl_app.settings import Settings

    data, run_id = maze_run
    settings = Settings(data_dir=data, viewer_port=None, trusted_hosts=None)
    with TestClient(create_app(settings)) as client:
        out = client.get(f"/api/runs/{run_id}/checkpoints/latest/maze?experiment=1")
        assert out.status_code == 200, out.text
        m = out.json()
        layout = maze_layout()
        assert m["walls"] == layout.walls.tolist() and tuple(m["start"]) == layout.start
        q = np.array(m["q"])
        assert q.shape == (8, 8, 4)
        # the arrows from the blue square lead to the goal along a shortest path (18 moves)
        cell, moves = tuple(m["start"]), 0
        while cell != tuple(m["goal"]) and moves < 100:
            move = m["policy"][cell[0]][cell[1]]
            dr, dc = {"left": (0, -1), "up": (-1, 0), "right": (0, 1), "down": (1, 0)}[
                m["moves"][move]
            ]
            cell, moves = (cell[0] + dr, cell[1] + dc), moves + 1
        assert moves == 18
        assert m["value"][7][0] == pytest.approx(q[7, 0].max())
        assert all(m["value"][r][c] is None for r, c in zip(*np.nonzero(layout.walls), strict=True))
        # experiment 0 learned its own table
        other = client.get(f"/api/runs/{run_id}/checkpoints/latest/maze").json()
        assert other["q"] != m["q"]
        # errors name what is wrong
        bad = client.get(f"/api/runs/{run_id}/checkpoints/latest/maze?experiment=5")
        assert bad.status_code == 404 and "experiment 5" in bad.json()["detail"]
        assert client.get(f"/api/runs/{run_id}/checkpoints/nope/maze").status_code == 404
        with RunStore(data) as store:  # a run that is no maze run has no maze view: 409
            pendulum = store.create_run(ExperimentConfig(task="pendulum"), name="p").id
        bad = client.get(f"/api/runs/{pendulum}/checkpoints/latest/maze")
        assert bad.status_code == 409 and "needs a tabular learner" in bad.json()["detail"]
        # a maze preset launched over HTTP trains as a job, like any run
        config = preset("maze-q-learning").with_overrides(episodes=30, eval_interval=10)
        r = client.post("/api/runs", json={"config": config.model_dump(), "name": "q"})
        assert r.status_code == 201, r.text
        new = r.json()["id"]
        for _ in range(300):
            run = client.get(f"/api/runs/{new}").json()
            if run["status"] in ("finished", "failed"):
                break
            time.sleep(0.1)
        assert run["status"] == "finished", run
        curve = client.get(f"/api/runs/{new}/checkpoints/latest/maze").json()
        assert curve["algorithm"] == "q_learning" and curve["episode"] == 29


@pytest.mark.slow
def test_maze_tab_draws_one_heat_map_per_checkpoint_in_the_browser(maze_run):
    """Real server, real chromium: the Maze tab draws the run's checkpoints; saves
    ``test-artifacts/maze.png``."""
    from pathlib import Path

    from playwright.sync_api import expect, sync_playwright
    from test_e2e_dashboard import ARTIFACTS, CHROMIUM, CHROMIUM_FLAGS, Server

    if not Path(CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed (make chromium)")
    data, run_id = maze_run
    server = Server(data)
    try:
        n_checkpoints = len(server.api("GET", f"/api/runs/{run_id}/checkpoints").json())
        ARTIFACTS.mkdir(exist_ok=True)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            try:
                page = browser.new_page(viewport={"width": 1440, "height": 900})
                problems: list[str] = []
                page.on("pageerror", lambda e: problems.append(str(e)))
                page.goto(server.url)
                page.locator(f".run[data-run='{run_id}']").click()
                page.click("[data-tab='maze']")
                canvases = page.locator("#maze-panels canvas")
                expect(canvases).to_have_count(n_checkpoints, timeout=30_000)
                expect(page.locator("#maze-note")).to_contain_text("greedy move")
                # the start cell of the last panel is coloured (not the wall colour)
                pixel = page.evaluate(
                    "() => { const cs = document.querySelectorAll('#maze-panels canvas');"
                    " const g = cs[cs.length - 1].getContext('2d');"
                    " return Array.from(g.getImageData(17, 7 * 34 + 17 + 8, 1, 1).data); }"
                )
                assert pixel[:3] != [34, 34, 34] and pixel[3] == 255
                page.screenshot(path=str(ARTIFACTS / "maze.png"), full_page=True)
                assert not problems, problems
            finally:
                browser.close()
    finally:
        server.stop()
