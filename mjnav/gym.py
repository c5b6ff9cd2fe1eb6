"""Gymnasium adapter for the ``nav_maze`` stages: ``gymnasium.make("mjnav/<Stage>-v0")``.

Importing this module registers one id per stage of :mod:`mjnav.suite.nav_maze`, the stage name
in CamelCase (see :data:`ENV_IDS`)::

    import gymnasium
    import mjnav.gym  # registers the ids

    env = gymnasium.make("mjnav/StaticGoalStaticSpawnStaticMap-v0", image_size=64,
                         render_mode="rgb_array")

or, without the explicit import, with gymnasium's module-prefix syntax, which imports
``mjnav.gym`` first (handy in subprocesses, e.g. for ``gymnasium.vector.AsyncVectorEnv``)::

    env = gymnasium.make("mjnav.gym:mjnav/StaticGoalStaticSpawnStaticMap-v0")

Keyword arguments of ``make`` other than ``render_mode``, ``render_size`` and ``observation``
are the suite's ``task_kwargs`` (``random``, ``image_size``, ``episode_steps``, ``map_set``,
``control_timestep``, ``privileged_observations``, ...).

``observation`` picks the observation space (:data:`OBSERVATION_MODES`):

* ``"dict"`` (default): the suite's dict (``rgb``, ``depth``, ``prev_action``, ``prev_reward``,
  ``velocity``, the privileged ``position``, ``yaw``, ``goal_position``, and any
  ``privileged_observations``), every value a numpy array; the scalars (``prev_action``,
  ``prev_reward``, ``yaw``) have shape (1,), as Stable-Baselines3's ``check_env`` asks of Box
  entries ("neither an image, nor a 1D vector" otherwise) and its ``MultiInputPolicy`` takes;
  ``depth`` keeps its (H, W) image shape in metres (the one entry SB3's checker remarks on;
  ``MultiInputPolicy`` flattens it);
* ``"rgb"``: the egocentric image alone, an (H, W, 3) uint8 Box in [0, 255]: the layout of
  SB3's ``CnnPolicy`` (channels last, transposed by its ``VecTransposeImage``) and of gymnasium's
  image wrappers (``ResizeObservation``, ``GrayscaleObservation``, ``FrameStackObservation``);
* ``"rgbd"``: an (H, W, 4) uint8 Box, the image with the depth as a fourth channel quantised
  linearly to :data:`DEPTH_STEP` = 0.05 m per level (metres = value x 0.05), saturating at 255
  (12.75 m or farther; the longest sight line inside a 9x9 map is under 10 m).

Semantics:

* an episode ends by its time limit after ``episode_steps`` steps: ``truncated=True`` on that
  step, ``terminated`` stays False (it would be True only for a dm_env LAST step with discount 0,
  which these tasks never produce); the ids carry no ``max_episode_steps`` as the env truncates
  itself;
* ``reset(seed=s)`` rebuilds the task's random state from ``s``, so equal seeds give equal
  episodes; ``reset()`` continues the current random stream;
* ``info`` of ``reset`` holds ``goal_cell``, ``spawn_cell``, ``map_set`` and ``map_id`` (the
  episode's map; both None for a hand-made ``maze``); ``info`` of ``step`` holds the step's
  :class:`~mjnav.suite.nav_maze.StepEvents` as a dict;
* ``render()`` (``render_mode="rgb_array"``) returns a top-down frame of the whole maze.

Each env owns a GL context.  For vectorised envs use ``AsyncVectorEnv(..., context="spawn")``
(or ``"forkserver"``): forking a process after a GL context exists can hang with Mesa.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import dm_env
import gymnasium
import numpy as np
from dm_env import specs
from gymnasium import spaces

from mjnav import suite
from mjnav.checks import check_int
from mjnav.suite import nav_maze

__all__ = ["DEPTH_STEP", "ENV_IDS", "OBSERVATION_MODES", "NavMazeEnv", "depth_to_uint8", "env_id",
           "register_envs", "spec_to_space"]

OBSERVATION_MODES = ("dict", "rgb", "rgbd")
DEPTH_STEP = 0.05  # Metres per level of the uint8 depth channel of observation="rgbd".


def env_id(stage: str) -> str:
    """The gymnasium id of a stage: ``"mjnav/" + CamelCase(stage) + "-v0"``."""
    return "mjnav/" + "".join(word.capitalize() for word in stage.split("_")) + "-v0"


def spec_to_space(spec: specs.Array) -> spaces.Box:
    """A Box for a dm_env array spec: its bounds when bounded, else the dtype's full range.

    A scalar spec (shape ``()``) gives a shape-(1,) Box; see the module docstring.
    """
    dtype = np.dtype(spec.dtype)
    shape = spec.shape or (1,)
    if isinstance(spec, specs.BoundedArray):
        low = np.broadcast_to(np.asarray(spec.minimum, dtype=dtype), shape)
        high = np.broadcast_to(np.asarray(spec.maximum, dtype=dtype), shape)
    elif np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        low, high = np.full(shape, info.min, dtype), np.full(shape, info.max, dtype)
    else:
        low, high = np.full(shape, -np.inf, dtype), np.full(shape, np.inf, dtype)
    return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)


def depth_to_uint8(depth: np.ndarray) -> np.ndarray:
    """Metric depth quantised to uint8 at :data:`DEPTH_STEP` metres per level, saturating at 255."""
    return np.minimum(np.rint(depth / DEPTH_STEP), 255).astype(np.uint8)


class NavMazeEnv(gymnasium.Env):
    """One ``nav_maze`` stage of :func:`mjnav.suite.load` as a ``gymnasium.Env``.

    ``render_size`` is the side of the top-down frame that ``render()`` returns (8..1024);
    ``observation`` is one of :data:`OBSERVATION_MODES` (module docstring); ``task_kwargs`` go
    to the suite unchanged.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 12}

    def __init__(self, stage: str, render_mode: str | None = None, *,
                 render_size: int = nav_maze.TOP_DOWN_SIZE, observation: str = "dict", **task_kwargs):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is not supported; allowed: None, "
                             + ", ".join(map(repr, self.metadata["render_modes"])))
        low, high = nav_maze.MIN_IMAGE_SIZE, nav_maze.MAX_IMAGE_SIZE
        render_size = check_int("render_size", render_size, low, high)
        if not isinstance(observation, str) or observation not in OBSERVATION_MODES:
            raise ValueError(f"observation={observation!r} is not supported; allowed: "
                             + ", ".join(map(repr, OBSERVATION_MODES)))
        if observation != "dict" and task_kwargs.get("privileged_observations"):
            raise ValueError(f"privileged_observations need observation='dict'; "
                             f"observation={observation!r} keeps only the camera image")
        self._env = None  # So that close() works if the suite rejects the arguments.
        self._env = suite.load("nav_maze", stage, task_kwargs=task_kwargs)
        self.stage = stage
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self.observation = observation
        self.task_kwargs = dict(task_kwargs)
        obs_spec = self._env.observation_spec()
        if observation == "dict":
            self.observation_space = spaces.Dict({k: spec_to_space(s) for k, s in obs_spec.items()})
        else:
            rows, cols, _ = obs_spec["rgb"].shape
            channels = 3 if observation == "rgb" else 4
            self.observation_space = spaces.Box(0, 255, (rows, cols, channels), np.uint8)
        self.action_space = spaces.Discrete(self._env.action_spec().num_values)
        self._needs_reset = True

    @property
    def suite_env(self) -> nav_maze.Environment:
        """The wrapped dm_control environment (its ``task`` and ``physics`` for metrics)."""
        return self._env

    @property
    def task(self) -> nav_maze.NavMaze:
        """The wrapped task: ``maze``, ``goal_cell``, ``spawn_cell``, ``last_events``, ..."""
        return self._env.task

    @property
    def action_names(self) -> tuple[str, ...]:
        """Names of the discrete actions, in index order."""
        return self._env.task.action_names

    def _obs(self, observation: dict[str, Any]):
        if self.observation == "rgb":
            return observation["rgb"]
        if self.observation == "rgbd":
            return np.concatenate([observation["rgb"], depth_to_uint8(observation["depth"])[..., None]],
                                  axis=-1)
        return {k: np.asarray(v).reshape(self.observation_space[k].shape) for k, v in observation.items()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Starts an episode; with ``seed``, first rebuilds the task's random state from it."""
        super().reset(seed=seed)
        if options:
            raise ValueError(f"NavMazeEnv.reset takes no options, got {sorted(options)}")
        if seed is not None:
            # dm_control's base.Task keeps its RandomState in ``_random`` (read via ``random``).
            self._env.task._random = np.random.RandomState(seed)
        timestep = self._env.reset()
        self._needs_reset = False
        task = self._env.task
        return self._obs(timestep.observation), {
            "goal_cell": tuple(task.goal_cell), "spawn_cell": tuple(task.spawn_cell),
            "map_set": task.map_set, "map_id": task.map_id}

    def step(self, action):
        """One agent step: ``(obs, reward, terminated, truncated, info)``."""
        if self._needs_reset:
            raise gymnasium.error.ResetNeeded(
                "call reset() before step(), and again after an episode ends")
        timestep = self._env.step(action)
        terminated = truncated = False
        if timestep.step_type == dm_env.StepType.LAST:
            self._needs_reset = True
            terminated = timestep.discount == 0
            truncated = not terminated
        info = dataclasses.asdict(self._env.task.last_events)
        return (self._obs(timestep.observation), float(timestep.reward), bool(terminated),
                bool(truncated), info)

    def render(self):
        """The top-down frame, ``(render_size, render_size, 3)`` uint8, in ``rgb_array`` mode."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass "
                                  "render_mode='rgb_array' when making the env")
            return None
        return self._env.task.render_top_down(self._env.physics, self.render_size)

    def close(self):
        """Frees the GL context and the physics; further calls do nothing."""
        if self._env is not None:
            self._env.close()
            self._env = None


ENV_IDS = tuple(env_id(stage) for stage in nav_maze.STAGES)


def register_envs() -> None:
    """Registers :data:`ENV_IDS` with gymnasium (done at import); ids already there are kept."""
    for stage, id_ in zip(nav_maze.STAGES, ENV_IDS):
        if id_ not in gymnasium.registry:
            gymnasium.register(id=id_, entry_point="mjnav.gym:NavMazeEnv", kwargs={"stage": stage})


register_envs()
