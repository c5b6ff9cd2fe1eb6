"""TaskSpec: the one description of a nav_maze task, its map rules, checks and round trips."""

import dataclasses
import json

import numpy as np
import pytest

import mjnav.suite
from mjnav.suite import TaskSpec
from mjnav.world import maps

STATIC = "random_goal_static_spawn_static_map"
RANDOM_MAP = "random_goal_random_spawn_random_map"
CORRIDOR = "*****\n*P G*\n*****\n"


def test_defaults_are_the_papers_and_the_map_rule_is_decided_once():
    spec = TaskSpec()
    assert (spec.stage, spec.map_id, spec.image_size, spec.episode_steps, spec.apple_prob) == (
        "static_goal_static_spawn_static_map", 127, 84, 1200, 0.25)
    assert spec.map_ids == (127,) and spec.train_map_ids is None
    # Static-map stages move map_id; the random-map stage runs every episode on the one map.
    assert TaskSpec(STATIC).on_map(169).map_ids == (169,)
    pool = TaskSpec(RANDOM_MAP, train_map_ids=[3, 1, 2])
    assert pool.map_id is None and pool.map_ids == (3, 1, 2)
    assert pool.on_map(246).train_map_ids == (246,)
    assert TaskSpec(RANDOM_MAP).map_ids == tuple(maps.ids("09x09-training"))
    assert TaskSpec.on_maps(RANDOM_MAP, [5, 6]).train_map_ids == (5, 6)
    assert TaskSpec.on_maps(STATIC, [7]).map_id == 7
    maze = TaskSpec(maze=CORRIDOR)
    assert maze.on_map(99) == maze and maze.map_ids == () and maze.first_maze().shape == (3, 5)


def test_specs_are_frozen_hashable_and_round_trip_through_json():
    spec = TaskSpec(STATIC, map_id=169, apple_prob=0, goal_cell=None, image_size=np.int64(32),
                    privileged_observations=["top_down", "layout"], top_down_size=16)
    assert spec.apple_prob == 0.0 and type(spec.image_size) is int
    assert spec.privileged_observations == ("layout", "top_down")       # normalised order
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.map_id = 3
    again = TaskSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert again == spec and hash(again) == hash(spec)
    assert spec.replace(map_id=246).map_id == 246 and spec.map_id == 169
    with pytest.raises(ValueError, match=r"unknown TaskSpec fields \['colour'\]"):
        spec.replace(colour=3)
    with pytest.raises(ValueError, match=r"unknown task spec fields \['colour'\]"):
        TaskSpec.from_dict({"colour": 3})


@pytest.mark.parametrize("kwargs, message", [
    (dict(stage="stage_9"), "unknown nav_maze task 'stage_9'"),
    (dict(stage=RANDOM_MAP, map_id=3), "map_id applies to the static-map stages only"),
    (dict(train_map_ids=[1, 2]), "train_map_ids applies to the random-map stage only"),
    (dict(stage=RANDOM_MAP, train_map_ids=[]), "train_map_ids is empty"),
    (dict(stage=RANDOM_MAP, train_map_ids=[1, 1001]), "map id 1001 is not in map set"),
    (dict(maze=CORRIDOR, map_id=3), "map_id and maze are both given"),
    (dict(map_id=127, goal_cell=(0, 0)), r"goal_cell=\(0, 0\) is not an open cell"),
    (dict(stage=RANDOM_MAP, goal_cell=(1, 1)), "goal_cell applies only to stages where it is static"),
    (dict(image_size=7), "image_size=7 is out of range; allowed 8..1024"),
    (dict(episode_steps=0), "episode_steps=0 is out of range"),
    (dict(apple_prob=True), r"apple_prob must be a number in \[0, 1\], got True"),
    (dict(random_textures=1), "random_textures must be True or False"),
    (dict(action_set="wasd"), "unknown action_set 'wasd'; allowed: paper4, mirowski8"),
    (dict(top_down_size=32), "top_down_size applies only with 'top_down'"),
    (dict(map_set="09x09-nowhere"), "unknown map set '09x09-nowhere'"),
])
def test_bad_values_are_named_when_the_spec_is_made(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TaskSpec(**kwargs)


def test_load_builds_what_suite_load_builds_and_reports_the_specs_it_promised():
    spec = TaskSpec(STATIC, map_id=169, image_size=16, episode_steps=30, action_set="mirowski8",
                    privileged_observations=("layout",))
    a = spec.load(seed=4)
    b = mjnav.suite.load("nav_maze", STATIC, task_kwargs={**{k: v for k, v in spec.to_dict().items()
                                                               if k != "stage"}, "random": 4})
    try:
        assert a.observation_spec() == spec.observation_spec() == b.observation_spec()
        assert a.action_spec() == spec.action_spec() and spec.action_spec().num_values == 8
        ta, tb = a.reset(), b.reset()
        assert a.task.goal_cell == b.task.goal_cell and a.task.map_id == 169
        np.testing.assert_array_equal(ta.observation["rgb"], tb.observation["rgb"])
        np.testing.assert_array_equal(ta.observation["layout"], tb.observation["layout"])
    finally:
        a.close()
        b.close()
    with pytest.raises(ValueError, match="random must be None, a seed"):
        spec.load(seed=-1)
