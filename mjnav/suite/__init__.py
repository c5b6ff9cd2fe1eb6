"""mjnav's task suite, loaded like dm_control's: ``mjnav.suite.load("nav_maze", TASK)``.

Domain ``nav_maze`` has one task per stage of the paper::

    static_goal_static_spawn_static_map   static_goal_random_spawn_static_map
    random_goal_static_spawn_static_map   random_goal_random_spawn_static_map
    random_goal_random_spawn_random_map

``task_kwargs`` (all optional): ``map_set``, ``map_id``, ``train_map_ids``, ``maze``, ``random``
(seed), ``apple_prob``, ``random_textures``, ``image_size``, ``episode_steps``, ``goal_cell``,
``spawn_cell``, ``action_set``, ``gl_context`` (a :class:`mjnav.world.render.SharedContext` for
environments stepped together), ``control_timestep``, ``privileged_observations``,
``top_down_size``; see :func:`mjnav.suite.nav_maze.build_environment`.  ``environment_kwargs``
go to ``dm_control.rl.control.Environment`` (``time_limit``, ``n_sub_steps``, ...), overriding
mjnav's defaults, as dm_control's suite passes them.
"""

from __future__ import annotations

import inspect

from mjnav.suite import nav_maze

_DOMAINS = {"nav_maze": nav_maze}

ALL_TASKS = tuple(("nav_maze", stage) for stage in nav_maze.STAGES)
TASKS_BY_DOMAIN = {"nav_maze": tuple(nav_maze.STAGES)}

_TASK_KWARGS = frozenset(inspect.signature(nav_maze.build_environment).parameters) - {
    "stage_name", "environment_kwargs"}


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
    unknown = sorted(set(task_kwargs) - _TASK_KWARGS)
    if unknown:
        raise ValueError(f"unknown task_kwargs {unknown}; allowed: {', '.join(sorted(_TASK_KWARGS))}")
    return nav_maze.build_environment(task_name, environment_kwargs=environment_kwargs, **task_kwargs)
