"""The maze task (thesis Examples 2.1-2.3, Fig. 2-5, Table 2-1)."""

from __future__ import annotations

import numpy as np
import pytest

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
