"""Attention heat maps of a NavA3C agent (Dhiman et al. 2018, "Attention heat maps", Fig. 6).

    from mjnav import attention
    maps = attention.attention_maps(model, rgb, prev_action, prev_reward, actions, rewards)
    strip = attention.attention_strip("trials/ID/train/checkpoint.pt",
                                      "static_goal_static_spawn_static_map",
                                      {"map_id": 127, "episode_steps": 150}, steps=160, every=20)

The paper: "we use the normalized sum of absolute gradient of the loss with respect to the input
image as a proxy for attention in the image.  The gradients are normalized for each image so
that the maximum gradient is one.  The attention values are then used as a soft mask on the
image."  Here, for each step ``t`` of an episode:

    map_t = sum over colour channels of |d loss_t / d image_t|, divided by its maximum

and the visualisation is ``image_t * map_t`` (:func:`attention_strip`: frames on top, masked
frames below).  An image whose gradient is zero everywhere gets an all-zero map.

Which loss (the paper does not spell it out; ``objective``):

* ``"a3c"`` (the default, the paper's "the loss"): the actor-critic part of the loss the agent
  was trained with, on step ``t``: ``-log pi(a_t) * A_t + value_coef * 0.5 * (R_t - V_t)^2 -
  entropy_coef * H(pi_t)``, with ``a_t`` the action the agent took, ``R_t`` the discounted
  return of the episode's recorded rewards from ``t`` on (bootstrapped with the value of the
  observation after the last step when the episode was cut by a time limit or by ``steps``),
  and ``A_t = R_t - V_t`` a constant, as in training (:func:`mjnav.agents.nav_a3c.a3c_losses`).
  The auxiliary depth and loop-closure terms are left out: they need labels the policy does not
  see, and the figure asks which pixels the *navigation* uses.
* ``"action_value"``: ``log pi(a_t) + V_t``, the saliency of the two outputs the A3C loss is
  built from, with no dependence on the returns.

Which gradient (``through_time``): by default the gradient of step ``t``'s loss with respect to
its own image, with the recurrent state that the episode's earlier steps produced held fixed:
what the agent looks at *now*.  ``through_time=True`` takes the gradient of the episode's summed
loss instead, so image ``t`` also gets credit for its effect (through the LSTM state) on later
steps' losses.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from mjnav.agents.nav_a3c import NavA3C, State, n_step_returns
from mjnav.suite import TaskSpec

OBJECTIVES = ("a3c", "action_value")


def _as_1d(name: str, values, T: int, dtype) -> np.ndarray:
    arr = np.asarray(values, dtype=dtype).reshape(-1)
    if arr.shape != (T,):
        raise ValueError(f"{name} must have one value per image ({T}), got shape "
                         f"{np.shape(values)}")
    return arr


def attention_maps(model: NavA3C, rgb, prev_action, prev_reward, actions=None, rewards=None, *,
                   objective: str = "a3c", gamma: float = 0.99, bootstrap_value: float = 0.0,
                   value_coef: float = 0.5, entropy_coef: float = 0.01,
                   state: State | None = None, through_time: bool = False) -> np.ndarray:
    """Attention maps of one episode's observations: float32 ``(T, H, W)`` in [0, 1].

    ``rgb``: ``(T, H, W, 3)`` uint8 images of consecutive steps of one episode (its first step
    first, unless ``state`` gives the recurrent state before step 0; default: zeros).
    ``prev_action``, ``prev_reward``: ``(T,)``, the observation's fields.  ``actions``: ``(T,)``
    the actions taken (default: the policy's most likely action).  ``rewards``: ``(T,)`` the
    reward after each action, in the training loss's units (``"a3c"`` only).  ``gamma`` and
    ``bootstrap_value`` (the value after the last step, 0 at a terminal) make the returns;
    ``value_coef`` and ``entropy_coef`` weigh the loss as in training.  See the module docstring for
    ``objective`` and ``through_time``.  Each map's maximum is exactly 1 (all zeros where the
    gradient vanishes).  The model's parameters get no ``.grad``.
    """
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    cfg = model.config
    rgb = np.asarray(rgb)
    size = cfg.image_size
    if rgb.ndim != 4 or rgb.shape[1:] != (size, size, 3) or len(rgb) == 0:
        raise ValueError(f"rgb must be (T, {size}, {size}, 3) images for this model, got shape "
                         f"{rgb.shape}")
    T = len(rgb)
    prev_action = _as_1d("prev_action", prev_action, T, np.int64)
    prev_reward = _as_1d("prev_reward", prev_reward, T, np.float32)
    if objective == "a3c" and rewards is None:
        raise ValueError("objective 'a3c' needs the rewards (or use objective='action_value')")
    state = model.initial_state(1) if state is None else state

    device = next(model.parameters()).device
    x = torch.tensor(rgb, dtype=torch.float32, device=device, requires_grad=True)
    pa, pr = torch.from_numpy(prev_action), torch.from_numpy(prev_reward)
    if through_time:  # One sequence: image t reaches the losses of steps t, t + 1, ...
        out = model(x.unsqueeze(1), pa.unsqueeze(1), pr.unsqueeze(1), state)
        logits, value = out.logits[:, 0], out.value[:, 0]
    else:  # Step t's state from steps < t, held fixed: a batch of T one-step sequences.
        states = []
        with torch.no_grad():
            s = state
            for t in range(T):
                states.append(s)
                s = model.step(rgb[t:t + 1], pa[t:t + 1], pr[t:t + 1], s).state
        batch_state = tuple(torch.cat([s[i] for s in states]) for i in range(4))
        out = model(x.unsqueeze(0), pa.unsqueeze(0), pr.unsqueeze(0), batch_state)
        logits, value = out.logits[0], out.value[0]

    log_probs = F.log_softmax(logits, dim=-1)
    if actions is None:
        act = log_probs.argmax(-1)
    else:
        act = torch.from_numpy(_as_1d("actions", actions, T, np.int64)).to(device)
        if int(act.min()) < 0 or int(act.max()) >= cfg.num_actions:
            raise ValueError(f"actions must be in 0..{cfg.num_actions - 1}")
    log_prob_a = log_probs.gather(-1, act.unsqueeze(-1)).squeeze(-1)
    if objective == "action_value":
        loss = (log_prob_a + value).sum()
    else:
        rewards = _as_1d("rewards", rewards, T, np.float64)
        values = value.detach().double().cpu().numpy()
        returns, advantages = n_step_returns(rewards, values, float(bootstrap_value),
                                             np.full(T, float(gamma)))
        returns = torch.from_numpy(returns).to(device)
        advantages = torch.from_numpy(advantages).to(device)
        entropy = -(log_probs.exp() * log_probs).sum(-1)
        loss = (-(log_prob_a * advantages) + value_coef * 0.5 * (returns - value).pow(2)
                - entropy_coef * entropy).sum()
    (grad,) = torch.autograd.grad(loss, x)
    g = grad.abs().sum(-1).double()                           # (T, H, W): summed over colour.
    peak = g.amax(dim=(1, 2), keepdim=True)
    maps = torch.where(peak > 0, g / torch.where(peak > 0, peak, 1.0), 0.0)
    return maps.float().cpu().numpy()


def masked_frames(frames, maps) -> np.ndarray:
    """The paper's soft mask ``frames * maps`` as uint8 (frames (T, H, W, 3), maps (T, H, W))."""
    frames = np.asarray(frames)
    maps = np.asarray(maps, dtype=np.float64)
    if frames.shape[:-1] != maps.shape or frames.shape[-1] != 3:
        raise ValueError(f"frames {frames.shape} and maps {maps.shape} do not match")
    return np.clip(np.rint(frames.astype(np.float64) * maps[..., None]), 0, 255).astype(np.uint8)


def make_strip(frames, maps, every: int = 20, gap: int = 2, scale: int = 1) -> np.ndarray:
    """The strip of frames 0, ``every``, 2 ``every``, ...: frames on top, masked frames below.

    uint8 ``(2 s H + gap, n s W + (n - 1) gap, 3)`` with ``n = ceil(T / every)`` frames, each
    scaled ``s = scale`` times (nearest neighbour), ``gap`` white pixels between tiles.
    """
    frames = np.asarray(frames)
    if every < 1 or gap < 0 or scale < 1:
        raise ValueError(f"need every >= 1, gap >= 0, scale >= 1; got {every}, {gap}, {scale}")
    picks = list(range(0, len(frames), every))
    top = frames[picks]
    bottom = masked_frames(frames, maps)[picks]
    if scale > 1:
        top, bottom = (np.repeat(np.repeat(a, scale, axis=1), scale, axis=2) for a in (top, bottom))
    n, h, w = top.shape[:3]
    strip = np.full((2 * h + gap, n * w + (n - 1) * gap, 3), 255, dtype=np.uint8)
    for i in range(n):
        c = i * (w + gap)
        strip[:h, c:c + w] = top[i]
        strip[h + gap:, c:c + w] = bottom[i]
    return strip


def play_episode(model: NavA3C, env, steps: int, seed: int = 0, greedy: bool = False) -> dict:
    """Plays up to ``steps`` steps of one episode of ``env`` with ``model``.

    Returns numpy arrays ``rgb`` (T, H, W, 3), ``prev_action``, ``prev_reward``, ``actions``,
    ``rewards`` (T,), and ``bootstrap_value``: the discounted value of the observation after the
    last step (0 when the episode terminated).  Actions are sampled (or greedy) as the
    evaluation's :class:`~mjnav.agents.nav_a3c_agent.NavA3CAgent` does, seeded by ``seed``.
    """
    from mjnav.agents.nav_a3c import policy_step
    from mjnav.agents.nav_a3c_agent import NavA3CAgent

    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    agent = NavA3CAgent.from_model(model, env, seed=seed, greedy=greedy)
    record = {k: [] for k in ("rgb", "prev_action", "prev_reward", "actions", "rewards")}
    ts = env.reset()
    agent.reset()
    for _ in range(steps):
        obs = ts.observation
        action = agent.act(ts)
        record["rgb"].append(np.array(obs["rgb"], dtype=np.uint8))
        record["prev_action"].append(int(obs["prev_action"]))
        record["prev_reward"].append(float(obs["prev_reward"]))
        ts = env.step(np.int32(action))
        record["actions"].append(action)
        record["rewards"].append(float(ts.reward))
        if ts.last():
            break
    discount = 1.0 if not ts.last() else float(ts.discount if ts.discount is not None else 0.0)
    bootstrap = 0.0
    if discount > 0:
        with torch.no_grad():
            o = ts.observation
            _, v, _ = policy_step(model, o["rgb"][None], [int(o["prev_action"])],
                                  [float(o["prev_reward"])], agent._state)
        bootstrap = discount * float(v[0])
    episode = {k: np.asarray(v) for k, v in record.items()}
    episode["bootstrap_value"] = bootstrap
    return episode


def attention_strip(checkpoint_path, task, task_kwargs: dict | None = None, steps: int = 160,
                    every: int = 20, seed: int = 0, *, objective: str = "a3c",
                    greedy: bool = False, through_time: bool = False, gap: int = 2,
                    scale: int = 1) -> np.ndarray:
    """Plays an episode of ``task`` with the checkpoint's agent and returns its strip.

    ``task`` is a :class:`~mjnav.suite.TaskSpec`, or a nav_maze stage with ``task_kwargs``
    (``map_set``, ``map_id`` or ``train_map_ids``, ``episode_steps``, ...; ``image_size``
    defaults to the model's); ``seed`` seeds the episode.
    The episode runs ``steps`` steps (or to its end); the strip (:func:`make_strip`) shows every
    ``every``-th frame over its attention-masked copy.  The loss is the checkpoint's: its
    ``gamma`` and ``reward_scale`` for ``"a3c"``.
    """
    from mjnav.agents.nav_a3c_agent import resolve_checkpoint_path
    from mjnav.train import load_checkpoint

    ckpt = load_checkpoint(resolve_checkpoint_path(checkpoint_path))
    model = ckpt.model.eval()
    if not isinstance(task, TaskSpec):
        task = TaskSpec(stage=task, **{"image_size": model.config.image_size, **dict(task_kwargs or {})})
    elif task_kwargs:
        raise ValueError("task_kwargs apply with a stage name; a TaskSpec holds its settings")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # One episode of a small net: extra threads only contend.
    env = task.load(int(seed))
    try:
        episode = play_episode(model, env, steps, seed=seed, greedy=greedy)
        maps = attention_maps(model, episode["rgb"], episode["prev_action"],
                              episode["prev_reward"], episode["actions"],
                              episode["rewards"] * ckpt.config.reward_scale,
                              objective=objective, gamma=ckpt.config.gamma,
                              value_coef=ckpt.config.value_coef, entropy_coef=ckpt.config.entropy_coef,
                              bootstrap_value=episode["bootstrap_value"], through_time=through_time)
    finally:
        env.close()
        torch.set_num_threads(threads)
    return make_strip(episode["rgb"], maps, every=every, gap=gap, scale=scale)


def strip_frames(steps_played: int, every: int) -> Sequence[int]:
    """The steps a strip of a ``steps_played``-step episode shows: 0, ``every``, ..."""
    return range(0, steps_played, every)


__all__ = ["OBJECTIVES", "attention_maps", "attention_strip", "make_strip", "masked_frames",
           "play_episode", "strip_frames"]
