"""The oracle: a privileged shortest-path follower, the ceiling that every metric is read against.

It reads the true maze (``env.task.maze``) and the privileged observations ``position``, ``yaw``
and ``goal_position``, so it is no navigation *policy*: it shows what a perfect planner with
this body achieves (distance inefficiency near 1, every segment as fast as it can be).
"""

from __future__ import annotations

import dm_env
import numpy as np

from mjnav.agents import steering
from mjnav.world.maze import Maze


def open_grid(maze: Maze) -> np.ndarray:
    """The maze's open cells as a world-aligned grid ``open_xy[ix, iy]`` (see :mod:`steering`)."""
    walls = np.array([[ch == "*" for ch in row] for row in maze.rows], dtype=bool)
    # Row r of the text is iy = rows - 1 - r; column c is ix = c.
    return ~walls[::-1].T.copy()


class OracleAgent:
    """Follows the BFS shortest path of the true maze to the goal, every step afresh.

    Each step it finds the agent's cell and the goal's cell, takes
    :meth:`Maze.shortest_path` between them (cheap: BFS distances are cached per goal cell),
    picks a waypoint with :func:`steering.pick_waypoint` (the farthest of the next few path
    cells in clear line of sight) and steers at it with :func:`steering.steer_to`.  Respawns
    and new maps need no special handling, as nothing is remembered between steps but a
    cached grid of the current maze.
    """

    def __init__(self, env: dm_env.Environment, seed: int = 0):
        """Keeps ``env`` to read its current maze; ``seed`` is unused (the oracle is deterministic)."""
        self._env = env
        self._to_env = steering.env_action_table(env)
        self._maze: Maze | None = None
        self._open_xy: np.ndarray | None = None

    def reset(self) -> None:
        """Nothing to forget: the maze is re-read every step."""

    def _grid(self, maze: Maze) -> np.ndarray:
        if maze is not self._maze:
            self._maze, self._open_xy = maze, open_grid(maze)
        return self._open_xy

    def path(self, position, goal_xy) -> list[tuple[int, int]]:
        """The shortest path from ``position`` to the goal as world-aligned cells ``(ix, iy)``."""
        maze = self._env.task.maze
        rows = maze.shape[0]
        start = maze.cell_at(float(position[0]), float(position[1]))
        goal = maze.cell_at(float(goal_xy[0]), float(goal_xy[1]))
        return [(c, rows - 1 - r) for r, c in maze.shortest_path(start, goal)]

    def act(self, timestep: dm_env.TimeStep) -> int:
        """The next action along the shortest path to the goal."""
        obs = timestep.observation
        position, yaw = obs["position"], float(obs["yaw"])
        open_xy = self._grid(self._env.task.maze)
        target = steering.pick_waypoint(open_xy, position, self.path(position, obs["goal_position"]))
        return self._to_env[steering.steer_to(position, yaw, target)]
