"""Tests of mjnav.train and nav_a3c_agent: batched rollouts and returns, Hogwild updates, shared
optimizers, checkpoints and resume, crashes, NaN, orphaned workers and Ctrl-C, the CLI arguments,
and a short real training run."""

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time

import dm_env
import numpy as np
import pytest
import torch

from mjnav import cli
from mjnav.agents.nav_a3c import (LoopClosureTracker, NavA3C, NavA3CConfig, loop_closure_labels,
                                  policy_step)
from mjnav.agents.nav_a3c_agent import (CHECKPOINT_FORMAT, NavA3CAgent, is_checkpoint_path,
                                        resolve_checkpoint_path)
from mjnav.experiments.grid import TrainSpec
from mjnav.suite.nav_maze import StepEvents
from mjnav.suite import TaskSpec
from mjnav.train import A3CConfig, CheckpointError, NonFiniteWeights, load_checkpoint, save_checkpoint, train
from mjnav.train.checkpoint import NONFINITE_NAME, _clone_state, restore_training_state
from mjnav.train.learner import NonFiniteUpdate, apply_gradients, gae_returns, learn, update
from mjnav.train.optim import SharedAdam, SharedRMSprop
from mjnav.train.progress import PROGRESS_FIELDS, format_duration, log_line
from mjnav.train.rollout import BatchedActor
from mjnav.train.supervisor import START_METHOD, usable_workers
from mjnav.train.worker import FAULT_ENV, capture_rng, restore_rng, start_worker
from procfs import alive, children, cmdline

torch.set_num_threads(1)

STAGE = "static_goal_static_spawn_static_map"
CORRIDOR = "*****\n*P G*\n*****\n"          # Spawn two cells from the goal.
TINY = {"maze": CORRIDOR, "episode_steps": 100}


def tiny_config(**kw) -> A3CConfig:
    base = dict(task=TaskSpec(STAGE, image_size=32, **TINY), workers=1, envs_per_worker=2,
                total_steps=300, log_interval_s=1.0, eval_episodes=0)
    base.update(kw)
    return A3CConfig(**base)


# --- a scripted environment for the rollout code path -----------------------------------------

class ScriptedEnv(dm_env.Environment):
    """Rewards 1, 2, 3, ... (one per step overall); episodes of ``length`` steps whose last step
    has discount ``final_discount`` (1.0: a time limit; 0.0: a terminal).  The agent is at
    x = 0.3 m x its steps since the episode began or it last respawned (at the overall steps
    ``respawn_steps``), so it enters cell x = 1 on its 4th step of a trip."""

    class Task:
        def __init__(self):
            self.random = np.random.RandomState(7)
            self.last_events = StepEvents()

    def __init__(self, length=3, final_discount=1.0, size=32, wall_steps=(), respawn_steps=()):
        self.length, self.final_discount, self.size = length, final_discount, size
        self.wall_steps = set(wall_steps)  # Overall step numbers (1, 2, ...) that touch a wall.
        self.respawn_steps = set(respawn_steps)
        self.trip = 0
        self.task = self.Task()
        self.t = self.k = 0

    def _obs(self, prev_action, prev_reward):
        return {"rgb": np.full((self.size, self.size, 3), 10 * self.t % 256, np.uint8),
                "depth": np.ones((self.size, self.size), np.float32),
                "prev_action": np.int32(prev_action), "prev_reward": np.float32(prev_reward),
                "velocity": np.zeros(3, np.float32),
                "position": np.array([0.3 * self.trip + 0.05, 0.5], np.float32)}

    def reset(self):
        self.k = self.trip = 0
        return dm_env.restart(self._obs(-1, 0.0))

    def step(self, action):
        self.t += 1
        self.k += 1
        self.trip = 0 if self.t in self.respawn_steps else self.trip + 1
        reward = float(self.t)
        self.task.last_events = StepEvents(wall=self.t in self.wall_steps,
                                           respawn_position=(0.05, 0.5) if self.trip == 0 else None)
        obs = self._obs(int(action), reward)
        if self.k == self.length:
            return dm_env.TimeStep(dm_env.StepType.LAST, reward, self.final_discount, obs)
        return dm_env.transition(reward, obs)

    def observation_spec(self):
        return {}

    def action_spec(self):
        return dm_env.specs.DiscreteArray(4)


def constant_value_model(c: float, image_size: int = 32) -> NavA3C:
    """A NavA3C whose value head outputs ``c`` for every input."""
    model = NavA3C(NavA3CConfig(image_size=image_size))
    with torch.no_grad():
        model.value.weight.zero_()
        model.value.bias.fill_(c)
    return model


@pytest.mark.parametrize("final_discount", [1.0, 0.0])
def test_rollout_returns_hand_computed(final_discount):
    """Two envs in lockstep (episodes of 3 and 4 steps); plain n-step returns (lambda = 1) by hand."""
    gamma, c = 0.9, 0.5
    envs = [ScriptedEnv(length=3, final_discount=final_discount), ScriptedEnv(length=4)]
    model = constant_value_model(c)
    actor = BatchedActor(envs, model, np.random.default_rng(0))
    ro = actor.collect(5)                   # env 0: steps 0-2 episode 1 (ends at 2), 3-4 episode 2
    assert ro.rewards[:, 0].tolist() == [1, 2, 3, 4, 5] and ro.rewards[:, 1].tolist() == [1, 2, 3, 4, 5]
    assert ro.ended[:, 0].tolist() == [False, False, True, False, False]
    assert ro.ended[:, 1].tolist() == [False, False, False, True, False]
    assert ro.first[:, 0].tolist() == [True, False, False, True, False, False]
    assert ro.prev_action[0, 0] == -1 and ro.prev_action[3, 0] == -1 and ro.prev_reward[3, 0] == 0
    assert ro.final_values[2, 0] == pytest.approx(c * final_discount)
    assert ro.final_values[3, 1] == pytest.approx(c)              # env 1 is a time limit
    config = tiny_config(gamma=gamma, gae_lambda=1.0, reward_scale=1.0, novelty_bonus=0.0)
    losses, returns, advantages = learn(model, ro, config)
    # By hand: a time limit bootstraps from V(final obs) = c; a terminal does not.
    R4 = 5 + gamma * c                     # bootstrap: V(obs after the rollout) = c
    R3 = 4 + gamma * R4
    R2 = 3 + gamma * c * final_discount    # the episode's last step
    R1 = 2 + gamma * R2
    R0 = 1 + gamma * R1
    expected = np.array([R0, R1, R2, R3, R4])
    np.testing.assert_allclose(returns[:, 0], expected, rtol=1e-5)
    np.testing.assert_allclose(advantages[:, 0], expected - c, rtol=1e-5)
    Q3 = 4 + gamma * c
    Q4 = 5 + gamma * c
    expected1 = np.array([1 + gamma * (2 + gamma * (3 + gamma * Q3))] + [0] * 4)
    np.testing.assert_allclose(returns[0, 1], expected1[0], rtol=1e-5)
    np.testing.assert_allclose(returns[3:, 1], [Q3, Q4], rtol=1e-5)
    every = np.stack([expected, [expected1[0], 2 + gamma * (3 + gamma * Q3), 3 + gamma * Q3, Q3, Q4]], 1)
    assert losses["value"].item() == pytest.approx(0.5 * np.mean((every - c) ** 2), rel=1e-5)
    assert actor.pop_episodes() == [{"reward": 6.0, "goals": 0, "wall_steps": 0, "novel_cells": 0, "length": 3},
                                    {"reward": 10.0, "goals": 0, "wall_steps": 0, "novel_cells": 1, "length": 4}]


@pytest.mark.parametrize("weight", [0.0, 0.5, 1.0])
def test_wall_penalty_weight_reweights_only_wall_steps(weight):
    """Steps 2 and 3 touch a wall: their rewards in the returns move by (weight - 1) x -0.2."""
    gamma, c = 0.9, 0.5
    actor = BatchedActor([ScriptedEnv(length=10, wall_steps=(2, 3))], constant_value_model(c),
                         np.random.default_rng(0))
    ro = actor.collect(4)
    assert ro.walls[:, 0].tolist() == [False, True, True, False]
    _, returns, _ = learn(actor.model, ro, tiny_config(gamma=gamma, gae_lambda=1.0, reward_scale=1.0,
                                                       wall_penalty_weight=weight, novelty_bonus=0.0))
    shift = (weight - 1.0) * -0.2
    r = [1.0, 2.0 + shift, 3.0 + shift, 4.0]
    expected = [sum(gamma ** j * r[i + j] for j in range(4 - i)) + gamma ** (4 - i) * c for i in range(4)]
    np.testing.assert_allclose(returns[:, 0], expected, rtol=1e-5)
    actor.collect(6)                        # the episode's last step is step 10
    assert actor.pop_episodes() == [{"reward": 55.0, "goals": 0, "wall_steps": 2, "novel_cells": 3,
                                     "length": 10}]  # cells x = 1, 2, 3 at steps 4, 7, 10


def test_novelty_bonus_pays_each_cells_first_entry_per_trip():
    """Env 0 respawns at its 6th step (back to x = 0.05 m), env 1's episode ends at its 5th (the
    reset takes no step): each enters cell x = 1 on the 4th step of every trip (x = 1.25 m) and
    nowhere else new; those steps earn the bonus."""
    gamma, c, bonus = 0.9, 0.5, 0.5
    envs = [ScriptedEnv(length=20, respawn_steps=(6,)), ScriptedEnv(length=5)]
    actor = BatchedActor(envs, constant_value_model(c), np.random.default_rng(0))
    ro = actor.collect(10)
    novel = [False, False, False, True, False, False, False, False, False, True]
    assert ro.novel[:, 0].tolist() == novel                 # trip 2 starts at index 5, at x = 0.05
    assert np.flatnonzero(ro.novel[:, 1]).tolist() == [3, 8]  # episode 2's first step is index 5
    config = tiny_config(gamma=gamma, gae_lambda=1.0, reward_scale=1.0, novelty_bonus=bonus,
                         novelty_schedule="constant")
    _, returns, _ = learn(actor.model, ro, config)
    r = [t + 1 + bonus * n for t, n in enumerate(novel)]
    expected = [sum(gamma ** j * r[i + j] for j in range(10 - i)) + gamma ** (10 - i) * c for i in range(10)]
    np.testing.assert_allclose(returns[:, 0], expected, rtol=1e-5)
    _, plain, _ = learn(actor.model, ro, dataclasses.replace(config, novelty_bonus=0.0))
    assert np.all(returns[:, 0] > plain[:, 0])
    episodes = actor.pop_episodes()                          # env 1's two episodes
    assert episodes[0]["reward"] == 15.0                     # the environment's reward has no bonus
    assert [e["novel_cells"] for e in episodes] == [1, 1]


def test_novelty_bonus_is_held_by_default_and_fades_to_zero_at_the_last_step_on_request():
    held = tiny_config(novelty_bonus=0.4, total_steps=1000)
    assert held.novelty_schedule == "constant"
    assert held.novelty_bonus_at(0) == held.novelty_bonus_at(1000) == held.novelty_bonus_at(10 ** 6) == 0.4
    config = tiny_config(novelty_bonus=0.4, total_steps=1000, novelty_schedule="linear")
    assert config.novelty_bonus_at(0) == 0.4 and config.novelty_bonus_at(1000) == 0.0
    assert config.novelty_bonus_at(750) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="novelty_bonus"):
        tiny_config(novelty_bonus=-1.0)
    with pytest.raises(ValueError, match="novelty_schedule.*'cosine'"):
        tiny_config(novelty_schedule="cosine")


def test_a_split_rollout_is_what_its_environments_alone_give():
    """Each group of a split rollout learns as if its environments had been the only ones: the
    same returns and, the groups being equal in size, losses whose mean is the whole rollout's."""
    envs = [ScriptedEnv(length=n) for n in (3, 4, 5, 6)]
    model = NavA3C(NavA3CConfig(image_size=32))
    ro = BatchedActor(envs, model, np.random.default_rng(0)).collect(7)
    config = tiny_config(envs_per_worker=4, update_groups=2)
    whole, returns, _ = learn(model, ro, config)
    parts = ro.split(2)
    assert [p.actions.shape for p in parts] == [(7, 2), (7, 2)] and sum(p.steps for p in parts) == ro.steps
    for g, part in enumerate(parts):
        np.testing.assert_array_equal(part.rgb, ro.rgb[:, 2 * g:2 * g + 2])
        torch.testing.assert_close(part.state0[1], ro.state0[1][2 * g:2 * g + 2])
        _, part_returns, _ = learn(model, part, config)
        np.testing.assert_allclose(part_returns, returns[:, 2 * g:2 * g + 2], rtol=1e-5)
    split = [learn(model, part, config)[0] for part in parts]
    for term in ("policy", "value", "entropy", "depth1", "loop", "total"):
        mean = (split[0][term].item() + split[1][term].item()) / 2
        assert mean == pytest.approx(whole[term].item(), rel=1e-4, abs=1e-6), term
    with pytest.raises(ValueError, match="cannot split a rollout of 4 environments into 3 groups"):
        ro.split(3)
    with pytest.raises(ValueError, match=r"update_groups must divide envs_per_worker \(4\), got 3"):
        tiny_config(envs_per_worker=4, update_groups=3)


def test_gae_hand_computed_and_lambda_one_is_n_step():
    r, v, gamma, lam = np.array([1.0, 0.0, 2.0]), np.array([0.5, 0.2, 0.1]), 0.9, 0.8
    ended = np.array([False, True, False])
    final = np.array([0.0, 0.3, 0.0])
    ret, adv = gae_returns(r, ended, final, v, 0.7, gamma, lam)
    d2 = 2.0 + gamma * 0.7 - 0.1
    d1 = 0.0 + gamma * 0.3 - 0.2                              # looks at the final value, not v[2]
    d0 = 1.0 + gamma * 0.2 - 0.5
    np.testing.assert_allclose(adv, [d0 + gamma * lam * d1, d1, d2], rtol=1e-6)
    np.testing.assert_allclose(ret, adv + v, rtol=1e-6)
    ret1, _ = gae_returns(r, ended, final, v, 0.7, gamma, 1.0)
    np.testing.assert_allclose(ret1, [1 + gamma * (0 + gamma * 0.3), gamma * 0.3, 2 + gamma * 0.7], rtol=1e-6)


def test_vtrace_weights_hand_computed_and_ones_are_gae():
    r, v, gamma, lam = np.array([1.0, 0.0, 2.0]), np.array([0.5, 0.2, 0.1]), 0.9, 0.8
    ended = np.array([False, True, False])
    final = np.array([0.0, 0.3, 0.0])
    rho = np.array([0.5, 0.25, 1.0])
    ret, adv = gae_returns(r, ended, final, v, 0.7, gamma, lam, rho)
    d2 = 2.0 + gamma * 0.7 - 0.1
    d1 = 0.0 + gamma * 0.3 - 0.2
    d0 = 1.0 + gamma * 0.2 - 0.5
    np.testing.assert_allclose(adv, [0.5 * (d0 + gamma * lam * 0.25 * d1), 0.25 * d1, d2], rtol=1e-6)
    np.testing.assert_allclose(ret, adv + v, rtol=1e-6)
    on_policy = gae_returns(r, ended, final, v, 0.7, gamma, lam, np.ones(3))
    for a, b in zip(on_policy, gae_returns(r, ended, final, v, 0.7, gamma, lam)):
        np.testing.assert_array_equal(a, b)


def _policy_head_preferring(model: NavA3C, action: int | None) -> NavA3C:
    """Zeroes ``model``'s policy head: a uniform policy, or (``action``) one that takes only it."""
    with torch.no_grad():
        model.policy.weight.zero_()
        model.policy.bias.zero_()
        if action is not None:
            model.policy.bias[action] = 30.0
    return model


def test_learn_weighs_a_rollout_acted_by_other_weights():
    """Acted by a uniform policy, learned by one that only takes action 0: the V-trace weight
    is 1 (clipped) where action 0 was taken and ~0 elsewhere, and so is every advantage there."""
    torch.manual_seed(0)
    behaviour = _policy_head_preferring(NavA3C(NavA3CConfig(image_size=32)), None)
    ro = BatchedActor([ScriptedEnv(length=50), ScriptedEnv(length=50)], behaviour,
                      np.random.default_rng(0)).collect(12)
    np.testing.assert_allclose(ro.behaviour_logp, np.log(0.25), rtol=1e-6)
    config = tiny_config(gae_lambda=1.0, vtrace=True)
    on, on_returns, _ = learn(behaviour, ro, config)          # the weights that acted
    assert on["rho"].item() == pytest.approx(1.0, abs=1e-6)
    _, plain_returns, _ = learn(behaviour, ro, dataclasses.replace(config, vtrace=False))
    np.testing.assert_allclose(on_returns, plain_returns, rtol=1e-5)

    target = _policy_head_preferring(NavA3C(NavA3CConfig(image_size=32)), 0)
    target.load_state_dict({k: v for k, v in behaviour.state_dict().items() if not k.startswith("policy")},
                           strict=False)
    off, _, advantages = learn(target, ro, config)
    taken = ro.actions == 0
    assert 0 < taken.sum() < taken.size
    assert off["rho"].item() == pytest.approx(taken.mean(), abs=1e-6)
    np.testing.assert_allclose(advantages[~taken], 0.0, atol=1e-6)
    assert np.all(advantages[taken] != 0)


@pytest.mark.parametrize("velocity_input", [False, True])
def test_policy_step_matches_model_step(velocity_input):
    torch.manual_seed(0)
    model = NavA3C(A3CConfig(task=TaskSpec(image_size=32), net=NavA3CConfig(velocity_input=velocity_input)).net)
    state = tuple(torch.randn(s.shape) for s in model.initial_state(3))
    rgb = np.random.default_rng(0).integers(0, 256, (3, 32, 32, 3), dtype=np.uint8)
    prev_action, prev_reward = np.array([-1, 2, 0]), np.array([0.7, 10.0, -0.2], np.float32)
    velocity = torch.randn(3, 3) if velocity_input else None
    with torch.no_grad():
        logits, value, new = policy_step(model, rgb, prev_action, prev_reward, state, velocity)
        ref = model.step(torch.from_numpy(rgb), torch.from_numpy(prev_action),
                         torch.from_numpy(prev_reward), state, velocity=velocity)
    torch.testing.assert_close(logits, ref.logits, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(value, ref.value, atol=1e-5, rtol=1e-5)
    for a, b in zip(new, ref.state):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    if velocity_input:
        with pytest.raises(ValueError, match="pass velocity"):
            model.step(torch.from_numpy(rgb), torch.from_numpy(prev_action), torch.from_numpy(prev_reward), state)


def test_reward_input_is_scaled():
    """reward_input_scale multiplies the previous reward before LSTM1: scale 0.1 with reward 10
    acts exactly like scale 1 with reward 1."""
    torch.manual_seed(0)
    a = NavA3C(NavA3CConfig(image_size=32, reward_input_scale=0.1))
    b = NavA3C(NavA3CConfig(image_size=32, reward_input_scale=1.0))
    b.load_state_dict(a.state_dict())
    rgb = torch.randint(0, 256, (2, 1, 32, 32, 3), dtype=torch.uint8)
    act = torch.zeros(2, 1)
    out_a = a(rgb, act, torch.full((2, 1), 10.0), a.initial_state(1))
    out_b = b(rgb, act, torch.full((2, 1), 1.0), b.initial_state(1))
    torch.testing.assert_close(out_a.logits, out_b.logits)
    out_c = b(rgb, act, torch.full((2, 1), 10.0), b.initial_state(1))
    assert not torch.allclose(out_a.logits, out_c.logits)


@pytest.mark.parametrize("kw", [{}, {"loop_max_gap": 40}, {"loop_min_gap": 15},
                                {"loop_reset_on_respawn": False}])
def test_loop_tracker_equals_episode_labels(kw):
    """Three episodes tracked together, with respawns, equal the episode-level definition."""
    cfg = NavA3CConfig(**kw)
    rng = np.random.default_rng(1)
    pos = np.cumsum(rng.normal(0, 0.3, (3, 300, 2)), axis=1) % 3.0   # wander in a 3 m box
    respawns = np.zeros((3, 300), bool)
    respawns[1, 120] = respawns[2, 60] = respawns[2, 200] = True
    tracker = LoopClosureTracker(cfg, batch=3, capacity=16)           # grows past its capacity
    labels = np.stack([tracker.add(pos[:, t], respawns[:, t]) for t in range(300)], axis=1)
    for k in range(3):
        np.testing.assert_array_equal(labels[k], loop_closure_labels(pos[k], cfg, respawns[k]))
    assert 0 < np.mean(labels) < 1


def test_loop_labels_forget_the_path_before_a_respawn():
    """Out 2 m and back is a loop; the same return right after a respawn teleport is not."""
    cfg = NavA3CConfig()
    out_and_back = np.array([[0.2 * i, 0] for i in range(11)] + [[2 - 0.2 * i, 0] for i in range(1, 11)])
    labels = loop_closure_labels(out_and_back, cfg)
    assert labels[-1] == 1.0
    respawn = np.zeros(len(out_and_back), bool)
    respawn[12] = True                                                 # teleported mid-way back
    assert loop_closure_labels(out_and_back, cfg, respawn)[-1] == 0.0


def test_depth_crop_scales_with_image_size():
    from mjnav.agents.nav_a3c import depth_crop_for

    assert depth_crop_for(84) == (32, 52, 2, 82) == NavA3CConfig().depth_crop
    assert depth_crop_for(32) == (12, 20, 0, 32)
    cfg = A3CConfig(task=TaskSpec(image_size=42, action_set="mirowski8"))   # net fitted to the task's specs
    assert cfg.net.image_size == 42 and cfg.net.depth_crop == depth_crop_for(42)
    assert cfg.net.num_actions == 8
    env = cfg.task.load(0)
    try:  # The specs the config was fitted to are the environment's own.
        assert env.observation_spec() == cfg.task.observation_spec()
        assert env.action_spec() == cfg.task.action_spec()
    finally:
        env.close()
    out = NavA3C(cfg.net)(torch.zeros(1, 1, 42, 42, 3, dtype=torch.uint8), torch.zeros(1, 1),
                          torch.zeros(1, 1), NavA3C(cfg.net).initial_state(1))
    assert out.depth1_logits.shape == (1, 1, 64, 8)


# --- gradients and the shared optimizers -------------------------------------------------------

def test_apply_gradients_hands_over_fresh_grads_every_update():
    cfg = NavA3CConfig(image_size=32)
    local, shared = NavA3C(cfg), NavA3C(cfg)
    x = (torch.randint(0, 255, (2, 1, 32, 32, 3), dtype=torch.uint8), torch.zeros(2, 1), torch.zeros(2, 1))
    for scale in (1.0, -3.0):
        local.zero_grad(set_to_none=True)
        out = local(*x, local.initial_state(1))
        (scale * (out.value.sum() + out.logits.sum())).backward()
        apply_gradients(local, shared, max_norm=1e9)
        for lp, sp in zip(local.parameters(), shared.parameters()):
            assert (sp.grad is None) == (lp.grad is None)
            if lp.grad is not None:
                torch.testing.assert_close(sp.grad, lp.grad)   # this update's, not the first one's


def test_update_applies_one_step_and_refuses_a_non_finite_one():
    """One update adds the rollout's T x K steps to the counter and moves the shared weights by
    the optimizer's step from the local model's gradient; a NaN loss raises and changes nothing."""
    import multiprocessing as mp

    config = tiny_config(envs_per_worker=2, lr_schedule="constant")
    local, shared = NavA3C(config.net), NavA3C(config.net)
    shared.load_state_dict(local.state_dict())
    ro = BatchedActor([ScriptedEnv(length=4), ScriptedEnv(length=5)], local,
                      np.random.default_rng(0)).collect(6)
    optimizer = SharedAdam(shared.parameters(), lr=config.lr)
    step = mp.Value("l", 100)
    before = [p.detach().clone() for p in shared.parameters()]
    stats = update(local, shared, optimizer, ro, config, step)
    assert step.value == 100 + 6 * 2 and stats["steps"] == 12
    assert stats["grad_norm"] > 0 and stats["clipped"] == (stats["grad_norm"] > config.max_grad_norm)
    # Adam's first step moves every weight with a gradient by about lr (its bias-corrected m/v).
    moved = [float((p.detach() - b).abs().max()) for p, b in zip(shared.parameters(), before)]
    assert max(moved) == pytest.approx(config.lr, rel=0.01)
    after = [p.detach().clone() for p in shared.parameters()]
    with pytest.raises(NonFiniteUpdate, match="loss nan, gradient norm nan; the update was not applied"):
        update(local, shared, optimizer, ro, config, step, poison=True)
    assert step.value == 112
    for p, a in zip(shared.parameters(), after):
        torch.testing.assert_close(p.detach(), a, rtol=0, atol=0)


@pytest.mark.parametrize("name", ["adam", "rmsprop"])
def test_shared_optimizers_match_torch_and_live_in_shared_memory(name):
    torch.manual_seed(0)
    ours_p = [torch.randn(5, 3, requires_grad=True), torch.randn(4, requires_grad=True)]
    ref_p = [p.detach().clone().requires_grad_() for p in ours_p]
    if name == "adam":
        ours, ref = SharedAdam(ours_p, lr=0.01, eps=1e-5), torch.optim.Adam(ref_p, lr=0.01, eps=1e-5)
    else:
        ours, ref = SharedRMSprop(ours_p, lr=0.01, eps=1e-5), torch.optim.RMSprop(ref_p, lr=0.01, eps=1e-5)
    for st in ours.state:                                   # eager, shared, with a step counter
        assert "step" in st and all(v.is_shared() for v in st.values())
    for k in range(3):
        g = [torch.randn_like(p) for p in ours_p]
        for p, q, gi in zip(ours_p, ref_p, g):
            p.grad, q.grad = gi.clone(), gi.clone()
        ours.step()
        ref.step()
    for p, q in zip(ours_p, ref_p):
        torch.testing.assert_close(p, q)
    assert float(ours.state[0]["step"]) == 3
    # The state dict round trip copies into the same shared tensors.
    sd = _clone_state(ours.state_dict())
    kept = [st[k].data_ptr() for st in ours.state for k in st]
    for st in ours.state:
        for v in st.values():
            v.zero_()
    ours.load_state_dict(sd)
    assert [st[k].data_ptr() for st in ours.state for k in st] == kept
    assert float(ours.state[0]["step"]) == 3
    with pytest.raises(ValueError, match="parameters"):
        SharedAdam([torch.zeros(2, requires_grad=True)]).load_state_dict(sd)


def _run_one_update(ctx, rank, config, shared, optimizer, global_step, messages, stop):
    proc = start_worker(ctx, rank, 0, config, shared, optimizer, global_step, messages, stop,
                            max_updates=1, report_deltas=True)
    deltas, deadline = None, time.monotonic() + 120
    while True:
        kind, r, payload = messages.get(timeout=max(1.0, deadline - time.monotonic()))
        if kind == "error":
            pytest.fail(payload)
        if kind == "update":
            deltas = payload["deltas"]
        if kind == "done":
            break
    proc.join(timeout=30)
    assert proc.exitcode == 0
    return deltas


def test_two_real_workers_each_update_the_shared_model():
    """Two spawned worker processes, one update each: both change the shared weights and state."""
    config = tiny_config(workers=2, total_steps=10**6)
    shared, optimizer = restore_training_state(config, None)
    ctx = torch.multiprocessing.get_context(START_METHOD)
    global_step, messages, stop = ctx.Value("q", 0), ctx.Queue(), ctx.Event()
    snap = lambda: [p.detach().clone() for p in shared.parameters()]  # noqa: E731
    before = snap()
    d0 = _run_one_update(ctx, 0, config, shared, optimizer, global_step, messages, stop)
    after0 = snap()
    d1 = _run_one_update(ctx, 1, config, shared, optimizer, global_step, messages, stop)
    after1 = snap()
    for b, a0, a1, x0, x1 in zip(before, after0, after1, d0, d1):
        torch.testing.assert_close(a0 - b, torch.from_numpy(x0), atol=1e-6, rtol=0)
        torch.testing.assert_close(a1 - a0, torch.from_numpy(x1), atol=1e-6, rtol=0)
    assert all(np.abs(x).max() > 0 for x in d0) and all(np.abs(x).max() > 0 for x in d1)
    assert any(not np.allclose(x0, x1) for x0, x1 in zip(d0, d1))   # different seeds, rollouts
    # The optimizer state that both children stepped is this process's: really shared.
    assert all(float(st["step"]) == 2 for st in optimizer.state)
    assert all(float(st["exp_avg_sq"].abs().sum()) > 0 for st in optimizer.state)
    assert global_step.value == 2 * config.batch_size



def test_a_worker_with_update_groups_makes_that_many_updates_per_rollout():
    """K=2 in 2 groups: two updates of one environment's rollout each, both applied to the shared
    model, each counting rollout x 1 agent steps."""
    config = tiny_config(update_groups=2, total_steps=10**6)
    assert config.batch_size == config.rollout
    shared, optimizer = restore_training_state(config, None)
    ctx = torch.multiprocessing.get_context(START_METHOD)
    global_step, messages, stop = ctx.Value("q", 0), ctx.Queue(), ctx.Event()
    proc = start_worker(ctx, 0, 0, config, shared, optimizer, global_step, messages, stop,
                        max_updates=2, report_deltas=True)
    updates = []
    while True:
        kind, _, payload = messages.get(timeout=120)
        if kind == "error":
            pytest.fail(payload)
        if kind == "update":
            updates.append(payload)
        if kind == "done":
            break
    proc.join(timeout=30)
    assert proc.exitcode == 0 and payload["updates"] == 2
    assert [u["steps"] for u in updates] == [config.rollout, config.rollout]
    assert global_step.value == 2 * config.batch_size
    assert all(float(st["step"]) == 2 for st in optimizer.state)
    first, second = (u["deltas"] for u in updates)
    assert any(np.abs(x).max() > 0 for x in second)
    assert any(not np.allclose(a, b) for a, b in zip(first, second))   # two groups, two gradients


def test_a_worker_given_non_finite_shared_weights_names_them_and_applies_nothing():
    config = tiny_config(total_steps=10**6)
    shared, optimizer = restore_training_state(config, None)
    with torch.no_grad():
        shared.policy.weight[0, 0] = float("nan")
    ctx = torch.multiprocessing.get_context(START_METHOD)
    global_step, messages, stop = ctx.Value("q", 0), ctx.Queue(), ctx.Event()
    before = [p.detach().clone() for p in shared.parameters()]
    proc = start_worker(ctx, 0, 0, config, shared, optimizer, global_step, messages, stop, max_updates=1)
    kinds = {}
    while "done" not in kinds and "error" not in kinds:
        kind, _, payload = messages.get(timeout=120)
        kinds[kind] = payload
    proc.join(timeout=30)
    assert "update 0: the shared weights are not finite (policy.weight)" in kinds["nonfinite"]
    assert "update" not in kinds and global_step.value == 0
    for b, a in zip(before, shared.parameters()):
        torch.testing.assert_close(a.detach(), b, equal_nan=True)

# --- RNG streams and checkpoints ---------------------------------------------------------------

def test_rng_streams_round_trip_through_a_weights_only_checkpoint(tmp_path):
    envs, rng = [ScriptedEnv(), ScriptedEnv()], np.random.default_rng(3)
    envs[1].task.random.rand(5)                                       # two different env streams
    state = capture_rng(rng, envs)
    draws = lambda: (rng.random(3).tolist(), np.random.rand(2).tolist(),  # noqa: E731
                     torch.rand(2).tolist(), [e.task.random.rand(2).tolist() for e in envs])
    first = draws()
    path = tmp_path / "rng.pt"
    torch.save(state, path)
    restore_rng(torch.load(path, weights_only=True), rng, envs)
    assert draws() == first
    with pytest.raises(ValueError, match="2 environments, this worker has 1"):
        restore_rng(state, rng, envs[:1])


@pytest.fixture
def saved_checkpoint(tmp_path):
    config = tiny_config()
    model, optimizer = restore_training_state(config, None)
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, config, model, optimizer, 40, {0: capture_rng(np.random.default_rng(0), [ScriptedEnv()])},
                    {"updates": 2})
    return config, model, path


def test_checkpoint_round_trip(saved_checkpoint):
    config, model, path = saved_checkpoint
    raw = torch.load(path, weights_only=True)                   # plain weights_only load works
    assert raw["format"] == CHECKPOINT_FORMAT and raw["global_step"] == 40
    ckpt = load_checkpoint(path, expected=config)
    assert ckpt.config == config and ckpt.global_step == 40 and 0 in ckpt.rng["workers"]
    for (k, a), b in zip(model.state_dict().items(), ckpt.model.state_dict().values()):
        torch.testing.assert_close(a, b, msg=k)
    assert not list(path.parent.glob(".*tmp*"))                  # atomic write left no temp file


def test_bad_checkpoints_give_clear_errors(saved_checkpoint, tmp_path):
    config, _, path = saved_checkpoint
    data = path.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"truncated\.pt: not a readable checkpoint \(truncated"):
        load_checkpoint(truncated)
    with pytest.raises(CheckpointError, match="missing.pt: no checkpoint file"):
        load_checkpoint(tmp_path / "missing.pt")
    other = tmp_path / "other.pt"
    torch.save([1, 2, 3], other)
    with pytest.raises(CheckpointError, match="other.pt: not an mjnav A3C checkpoint"):
        load_checkpoint(other)
    # Weights that do not fit the architecture named in the checkpoint's config.
    raw = torch.load(path, weights_only=True)
    raw["config"]["net"]["lstm2_size"] = 32
    wrong = tmp_path / "wrong.pt"
    torch.save(raw, wrong)
    with pytest.raises(CheckpointError, match=r"wrong.pt: wrong architecture.*lstm2"):
        load_checkpoint(wrong)
    # A checkpoint of another architecture than the one expected.
    with pytest.raises(CheckpointError, match=r"checkpoint.pt: wrong architecture: image_size"):
        load_checkpoint(path, expected=A3CConfig(task=TaskSpec(image_size=84)).net)
    raw = torch.load(path, weights_only=True)
    raw["global_step"] = "many"
    torch.save(raw, tmp_path / "step.pt")
    with pytest.raises(CheckpointError, match=r"step.pt: its global_step must be an int >= 0, got 'many'"):
        load_checkpoint(tmp_path / "step.pt")
    raw = torch.load(path, weights_only=True)
    raw["version"] = 1
    torch.save(raw, tmp_path / "v1.pt")
    with pytest.raises(CheckpointError, match=r"v1.pt: checkpoint version 1; this mjnav reads version 2"):
        load_checkpoint(tmp_path / "v1.pt")
    assert isinstance(CheckpointError("x"), ValueError)          # the CLI prints it on one line


def test_nan_weights_are_never_saved_and_never_loaded(saved_checkpoint, tmp_path):
    config, model, path = saved_checkpoint
    raw = torch.load(path, weights_only=True)
    raw["model"]["policy.weight"][0, 0] = float("nan")
    nan = tmp_path / "nan.pt"
    torch.save(raw, nan)
    with pytest.raises(CheckpointError, match=r"nan.pt: its weights are not finite .*policy.weight"):
        load_checkpoint(nan)
    env = config.task.load(0)
    try:
        with pytest.raises(CheckpointError, match=r"nan.pt: its weights are not finite"):
            NavA3CAgent(nan, env)                                   # what `mjnav eval` builds
    finally:
        env.close()
    before = path.read_bytes()
    with torch.no_grad():
        model.value.bias.fill_(float("inf"))
    _, optimizer = restore_training_state(config, None)
    with pytest.raises(NonFiniteWeights, match=r"at step 80: value.bias: 1 of 1 elements \(exp_avg 0, "
                                               r"exp_avg_sq 0 of them non-finite; step 0; largest finite \|w\| none\)"):
        save_checkpoint(path, config, model, optimizer, 80, {}, {})
    assert path.read_bytes() == before                            # the finite one is kept
    dump = torch.load(path.with_name(NONFINITE_NAME), weights_only=True)   # the state as it was
    assert dump["global_step"] == 80 and torch.isinf(dump["model"]["value.bias"]).all()
    assert set(dump["optimizer"]["state"][0]) == {"step", "exp_avg", "exp_avg_sq"}


# --- training runs -----------------------------------------------------------------------------

def _rows(run):
    import csv

    with open(run / "progress.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_crash_restart_checkpoint_and_resume(tmp_path, monkeypatch, capfd):
    """1 worker, 300 steps; the worker crashes once (injected) and is restarted; then resume to 600."""
    run = tmp_path / "run"
    config = tiny_config(eval_episodes=1)
    monkeypatch.setenv(FAULT_ENV, "0:2")
    s1 = train(config, run, show_progress=False)
    monkeypatch.delenv(FAULT_ENV)
    captured = capfd.readouterr()
    err = captured.err
    # Without a progress bar each log row prints a line with the run's total and the rate.
    assert re.search(r"^step \d+/300 \(\d+%\) \| \d+ steps/s \|", captured.out, re.M), captured.out
    assert "worker 0 crashed" in err and "Traceback" in err and "injected fault" in err
    assert "restarting worker 0 (1/3)" in err
    assert s1["worker_restarts"] == 1 and s1["global_step"] >= 300
    assert {"config.json", "progress.csv", "checkpoint.pt", "eval.json", "eval"} <= {p.name for p in run.iterdir()}
    assert any(p.name.startswith("events.out.tfevents") for p in run.iterdir())
    rows = _rows(run)
    assert set(PROGRESS_FIELDS) <= set(rows[0]) and int(rows[-1]["step"]) == s1["global_step"]
    assert rows[-1]["loss_total"] != "" and float(rows[-1]["loss_total"]) > 0
    assert 0 <= float(rows[-1]["grad_clipped"]) <= 1 and 0 <= float(rows[-1]["loop_positive"]) <= 1
    ev = json.loads((run / "eval.json").read_text())                # mjnav.evaluate's summary row
    assert ev["episodes"] == 1 and {"reward", "goals", "latency", "di", "spl"} <= set(ev)
    assert ev["global_step"] == s1["global_step"]
    assert (run / "eval" / "episodes.jsonl").read_text().count("\n") == 1

    ckpt1 = load_checkpoint(run / "checkpoint.pt", expected=config)
    assert ckpt1.global_step == s1["global_step"] and 0 in ckpt1.rng["workers"]
    assert ckpt1.stats["worker_restarts"] == 1
    updates1 = ckpt1.global_step // config.batch_size            # 1 worker: no Hogwild races
    assert all(float(st["step"]) == updates1 for st in ckpt1.optimizer_state["state"].values())
    # Restoring gives exactly the saved model and optimizer state.
    model, optimizer = restore_training_state(config, ckpt1)
    for i, st in enumerate(optimizer.state):
        for k, v in st.items():
            torch.testing.assert_close(v, ckpt1.optimizer_state["state"][i][k])
    for a, b in zip(model.state_dict().values(), ckpt1.model.state_dict().values()):
        torch.testing.assert_close(a, b)

    with pytest.raises(ValueError, match=r"already holds a run"):
        train(config, run, show_progress=False)
    with pytest.raises(ValueError, match=r"config differs.*lr: saved 0.001, now 0.002"):
        train(dataclasses.replace(config, lr=2e-3), run, resume=True)
    with pytest.raises(ValueError, match=r"already at step"):
        train(config, run, resume=True)

    with pytest.raises(ValueError, match=r"only total_steps may change.*eval_episodes: saved 1, now 0"):
        train(dataclasses.replace(config, total_steps=600, eval_episodes=0), run, resume=True)
    s2 = train(dataclasses.replace(config, total_steps=600), run, resume=True, show_progress=False)
    assert s2["start_step"] == ckpt1.global_step and s2["global_step"] >= 600
    ckpt2 = load_checkpoint(run / "checkpoint.pt")
    assert all(float(st["step"]) == ckpt2.global_step // config.batch_size
               for st in ckpt2.optimizer_state["state"].values())   # the counters continued
    assert ckpt2.stats["updates"] >= ckpt2.global_step // config.batch_size
    steps = [int(r["step"]) for r in _rows(run)]
    assert steps == sorted(steps) and steps[-1] == s2["global_step"] and ckpt1.global_step in steps
    assert json.loads((run / "config.json").read_text())["total_steps"] == 600

    # The trained checkpoint drives an Agent; a mismatched env is refused clearly.
    env = config.task.load(5)
    try:
        agent = NavA3CAgent(run, env, seed=1)                     # the run directory works too
        ts = env.reset()
        agent.reset()
        for _ in range(5):
            action = agent.act(ts)
            assert 0 <= action < 4
            ts = env.step(np.int32(action))
    finally:
        env.close()
    big = config.task.replace(image_size=40).load(0)
    try:
        with pytest.raises(ValueError, match="expects 32x32 RGB but the environment gives 40x40"):
            NavA3CAgent(run / "checkpoint.pt", big)
    finally:
        big.close()


def _start_cli_training(tmp_path, *extra):
    """`python -m mjnav train` on the corridor, 1 worker; returns (process, run dir) once it steps."""
    maze = tmp_path / "corridor.txt"
    maze.write_text(CORRIDOR)
    run = tmp_path / "run"
    args = ["--task", STAGE, "--maze", str(maze), "--episode-steps", "100", "--image-size", "32",
            "--workers", "1", "--envs-per-worker", "2", "--steps", "1e6", "--out", str(run),
            "--log-interval", "0.5", "--eval-episodes", "0", "--no-progress", *extra]
    proc = subprocess.Popen([sys.executable, "-m", "mjnav", "train", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if (run / "progress.csv").exists() and any(int(r["step"]) > 0 for r in _rows(run)):
            break
        time.sleep(0.3)
    assert proc.poll() is None, proc.communicate()
    return proc, run


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_saves_a_checkpoint_and_exits(tmp_path, signum):
    """SIGINT (Ctrl-C) or SIGTERM (a scheduler's stop) to `mjnav train`: checkpoint, exit 130."""
    proc, run = _start_cli_training(tmp_path)
    try:
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert "interrupted at step" in err and "--resume" in err
    ckpt = load_checkpoint(run / "checkpoint.pt")
    assert ckpt.global_step > 0 and ckpt.config.total_steps == 10**6


def _survivors(pids: list[int], seconds: float) -> list[int]:
    """The processes of ``pids`` still alive after waiting up to ``seconds``; they are then killed."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.2)
    left = [p for p in pids if alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    return left


def test_workers_exit_within_seconds_after_kill_9_of_the_trainer(tmp_path):
    """kill -9 of `mjnav train` leaves no worker behind (they would hold ~460 MB each)."""
    proc, _ = _start_cli_training(tmp_path, "--workers", "2")
    workers = [p for p in children(proc.pid)
               if "multiprocessing" in (cmd := cmdline(p)) and "resource_tracker" not in cmd]
    assert len(workers) >= 2, workers
    proc.kill()
    proc.communicate()
    left = _survivors(workers, seconds=15)
    assert not left, f"workers {left} outlived their killed parent by 15 s"


def test_workers_exit_when_the_trainer_dies_while_they_start(tmp_path):
    """kill -9 of the trainer while its workers still import: they are orphans from the start."""
    maze = tmp_path / "corridor.txt"
    maze.write_text(CORRIDOR)
    proc = subprocess.Popen([sys.executable, "-m", "mjnav", "train", "--task", STAGE, "--maze", str(maze),
                             "--image-size", "32", "--workers", "2", "--out", str(tmp_path / "run"),
                             "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline, workers = time.monotonic() + 60, []
    while time.monotonic() < deadline and len(workers) < 2:
        workers = [p for p in children(proc.pid) if "spawn_main" in cmdline(p)]
        time.sleep(0.05)
    proc.kill()
    proc.communicate()
    assert len(workers) == 2
    left = _survivors(workers, seconds=60)                         # they finish importing first
    assert not left, f"workers {left} outlived their parent, killed while they started"


def test_non_finite_training_stops_with_a_clear_error_and_keeps_the_finite_checkpoint(tmp_path, monkeypatch):
    run = tmp_path / "run"
    config = tiny_config(total_steps=10**6, checkpoint_interval_s=1e-3, log_interval_s=0.2)
    monkeypatch.setenv(FAULT_ENV, "0:3:nan")                       # worker 0's 4th update is NaN
    with pytest.raises(NonFiniteWeights, match=r"update 3: loss nan.*not applied.*keeps the last finite"):
        train(config, run, show_progress=False)
    ckpt = load_checkpoint(run / "checkpoint.pt")                   # loads: it is finite
    assert ckpt.global_step <= 3 * config.batch_size               # nothing after the NaN update
    assert not (run / NONFINITE_NAME).exists()                     # a NaN loss, the weights finite


def test_weights_gone_infinite_stop_training_and_their_state_is_kept_for_a_post_mortem(tmp_path, monkeypatch):
    run = tmp_path / "run"
    config = tiny_config(total_steps=10**6, checkpoint_interval_s=1e-3, log_interval_s=0.2)
    name, first = next(NavA3C(config.net).named_parameters())
    monkeypatch.setenv(FAULT_ENV, "0:3:inf")                       # after worker 0's 4th step
    # The next update's loss or the next checkpoint finds it, whichever comes first; the moments
    # stay finite, so the report points at the weight, not at a gradient.
    with pytest.raises(NonFiniteWeights, match=rf"{re.escape(name)}: 1 of {first.numel()} elements "
                                               r"\(exp_avg 0, exp_avg_sq 0 of them non-finite"):
        train(config, run, show_progress=False)
    dump = torch.load(run / NONFINITE_NAME, weights_only=True)
    assert torch.isinf(dump["model"][name].view(-1)[0]) and torch.isfinite(dump["model"][name].view(-1)[1:]).all()
    assert dump["global_step"] >= 4 * config.batch_size
    ckpt = load_checkpoint(run / "checkpoint.pt")                   # the last finite one loads
    assert ckpt.global_step <= dump["global_step"]


def test_too_many_workers_are_capped_with_a_warning():
    n, warning = usable_workers(500)
    assert 1 <= n <= 4 * (os.cpu_count() or 1)
    assert "500 workers asked for" in warning and f"using {n}" in warning
    assert usable_workers(1) == (1, None)


def test_train_argument_parsing(tmp_path):
    parser = cli.build_parser()
    parse = lambda *a: cli.train_config_from_args(parser.parse_args(["train", *a, "--out", str(tmp_path)]))  # noqa: E731
    cfg = parse("--task", "random_goal_random_spawn_random_map", "--train-maps", "1,5,9-12",
                "--steps", "2e6", "--workers", "2", "--lr", "1e-4", "--net", "depth2=false",
                "--image-size", "64", "--optimizer", "rmsprop", "--envs-per-worker", "4",
                "--gae-lambda", "1", "--entropy-coef", "0.02", "--set", "depth1_coef=33",
                "--update-groups", "2", "--vtrace")
    assert cfg.vtrace is True and parse("--task", STAGE).vtrace is False
    assert cfg.task.train_map_ids == (1, 5, 9, 10, 11, 12) and cfg.total_steps == 2_000_000
    assert cfg.workers == 2 and cfg.lr == 1e-4 and cfg.optimizer == "rmsprop"
    assert cfg.envs_per_worker == 4 and cfg.gae_lambda == 1.0 and cfg.entropy_coef == 0.02
    assert cfg.depth1_coef == 33.0 and cfg.update_groups == 2 and cfg.batch_size == 40 * 4 // 2
    assert cfg.net.depth2 is False and cfg.net.image_size == 64
    assert parse("--task", STAGE, "--map", "130").task.map_id == 130
    assert parse("--task", STAGE, "--episode-steps", "50").task.episode_steps == 50
    paper = parse("--task", STAGE, "--config", "paper")
    assert (paper.lr, paper.gae_lambda, paper.reward_scale, paper.entropy_coef, paper.depth1_coef,
            paper.envs_per_worker, paper.net.reward_input_scale) == (1e-4, 1.0, 1.0, 1e-3, 33.0, 1, 1.0)
    assert parse("--task", STAGE, "--config", "paper", "--lr", "3e-4").lr == 3e-4   # options win
    for bad, match in (((), "--task is required"),
                       (("--task", "nope"), "unknown nav_maze task"),
                       (("--task", "random_goal_random_spawn_random_map", "--map", "3"), "--map applies"),
                       (("--task", STAGE, "--train-maps", "1-3"), "random-map stage only"),
                       (("--task", "random_goal_random_spawn_random_map", "--train-maps", "5-1"), "bad map id range"),
                       (("--task", STAGE, "--lr", "-1"), "lr must be a number > 0"),
                       (("--task", STAGE, "--workers", "0"), "workers must be an int >= 1"),
                       (("--task", STAGE, "--envs-per-worker", "0"), "envs_per_worker must be an int >= 1"),
                       (("--task", STAGE, "--gae-lambda", "1.5"), r"gae_lambda must be a number in \[0, 1\]"),
                       (("--task", STAGE, "--gamma", "1.5"), "gamma"),
                       (("--task", STAGE, "--image-size", "8"), "image_size"),
                       (("--task", STAGE, "--net", "lstm3=4"), "unknown NavA3CConfig field"),
                       (("--task", STAGE, "--set", "colour=4"), "not an A3CConfig field"),
                       (("--task", STAGE, "--maze", str(tmp_path / "none.txt")), "cannot read --maze")):
        with pytest.raises(ValueError, match=match):
            parse(*bad)
    with pytest.raises(ValueError, match=r"unknown task spec fields \['colour'\]"):
        A3CConfig(task={"colour": 3})
    with pytest.raises(ValueError, match="task must be a mjnav.suite.TaskSpec"):
        A3CConfig(task=3)
    cfg = A3CConfig(task=TaskSpec(episode_steps=50))
    assert A3CConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_version_1_configs_are_read_as_their_task():
    """config.json files from before TaskSpec (the task's fields flat) still load and resume."""
    v1 = {"task": "random_goal_random_spawn_random_map", "map_set": "09x09-training", "map_id": 127,
          "train_map_ids": [1, 2, 3], "apple_prob": 0.5, "image_size": 32,
          "task_kwargs": {"episode_steps": 60}, "workers": 1, "net": {"image_size": 32}}
    cfg = A3CConfig.from_dict(v1)
    assert cfg.task == TaskSpec("random_goal_random_spawn_random_map", train_map_ids=(1, 2, 3),
                                apple_prob=0.5, image_size=32, episode_steps=60)
    assert cfg.lr_schedule == "constant"       # version 1 without the key predates the schedule
    assert cfg.novelty_bonus == 0.0            # and the novelty bonus
    assert cfg.to_dict()["config_version"] == 2 and A3CConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="config_version 7 is not one this mjnav reads"):
        A3CConfig.from_dict({**cfg.to_dict(), "config_version": 7})


def test_configs_from_before_the_novelty_bonus_resume_without_it():
    d = A3CConfig(novelty_bonus=0.5).to_dict()
    del d["novelty_bonus"]                     # as config.json files written before the bonus
    assert A3CConfig.from_dict(d).novelty_bonus == 0.0


def test_new_runs_get_the_default_novelty_bonus(tmp_path):
    """Dicts of overrides (``mjnav train``'s options, the suite's grid) are not old config files."""
    default = A3CConfig().novelty_bonus
    assert default > 0
    assert A3CConfig.from_dict({"task": {"stage": STAGE}}).novelty_bonus == default
    parser = cli.build_parser()
    parse = lambda *a: cli.train_config_from_args(parser.parse_args(["train", "--task", STAGE, *a, "--out", str(tmp_path)]))  # noqa: E731
    assert parse().novelty_bonus == default
    assert parse("--novelty-bonus", "0").novelty_bonus == 0.0
    assert parse("--novelty-schedule", "constant").novelty_schedule == "constant"
    assert parse("--novelty-schedule", "linear").novelty_schedule == "linear"
    assert parse("--config", "paper").novelty_bonus == 0.0
    spec = TrainSpec(stage=STAGE, map_set="09x09-training", map_ids=(127,), steps=1000, seed=0, workers=1,
                     image_size=32, episode_steps=60, apple_prob=0.25, random_textures=False)
    assert spec.a3c_config().novelty_bonus == default


def test_log_line_and_durations():
    """The line a run without a progress bar prints: its place in the run, rate, ETA and means."""
    assert [format_duration(s) for s in (0.4, 59, 61, 3569, 3599, 7530)] == \
        ["0 s", "59 s", "1 min", "59 min", "1 h 00 min", "2 h 06 min"]
    row = dict.fromkeys(PROGRESS_FIELDS, "")
    row.update(step=500_000, steps_per_s=812.4, episode_reward=37.456, goals=3.25, loss_total=1.9,
               loss_entropy=0.913)
    assert log_line(row, 2_000_000, 1850.0) == ("step 500000/2000000 (25%) | 812 steps/s | eta 31 min | "
                                                "episode reward 37.46 | goals 3.2 | loss 1.900 | entropy 0.91")
    # No episode ended and no update in the interval; the last row has no ETA.
    row.update(step=2_000_000, episode_reward="", goals="", loss_total="", loss_entropy="")
    assert log_line(row, 2_000_000, 0.0) == ("step 2000000/2000000 (100%) | 812 steps/s | "
                                             "episode reward - | goals - | loss - | entropy -")


def test_is_checkpoint_path(tmp_path):
    (tmp_path / "run").mkdir()
    assert not is_checkpoint_path("random") and not is_checkpoint_path(str(tmp_path / "run"))
    (tmp_path / "run" / "checkpoint.pt").write_bytes(b"")
    assert is_checkpoint_path(str(tmp_path / "run")) and is_checkpoint_path("runs/x/checkpoint.pt")
    assert resolve_checkpoint_path(tmp_path / "run") == str(tmp_path / "run" / "checkpoint.pt")


@pytest.mark.slow
def test_short_training_beats_random(tmp_path):
    """2 workers, 60k steps in the corridor: the sampled policy clearly beats random actions."""
    from mjnav.agents.base import RandomAgent

    episodes = 10
    # 10-step rollouts: 3000 updates in 60k steps (the default 40 gives a quarter as many, too
    # few here).  At 30k steps the outcome varied with the workers' interleaving (evaluated
    # rewards 6.4 and 49.6, and once 0.1 goals per episode, in three runs); at 60k three runs
    # gave 110.9-115.9 against random's -7.7.
    config = tiny_config(workers=2, total_steps=60_000, eval_episodes=episodes, log_interval_s=5.0,
                         rollout=10, gae_lambda=0.95,
                         task=TaskSpec(STAGE, image_size=32, maze=CORRIDOR, episode_steps=200))
    summary = train(config, tmp_path / "run", show_progress=False)
    trained = summary["eval"]["reward"]
    env = config.task.load(123)
    try:
        agent, rewards = RandomAgent(env, seed=0), []
        for _ in range(episodes):
            ts, total = env.reset(), 0.0
            while not ts.last():
                ts = env.step(np.int32(agent.act(ts)))
                total += ts.reward
            rewards.append(total)
    finally:
        env.close()
    random_mean = float(np.mean(rewards))
    print(f"trained {trained:.2f} vs random {random_mean:.2f}")
    assert trained > random_mean + 5.0, (trained, random_mean)
    assert summary["eval"]["goals"] > 0.5
