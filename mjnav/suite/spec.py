"""``TaskSpec``: one frozen description of a nav_maze task, the only home of its defaults.

A spec says *which* task (stage, maps, image size, episode length, apples, textures, actions,
control rate); a seed given to :meth:`TaskSpec.load` says *which episodes*.  The training config,
the presets and the evaluation harness each hold one, so the rules about maps are decided here
once:

* the static-map stages run on one map, ``map_id`` (default :data:`DEFAULT_MAP_ID`), or on a
  hand-made ``maze`` (entity text), which then replaces the map set;
* the random-map stage draws a map per episode from ``train_map_ids`` (default: the whole set);
* :meth:`TaskSpec.on_map` is the same task on one map: ``map_id`` for a static-map stage,
  ``train_map_ids=(id,)`` for the random-map stage (every episode on that map, goal and spawn
  still drawn), unchanged for a hand-made maze.

Every field is checked when a spec is made, so a bad value is named before MuJoCo compiles
anything.  Defaults follow Dhiman et al. 2018 (section 4, after Mirowski et al. 2017): 84x84 RGB,
1200-step episodes, apples on 25% of the candidate cells.

    spec = TaskSpec("random_goal_static_spawn_static_map", map_id=169, apple_prob=0.0)
    env = spec.load(seed=3)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from mjnav.checks import (check_bool, check_choice, check_fields, check_int, check_int_list,
                          check_number, is_int)
from mjnav.suite import nav_maze
from mjnav.suite.nav_maze import (ACTION_SETS, DEFAULT_MAP_ID, DEFAULT_MAP_SET, ENVIRONMENT_KWARGS,
                                  MAX_CONTROL_TIMESTEP, MAX_IMAGE_SIZE, MIN_IMAGE_SIZE,
                                  PRIVILEGED_OBSERVATIONS, STAGES, TOP_DOWN_OBSERVATION_SIZE,
                                  Environment, NavMaze, Physics)
from mjnav.world import maps, mjcf
from mjnav.world.geometry import GEOMETRY
from mjnav.world.maze import Cell, Maze
from mjnav.world.render import Renderer, SharedContext

MAX_EPISODE_STEPS = 10**7


@dataclass(frozen=True)
class TaskSpec:
    """A nav_maze task; see the module docstring for the map rules.

    ``goal_cell`` and ``spawn_cell`` override the map's ``G`` / ``P`` on stages where they are
    static.  ``control_timestep`` is the agent step in seconds, a whole number of 0.01 s physics
    steps (None: 0.08 s).  ``privileged_observations`` adds views from
    :data:`~mjnav.suite.nav_maze.PRIVILEGED_OBSERVATIONS` (``top_down_size`` sets the side of
    ``top_down``).  ``maze_variations`` is a hand-made maze's texture layer (None: derived).
    """

    stage: str = "static_goal_static_spawn_static_map"
    map_set: str = DEFAULT_MAP_SET
    map_id: int | None = None               # Static-map stages; None: DEFAULT_MAP_ID there.
    train_map_ids: tuple[int, ...] | None = None  # Random-map stage; None: the whole map set.
    maze: str | None = None                 # A hand-made maze's entity text (static-map stages).
    maze_variations: str | None = None
    image_size: int = 84                    # Mirowski et al. 2017 and Dhiman et al.: 84x84 RGB.
    episode_steps: int = 1200               # Dhiman et al.: 1200 agent steps per episode.
    apple_prob: float = 0.25                # Dhiman et al.: apples on 25% of the candidate cells.
    random_textures: bool = True            # Wall textures drawn per episode.
    action_set: str = "paper4"              # Dhiman et al.'s four actions.
    goal_cell: Cell | None = None
    spawn_cell: Cell | None = None
    control_timestep: float | None = None
    privileged_observations: tuple[str, ...] = ()
    top_down_size: int | None = None

    def __post_init__(self):
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        stage = STAGES[check_choice("nav_maze task", self.stage, STAGES)]
        if not isinstance(self.map_set, str) or not self.map_set:
            raise ValueError(f"map_set must be a map set name, got {self.map_set!r}")
        if isinstance(self.maze, Maze):
            put("maze_variations", self.maze.variations)
            put("maze", self.maze.entity)
        if stage.static_map:
            if self.train_map_ids is not None:
                raise ValueError(f"train_map_ids applies to the random-map stage only, not {self.stage!r}")
            if self.maze is not None:
                if self.map_id is not None:
                    raise ValueError("map_id and maze are both given; a hand-made maze replaces the map set")
                if not isinstance(self.maze, str):
                    raise ValueError(f"maze must be a Maze or its entity text, got {type(self.maze).__name__}")
                Maze.from_text(self.maze, self.maze_variations)  # MazeError names the problem.
            else:
                map_id = DEFAULT_MAP_ID if self.map_id is None else check_int("map_id", self.map_id, 0)
                put("map_id", maps.check_ids(self.map_set, [map_id])[0])
        else:
            for name in ("map_id", "maze"):
                if getattr(self, name) is not None:
                    raise ValueError(f"{name} applies to the static-map stages only, not "
                                     f"{self.stage!r}; use map_set and train_map_ids")
            if self.train_map_ids is not None:
                ids = maps.check_ids(self.map_set, check_int_list("train_map_ids", self.train_map_ids))
                put("train_map_ids", tuple(ids))
            shapes = {maps.shape(self.map_set, i) for i in self.map_ids}
            if len(shapes) > 1:
                raise ValueError(f"train maps must share one grid shape, got {sorted(shapes)}")
        if self.maze_variations is not None and self.maze is None:
            raise ValueError("maze_variations applies only with a hand-made maze")
        put("image_size", check_int("image_size", self.image_size, MIN_IMAGE_SIZE, MAX_IMAGE_SIZE))
        put("episode_steps", check_int("episode_steps", self.episode_steps, 1, MAX_EPISODE_STEPS))
        put("apple_prob", check_number("apple_prob", self.apple_prob, 0.0, 1.0))
        put("random_textures", check_bool("random_textures", self.random_textures))
        check_choice("action_set", self.action_set, ACTION_SETS)
        if self.control_timestep is not None:
            put("control_timestep", _check_control_timestep(self.control_timestep))
        put("privileged_observations", _check_privileged(self.privileged_observations))
        if self.top_down_size is not None:
            if "top_down" not in self.privileged_observations:
                raise ValueError("top_down_size applies only with 'top_down' in privileged_observations")
            put("top_down_size", check_int("top_down_size", self.top_down_size, MIN_IMAGE_SIZE,
                                           MAX_IMAGE_SIZE))
        self._check_cells(stage)

    def _check_cells(self, stage) -> None:
        for name, static in (("goal_cell", stage.static_goal), ("spawn_cell", stage.static_spawn)):
            if getattr(self, name) is not None and not (static and stage.static_map):
                raise ValueError(f"{name} applies only to stages where it is static on one map, "
                                 f"not {self.stage!r}")
        if self.goal_cell is None and self.spawn_cell is None:
            return
        first = self.first_maze()
        goal = _check_cell("goal_cell", self.goal_cell, first)
        spawn = _check_cell("spawn_cell", self.spawn_cell, first)
        object.__setattr__(self, "goal_cell", goal)
        object.__setattr__(self, "spawn_cell", spawn)
        if goal is not None and goal == (spawn or first.spawn_cells[0]):
            raise ValueError(f"goal_cell={goal} is the spawn cell; pick another cell")
        if spawn is not None and spawn == (goal or first.goal_cells[0]):
            raise ValueError(f"spawn_cell={spawn} is the goal cell (the agent would collect the goal "
                             "on every step); pick another cell")

    # ---- maps ----
    @property
    def static_map(self) -> bool:
        """Whether every episode runs on the same map (stages 1-4)."""
        return STAGES[self.stage].static_map

    @property
    def map_ids(self) -> tuple[int, ...]:
        """The ids episodes run on: ``(map_id,)``, the random-map pool, or ``()`` for a maze."""
        if self.maze is not None:
            return ()
        if self.static_map:
            return (self.map_id,)
        return self.train_map_ids if self.train_map_ids is not None else tuple(maps.ids(self.map_set))

    def first_maze(self) -> Maze:
        """The maze the environment is compiled for (the first of the pool on the random-map stage)."""
        if self.maze is not None:
            return Maze.from_text(self.maze, self.maze_variations)
        return maps.load(self.map_set, self.map_ids[0])

    def on_map(self, map_id: int) -> "TaskSpec":
        """This task with every episode on map ``map_id`` (a hand-made maze: this task unchanged)."""
        return dataclasses.replace(self, **_map_fields(self.stage, (map_id,), self.maze))

    @classmethod
    def on_maps(cls, stage: str, map_ids, **fields) -> "TaskSpec":
        """The task ``stage`` on ``map_ids``: one map for a static-map stage, the pool of the
        random-map stage (one id: every episode on it, as :meth:`on_map` puts it)."""
        check_choice("nav_maze task", stage, STAGES)
        return cls(stage=stage, **_map_fields(stage, tuple(map_ids), fields.get("maze")), **fields)

    def replace(self, **changes) -> "TaskSpec":
        """A copy with ``changes`` applied and checked; unknown field names are refused."""
        check_fields("TaskSpec fields", changes, FIELDS)
        return dataclasses.replace(self, **changes)

    # ---- environments ----
    def observation_spec(self) -> dict:
        """The observation specs of this task's environment, without building it."""
        return nav_maze.observation_spec(self.image_size, len(ACTION_SETS[self.action_set]),
                                         self.first_maze().shape, self.privileged_observations,
                                         self.top_down_size or TOP_DOWN_OBSERVATION_SIZE)

    def action_spec(self):
        """The action spec of this task's environment, without building it."""
        return nav_maze.action_spec(len(ACTION_SETS[self.action_set]))

    def load(self, seed=None, gl_context: SharedContext | None = None,
             environment_kwargs: dict | None = None) -> Environment:
        """Compiles the model and returns the environment; ``seed`` (an int or a RandomState)
        seeds the task's draws.

        ``gl_context`` lets environments stepped by one thread share one GL context, as a
        training worker's batch does.  ``environment_kwargs`` go to
        ``dm_control.rl.control.Environment`` as in dm_control's suite (``time_limit``,
        ``n_sub_steps``, ``control_timestep``, ``flat_observation``, ``legacy_step``),
        overriding mjnav's defaults; setting the control rate both there and in the spec is refused.
        """
        if seed is not None and not isinstance(seed, np.random.RandomState) and (
                not is_int(seed) or seed < 0):
            raise ValueError(f"random must be None, a seed (an int >= 0) or a numpy RandomState, got {seed!r}")
        if gl_context is not None and not isinstance(gl_context, SharedContext):
            raise ValueError(f"gl_context must be a mjnav.world.render.SharedContext, got {type(gl_context).__name__}")
        env_kwargs = _environment_kwargs(environment_kwargs, self.control_timestep)
        first = self.first_maze()
        rows, cols = first.shape
        max_apples = int(np.floor(self.apple_prob * (rows - 2) * (cols - 2) + 0.5))
        maze_model = mjcf.compile_model(first.shape, max_apples)
        physics = Physics.from_maze_model(maze_model)
        renderer = Renderer(maze_model.model, context=gl_context)
        map_set = None if self.maze is not None else self.map_set
        task = NavMaze(STAGES[self.stage], maze_model, renderer, first, map_set, list(self.map_ids),
                       self.action_set, self.apple_prob, self.random_textures, self.image_size,
                       self.episode_steps, self.goal_cell, self.spawn_cell,
                       self.privileged_observations, self.top_down_size or TOP_DOWN_OBSERVATION_SIZE,
                       random=seed)
        return Environment(physics, task, **env_kwargs)

    # ---- serialisation ----
    def to_dict(self) -> dict:
        """Every field as JSON stores it (tuples as lists)."""
        d = dataclasses.asdict(self)
        for name in ("train_map_ids", "goal_cell", "spawn_cell", "privileged_observations"):
            if d[name] is not None:
                d[name] = list(d[name])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TaskSpec":
        """Inverse of :meth:`to_dict` (missing fields take their defaults); unknown keys are refused."""
        if not isinstance(d, dict):
            raise ValueError(f"a task spec must be a dict, got {type(d).__name__}")
        check_fields("task spec fields", d, FIELDS)
        d = dict(d)
        for name in ("train_map_ids", "goal_cell", "spawn_cell", "privileged_observations"):
            if isinstance(d.get(name), list):
                d[name] = tuple(d[name])
        return cls(**d)


FIELDS = tuple(f.name for f in dataclasses.fields(TaskSpec))


def _map_fields(stage: str, map_ids: tuple, maze) -> dict:
    """The fields that put the episodes of ``stage`` on ``map_ids`` (none for a hand-made maze)."""
    if maze is not None:
        return {}
    if not STAGES[stage].static_map:
        return {"train_map_ids": map_ids}
    if len(map_ids) != 1:
        raise ValueError(f"{stage!r} runs on one map, got map ids {list(map_ids)}")
    return {"map_id": map_ids[0]}


def _check_cell(name: str, cell, maze: Maze) -> Cell | None:
    if cell is None:
        return None
    try:
        ok = len(cell) == 2 and all(is_int(v) for v in cell)
    except TypeError:
        ok = False
    if not ok:
        raise ValueError(f"{name} must be a (row, col) pair of ints, got {cell!r}")
    cell = (int(cell[0]), int(cell[1]))
    if cell not in maze.reachable_cells:
        raise ValueError(f"{name}={cell} is not an open cell reachable from the spawn of this map; "
                         f"open cells: {list(maze.reachable_cells)}")
    return cell


def _check_privileged(names) -> tuple[str, ...]:
    """``privileged_observations`` as a tuple in :data:`PRIVILEGED_OBSERVATIONS` order."""
    if isinstance(names, (str, bytes)) or not hasattr(names, "__iter__"):
        raise ValueError(f"privileged_observations must be a list of names from "
                         f"{PRIVILEGED_OBSERVATIONS}, got {names!r}")
    names = list(names)
    check_fields("privileged_observations", names, PRIVILEGED_OBSERVATIONS)
    return tuple(n for n in PRIVILEGED_OBSERVATIONS if n in names)


def _check_control_timestep(control_timestep) -> float:
    """``control_timestep`` if it is a whole number of physics steps within the limit."""
    dt = GEOMETRY.physics_timestep
    value = check_number("control_timestep (seconds)", control_timestep, 0.0, MAX_CONTROL_TIMESTEP, low_open=True)
    n = round(value / dt)
    if n < 1 or abs(n * dt - value) > 1e-9:
        raise ValueError(f"control_timestep={control_timestep} s is not a whole number of {dt} s "
                         f"physics steps; use e.g. {GEOMETRY.control_timestep} (the default)")
    return value


def _environment_kwargs(environment_kwargs, control_timestep) -> dict:
    """The keyword arguments of ``control.Environment``: mjnav's control rate, then the user's."""
    if environment_kwargs is None:
        environment_kwargs = {}
    if not isinstance(environment_kwargs, dict):
        raise ValueError(f"environment_kwargs must be a dict, got {type(environment_kwargs).__name__}")
    check_fields("environment_kwargs (dm_control's control.Environment)", environment_kwargs,
                 ENVIRONMENT_KWARGS)
    rate_keys = sorted({"n_sub_steps", "control_timestep"} & set(environment_kwargs))
    if rate_keys and control_timestep is not None:
        raise ValueError(f"the control rate is set twice: task kwarg control_timestep and "
                         f"environment_kwargs {rate_keys}; give one")
    if rate_keys:
        return dict(environment_kwargs)
    n_sub_steps = GEOMETRY.n_sub_steps if control_timestep is None else \
        round(control_timestep / GEOMETRY.physics_timestep)
    return {"n_sub_steps": n_sub_steps, **environment_kwargs}
