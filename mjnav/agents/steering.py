"""Waypoint steering shared by the map-based baselines (oracle and explorer).

The baselines plan on a grid of 1 m cells and drive with the paper's four actions.  Two pieces:

* :func:`steer_to` -- turn toward a target point while the heading error exceeds a little more
  than half a turn step (22.5 degrees), otherwise step forward;
* :func:`pick_waypoint` -- among the next few cells of a planned path, the farthest whose centre
  the agent can drive to in a straight line without brushing a wall (:func:`segment_clear`),
  so the agent cuts across open areas and never drives into a corner.

Grids here are world-aligned boolean arrays ``open_xy[ix, iy]``, True where cell
``(floor(x), floor(y))`` may be driven through; anything outside the array counts as blocked.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from mjnav.world.geometry import GEOMETRY

FORWARD, BACKWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2, 3  # The paper4 action set.
PAPER4 = ("forward", "backward", "turn_left", "turn_right")  # Their names, in that order.

# Turning is done when the heading error is within half a turn step; a little more than half
# keeps the servo's overshoot (a few degrees of spill into the next step) from causing chatter.
TURN_TOLERANCE = math.radians(12.0)
# How far a straight drive must stay from walls: the agent's radius plus a margin.
CLEARANCE = GEOMETRY.agent_radius + 0.06
# Samples of a drive segment are this far apart (less than twice the clearance, so no wall
# corner slips between two samples' checks).
_SAMPLE_SPACING = 0.15
# The first part of a segment, within this distance of the agent, is not checked: an agent that
# already brushes a wall must still be able to drive away from it.
_START_SKIP = 0.12


def env_action_table(env) -> tuple[int, ...]:
    """``env``'s action index of each paper4 action, indexed by FORWARD .. TURN_RIGHT.

    The baselines decide in paper4 terms whatever action set the task uses; mirowski8 has the
    same four actions at other indices (strafing sits at 2 and 3).
    """
    names = tuple(env.task.action_names)
    missing = [name for name in PAPER4 if name not in names]
    if missing:
        raise ValueError(f"the baselines need the actions {', '.join(PAPER4)}; this task's "
                         f"action set has no {', '.join(missing)}")
    return tuple(names.index(name) for name in PAPER4)


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def heading_error(position: Sequence[float], yaw: float, target_xy: Sequence[float]) -> float:
    """Signed angle (rad, CCW positive) from the agent's heading to the bearing of ``target_xy``."""
    bearing = math.atan2(target_xy[1] - position[1], target_xy[0] - position[0])
    return wrap_angle(bearing - yaw)


def steer_to(position: Sequence[float], yaw: float, target_xy: Sequence[float],
             tolerance: float = TURN_TOLERANCE) -> int:
    """The paper4 action that drives the agent at ``position`` facing ``yaw`` toward ``target_xy``.

    Turns left or right while the heading error exceeds ``tolerance``, otherwise moves forward.
    """
    error = heading_error(position, yaw, target_xy)
    if error > tolerance:
        return TURN_LEFT
    if error < -tolerance:
        return TURN_RIGHT
    return FORWARD


def cell_of(xy: Sequence[float]) -> tuple[int, int]:
    """The world-aligned grid index ``(floor(x), floor(y))`` of a point, for 1 m cells."""
    s = GEOMETRY.cell_size
    return int(math.floor(xy[0] / s)), int(math.floor(xy[1] / s))


def centre_of(ix: int, iy: int) -> tuple[float, float]:
    """World (x, y) of the centre of world-aligned grid cell ``(ix, iy)``."""
    s = GEOMETRY.cell_size
    return (ix + 0.5) * s, (iy + 0.5) * s


def segment_clear(open_xy: np.ndarray, start: Sequence[float], end: Sequence[float],
                  clearance: float = CLEARANCE) -> bool:
    """Whether a disc of radius ``clearance`` can slide from ``start`` to ``end`` in open cells.

    Checks the four corners of a ``2 * clearance`` square around points sampled along the
    segment (the square holds the disc, and a 1 m cell touching the square holds one of its
    corners).  The first few centimetres next to ``start`` are skipped.
    """
    start = np.asarray(start, dtype=float)
    delta = np.asarray(end, dtype=float) - start
    length = float(np.hypot(*delta))
    if length <= _START_SKIP:
        return True
    n = int(math.ceil((length - _START_SKIP) / _SAMPLE_SPACING)) + 1
    t = np.linspace(_START_SKIP / length, 1.0, n)
    points = start + t[:, None] * delta  # (n, 2)
    offsets = np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]], dtype=float) * clearance
    corners = (points[:, None, :] + offsets[None]).reshape(-1, 2) / GEOMETRY.cell_size
    idx = np.floor(corners).astype(np.int64)
    w, h = open_xy.shape
    inside = (idx[:, 0] >= 0) & (idx[:, 0] < w) & (idx[:, 1] >= 0) & (idx[:, 1] < h)
    if not inside.all():
        return False
    return bool(open_xy[idx[:, 0], idx[:, 1]].all())


def pick_waypoint(open_xy: np.ndarray, position: Sequence[float],
                  path: Sequence[tuple[int, int]], lookahead: int = 8) -> tuple[float, float]:
    """The point to steer at next while following ``path`` (world-aligned cells, agent's first).

    The farthest of the next ``lookahead`` path cells whose centre is reachable in a clear
    straight line; failing that, the centre of the agent's own cell when it is off-centre (to
    back away from a corner it brushes), else the centre of the next path cell.
    """
    if len(path) == 1:
        return centre_of(*path[0])
    for k in range(min(lookahead, len(path) - 1), 0, -1):
        target = centre_of(*path[k])
        if segment_clear(open_xy, position, target):
            return target
    here = centre_of(*path[0])
    if math.hypot(here[0] - position[0], here[1] - position[1]) > 0.2:
        return here
    return centre_of(*path[1])
