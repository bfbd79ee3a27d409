"""The thesis's maze (Examples 2.1–2.3, Fig. 2-5, Table 2-1): a grid world for the tabular
learners of chapter 2.

The agent's state is its cell (row, column); it moves left, up, right or down, and a move
into a wall or off the grid leaves it where it is (Example 2.1). Rewards are Table 2-1's:
−1 for every step that does not end on the goal, +100 for the step that reaches it.
Episodes last at most 100 steps (Tables A-1..A-3).

The thesis shows the maze only as a picture (Fig. 2-5: "the blue square represents the
start position, and the green square represents the goal position"), which the text does
not describe. The layout below is ours: an 8 x 8 grid, start in the bottom-left corner,
goal in the top-right, 40 open cells, a shortest path of 18 moves (optimal return
17 · (−1) + 100 = 83) along the bottom and up the right, and a longer route of 28 moves
through the left half with dead ends, so the value functions of Figs. 2-6..2-12 have
something to show.

Terminal goal: the thesis's algorithms run "while s ≠ terminated". Tasks here have fixed-
length episodes, so the goal is absorbing instead: once there, the agent stays with reward
0, which gives every return exactly the terminated episode's, for any learner; the tabular
learners also treat the goal as terminal (:attr:`Maze.at_goal`). Training episodes start
in a random open cell (Alg. 6: "Randomly Initialize start state"); evaluation episodes
start on the blue square, as Figs. 2-8, 2-11 and 2-14 do (``start="fixed"``, the spec's
``evaluation_kwargs``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np

from flexrl_core.tasks.base import StepResult, Task, TaskSpec, register

LAYOUT = (
    "...#...G",
    ".#.#.##.",
    ".#...#..",
    ".###.#.#",
    "...#....",
    "##.####.",
    "......#.",
    "S####...",
)
"""Rows top to bottom: ``#`` wall, ``S`` start (blue in Fig. 2-5), ``G`` goal (green)."""

MOVES = ("left", "up", "right", "down")
"""The actions in the order of Example 2.1."""
_DELTAS = np.array([(0, -1), (-1, 0), (0, 1), (1, 0)])  # (row, column) per move

STEP_REWARD, GOAL_REWARD = -1.0, 100.0  # Table 2-1
_CELL = 0.25  # m, one cell in the 3D drawing


class MazeLayout(NamedTuple):
    """The grid as arrays, for the learners' tables and the dashboard's heat map."""

    walls: np.ndarray  # (H, W) bool
    start: tuple[int, int]  # (row, column)
    goal: tuple[int, int]


def maze_layout() -> MazeLayout:
    grid = np.array([list(r) for r in LAYOUT])
    (start,) = zip(*np.nonzero(grid == "S"), strict=True)
    (goal,) = zip(*np.nonzero(grid == "G"), strict=True)
    return MazeLayout(grid == "#", (int(start[0]), int(start[1])), (int(goal[0]), int(goal[1])))


def _drawing(layout: MazeLayout) -> str:
    """MJCF of the maze seen from above: walls as blocks, the start and goal as tiles, and
    the agent on two slide joints (qpos = x, y of its cell centre)."""
    H, W = layout.walls.shape
    half = _CELL / 2

    def xy(r: int, c: int) -> str:
        return f"{c * _CELL + half:.3f} {(H - 1 - r) * _CELL + half:.3f}"

    walls = "\n".join(
        f'    <geom type="box" pos="{xy(r, c)} {half:.3f}" size="{half} {half} {half}" '
        'material="wall"/>'
        for r, c in zip(*np.nonzero(layout.walls), strict=True)
    )
    return f"""
<mujoco model="maze (drawing)">
  <!-- A drawing of the thesis's maze (Fig. 2-5, layout ours); qpos = the agent's x, y. -->
  <visual><headlight ambient=".4 .4 .4" diffuse=".8 .8 .8" specular=".1 .1 .1"/></visual>
  <asset>
    <material name="wall" rgba=".35 .35 .4 1"/>
    <material name="self" rgba=".9 .6 .2 1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" pos="{W * half} {H * half} 0" size="{W * half} {H * half} .1"
          rgba=".85 .85 .85 1"/>
    <geom name="start" type="box" pos="{xy(*layout.start)} .002" size="{half} {half} .002"
          rgba=".2 .4 .9 1"/>
    <geom name="goal" type="box" pos="{xy(*layout.goal)} .002" size="{half} {half} .002"
          rgba=".2 .8 .3 1"/>
{walls}
    <body name="agent" pos="0 0 {half:.3f}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <geom name="agent" type="sphere" size="{0.35 * _CELL:.3f}" material="self"/>
    </body>
  </worldbody>
</mujoco>
"""


_LAYOUT = maze_layout()
_H, _W = _LAYOUT.walls.shape


def _moves_table(layout: MazeLayout) -> np.ndarray:
    """(H * W, 4) the cell (row-major index) each move leads to: a move into a wall or off
    the grid stays put (Example 2.1); the goal is absorbing (module docstring)."""
    H, W = layout.walls.shape
    table = np.zeros((H * W, len(MOVES)), dtype=np.int64)
    for r in range(H):
        for c in range(W):
            for m, (dr, dc) in enumerate(_DELTAS):
                r2, c2 = r + dr, c + dc
                if not (0 <= r2 < H and 0 <= c2 < W) or layout.walls[r2, c2]:
                    r2, c2 = r, c
                table[r * W + c, m] = r2 * W + c2
    goal = layout.goal[0] * W + layout.goal[1]
    table[goal] = goal
    return table


_NEXT = _moves_table(_LAYOUT)
_CELLS = np.array([(r, c) for r in range(_H) for c in range(_W)], dtype=np.float64)
_GOAL = _LAYOUT.goal[0] * _W + _LAYOUT.goal[1]

_SPEC = TaskSpec(
    name="maze",
    description="The thesis's maze for tabular learners (Examples 2.1-2.3, Fig. 2-5; layout ours)",
    observation_names=("agent/row", "agent/col"),
    action_names=("agent/move",),
    action_low=(0.0,),
    action_high=(float(len(MOVES) - 1),),
    reward_components=("maze",),
    episode_steps=100,  # Tables A-1..A-3
    control_timestep=1.0,
    observation_low=(0.0, 0.0),
    observation_high=(float(_H - 1), float(_W - 1)),
    reward_range=(STEP_REWARD, GOAL_REWARD),
    uses_mujoco=False,
    units={"agent/row": "cell", "agent/col": "cell", "agent/move": "move"},
    drawing_xml=_drawing(_LAYOUT),
    discrete=True,
    action_labels=MOVES,
    evaluation_kwargs={"start": "fixed"},
)


@register("maze", _SPEC)
class Maze(Task):
    """``num_instances`` agents in copies of the maze. Actions are move indices (0 left,
    1 up, 2 right, 3 down), rounded and clipped to that range."""

    spec = _SPEC

    def __init__(
        self,
        num_instances: int = 1,
        spec: TaskSpec | None = None,
        start: Literal["random", "fixed"] = "random",
    ) -> None:
        super().__init__(num_instances, spec)
        if start not in ("random", "fixed"):
            raise ValueError(f"maze: start must be 'random' or 'fixed', got {start!r}")
        self.layout = _LAYOUT
        self.start = start
        open_cells = np.flatnonzero(~self.layout.walls.ravel())
        self._starts = open_cells[open_cells != _GOAL]  # row-major cell indices
        self._start = self.layout.start[0] * _W + self.layout.start[1]
        self._pos = np.zeros(num_instances, dtype=np.int64)  # (N,) row-major cell index
        self.at_goal = np.zeros(num_instances, dtype=bool)
        """(N,) True where the agent has reached the goal (absorbing from then on)."""

    def reset(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        self._check_rngs(rngs)
        if self.start == "fixed":
            self._pos[:] = self._start
        else:
            for i, rng in enumerate(rngs):
                self._pos[i] = self._starts[rng.integers(len(self._starts))]
        self.at_goal = self._pos == _GOAL
        return _CELLS[self._pos]

    def place(self, cells: np.ndarray) -> None:
        """Put the agents in ``cells`` (N, 2) (row, column): for tests and inspection."""
        cells = np.asarray(cells, dtype=np.int64)
        self._pos = cells[:, 0] * _W + cells[:, 1]
        self.at_goal = self._pos == _GOAL

    def step(self, actions: np.ndarray) -> StepResult:
        move = np.minimum(np.maximum(np.rint(actions[:, 0]), 0), len(MOVES) - 1).astype(np.int64)
        done = self.at_goal
        self._pos = _NEXT[self._pos, move]
        self.at_goal = self._pos == _GOAL
        reward = np.where(done, 0.0, np.where(self.at_goal, GOAL_REWARD, STEP_REWARD))
        return StepResult(_CELLS[self._pos], reward, reward[:, None])

    def qpos(self) -> np.ndarray:
        """(N, 2): the drawing's x, y of the agent's cell centre."""
        half = _CELL / 2
        cells = _CELLS[self._pos]
        x = cells[:, 1] * _CELL + half
        y = (_H - 1 - cells[:, 0]) * _CELL + half
        return np.stack([x, y], axis=1).astype(np.float64)
