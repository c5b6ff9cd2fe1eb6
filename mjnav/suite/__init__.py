"""mjnav's task suite, loaded like dm_control's: ``mjnav.suite.load("nav_maze", TASK)``.

Domain ``nav_maze`` has one task per stage of the paper::

    static_goal_static_spawn_static_map   static_goal_random_spawn_static_map
    random_goal_static_spawn_static_map   random_goal_random_spawn_static_map
    random_goal_random_spawn_random_map

``task_kwargs`` (all optional): ``map_set``, ``map_id``, ``train_map_ids``, ``maze``, ``random``
(seed), ``apple_prob``, ``random_textures``, ``image_size``, ``episode_steps``, ``goal_cell``,
``spawn_cell``, ``action_set``, ``gl_context`` (a :class:`mjnav.world.render.SharedContext` for
environments stepped together), ``control_timestep``, ``privileged_observations``,
``top_down_size``: the fields of :class:`TaskSpec` (``random`` and ``gl_context`` go to
:meth:`TaskSpec.load`).  ``environment_kwargs`` go to ``dm_control.rl.control.Environment``
(``time_limit``, ``n_sub_steps``, ...), overriding mjnav's defaults, as dm_control's suite
passes them.  ``TaskSpec(stage, ...).load(seed)`` builds the same environment.
"""

from __future__ import annotations

from mjnav.checks import check_fields
from mjnav.suite import nav_maze
from mjnav.suite.spec import FIELDS, TaskSpec

_DOMAINS = {"nav_maze": nav_maze}

ALL_TASKS = tuple(("nav_maze", stage) for stage in nav_maze.STAGES)
TASKS_BY_DOMAIN = {"nav_maze": tuple(nav_maze.STAGES)}

# The task_kwargs of load(): the spec's fields (the stage is the task name) and load()'s own.
TASK_KWARGS = tuple(sorted((set(FIELDS) - {"stage"}) | {"random", "gl_context"}))

__all__ = ["ALL_TASKS", "TASKS_BY_DOMAIN", "TASK_KWARGS", "TaskSpec", "load"]


def load(domain_name: str, task_name: str, task_kwargs=None, environment_kwargs=None,
         visualize_reward: bool = False):
    """Returns a ``dm_env.Environment`` for ``(domain_name, task_name)``, as dm_control.suite does.

    ``environment_kwargs`` reach ``control.Environment`` over mjnav's defaults (an unknown key is
    a ValueError naming the allowed ones).  ``visualize_reward`` is accepted for signature
    compatibility with dm_control; nav_maze has no reward-coloured geoms, so it changes nothing.
    """
    if domain_name not in _DOMAINS:
        raise ValueError(f"unknown domain {domain_name!r}; domains: {', '.join(_DOMAINS)}")
    if task_name not in TASKS_BY_DOMAIN[domain_name]:
        raise ValueError(f"unknown task {task_name!r} in domain {domain_name!r}; "
                         f"tasks: {', '.join(TASKS_BY_DOMAIN[domain_name])}")
    task_kwargs = dict(task_kwargs or {})
    check_fields("task_kwargs", task_kwargs, TASK_KWARGS)
    seed, gl_context = task_kwargs.pop("random", None), task_kwargs.pop("gl_context", None)
    return TaskSpec(stage=task_name, **task_kwargs).load(seed, gl_context, environment_kwargs)
