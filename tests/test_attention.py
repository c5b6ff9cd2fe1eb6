"""mjnav.attention: the paper's attention heat maps, on tiny untrained NavA3C networks.

The checks compare against independent step-by-step autograd, and use a network whose
gradient is known to vanish on some pixels (its receptive field and zeroed kernel columns).
"""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from mjnav import attention
from mjnav.agents.nav_a3c import NavA3C, NavA3CConfig, depth_crop_for
from mjnav.suite import TaskSpec
from mjnav.train import A3CConfig, save_checkpoint
from mjnav.train.optim import make_optimizer

torch.set_num_threads(1)
SIZE = 24  # conv 8x8/4 then 4x4/2: 5x5 then 1x1, which reads only pixels 0..19 of each axis.
T = 7


def _model(seed=0, size=SIZE):
    torch.manual_seed(seed)
    return NavA3C(NavA3CConfig(image_size=size, depth_crop=depth_crop_for(size)))


def _episode(seed=0, size=SIZE, steps=T):
    rng = np.random.default_rng(seed)
    return dict(rgb=rng.integers(0, 256, (steps, size, size, 3), dtype=np.uint8),
                prev_action=np.r_[-1, rng.integers(0, 4, steps - 1)],
                prev_reward=np.r_[0.0, rng.normal(size=steps - 1)],
                actions=rng.integers(0, 4, steps), rewards=rng.normal(size=steps))


def _maps(model, ep, **kw):
    return attention.attention_maps(model, ep["rgb"], ep["prev_action"], ep["prev_reward"],
                                    ep["actions"], ep["rewards"], **kw)


def _reference(model, ep, objective, gamma=0.9, bootstrap=0.5, zero_state=False):
    """Step-by-step autograd: step t's loss w.r.t. image t, the state of steps < t fixed."""
    values, states, state = [], [], model.initial_state(1)
    with torch.no_grad():  # First pass: the states and values (for the returns).
        for t in range(len(ep["rgb"])):
            states.append(model.initial_state(1) if zero_state else state)
            out = model.step(ep["rgb"][t:t + 1], ep["prev_action"][t:t + 1],
                             np.float32(ep["prev_reward"][t:t + 1]), states[-1])
            values.append(float(out.value[0]))
            state = out.state
    returns, ret = [], bootstrap
    for r in reversed(ep["rewards"]):
        ret = r + gamma * ret
        returns.append(ret)
    returns = returns[::-1]
    maps = []
    for t in range(len(ep["rgb"])):
        x = torch.tensor(ep["rgb"][t:t + 1], dtype=torch.float32, requires_grad=True)
        out = model.step(x, ep["prev_action"][t:t + 1], np.float32(ep["prev_reward"][t:t + 1]),
                         states[t])
        logp = F.log_softmax(out.logits[0], -1)
        a = int(ep["actions"][t])
        if objective == "action_value":
            loss = logp[a] + out.value[0]
        else:
            adv = returns[t] - values[t]
            loss = (-logp[a] * adv + 0.5 * 0.5 * (returns[t] - out.value[0]) ** 2
                    + 0.01 * (logp.exp() * logp).sum())       # attention_maps' default weights
        (g,) = torch.autograd.grad(loss, x)
        g = g[0].abs().sum(-1)
        maps.append((g / g.max()).numpy())
    return np.stack(maps)


@pytest.mark.parametrize("objective", attention.OBJECTIVES)
@pytest.mark.parametrize("through_time", [False, True])
def test_maps_are_normalised_per_image(objective, through_time):
    model, ep = _model(), _episode()
    maps = _maps(model, ep, objective=objective, through_time=through_time)
    assert maps.shape == (T, SIZE, SIZE) and maps.dtype == np.float32
    assert maps.min() >= 0.0 and maps.max() <= 1.0
    assert np.array_equal(maps.max(axis=(1, 2)), np.ones(T, dtype=np.float32))
    assert all(p.grad is None for p in model.parameters())  # Only the input's gradient.


@pytest.mark.parametrize("objective", attention.OBJECTIVES)
def test_matches_step_by_step_autograd_with_the_episode_state(objective):
    model, ep = _model(1), _episode(1)
    maps = _maps(model, ep, objective=objective, gamma=0.9, bootstrap_value=0.5)
    ref = _reference(model, ep, objective)
    np.testing.assert_allclose(maps, ref, atol=2e-5)
    # The recurrent state matters: maps made with a fresh state at every step differ.
    stateless = _reference(model, ep, objective, zero_state=True)
    assert np.abs(stateless[1:] - ref[1:]).max() > 1e-3


def test_through_time_adds_credit_from_later_steps():
    model, ep = _model(2), _episode(2)
    own = _maps(model, ep, objective="action_value")
    through = _maps(model, ep, objective="action_value", through_time=True)
    np.testing.assert_allclose(through[-1], own[-1], atol=2e-5)  # The last image: no later step.
    assert np.abs(through[0] - own[0]).max() > 1e-3


def test_pixels_the_network_cannot_see_get_zero_attention():
    model, ep = _model(3), _episode(3)
    with torch.no_grad():  # Kernel columns 0-3 of conv1 off: image columns 0-3 are never read.
        model.encoder[0].weight[..., :4] = 0.0
    maps = _maps(model, ep)
    assert np.all(maps[:, 20:, :] == 0) and np.all(maps[:, :, 20:] == 0)  # Receptive field.
    assert np.all(maps[:, :, :4] == 0)                                   # Zeroed columns ...
    assert np.all(maps[:, :20, 4:20].max(axis=(1, 2)) == 1.0)            # ... not rows.
    assert np.all((maps[:, :20, 4:20] > 0).mean(axis=(1, 2)) > 0.5)


def test_bad_inputs_are_refused():
    model, ep = _model(), _episode()
    with pytest.raises(ValueError, match="needs the rewards"):
        attention.attention_maps(model, ep["rgb"], ep["prev_action"], ep["prev_reward"])
    with pytest.raises(ValueError, match=r"\(T, 24, 24, 3\)"):
        attention.attention_maps(model, ep["rgb"][:, :20], ep["prev_action"], ep["prev_reward"],
                                 objective="action_value")
    with pytest.raises(ValueError, match="one value per image"):
        attention.attention_maps(model, ep["rgb"], ep["prev_action"][:3], ep["prev_reward"],
                                 objective="action_value")
    with pytest.raises(ValueError, match="objective"):
        _maps(model, ep, objective="saliency")


def test_make_strip_layout():
    frames = np.random.default_rng(0).integers(0, 256, (45, 8, 8, 3), dtype=np.uint8)
    maps = np.random.default_rng(1).random((45, 8, 8))
    strip = attention.make_strip(frames, maps, every=20, gap=2, scale=3)  # Frames 0, 20, 40.
    assert strip.shape == (2 * 24 + 2, 3 * 24 + 2 * 2, 3) and strip.dtype == np.uint8
    tile = lambda row, i: strip[row * 26:row * 26 + 24, i * 26:i * 26 + 24][::3, ::3]  # noqa: E731
    assert np.array_equal(tile(0, 2), frames[40])
    assert np.array_equal(tile(1, 1), attention.masked_frames(frames[20:21], maps[20:21])[0])
    assert np.all(strip[24:26] == 255) and np.all(strip[:, 24:26] == 255)
    masked = attention.masked_frames(frames[:1], np.zeros((1, 8, 8)))
    assert not masked.any()


def test_attention_strip_plays_a_checkpoint(tmp_path):
    config = A3CConfig(task=TaskSpec(image_size=32, episode_steps=12), workers=1)
    torch.manual_seed(0)
    model = NavA3C(config.net)
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, config, model, make_optimizer(config, model.parameters()), 0, {}, {})
    strip = attention.attention_strip(path, "static_goal_static_spawn_static_map",
                                      {"map_id": 127, "episode_steps": 12}, steps=50, every=5)
    assert strip.shape == (2 * 32 + 2, 3 * 32 + 2 * 2, 3)  # 12 steps: frames 0, 5, 10.
    top, bottom = strip[:32, :32].astype(int), strip[34:, :32].astype(int)
    assert top.std() > 0 and np.all(bottom <= top)  # A frame, and its soft-masked copy.
    assert bottom.sum() < top.sum()
