"""The wall follower: the left-hand rule, from the depth image alone.

It reads two rows of ``depth`` (no pose, no maze, no goal position) and turns each into points
in its own horizontal frame (``forward``, ``left``):

* the *middle row* looks level and sees walls at every distance -- but also the goal's sphere,
  which floats at eye height;
* the *upper row* (:func:`upper_row`) looks up at ~26 degrees, so it sees walls only within
  ~1.2 m and passes over the goal's sphere until the goal is reached.

Cues:

* **compass** (both rows) -- every wall face of a text maze runs along one of the two grid
  axes, so the directions of the wall segments seen give the heading modulo 90 degrees
  (:func:`grid_heading`); points are then rotated into this *grid-aligned* frame;
* **front** (upper row) -- the nearest wall in the strip the body would sweep along the axis;
* **side opening** (upper row) -- the box ahead on the hand side, where a side corridor's
  mouth shows, is seen through with no wall in it; the middle row then finds the mouth's far
  edge, hence how far on its middle lies;
* **centre line** (upper row) -- the side walls' lateral positions.

The rule, in order: if the front is blocked, turn away from the hand until the way ahead is
clear and the heading lies along a grid axis; if a side opening shows on the hand side, walk on
to its middle, turn 90 degrees into it and walk in; otherwise walk forward, steering at a point
1 m ahead on the corridor's centre line (pure pursuit, which keeps the heading along the grid
and the body off the walls).  A hand rule circles forever around a free-standing block of
walls, and the paper's mazes have loops, so the agent switches hands at random moments (on
average every 150 steps; the generator is seeded by ``seed``).
"""

from __future__ import annotations

import math

import dm_env
import numpy as np

from mjnav.agents import steering
from mjnav.world.geometry import GEOMETRY

MAX_RANGE = 6.0  # Metres: middle-row depth beyond this says nothing.
BODY_HALF_WIDTH = GEOMETRY.agent_radius + 0.06  # Half-width of the strip checked ahead.
FRONT_BLOCKED = 0.6  # Metres: turn away when the nearest wall in the strip ahead is closer.
FRONT_CLEAR = 1.0  # Metres: a turn away ends once this much is clear (and the heading aligned).
ALIGNED = math.radians(12.0)  # The heading counts as along a grid axis within this.
# The box ahead on the hand side, (forward, sideways) ranges in metres in the grid-aligned
# frame, where the mouth of a side corridor shows while the agent walks down a corridor.
SIDE_BOX = ((0.55, 0.95), (0.25, 1.0))
STEP_LENGTH = GEOMETRY.forward_speed * GEOMETRY.control_timestep * 0.95  # Metres per forward step.
SWITCH_PROB = 1 / 150  # Chance per step of switching hands (every 150 steps on average).
COOLDOWN_STEPS = 6  # Steps after turning into an opening before another may be taken.
_FREE_SAMPLES = np.arange(0.05, 1.6, 0.1)  # Metres along each ray for the seen-through test.


def floor_points(depth: np.ndarray, row: int) -> tuple[np.ndarray, np.ndarray]:
    """``(forward, left)`` metres of the hits of depth row ``row`` in the agent's frame.

    The camera has a 90 degree field of view both ways, so column ``j`` of ``W`` looks along
    ``tan = 1 - 2 (j + 0.5) / W`` to the left; ``depth`` is the distance along the optical axis,
    i.e. the hit's ``forward`` coordinate.
    """
    width = depth.shape[1]
    left_tan = 1.0 - 2.0 * (np.arange(width) + 0.5) / width
    forward = depth[row].astype(float)
    return forward, forward * left_tan


def upper_row(height: int) -> int:
    """The depth row that looks up at about 26 degrees (``tan = 1/2``).

    Its rays climb ~0.5 m per metre ahead from the 0.4 m eye, so they hit the 1 m walls within
    ~1.2 m and pass over the goal's sphere (top at 0.57 m) until the agent is within the goal's
    radius: the row for near walls that the goal does not hide.
    """
    return int(round(height / 4 - 0.5))


def upper_wall_reach(height: int) -> float:
    """Forward metres within which the :func:`upper_row` hits walls rather than the sky."""
    up_tan = 1.0 - 2.0 * (upper_row(height) + 0.5) / height
    return (GEOMETRY.wall_height - GEOMETRY.eye_height) / up_tan


def grid_heading(rows) -> float:
    """The angle (rad, CCW, in [-pi/4, pi/4)) from the agent's heading to the nearest grid axis.

    ``rows`` holds ``(forward, left, ok)`` arrays per depth row.  Segments between neighbouring
    columns' hits that lie on one surface (both ``ok``, under 0.2 m apart) vote with their
    length for ``exp(4 i angle)``; wall faces along either axis agree.  0 with no votes.
    """
    z = 0j
    for forward, left, ok in rows:
        df, dl = np.diff(forward), np.diff(left)
        length = np.hypot(df, dl)
        use = ok[1:] & ok[:-1] & (length < 0.2)
        z += np.sum(length[use] * np.exp(4j * np.arctan2(dl[use], df[use])))
    return float(np.angle(z) / 4) if abs(z) > 1e-9 else 0.0


def _rotate(forward, left, c: float, s: float):
    """Agent-frame points into the grid-aligned frame (rotated by the heading offset)."""
    return forward * c + left * s, -forward * s + left * c


class WallFollowerAgent:
    """Follows the left-hand wall using only the depth image (see the module docstring).

    State: :attr:`hand` (+1 left, -1 right), :attr:`mode` (``"walk"``, ``"to_mouth"`` walking
    on to a side opening's middle, ``"turn_in"`` turning into it, ``"turn_away"`` turning from
    a blocked front) with its counters, and :attr:`rule`, the rule behind the last action.
    """

    def __init__(self, env: dm_env.Environment, seed: int = 0, switch_prob: float = SWITCH_PROB):
        """``env`` gives the action set; ``seed`` seeds the moments of the hand switches, which
        happen with probability ``switch_prob`` per step (0: a pure left-hand rule)."""
        self._to_env = steering.env_action_table(env)
        self._rng = np.random.default_rng(seed)
        self._switch_prob = switch_prob
        self.reset()

    def reset(self) -> None:
        """Starts the episode on the left hand, walking."""
        self.hand = 1
        self.mode = "walk"
        self.rule = ""
        self._to_go = 0.0  # "to_mouth": metres left to walk before turning in.
        self._turns = 0  # "turn_in": turn steps taken.
        self._cooldown = 0  # Steps before another opening may be taken.
        self._steps = 0

    def _turn(self, side: int) -> int:
        """The action turning toward ``side`` (+1 the hand side, -1 away from it)."""
        return steering.TURN_LEFT if side * self.hand > 0 else steering.TURN_RIGHT

    def _chose(self, rule: str, action: int) -> int:
        self.rule = rule
        return self._to_env[action]

    def act(self, timestep: dm_env.TimeStep) -> int:
        """The next action of the hand rule for this depth image."""
        self._steps += 1
        if self._rng.random() < self._switch_prob:
            self.hand, self.mode = -self.hand, "walk"
        self._cooldown = max(0, self._cooldown - 1)
        depth = timestep.observation["depth"]
        height = depth.shape[0]
        # Views mirrored for the right hand, so that +left is always the hand side.
        mid_f, mid_l = floor_points(depth, height // 2)
        mid_l = mid_l * self.hand
        mid_ok = np.hypot(mid_f, mid_l) < MAX_RANGE
        up_f, up_l = floor_points(depth, upper_row(height))
        up_l = up_l * self.hand
        up_ok = up_f < 0.95 * upper_wall_reach(height)
        heading = grid_heading([(mid_f, mid_l, mid_ok), (up_f, up_l, up_ok)])
        c, s = math.cos(heading), math.sin(heading)
        mid_fa, mid_la = _rotate(mid_f, mid_l, c, s)
        up_fa, up_la = _rotate(up_f, up_l, c, s)
        aligned = abs(heading) < ALIGNED
        strip = up_ok & (np.abs(up_la) < BODY_HALF_WIDTH)
        front = float(up_fa[strip].min()) if strip.any() else MAX_RANGE

        if self.mode == "turn_away":  # Turning from a blocked front until clear and aligned.
            if front >= FRONT_CLEAR and aligned:
                self.mode = "walk"
            else:
                return self._chose("blocked", self._turn(-1))
        if self.mode == "turn_in":  # Four turn steps into the opening, then align.
            if self._turns < 4 or not aligned:
                self._turns += 1
                side = 1 if self._turns <= 4 or heading > 0 else -1
                return self._chose("opening", self._turn(side))
            self.mode, self._cooldown = "walk", COOLDOWN_STEPS
        if self.mode == "walk" and not self._cooldown:
            mouth = self._side_opening(up_f, up_l, up_ok, c, s, mid_fa, mid_la, mid_ok)
            if mouth is not None:
                self.mode, self._to_go = "to_mouth", mouth
        if front < FRONT_BLOCKED and self.mode != "to_mouth":
            self.mode = "turn_away"
            return self._chose("blocked", self._turn(-1))
        # Turn in at the opening's middle, or early where a wall ahead stops the walk.
        if self.mode == "to_mouth" and (self._to_go <= 0.5 * STEP_LENGTH or front < FRONT_BLOCKED):
            self.mode, self._turns = "turn_in", 1
            return self._chose("opening", self._turn(1))
        action = self._corridor_action(heading, up_fa, up_la, up_ok)
        if self.mode == "to_mouth" and action == steering.FORWARD:
            self._to_go -= STEP_LENGTH
        return self._chose(self.mode, action)

    def _corridor_action(self, heading: float, fa, la, ok) -> int:
        """Forward, or a turn toward a point 1 m ahead on the corridor's centre line."""
        error = heading + math.atan2(self._centre_offset(fa, la, ok), 1.0)
        if abs(error) > ALIGNED:
            return self._turn(1 if error > 0 else -1)
        return steering.FORWARD

    @staticmethod
    def _side_opening(up_f, up_l, up_ok, c, s, mid_fa, mid_la, mid_ok) -> float | None:
        """Metres ahead to the middle of a side opening on the hand side, or None if none shows.

        The opening shows when no upper-row wall lies in :data:`SIDE_BOX` and some upper-row
        ray's free stretch crosses it.  Its far edge is the nearest middle-row wall beyond.
        """
        (f0, f1), (l0, l1) = SIDE_BOX
        fa, la = _rotate(up_f, up_l, c, s)
        if (up_ok & (fa >= f0) & (fa <= f1) & (la >= l0) & (la <= l1)).any():
            return None
        ranges = np.hypot(up_f, up_l)
        frac = _FREE_SAMPLES[None, :] / ranges[:, None]  # Sample positions as fractions of rays.
        seen = frac < 1.0 - 0.05 / ranges[:, None]
        pfa, pla = _rotate(up_f[:, None] * frac, up_l[:, None] * frac, c, s)
        if not (seen & (pfa >= f0) & (pfa <= f1) & (pla >= l0) & (pla <= l1)).any():
            return None
        beyond = mid_ok & (mid_fa > f1) & (mid_fa < 2.5) & (mid_la >= l0) & (mid_la <= l1)
        far = float(mid_fa[beyond].min()) if beyond.any() else f1 + 0.5 * GEOMETRY.cell_size
        return far - 0.5 * GEOMETRY.cell_size

    @staticmethod
    def _centre_offset(fa, la, ok) -> float:
        """Offset (m, toward the hand side) of the corridor's centre line, from the side walls.

        Side-wall points are those on a face along the forward axis: their neighbours' points
        differ mostly in ``forward``.
        """
        dfa, dla = np.diff(fa), np.diff(la)
        along = ok[1:] & ok[:-1] & (np.abs(dla) < 0.3 * np.abs(dfa)) & (np.abs(dfa) < 0.2)
        side = np.zeros_like(ok)
        side[1:] |= along
        side[:-1] |= along
        side &= fa > 0.3
        hand_side, other_side = la[side & (la > 0.1) & (la < 1.0)], la[side & (la < -0.1) & (la > -1.0)]
        half = 0.5 * GEOMETRY.cell_size
        if hand_side.size and other_side.size:
            return 0.5 * (hand_side.min() + other_side.max())
        if hand_side.size:
            return hand_side.min() - half
        if other_side.size:
            return other_side.max() + half
        return 0.0
