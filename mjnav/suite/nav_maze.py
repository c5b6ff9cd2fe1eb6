"""Domain ``nav_maze``: the paper's five navigation stages on DeepMind Lab text mazes.

Rules (Dhiman et al. 2018, after Mirowski et al. 2017):

* +10 on reaching the goal, after which the agent respawns (static spawn: the map's ``P``;
  random spawn: a random reachable cell that is not the goal) and keeps going;
* +1 per apple, each collected once per episode; apples sit on ``floor(apple_prob x candidates
  + 0.5)`` of the map's ``A`` cells, drawn per episode;
* -0.2 on every step the agent touches a wall, detected from MuJoCo contacts;
* 1200 agent steps per episode (a time limit: the last step has discount 1).

The stage names say what is static and what is drawn per episode: the goal (the map's ``G`` or a
random reachable cell), the spawn (``P`` or random) and the map (one map, or a new one from
``train_map_ids`` each episode).  The spawn heading is drawn at random on every (re)spawn.
Goals and apples are checked once per control step.

Observations: ``rgb`` and ``depth`` from the egocentric camera, ``prev_action`` (-1 at the first
step), ``prev_reward`` and egocentric ``velocity`` (forward, leftward, yaw rate).  ``position``,
``yaw`` and ``goal_position`` are privileged: for labels, metrics and baselines, not for a policy.
``privileged_observations`` adds two more privileged views, both off by default:

* ``layout``: the maze as a (rows, cols) uint8 grid indexed like the text, ``[row, col]`` with
  row 0 at the top: :data:`LAYOUT_FLOOR` 0, :data:`LAYOUT_WALL` 1, :data:`LAYOUT_GOAL` 2 (this
  episode's goal), :data:`LAYOUT_APPLE` 3 (an apple not yet eaten), :data:`LAYOUT_AGENT` 4 (the
  agent's cell, drawn over whatever lies there);
* ``top_down``: a (``top_down_size``, ``top_down_size``, 3) uint8 view from the top camera, the
  frame of :meth:`NavMaze.render_top_down` (walls, goal, apples and the agent).

The control rate is 0.08 s per agent step (``GEOMETRY.n_sub_steps`` physics steps of 0.01 s);
``control_timestep`` changes it, keeping the speeds in m/s and rad/s, so a step moves and turns
further or less far.
"""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
from dm_env import specs

from mjnav._gl import backend_failed, require_backend

require_backend()  # dm_control reads MUJOCO_GL when imported; a bad value is named here first.
try:  # dm_control opens a headless display when imported ("Cannot initialize ... EGL display").
    from dm_control import mujoco as dm_mujoco
    from dm_control.mujoco import wrapper
    from dm_control.rl import control
    from dm_control.suite import base
except ModuleNotFoundError:
    raise
except ImportError as exc:
    raise backend_failed(exc) from exc

from mjnav.world import maps, mjcf, textures
from mjnav.checks import check_int
from mjnav.world.geometry import GEOMETRY
from mjnav.world.maze import Cell, Maze
from mjnav.world.render import Renderer

DEFAULT_MAP_SET = "09x09-training"
DEFAULT_MAP_ID = 127  # The first of the paper's ten static-map maps.
TOP_DOWN_SIZE = 256  # Default side of top-down frames for videos.
TOP_DOWN_OBSERVATION_SIZE = 64  # Default side of the privileged ``top_down`` observation.
MIN_IMAGE_SIZE, MAX_IMAGE_SIZE = 8, 1024
MAX_CONTROL_TIMESTEP = 1.0  # Seconds; at 2.2 m/s a step of 1 s already crosses two cells.

# Cell codes of the privileged ``layout`` observation.
LAYOUT_FLOOR, LAYOUT_WALL, LAYOUT_GOAL, LAYOUT_APPLE, LAYOUT_AGENT = range(5)
PRIVILEGED_OBSERVATIONS = ("layout", "top_down")
# The keyword arguments of dm_control's control.Environment that environment_kwargs may set.
ENVIRONMENT_KWARGS = tuple(sorted(set(inspect.signature(control.Environment.__init__).parameters)
                                  - {"self", "physics", "task"}))

GOAL_REWARD = 10.0
APPLE_REWARD = 1.0
WALL_PENALTY = -0.2

# Each action is (forward, leftward, yaw) in units of the geometry's speeds.
ACTION_SETS = {
    # The paper's four actions (DeepMind Lab's discretised set without strafing or looking up).
    "paper4": {
        "forward": (1.0, 0.0, 0.0),
        "backward": (-1.0, 0.0, 0.0),
        "turn_left": (0.0, 0.0, 1.0),
        "turn_right": (0.0, 0.0, -1.0),
    },
    # The 8 actions of Mirowski et al. 2017: strafing and turning while moving forward added.
    "mirowski8": {
        "forward": (1.0, 0.0, 0.0),
        "backward": (-1.0, 0.0, 0.0),
        "strafe_left": (0.0, 1.0, 0.0),
        "strafe_right": (0.0, -1.0, 0.0),
        "turn_left": (0.0, 0.0, 1.0),
        "turn_right": (0.0, 0.0, -1.0),
        "forward_turn_left": (1.0, 0.0, 1.0),
        "forward_turn_right": (1.0, 0.0, -1.0),
    },
}


@dataclasses.dataclass(frozen=True)
class Stage:
    """Which of goal, spawn and map stay fixed across episodes."""

    static_goal: bool
    static_spawn: bool
    static_map: bool


STAGES = {
    "static_goal_static_spawn_static_map": Stage(True, True, True),
    "static_goal_random_spawn_static_map": Stage(True, False, True),
    "random_goal_static_spawn_static_map": Stage(False, True, True),
    "random_goal_random_spawn_static_map": Stage(False, False, True),
    "random_goal_random_spawn_random_map": Stage(False, False, False),
}


def action_spec(num_actions: int) -> specs.DiscreteArray:
    """The action spec of a task with ``num_actions`` discrete actions."""
    return specs.DiscreteArray(num_actions, dtype=np.int32, name="action")


def observation_spec(image_size: int, num_actions: int, maze_shape: tuple[int, int],
                     privileged_observations: tuple[str, ...], top_down_size: int) -> dict[str, specs.Array]:
    """The observation specs of a task with these settings (what its environment reports)."""
    n = image_size
    out = {
        "rgb": specs.BoundedArray((n, n, 3), np.uint8, 0, 255, name="rgb"),
        "depth": specs.Array((n, n), np.float32, name="depth"),
        "prev_action": specs.BoundedArray((), np.int32, -1, num_actions - 1, name="prev_action"),
        "prev_reward": specs.Array((), np.float32, name="prev_reward"),
        "velocity": specs.Array((3,), np.float32, name="velocity"),
        "position": specs.Array((2,), np.float32, name="position"),
        "yaw": specs.Array((), np.float32, name="yaw"),
        "goal_position": specs.Array((2,), np.float32, name="goal_position"),
    }
    if "layout" in privileged_observations:
        out["layout"] = specs.BoundedArray(maze_shape, np.uint8, LAYOUT_FLOOR, LAYOUT_AGENT, name="layout")
    if "top_down" in privileged_observations:
        out["top_down"] = specs.BoundedArray((top_down_size, top_down_size, 3), np.uint8, 0, 255,
                                             name="top_down")
    return out


@dataclasses.dataclass(frozen=True)
class StepEvents:
    """What happened during one agent step, for the metrics.

    ``distance`` is the path length walked in the step in metres, before any respawn teleport;
    ``respawn_position`` is where the agent was put after reaching the goal (None otherwise).
    """

    goal: bool = False
    apples: int = 0
    wall: bool = False
    distance: float = 0.0
    respawn_position: tuple[float, float] | None = None


class Physics(dm_mujoco.Physics):
    """Physics of a nav_maze model with the agent's derived quantities."""

    @classmethod
    def from_maze_model(cls, maze_model: mjcf.MazeModel) -> "Physics":
        """The physics of a compiled maze model (one per environment: it owns the model's data)."""
        return cls.from_model(wrapper.MjModel(maze_model.model))

    def agent_xy(self) -> np.ndarray:
        """World (x, y) of the agent in metres."""
        return self.data.qpos[:2].copy()

    def agent_yaw(self) -> float:
        """Heading of the agent in radians, counter-clockwise from +x, wrapped to [-pi, pi)."""
        return float((self.data.qpos[2] + np.pi) % (2 * np.pi) - np.pi)

    def egocentric_velocity(self) -> np.ndarray:
        """(forward m/s, leftward m/s, yaw rate rad/s) in the agent's frame."""
        vx, vy, wz = self.data.qvel[:3]
        c, s = np.cos(self.data.qpos[2]), np.sin(self.data.qpos[2])
        return np.array([c * vx + s * vy, -s * vx + c * vy, wz])

    def touching_wall(self) -> bool:
        """Whether the agent touches a wall: only agent-wall pairs can collide in this model."""
        return self.data.ncon > 0

    def place_agent(self, xy: tuple[float, float], yaw: float) -> None:
        """Teleports the agent to ``xy`` facing ``yaw``, at rest."""
        self.data.qpos[:3] = (xy[0], xy[1], yaw)
        self.data.qvel[:3] = 0.0
        self.forward()


class NavMaze(base.Task):
    """A navigation stage on a text maze: find the goal, respawn, find it again."""

    def __init__(self, stage: Stage, maze_model: mjcf.MazeModel, renderer: Renderer, first_maze: Maze,
                 map_set: str | None, map_ids: list[int], action_set: str, apple_prob: float,
                 random_textures: bool, image_size: int, episode_steps: int,
                 goal_cell: Cell | None, spawn_cell: Cell | None,
                 privileged_observations: tuple[str, ...], top_down_size: int, random=None):
        """Use :meth:`mjnav.suite.TaskSpec.load`, which validates the arguments first.

        ``map_set`` is None for a hand-made maze; then ``map_ids`` is empty and ``map_id`` None.
        """
        super().__init__(random=random)
        self.stage = stage
        self.map_set = map_set
        self.map_ids = map_ids
        # The map of the current episode: the one map of a static-map stage, the draw of the
        # random-map stage (updated by each reset), None for a hand-made maze.
        self.map_id: int | None = map_ids[0] if map_ids else None
        self.privileged_observations = privileged_observations
        self._top_down_size = top_down_size
        self.action_names = tuple(ACTION_SETS[action_set])
        self._action_table = np.array(list(ACTION_SETS[action_set].values()))
        self._speeds = np.array([GEOMETRY.forward_speed, GEOMETRY.strafe_speed, GEOMETRY.turn_speed])
        self._maze_model = maze_model
        self._renderer = renderer
        self._apple_prob = apple_prob
        self._random_textures = random_textures
        self._image_size = image_size
        self.episode_steps = episode_steps
        self._goal_cell_override = goal_cell
        self._spawn_cell_override = spawn_cell
        self.maze: Maze = first_maze
        self.goal_cell: Cell = (0, 0)
        self.spawn_cell: Cell = (0, 0)
        self.last_events = StepEvents()

    # ---- episode set-up ----
    def initialize_episode(self, physics: Physics) -> None:
        """Draws this episode's map, goal, spawn, apples and wall textures, and spawns the agent."""
        rng = self.random
        if not self.stage.static_map:
            self.map_id = self.map_ids[rng.randint(len(self.map_ids))]
            self.maze = maps.load(self.map_set, self.map_id)
        maze = self.maze
        mjcf.place_maze(self._maze_model, maze, self._region_textures(maze))
        static_spawn = self._spawn_cell_override or maze.spawn_cells[0]
        if self.stage.static_goal:
            self.goal_cell = self._goal_cell_override or maze.goal_cells[0]
        else:
            exclude = {static_spawn} if self.stage.static_spawn else set()
            self.goal_cell = self._draw_cell(maze.reachable_cells, exclude)
        self.spawn_cell = static_spawn
        candidates = [c for c in maze.apple_cells if c not in (self.goal_cell, static_spawn)]
        n_apples = min(int(np.floor(self._apple_prob * len(candidates) + 0.5)),
                       len(self._maze_model.apple_geoms))
        chosen = rng.choice(len(candidates), size=n_apples, replace=False) if n_apples else []
        self._apple_cells = [candidates[i] for i in chosen]
        self._apple_xy = np.array([maze.cell_center(*cell) for cell in self._apple_cells]).reshape(-1, 2)
        self._apple_active = np.ones(len(self._apple_xy), dtype=bool)
        self._goal_xy = np.array(maze.cell_center(*self.goal_cell))
        mjcf.place_goal_and_apples(self._maze_model, tuple(self._goal_xy), list(map(tuple, self._apple_xy)))
        self._spawn(physics)
        self._prev_action = -1
        self._prev_reward = 0.0
        self._step_reward = 0.0
        self._steps = 0
        self.last_events = StepEvents()

    def _region_textures(self, maze: Maze) -> dict[str, int]:
        letters = sorted(set(maze.variations) - {"\n"})
        if self._random_textures:
            drawn = self.random.randint(textures.POOL_SIZE, size=len(letters))
            return dict(zip(letters, drawn.tolist()))
        return {ch: (ord(ch) * 7) % textures.POOL_SIZE for ch in letters}

    def _draw_cell(self, cells: tuple[Cell, ...], exclude: set[Cell]) -> Cell:
        options = [c for c in cells if c not in exclude]
        return options[self.random.randint(len(options))]

    def _spawn(self, physics: Physics) -> tuple[float, float]:
        if not self.stage.static_spawn:
            self.spawn_cell = self._draw_cell(self.maze.reachable_cells, {self.goal_cell})
        xy = self.maze.cell_center(*self.spawn_cell)
        physics.place_agent(xy, self.random.uniform(-np.pi, np.pi))
        return xy

    # ---- specs ----
    def action_spec(self, physics: Physics) -> specs.DiscreteArray:
        """One discrete action per step; see :data:`ACTION_SETS` for their meanings."""
        return action_spec(len(self.action_names))

    def observation_spec(self, physics: Physics) -> dict[str, specs.Array]:
        """Specs of the observation dict; see the module docstring for what is privileged."""
        return observation_spec(self._image_size, len(self.action_names), self._maze_model.shape,
                                self.privileged_observations, self._top_down_size)

    # ---- stepping ----
    def before_step(self, action, physics: Physics) -> None:
        """Checks the action and sets the velocity servos' targets for it."""
        index = self._checked_action(action)
        self._prev_action = index
        self._xy_before = physics.agent_xy()
        ctrl = self._action_table[index] * self._speeds
        if ctrl[0] < 0:
            ctrl[0] *= GEOMETRY.backward_speed / GEOMETRY.forward_speed
        physics.set_control(ctrl)

    def _checked_action(self, action) -> int:
        a = np.asarray(action)
        n = len(self.action_names)
        if a.shape != () or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"action must be one integer in [0, {n}), got {action!r}")
        if not 0 <= int(a) < n:
            raise ValueError(f"action {int(a)} is out of range; allowed 0..{n - 1} "
                             f"({', '.join(self.action_names)})")
        return int(a)

    def after_step(self, physics: Physics) -> None:
        """Collects apples, detects wall contact and the goal, and respawns after a goal."""
        xy = physics.agent_xy()
        distance = float(np.hypot(*(xy - self._xy_before)))
        wall = physics.touching_wall()
        apples = 0
        if len(self._apple_xy):
            hit = self._apple_active & (np.hypot(*(self._apple_xy - xy).T) < GEOMETRY.apple_radius)
            for i in np.flatnonzero(hit):
                mjcf.hide_apple(self._maze_model, i)
            self._apple_active &= ~hit
            apples = int(hit.sum())
        goal = bool(np.hypot(*(self._goal_xy - xy)) < GEOMETRY.goal_radius)
        respawn = self._spawn(physics) if goal else None
        self._step_reward = GOAL_REWARD * goal + APPLE_REWARD * apples + WALL_PENALTY * wall
        self._prev_reward = self._step_reward
        self._steps += 1
        self.last_events = StepEvents(goal, apples, wall, distance, respawn)

    def get_reward(self, physics: Physics) -> float:
        """The reward of the last step: +10 goal, +1 per apple, -0.2 touching a wall."""
        return self._step_reward

    def get_termination(self, physics: Physics):
        """Ends the episode after ``episode_steps`` steps with discount 1 (a time limit)."""
        return 1.0 if self._steps >= self.episode_steps else None

    def get_observation(self, physics: Physics) -> dict[str, np.ndarray]:
        """Renders the egocentric camera and gathers the vector observations."""
        n = self._image_size
        rgb, depth = self._renderer.render(physics.data.ptr, self._maze_model.eye_camera, n, n)
        return {
            "rgb": rgb,
            "depth": depth,
            "prev_action": np.int32(self._prev_action),
            "prev_reward": np.float32(self._prev_reward),
            "velocity": physics.egocentric_velocity().astype(np.float32),
            "position": physics.agent_xy().astype(np.float32),
            "yaw": np.float32(physics.agent_yaw()),
            "goal_position": self._goal_xy.astype(np.float32),
            **self._privileged_observation(physics),
        }

    def _privileged_observation(self, physics: Physics) -> dict[str, np.ndarray]:
        out = {}
        if "layout" in self.privileged_observations:
            out["layout"] = self.layout(physics)
        if "top_down" in self.privileged_observations:
            out["top_down"] = self.render_top_down(physics, self._top_down_size)
        return out

    def layout(self, physics: Physics) -> np.ndarray:
        """The maze now as a (rows, cols) uint8 grid of the ``LAYOUT_*`` codes (module docstring)."""
        grid = np.where(self.maze.wall_mask, LAYOUT_WALL, LAYOUT_FLOOR).astype(np.uint8)
        for cell, active in zip(self._apple_cells, self._apple_active):
            if active:
                grid[cell] = LAYOUT_APPLE
        grid[self.goal_cell] = LAYOUT_GOAL
        grid[self.maze.cell_at(*physics.agent_xy())] = LAYOUT_AGENT
        return grid

    @property
    def goal_xy(self) -> np.ndarray:
        """World (x, y) of this episode's goal."""
        return self._goal_xy.copy()

    @property
    def apple_positions(self) -> np.ndarray:
        """World (x, y) of the apples not yet collected this episode, shape (n, 2)."""
        return self._apple_xy[self._apple_active].copy()

    def render_top_down(self, physics: Physics, size: int = TOP_DOWN_SIZE) -> np.ndarray:
        """A (size, size, 3) top-down frame of the whole maze with the agent drawn."""
        size = check_int("size", size, MIN_IMAGE_SIZE, MAX_IMAGE_SIZE)
        rgb, _ = self._renderer.render(physics.data.ptr, self._maze_model.top_camera, size, size,
                                       depth=False, show_agent=True)
        return rgb


class Environment(control.Environment):
    """A dm_control environment that also frees its renderer on ``close()``."""

    _closed = False

    def reset(self):
        """Starts an episode (see ``dm_env.Environment``); RuntimeError once closed."""
        self._check_open()
        return super().reset()

    def step(self, action):
        """Steps the episode (see ``dm_env.Environment``); RuntimeError once closed."""
        self._check_open()
        return super().step(action)

    def observation_spec(self):
        """The task's observation specs; with ``flat_observation``, the one flat array's spec.

        dm_control infers a flat spec only for tasks without ``observation_spec``; nav_maze has
        one, so the flat spec is derived here from a value of each spec, flattened as
        ``control.flatten_observation`` flattens the observations.
        """
        spec = self.task.observation_spec(self.physics)
        if not self._flat_observation:
            return spec
        flat = control.flatten_observation({k: s.generate_value() for k, s in spec.items()})
        return {k: specs.Array(v.shape, v.dtype, name=k) for k, v in flat.items()}

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("this nav_maze environment is closed; build a new one with mjnav.suite.load")

    def close(self):
        """Frees the GL context and the physics."""
        if not self._closed:
            self._closed = True
            self.task._renderer.close()
            super().close()
