"""The gymnasium ids with Stable-Baselines3 and gymnasium's image wrappers, on real rendering.

SB3's ``check_env`` is its own statement of what its algorithms accept
(https://stable-baselines3.readthedocs.io/en/master/common/env_checker.html); the PPO runs are
tiny (n_steps 64, a few hundred steps) and only show that the spaces go through SB3's policies.
"""

import warnings

import gymnasium
import numpy as np
import pytest
import stable_baselines3  # The test extra installs it: a missing SB3 must fail, not skip.
import torch
from stable_baselines3.common.env_checker import check_env

import mjnav.gym

STATIC = mjnav.gym.env_id("static_goal_static_spawn_static_map")
# 64x64: SB3's NatureCNN (CnnPolicy, and MultiInputPolicy's image branch) needs at least 36x36.
SMALL = {"image_size": 64, "episode_steps": 100, "random": 0}


def _sb3_warnings(env) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    return [str(w.message) for w in caught]


def test_sb3_check_env_accepts_the_dict_and_rgb_ids():
    env = gymnasium.make(STATIC, **SMALL)
    try:
        messages = _sb3_warnings(env)
        # Only depth's (H, W) image shape earns a remark (MultiInputPolicy flattens it); no
        # scalar entry does, and check_env raised nothing.
        assert len(messages) == 1 and "observation depth has an unconventional shape" in messages[0], messages
    finally:
        env.close()
    for mode in ("rgb", "rgbd"):
        env = gymnasium.make(STATIC, observation=mode, **SMALL)
        try:
            assert _sb3_warnings(env) == []
        finally:
            env.close()


@pytest.fixture
def one_torch_thread():
    """Tiny networks on 2 shared cores: one intra-op thread ran these PPO runs 4x faster than two
    (2.5 s against 10.7 s each, measured beside a training run)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _ppo(env, policy: str) -> stable_baselines3.PPO:
    model = stable_baselines3.PPO(policy, env, n_steps=64, batch_size=64, n_epochs=1, seed=0,
                                  device="cpu", verbose=0)
    return model.learn(total_timesteps=192)


def test_ppo_multi_input_policy_on_dict_and_cnn_policy_on_rgb(one_torch_thread):
    for mode, policy in (("dict", "MultiInputPolicy"), ("rgb", "CnnPolicy")):
        env = gymnasium.make(STATIC, observation=mode, **SMALL)
        try:
            model = _ppo(env, policy)
            assert model.num_timesteps == 192
            obs, _ = env.reset(seed=1)
            action, _ = model.predict(obs, deterministic=True)
            assert env.action_space.contains(int(action))
        finally:
            env.close()


def test_resize_observation_on_rgb():
    env = gymnasium.wrappers.ResizeObservation(
        gymnasium.make(STATIC, observation="rgb", **SMALL), (16, 16))
    try:
        assert env.observation_space == gymnasium.spaces.Box(0, 255, (16, 16, 3), np.uint8)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (16, 16, 3) and obs.dtype == np.uint8 and obs.std() > 0
        obs, *_ = env.step(0)
        assert env.observation_space.contains(obs)
    finally:
        env.close()
