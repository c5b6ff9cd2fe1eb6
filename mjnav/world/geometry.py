"""The one place where the simulator's physical proportions live.

DeepMind Lab text mazes use 100 units per cell, a player of radius 16 units with its eye about a
third of the way up a wall of 100 units, and move at a speed where a corridor cell takes a few
frames.  We keep those proportions in metres (1 unit = 1 cm) so that 1200-step episodes have the
time scale of the paper:

* forward speed 2.2 m/s over a control step of 0.08 s is 0.176 m per step, so one 1 m corridor
  cell takes about 5.7 steps;
* yaw rate 4.9 rad/s over 0.08 s is 22.5 degrees per step, so a 90 degree turn takes 4 steps
  (a corridor turn costs about as much as a cell of corridor).

The agent is a sphere on planar slide-x / slide-y / hinge-z joints driven by velocity servos, so
walls stop it through real MuJoCo contacts.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Geometry:
    """Physical proportions of the maze and the agent, in metres, seconds and radians."""

    cell_size: float = 1.0  # DeepMind Lab: 100 units per maze cell.
    wall_height: float = 1.0  # DeepMind Lab walls are one cell high.
    agent_radius: float = 0.16  # DeepMind Lab player radius, 16 units.
    eye_height: float = 0.4  # Camera height above the floor.
    camera_fovy: float = 90.0  # DeepMind Lab's default field of view (square images).
    physics_timestep: float = 0.01  # Seconds per MuJoCo step (2x below the contact time constant).
    n_sub_steps: int = 8  # Physics steps per control step: 0.08 s per agent step.
    forward_speed: float = 2.2  # m/s: ~5.7 steps per corridor cell.
    backward_speed: float = 1.1  # m/s: moving backwards is slower, as in DeepMind Lab.
    strafe_speed: float = 1.5  # m/s, for the 8-action set.
    turn_speed: float = 4.9087385  # rad/s: 22.5 degrees per step, 4 steps per 90 degrees.
    goal_radius: float = 0.35  # The goal counts as reached within this distance of its centre.
    apple_radius: float = 0.3  # An apple is collected within this distance of its centre.
    wall_touch_margin: float = 0.01  # Contacts within this gap of a wall count as touching.

    @property
    def control_timestep(self) -> float:
        """Seconds per agent step."""
        return self.physics_timestep * self.n_sub_steps


GEOMETRY = Geometry()
