"""Tests of mjnav.agents.nav_a3c: shapes, sequence/step equivalence, auxiliary targets, losses."""

import json
import math

import numpy as np
import pytest
import torch

from mjnav.agents.nav_a3c import (NavA3C, NavA3CConfig, a3c_losses, depth_targets,
                                  discounts_from_dones, loop_closure_labels, n_step_returns,
                                  quantile_bin_edges)
from mjnav.train import A3CConfig
from mjnav.train.learner import total_loss

torch.set_num_threads(1)


def _inputs(T, B, num_actions=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randint(0, 256, (T, B, 84, 84, 3), dtype=torch.uint8, generator=g)
    prev_action = torch.randint(-1, num_actions, (T, B), generator=g)
    prev_reward = torch.randn(T, B, generator=g)
    return rgb, prev_action, prev_reward


def _random_state(model, B, seed=1):
    g = torch.Generator().manual_seed(seed)
    return tuple(torch.randn(s.shape, generator=g) for s in model.initial_state(B))


# --- config -----------------------------------------------------------------------------------

def test_config_json_round_trip_and_validation():
    cfg = NavA3CConfig(num_actions=8, loop_closure=False, depth_bin_edges=(1, 2, 3, 4, 5, 6, 7))
    again = NavA3CConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg
    assert again.depth_bin_edges == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)
    assert cfg.depth_cells == 64
    with pytest.raises(ValueError, match="unknown"):
        NavA3CConfig.from_dict({"lstm3": 3})
    with pytest.raises(ValueError):
        NavA3CConfig(depth_bin_edges=(1.0, 0.5, 2, 3, 4, 5, 6))     # not increasing
    with pytest.raises(ValueError):
        NavA3CConfig(depth_crop=(32, 53, 2, 82))                    # 21 rows do not split in 4
    with pytest.raises(ValueError):
        NavA3CConfig(loop_eta1=2.0, loop_eta2=1.5)


# --- network ----------------------------------------------------------------------------------

@pytest.mark.parametrize("flags", [dict(), dict(depth1=False, depth2=False, loop_closure=False),
                                   dict(depth2=False, num_actions=8, depth1_input="encoder", aux_hidden=0),
                                   dict(encoder_layer_norm=False, velocity_input=True)])
def test_head_shapes(flags):
    cfg = NavA3CConfig(**flags)
    model = NavA3C(cfg)
    T, B, A = 3, 2, cfg.num_actions
    velocity = torch.zeros(T, B, 3) if cfg.velocity_input else None
    out = model(*_inputs(T, B, A), model.initial_state(B), velocity=velocity)
    assert out.logits.shape == (T, B, A)
    assert any(isinstance(m, torch.nn.LayerNorm) for m in model.encoder) == cfg.encoder_layer_norm
    assert out.value.shape == (T, B)
    for on, logits in ((cfg.depth1, out.depth1_logits), (cfg.depth2, out.depth2_logits)):
        assert (logits.shape == (T, B, 64, 8)) if on else (logits is None)
    assert (out.loop_logit.shape == (T, B)) if cfg.loop_closure else (out.loop_logit is None)
    assert [s.shape for s in out.state] == [(B, 256), (B, 256), (B, 64), (B, 64)]
    assert (model.depth1_head is None) == (not cfg.depth1)
    assert (model.loop_head is None) == (not cfg.loop_closure)

    step = model.step(*(x[0] for x in _inputs(1, B, A)), model.initial_state(B),
                      velocity=None if velocity is None else velocity[0])
    assert step.logits.shape == (B, A) and step.value.shape == (B,)
    assert (step.depth1_logits.shape == (B, 64, 8)) if cfg.depth1 else step.depth1_logits is None


def test_sequence_forward_equals_steps_with_resets():
    model = NavA3C(NavA3CConfig())
    T, B = 7, 3
    rgb, prev_action, prev_reward = _inputs(T, B)
    state0 = _random_state(model, B)               # non-zero, so a missed reset would show
    done = torch.zeros(T, B, dtype=torch.bool)
    done[0, 2] = True                              # row 2 starts an episode at step 0
    done[3, 1] = True                              # row 1 resets mid-sequence
    done[5, 0] = done[5, 1] = True                 # two rows reset together

    with torch.no_grad():
        seq = model(rgb, prev_action, prev_reward, state0, done_mask=done)
        state, steps = state0, []
        for t in range(T):
            keep = (~done[t]).float().unsqueeze(1)  # reset by hand, independently of the model
            state = tuple(s * keep for s in state)
            out = model.step(rgb[t], prev_action[t], prev_reward[t], state)
            state = out.state
            steps.append(out)
        unmasked = model(rgb, prev_action, prev_reward, state0)

    for field in ("logits", "value", "depth1_logits", "depth2_logits", "loop_logit"):
        stepped = torch.stack([getattr(o, field) for o in steps])
        torch.testing.assert_close(getattr(seq, field), stepped, rtol=1e-5, atol=1e-5)
    for a, b in zip(seq.state, state):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    # the resets matter: without them the reset rows differ, the untouched steps do not
    assert not torch.allclose(unmasked.logits[3, 1], seq.logits[3, 1], atol=1e-6)
    torch.testing.assert_close(unmasked.logits[:3, :2], seq.logits[:3, :2])


def test_forward_carries_state_across_chunks():
    model = NavA3C(NavA3CConfig())
    rgb, pa, pr = _inputs(6, 2)
    state0 = _random_state(model, 2)
    with torch.no_grad():
        whole = model(rgb, pa, pr, state0)
        first = model(rgb[:4], pa[:4], pr[:4], state0)
        second = model(rgb[4:], pa[4:], pr[4:], first.state)
    torch.testing.assert_close(torch.cat([first.value, second.value]), whole.value, rtol=1e-5, atol=1e-5)


# --- depth targets ----------------------------------------------------------------------------

def test_depth_targets_constant_planes():
    cfg = NavA3CConfig()            # edges 0.3, 0.42, 0.6, 0.85, 1.2, 1.7, 2.4
    for depth, cls in ((0.2, 0), (0.5, 2), (0.6, 3), (1.0, 4), (2.0, 6), (10.0, 7), (np.inf, 7)):
        t = depth_targets(np.full((84, 84), depth, np.float32), cfg)
        assert t.shape == (64,) and t.dtype == np.int64
        assert np.all(t == cls), (depth, np.unique(t))


def test_depth_targets_corridor():
    cfg = NavA3CConfig()            # crop rows 32:52, cols 2:82, 5x5 blocks
    img = np.full((84, 84), 0.1, np.float32)   # floor/ceiling outside the band: must be cropped away
    img[32:52, :] = 0.5                        # side walls: class 2
    img[32:52, 32:52] = 8.0                    # far corridor end in the centre columns: class 7
    grid = depth_targets(img, cfg).reshape(4, 16)
    expected = np.full(16, 2, np.int64)
    expected[6:10] = 7                         # blocks 6..9 cover columns 32..51 exactly
    assert np.array_equal(grid, np.tile(expected, (4, 1))), grid
    # a block straddling a wall edge takes its median: 10 of 25 pixels far -> still near
    img[32:37, 27:29] = 8.0                    # block (0, 5): 2 of its 5 columns far
    grid = depth_targets(img, cfg).reshape(4, 16)
    assert grid[0, 5] == 2 and np.array_equal(grid[1:], np.tile(expected, (3, 1)))


def test_depth_targets_of_a_batch_equal_one_image_at_a_time():
    cfg = NavA3CConfig()
    depth = np.random.default_rng(0).uniform(0.1, 3.0, (3, 2, 84, 84)).astype(np.float32)
    depth[0, 1, 40:45, 10:15] = np.inf
    batch = depth_targets(depth, cfg)
    assert batch.shape == (3, 2, 64)
    for i in range(3):
        for j in range(2):
            np.testing.assert_array_equal(batch[i, j], depth_targets(depth[i, j], cfg))


def test_quantile_bin_edges():
    edges = quantile_bin_edges(np.concatenate([np.linspace(0, 8, 80001), [np.inf, np.nan]]), 8)
    np.testing.assert_allclose(edges, [1, 2, 3, 4, 5, 6, 7], atol=1e-3)
    NavA3CConfig(depth_bin_edges=edges)        # usable as a config


# --- loop closure -----------------------------------------------------------------------------

def test_loop_closure_out_and_back():
    cfg = NavA3CConfig(loop_eta1=0.5, loop_eta2=1.5)
    x = np.concatenate([np.arange(13) * 0.25, 3.0 - np.arange(1, 13) * 0.25])   # 0 -> 3 m -> 0
    pos = np.stack([x, np.zeros_like(x)], axis=1)
    labels = loop_closure_labels(pos, cfg)
    assert labels.shape == (25,) and labels.dtype == np.float32
    # first closure: step 18 (x = 1.5) is within 0.5 of x_5 = 1.25, which the agent left by
    # 1.75 > 1.5 at the turn; step 17 (x = 1.75) is near only places it never left by > 1.5
    expected = np.zeros(25, np.float32)
    expected[18:] = 1
    np.testing.assert_array_equal(labels, expected)
    # a large minimum gap excludes the closures with s too recent: step 18's partners are s <= 5
    gap = loop_closure_labels(pos, NavA3CConfig(loop_min_gap=14))
    assert gap[18] == 0 and gap[19] == 1
    # a window: step 24 (x = 0) matches s = 0, 1 (gaps 24, 23) only
    window = loop_closure_labels(pos, NavA3CConfig(loop_max_gap=22))
    assert window[23] == 1 and window[24] == 0


def test_loop_closure_never_leaving_eta2():
    rng = np.random.default_rng(0)
    r, a = 0.7 * np.sqrt(rng.random(300)), 2 * np.pi * rng.random(300)
    pos = np.stack([r * np.cos(a), r * np.sin(a)], 1)          # all within 1.4 m of each other
    assert not loop_closure_labels(pos, NavA3CConfig()).any()


def test_loop_closure_matches_brute_force():
    cfg = NavA3CConfig(loop_min_gap=3, loop_max_gap=40)
    pos = 1.5 * np.sin(np.cumsum(np.random.default_rng(1).normal(0, 0.5, (80, 2)), axis=0))  # bounded walk
    brute = np.zeros(80, np.float32)
    for t in range(80):
        for s in range(max(0, t - cfg.loop_max_gap), t - cfg.loop_min_gap + 1):
            d = np.linalg.norm(pos - pos[s], axis=1)
            if d[t] < cfg.loop_eta1 and d[s + 1:t].max(initial=0) > cfg.loop_eta2:
                brute[t] = 1
    labels = loop_closure_labels(pos, cfg)
    assert 0 < brute.sum() < 80 - 10
    np.testing.assert_array_equal(labels, brute)
    long_walk = np.cumsum(np.random.default_rng(2).normal(0, 0.2, (1200, 2)), axis=0)
    assert loop_closure_labels(long_walk, cfg).shape == (1200,)


# --- returns and losses -----------------------------------------------------------------------

def test_n_step_returns_hand_computed():
    rewards, values = [1.0, 0.0, 2.0], [0.5, 0.2, 1.0]
    ret, adv = n_step_returns(rewards, values, 10.0, discounts_from_dones([0, 0, 0], 0.9))
    np.testing.assert_allclose(ret, [9.91, 9.9, 11.0], rtol=1e-6)     # bootstrap from V = 10
    np.testing.assert_allclose(adv, [9.41, 9.7, 10.0], rtol=1e-6)
    ret, adv = n_step_returns(rewards, values, 10.0, discounts_from_dones([0, 0, 1], 0.9))
    np.testing.assert_allclose(ret, [2.62, 1.8, 2.0], rtol=1e-6)      # terminal: no bootstrap
    np.testing.assert_allclose(adv, [2.12, 1.6, 1.0], rtol=1e-6)
    ret, _ = n_step_returns(rewards, values, 10.0, discounts_from_dones([0, 1, 0], 0.9))
    np.testing.assert_allclose(ret, [1.0, 0.0, 11.0], rtol=1e-6)      # episode ends at step 1
    # batched (T, B) columns are independent rollouts
    ret, _ = n_step_returns(np.array([rewards, rewards]).T, np.zeros((3, 2)), [10.0, 0.0],
                            discounts_from_dones(np.array([[0, 0], [0, 0], [0, 1]]), 0.9))
    np.testing.assert_allclose(ret[:, 0], [9.91, 9.9, 11.0], rtol=1e-6)
    np.testing.assert_allclose(ret[:, 1], [2.62, 1.8, 2.0], rtol=1e-6)


def test_losses_known_values_at_uniform_logits():
    from mjnav.agents.nav_a3c import NavA3COutput
    T, B = 2, 3
    out = NavA3COutput(torch.zeros(T, B, 4), torch.ones(T, B), torch.zeros(T, B, 64, 8),
                       torch.zeros(T, B, 64, 8), torch.zeros(T, B), state=())
    adv = np.arange(6, dtype=np.float32).reshape(T, B)                 # mean 2.5
    L = a3c_losses(out, np.zeros((T, B)), np.full((T, B), 3.0), adv,
                   np.zeros((T, B, 64)), np.ones((T, B)))
    assert math.isclose(L["policy"].item(), math.log(4) * 2.5, rel_tol=1e-6)
    assert math.isclose(L["value"].item(), 0.5 * 4.0, rel_tol=1e-6)
    assert math.isclose(L["entropy"].item(), math.log(4), rel_tol=1e-6)
    assert math.isclose(L["depth1"].item(), math.log(8), rel_tol=1e-6)
    assert math.isclose(L["loop"].item(), math.log(2), rel_tol=1e-6)
    config = A3CConfig(entropy_coef=0.01, depth1_coef=2.0, depth2_coef=3.0, loop_coef=0.5)
    expected = (math.log(4) * 2.5 + 0.5 * 2.0 - 0.01 * math.log(4)
                + 2 * math.log(8) + 3 * math.log(8) + 0.5 * math.log(2))
    assert math.isclose(total_loss(L, config).item(), expected, rel_tol=1e-6)
    # A linear entropy schedule over 1000 steps: at step 750 a quarter of the cost is left.
    annealed = A3CConfig(entropy_coef=0.01, entropy_schedule="linear", total_steps=1000,
                         depth1_coef=2.0, depth2_coef=3.0, loop_coef=0.5)
    assert math.isclose(total_loss(L, annealed, step=750).item(),
                        expected + 0.01 * math.log(4) * 0.75, rel_tol=1e-6)


def test_schedules_have_known_values():
    config = A3CConfig(lr=1e-3, entropy_coef=0.004, total_steps=2000,
                       lr_schedule="linear", entropy_schedule="constant")
    assert [config.lr_at(s) for s in (0, 500, 2000, 2500)] == [1e-3, 7.5e-4, 0.0, 0.0]
    assert config.entropy_coef_at(1500) == 0.004
    annealed = A3CConfig(entropy_coef=0.004, total_steps=2000, entropy_schedule="linear")
    assert math.isclose(annealed.entropy_coef_at(1500), 0.001)
    with pytest.raises(ValueError, match="entropy_schedule.*'cosine'"):
        A3CConfig(entropy_schedule="cosine")


@pytest.mark.parametrize("aux", [True, False])
def test_losses_finite_and_gradients_reach_all_parameters(aux):
    cfg = NavA3CConfig(depth1=aux, depth2=aux, loop_closure=aux)
    model = NavA3C(cfg)
    T, B = 4, 2
    rgb, pa, pr = _inputs(T, B)
    done = torch.zeros(T, B, dtype=torch.bool)
    done[2, 0] = True
    out = model(rgb, pa, pr, model.initial_state(B), done_mask=done)
    g = torch.Generator().manual_seed(3)
    targets = torch.randint(0, 8, (T, B, 64), generator=g) if aux else None
    labels = (torch.rand(T, B, generator=g) > 0.5).float() if aux else None
    L = a3c_losses(out, torch.randint(0, 4, (T, B), generator=g), torch.randn(T, B, generator=g),
                   torch.randn(T, B, generator=g), targets, labels)
    assert set(L) == {"policy", "value", "entropy", "depth1", "depth2", "loop"}
    assert all(v.dim() == 0 and torch.isfinite(v) for v in L.values())
    assert (L["depth1"].item() > 0) == aux and (L["loop"].item() > 0) == aux
    total_loss(L, A3CConfig()).backward()
    names = [n for n, _ in model.named_parameters()]
    assert any(n.startswith("depth2_head") for n in names) == aux
    for name, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
