"""The classical explore-then-exploit baseline: map from depth, explore, return by A*.

Its inputs are the ``depth`` image and the agent's pose (``position``, ``yaw``): *perfect
odometry*, a privileged observation that stands in for a SLAM system.  It never reads the maze
or ``goal_position``; all it assumes about the world is the 1 m cell size and that positions are
non-negative and under 64 m, the extent of its grid.

* Mapping (:class:`OccupancyGrid`): the middle row of the depth image is cast as rays into a
  world-aligned grid of 1 m cells.  Cells that a ray passes through count as free; the cell just
  behind a ray's hit counts as a wall when the hit lies on a cell boundary (wall faces do; the
  goal's sphere, floating inside its cell, does not).  Hits beyond :data:`MAX_RANGE` only free
  the cells up to that range.  A cell is a wall while it has more wall votes than free votes.
* Exploring: the goal counts only within 0.35 m of its cell's centre, so seeing a cell is not
  enough: until the goal is found, it takes a BFS path over known-free cells to the nearest
  unexplored place -- a free cell whose centre it has not yet passed (:data:`COVER_RADIUS`),
  or a *frontier* (a free cell next to an unknown one, where it turns to face the unknown).
* Exploiting: the goal's reward (+10) arrives on the step that reaches it, together with the
  respawn teleport; the goal cell is where the agent was heading just before (its last position
  plus the last forward step).  After that it plans A* to the goal cell over every cell not
  known to be a wall (optimistic about unknown cells) and re-plans when a wall blocks the plan.

Both phases steer with the oracle's controller (:mod:`mjnav.agents.steering`).  The map is
cleared at every :meth:`ExplorerAgent.reset`: the paper's agents must find the goal afresh in
each episode, even where the map stays the same.
"""

from __future__ import annotations

import collections
import heapq
import math

import dm_env
import numpy as np

from mjnav.agents import steering
from mjnav.world.geometry import GEOMETRY
from mjnav.suite import nav_maze

GRID_SIZE = 64  # Cells per side of the map, anchored at the world origin.
MAX_RANGE = 6.0  # Metres: depth hits beyond this are ignored (only free space up to it counts).
_FREE_STEP = 0.1  # Metres between the free-space samples along a ray.
_FREE_MARGIN = 0.05  # Free samples stop this short of a hit, so they stay outside the wall.
_WALL_PROBE = 0.05  # The wall cell is the one this far behind a hit.
_FACE_TOLERANCE = 0.04  # A hit this close to a cell boundary is on a wall face.
# The goal's reward is +10, less 0.2 if the agent also touched a wall; apples give +1 each.
GOAL_REWARD_THRESHOLD = nav_maze.GOAL_REWARD / 2
# A cell is covered (explored) once the agent passed this close to its centre; the goal counts
# within 0.35 m of its centre.
COVER_RADIUS = 0.3

Cell = tuple[int, int]
_STEPS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def ray_angles(width: int, fovy_deg: float = GEOMETRY.camera_fovy) -> np.ndarray:
    """Horizontal angle (rad, CCW from the optical axis, so left is positive) of each column.

    Square images: the horizontal field of view equals ``fovy``.  Column ``j`` looks along
    ``atan((2 (j + 0.5) / W - 1) tan(fovy / 2))`` to the right.
    """
    u = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * math.tan(math.radians(fovy_deg) / 2)
    return -np.arctan(u)


class OccupancyGrid:
    """A world-aligned grid of 1 m cells with free and wall votes from depth rays.

    Cell ``(ix, iy)`` covers ``[ix, ix + 1) x [iy, iy + 1)`` metres.  See the module docstring
    for the voting rules; :meth:`occupied`, :meth:`free` and :meth:`unknown` classify cells.
    """

    def __init__(self, size: int = GRID_SIZE):
        """An empty (all unknown) map of ``size`` x ``size`` cells."""
        self.size = size
        self.free_votes = np.zeros((size, size), dtype=np.int32)
        self.wall_votes = np.zeros((size, size), dtype=np.int32)
        self.visited = np.zeros((size, size), dtype=bool)
        self._angles: np.ndarray | None = None
        self._samples = np.arange(0.0, MAX_RANGE, _FREE_STEP)

    def integrate(self, position, yaw: float, depth: np.ndarray) -> None:
        """Adds the rays of the middle row of ``depth`` seen from pose (``position``, ``yaw``)."""
        width = depth.shape[1]
        if self._angles is None or self._angles.size != width:
            self._angles = ray_angles(width)
        angles = self._angles
        row = depth[depth.shape[0] // 2].astype(float)
        ranges = row / np.cos(angles)  # Depth is along the optical axis; rays are slanted.
        theta = yaw + angles
        dirs = np.stack([np.cos(theta), np.sin(theta)], axis=1)  # (W, 2)
        pos = np.asarray(position, dtype=float)
        self.visited[steering.cell_of(pos)] = True

        # Free space: samples along each ray up to just before its hit (or the range limit).
        reach = np.minimum(ranges - _FREE_MARGIN, MAX_RANGE)
        s = self._samples
        mask = s[None, :] < reach[:, None]  # (W, S)
        pts = pos + dirs[:, None, :] * s[None, :, None]  # (W, S, 2)
        free_now = np.zeros((self.size, self.size), dtype=bool)
        ix, iy = self._indices(pts[mask])
        free_now[ix, iy] = True

        # Walls: hits within range that lie on a cell boundary.
        hit = ranges < MAX_RANGE
        hit_pts = pos + dirs * ranges[:, None]
        frac = np.abs(hit_pts - np.round(hit_pts / GEOMETRY.cell_size) * GEOMETRY.cell_size)
        on_face = hit & (frac.min(axis=1) < _FACE_TOLERANCE)
        wall_now = np.zeros((self.size, self.size), dtype=bool)
        ix, iy = self._indices(hit_pts[on_face] + _WALL_PROBE * dirs[on_face])
        wall_now[ix, iy] = True

        self.free_votes += free_now
        self.wall_votes += wall_now

    def _indices(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        idx = np.floor(points / GEOMETRY.cell_size).astype(np.int64)
        keep = ((idx >= 0) & (idx < self.size)).all(axis=1)
        return idx[keep, 0], idx[keep, 1]

    def occupied(self) -> np.ndarray:
        """Cells believed to be walls: more wall votes than free votes, and never stood in."""
        return (self.wall_votes > self.free_votes) & ~self.visited

    def free(self) -> np.ndarray:
        """Cells believed to be open: stood in, or seen through and not believed walls."""
        return self.visited | ((self.free_votes > 0) & ~self.occupied())

    def unknown(self) -> np.ndarray:
        """Cells with no evidence either way."""
        return ~self.free() & ~self.occupied()


def _in_grid(cell: Cell, size: int) -> bool:
    return 0 <= cell[0] < size and 0 <= cell[1] < size


def _neighbours(cell: Cell, size: int):
    for dx, dy in _STEPS:
        nb = (cell[0] + dx, cell[1] + dy)
        if _in_grid(nb, size):
            yield nb


def bfs_to_frontier(free: np.ndarray, unknown: np.ndarray, covered: np.ndarray,
                    start: Cell) -> list[Cell] | None:
    """BFS over free cells from ``start`` to the nearest unexplored place; the path, or None.

    Unexplored places are free cells not yet ``covered`` (the path ends there) and unknown
    cells next to a free one (the path ends with the unknown cell, to be looked at).
    """
    size = free.shape[0]
    parent = {start: None}
    queue = collections.deque([start])

    def path_to(cell):
        path = [cell]
        while parent[path[-1]] is not None:
            path.append(parent[path[-1]])
        return path[::-1]

    while queue:
        cell = queue.popleft()
        if not covered[cell]:
            return path_to(cell)
        for nb in _neighbours(cell, size):
            if unknown[nb]:
                return path_to(cell) + [nb]
        for nb in _neighbours(cell, size):
            if free[nb] and nb not in parent:
                parent[nb] = cell
                queue.append(nb)
    return None


def astar(passable: np.ndarray, start: Cell, goal: Cell) -> list[Cell] | None:
    """Shortest 4-connected path from ``start`` to ``goal`` through ``passable`` cells, or None.

    ``start`` and ``goal`` are always passable.  Unit step costs, Manhattan heuristic.
    """
    size = passable.shape[0]
    g = {start: 0}
    parent = {start: None}
    heap = [(abs(start[0] - goal[0]) + abs(start[1] - goal[1]), 0, start)]
    while heap:
        _, cost, cell = heapq.heappop(heap)
        if cell == goal:
            path = [cell]
            while parent[path[-1]] is not None:
                path.append(parent[path[-1]])
            return path[::-1]
        if cost > g[cell]:
            continue
        for nb in _neighbours(cell, size):
            if (passable[nb] or nb == goal) and cost + 1 < g.get(nb, 1 << 30):
                g[nb] = cost + 1
                parent[nb] = cell
                h = abs(nb[0] - goal[0]) + abs(nb[1] - goal[1])
                heapq.heappush(heap, (cost + 1 + h, cost + 1, nb))
    return None


class ExplorerAgent:
    """Explores its own depth map until it finds the goal, then returns to it by A*.

    Uses ``depth`` with the privileged pose ``position`` and ``yaw`` as perfect odometry, and
    the reward to notice the goal; see the module docstring.  The goal counts only within
    0.35 m of its cell's centre, so exploring means *covering* cells: passing within
    :data:`COVER_RADIUS` of every free cell's centre, not just seeing it.  Public state for
    inspection: :attr:`grid` (the map), :attr:`covered` and :attr:`goal_cell` (None until the
    goal is found).
    """

    def __init__(self, env: dm_env.Environment, seed: int = 0):
        """``env`` gives the action set; ``seed`` is unused: the explorer is deterministic."""
        self._to_env = steering.env_action_table(env)
        self.reset()

    def reset(self) -> None:
        """Clears the map and the goal: each episode is explored afresh."""
        self.grid = OccupancyGrid()
        self.covered = np.zeros_like(self.grid.visited)
        self.goal_cell: Cell | None = None
        self._last_pose = None
        self._last_action = -1
        self._plan: list[Cell] | None = None

    # ---- goal memory ----
    def _note_goal(self, timestep: dm_env.TimeStep) -> None:
        reward = timestep.reward
        if reward is None or reward < GOAL_REWARD_THRESHOLD or self._last_pose is None:
            return
        if self.goal_cell is None:
            (x, y), yaw = self._last_pose
            step = {steering.FORWARD: GEOMETRY.forward_speed,
                    steering.BACKWARD: -GEOMETRY.backward_speed}.get(self._last_action, 0.0)
            step *= GEOMETRY.control_timestep
            self.goal_cell = steering.cell_of((x + step * math.cos(yaw), y + step * math.sin(yaw)))
        self._plan = None  # Teleported: the old plan starts elsewhere.

    # ---- planning ----
    def _plan_valid(self, here: Cell, free: np.ndarray, blocked: np.ndarray,
                    unknown: np.ndarray) -> bool:
        """Whether the current plan still holds: the agent is on it, no wall blocks its rest,
        and (while exploring) its end is still unexplored."""
        plan = self._plan
        if not plan or here not in plan:
            return False
        rest = plan[plan.index(here):]
        if any(blocked[c] for c in rest[1:] if c != self.goal_cell):
            return False
        if self.goal_cell is None:
            end = rest[-1]
            return bool(unknown[end] or (free[end] and not self.covered[end]))
        return True

    def _replan(self, here: Cell, free: np.ndarray, blocked: np.ndarray, unknown: np.ndarray):
        if self.goal_cell is None:
            return bfs_to_frontier(free, unknown, self.covered, here)
        return astar(~blocked, here, self.goal_cell)

    def _explore_action(self, position, yaw: float, rest: list[Cell], unknown: np.ndarray) -> int:
        here = rest[0]
        if not self.covered[here] or len(rest) == 1:
            return steering.steer_to(position, yaw, steering.centre_of(*here))
        action = steering.steer_to(position, yaw, steering.centre_of(*rest[1]))
        if len(rest) == 2 and unknown[rest[1]] and action == steering.FORWARD:
            # Facing the unknown cell and still not seeing it: call it a wall.
            self.grid.wall_votes[rest[1]] += self.grid.free_votes[rest[1]] + 1
            self._plan = None
            return steering.TURN_LEFT
        return action

    def act(self, timestep: dm_env.TimeStep) -> int:
        """Maps the new view, then steps along the exploration or the return plan."""
        obs = timestep.observation
        position, yaw = np.asarray(obs["position"], dtype=float), float(obs["yaw"])
        self._note_goal(timestep)
        self.grid.integrate(position, yaw, obs["depth"])
        here = steering.cell_of(position)
        if math.dist(position, steering.centre_of(*here)) < COVER_RADIUS:
            self.covered[here] = True
            if here == self.goal_cell:  # On the goal's centre without its reward: wrong cell.
                self.goal_cell = self._plan = None
        blocked, free, unknown = self.grid.occupied(), self.grid.free(), self.grid.unknown()
        if not self._plan_valid(here, free, blocked, unknown):
            self._plan = self._replan(here, free, blocked, unknown)
        if self._plan is None:  # Nothing left to explore and no goal: look around.
            action = steering.TURN_LEFT
        else:
            rest = self._plan[self._plan.index(here):]
            if self.goal_cell is None:
                action = self._explore_action(position, yaw, rest, unknown)
            else:
                target = steering.pick_waypoint(free & ~blocked, position, rest)
                action = steering.steer_to(position, yaw, target)
        self._last_pose, self._last_action = ((position[0], position[1]), yaw), action
        return self._to_env[action]
