"""The gymnasium adapter, with real physics and rendering: checker, seeding, truncation, vector envs."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mjnav.gym
from mjnav.world import maps
from mjnav.gym import ENV_IDS, NavMazeEnv
from mjnav.suite import nav_maze

SMALL = {"image_size": 32, "episode_steps": 8}
STATIC = mjnav.gym.env_id("static_goal_static_spawn_static_map")
RANDOM_GOAL = mjnav.gym.env_id("random_goal_random_spawn_static_map")


def assert_same_obs(a, b):
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_ids_one_per_stage_and_registration_is_idempotent():
    assert ENV_IDS == tuple(mjnav.gym.env_id(s) for s in nav_maze.STAGES)
    assert STATIC == "mjnav/StaticGoalStaticSpawnStaticMap-v0"
    for env_id, stage in zip(ENV_IDS, nav_maze.STAGES):
        spec = gymnasium.spec(env_id)
        assert spec.entry_point == "mjnav.gym:NavMazeEnv"
        assert spec.kwargs == {"stage": stage} and spec.max_episode_steps is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # Registering again neither raises nor warns.
        mjnav.gym.register_envs()


def test_check_env_passes():
    env = gymnasium.make(STATIC, render_mode="rgb_array", render_size=32, **SMALL)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
        # The only complaints allowed are about the unbounded float observations.
        assert all("infinity" in str(w.message) for w in caught), [str(w.message) for w in caught]
    finally:
        env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_every_id(env_id):
    env = gymnasium.make(env_id, **SMALL)
    try:
        assert isinstance(env.unwrapped, NavMazeEnv)
        assert env.action_space == gymnasium.spaces.Discrete(4)
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        assert set(info) == {"goal_cell", "spawn_cell", "map_set", "map_id"}
        assert info["map_set"] == "09x09-training" and info["map_id"] == env.unwrapped.task.map_id
        assert obs["prev_action"].tolist() == [-1] and obs["rgb"].shape == (32, 32, 3)
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert isinstance(reward, float) and not terminated and not truncated
        assert set(info) == {"goal", "apples", "wall", "distance", "respawn_position"}
    finally:
        env.close()


def test_module_prefix_id_and_mirowski_actions():
    env = gymnasium.make("mjnav.gym:" + STATIC, action_set="mirowski8", **SMALL)
    try:
        assert env.action_space.n == 8
        assert env.unwrapped.action_names[0] == "forward"
        assert env.observation_space["prev_action"] == gymnasium.spaces.Box(-1, 7, (1,), np.int32)
    finally:
        env.close()


def test_seeded_reset_is_deterministic_and_seeds_differ():
    env = gymnasium.make(RANDOM_GOAL, **SMALL)
    try:
        first, info = env.reset(seed=3)
        for action in (0, 2, 0):
            env.step(action)
        again, info_again = env.reset(seed=3)
        assert_same_obs(first, again)
        assert info == info_again
        goals = {tuple(env.reset(seed=s)[0]["goal_position"]) for s in range(4)}
        assert len(goals) > 1, "different seeds should draw different goals"
        # Without a seed, reset continues the random stream instead of repeating the episode.
        env.reset(seed=3)
        unseeded = [env.reset()[0] for _ in range(3)]
        assert any(not np.array_equal(u["position"], first["position"]) for u in unseeded)
    finally:
        env.close()


def test_truncates_exactly_at_episode_steps():
    env = gymnasium.make(STATIC, image_size=32, episode_steps=5)
    try:
        for _ in range(2):  # Two episodes: the step count restarts with reset.
            env.reset(seed=1)
            flags = [env.step(0)[2:4] for _ in range(5)]
            assert flags == [(False, False)] * 4 + [(False, True)]
        with pytest.raises(gymnasium.error.ResetNeeded):
            env.unwrapped.step(0)
    finally:
        env.close()


def test_render_top_down_frame():
    env = gymnasium.make(STATIC, render_mode="rgb_array", render_size=48, **SMALL)
    try:
        env.reset(seed=0)
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.shape == (48, 48, 3)
        assert frame.std() > 0, "a blank frame"
    finally:
        env.close()
    with pytest.raises(ValueError, match="render_mode"):
        NavMazeEnv("static_goal_static_spawn_static_map", render_mode="human", **SMALL)
    with pytest.raises(ValueError, match="render_size"):
        NavMazeEnv("static_goal_static_spawn_static_map", render_size=5000, **SMALL)


def test_async_vector_env_spawn():
    envs = gymnasium.vector.AsyncVectorEnv(
        [lambda: gymnasium.make("mjnav.gym:" + RANDOM_GOAL, image_size=32, episode_steps=2)] * 2,
        context="spawn")
    try:
        obs, info = envs.reset(seed=[0, 1])
        assert obs["rgb"].shape == (2, 32, 32, 3) and obs["rgb"].dtype == np.uint8
        assert obs["depth"].shape == (2, 32, 32) and obs["prev_action"].shape == (2, 1)
        assert envs.single_observation_space.contains({k: np.asarray(v[0]) for k, v in obs.items()})
        for t in range(2):
            obs, reward, terminated, truncated, info = envs.step(np.array([0, 2]))
            assert reward.shape == (2,) and obs["velocity"].shape == (2, 3)
            assert not terminated.any() and truncated.tolist() == [t == 1] * 2
        np.testing.assert_array_equal(obs["prev_action"], [[0], [2]])
    finally:
        envs.close()


def test_scalar_entries_are_shape_one_boxes_holding_the_suite_values():
    env = gymnasium.make(STATIC, **SMALL)
    try:
        space = env.observation_space
        suite_spec = env.unwrapped.suite_env.observation_spec()
        scalars = {k for k, s in suite_spec.items() if s.shape == ()}
        assert scalars == {"prev_action", "prev_reward", "yaw"}
        for key in scalars:
            assert space[key].shape == (1,) and space[key].dtype == suite_spec[key].dtype, key
        assert all(len(space[k].shape) >= 1 for k in space)
        env.reset(seed=0)
        obs, reward, *_ = env.step(2)
        assert obs["prev_action"].tolist() == [2] and obs["prev_reward"].tolist() == [reward]
        physics = env.unwrapped.suite_env.physics
        assert obs["yaw"][0] == pytest.approx(physics.agent_yaw(), abs=1e-6)
    finally:
        env.close()


def test_rgb_and_rgbd_observations_are_the_dict_images():
    frames = {}
    for mode in mjnav.gym.OBSERVATION_MODES:
        env = gymnasium.make(RANDOM_GOAL, observation=mode, **SMALL)
        try:
            obs, _ = env.reset(seed=4)
            obs, *_ = env.step(0)
            assert env.observation_space.contains(obs)
            frames[mode] = obs
        finally:
            env.close()
    assert frames["rgb"].shape == (32, 32, 3) and frames["rgbd"].shape == (32, 32, 4)
    np.testing.assert_array_equal(frames["rgb"], frames["dict"]["rgb"])
    np.testing.assert_array_equal(frames["rgbd"][..., :3], frames["dict"]["rgb"])
    np.testing.assert_array_equal(frames["rgbd"][..., 3], mjnav.gym.depth_to_uint8(frames["dict"]["depth"]))
    # 0.05 m per level, saturating at 255 (12.75 m).
    levels = mjnav.gym.depth_to_uint8(np.array([0.0, 0.024, 0.026, 0.5, 3.5, 12.75, 40.0], np.float32))
    assert levels.tolist() == [0, 0, 1, 10, 70, 255, 255]


def test_bad_observation_mode_is_named():
    with pytest.raises(ValueError, match="observation='grey' is not supported; allowed: 'dict', 'rgb', 'rgbd'"):
        NavMazeEnv("static_goal_static_spawn_static_map", observation="grey", **SMALL)
    with pytest.raises(ValueError, match="privileged_observations need observation='dict'"):
        NavMazeEnv("static_goal_static_spawn_static_map", observation="rgb",
                   privileged_observations=["layout"], **SMALL)


def test_reset_info_names_the_map_actually_loaded_in_the_random_map_stage():
    env = gymnasium.make(mjnav.gym.env_id("random_goal_random_spawn_random_map"),
                         train_map_ids=[5, 6, 7, 8], **SMALL)
    try:
        task = env.unwrapped.task
        walls = task._maze_model.cell_geoms()
        ids = []
        for episode in range(6):
            _, info = env.reset(seed=episode) if episode == 0 else env.reset()
            assert info["map_set"] == "09x09-training" and info["map_id"] == task.map_id
            reported = maps.load("09x09-training", info["map_id"])
            # The walls raised in the physics model are the reported map's.
            raised = env.unwrapped.suite_env.physics.model.geom_pos[walls, 2] > 0
            np.testing.assert_array_equal(raised, reported.wall_mask)
            ids.append(info["map_id"])
        assert set(ids) <= {5, 6, 7, 8} and len(set(ids)) > 1
    finally:
        env.close()
