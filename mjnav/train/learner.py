"""Learning from a rollout: GAE(lambda) or V-trace returns, the A3C + auxiliary loss, the Hogwild hand-off.

One update of a worker (ikostrikov/pytorch-a3c's loop, batched over the worker's K
environments)::

    sync_from(local, shared)                     # copy the shared weights
    ro = actor.collect(T)                        # (T, K) steps under no_grad
    update(local, shared, optimizer, ro, ...)    # :func:`update`, which is
        losses = learn(local, ro, config, step)  #   one forward over (T + 1, K), from ro.state0
        losses["total"].backward()
        apply_gradients(local, shared, clip)     #   the local grads become the shared params' grads
        optimizer.step()                         #   the shared optimizer, no lock (Hogwild)
"""

from __future__ import annotations

import math

import numpy as np
import torch

from mjnav.agents.nav_a3c import (NavA3C, NavA3COutput, a3c_losses, action_log_probs, depth_targets,
                                  non_finite_parameters)
from mjnav.suite.nav_maze import WALL_PENALTY
from mjnav.train.config import A3CConfig


def gae_returns(rewards, ended, final_values, values, bootstrap_value, gamma: float, lam: float,
                rho=None):
    """GAE(lambda) advantages and their returns (advantage + value) of a rollout, float32.

    ``rewards``, ``ended``, ``final_values``, ``values``: (T,) or (T, K); ``bootstrap_value``: V
    of the observation after the rollout, () or (K,).  A step that ended its episode looks ahead
    to ``final_values`` (the env's discount x V(final observation): a time limit bootstraps, a
    terminal has 0) and nothing after it; other steps to the next step's value.
    ``delta_t = r_t + gamma * V_next - V_t``, ``A_t = delta_t + gamma * lam * A_{t+1}`` within an
    episode.  ``lam = 1`` gives plain n-step returns (Mnih et al.'s A3C).

    ``rho`` (same shape as ``rewards``): truncated importance weights ``min(1, pi / mu)`` of the
    actions taken, for a rollout acted by older weights ``mu``.  Then
    ``A_t = rho_t * delta_t + gamma * lam * rho_t * A_{t+1}``: V-trace's targets (Espeholt et al.
    2018, eq. 1, with c = lambda * rho) as returns, and, as the policy's advantage,
    ``rho_t * (r_t + gamma * ((1 - lam) V_{t+1} + lam * v_{t+1}) - V_t)``; all-ones ``rho`` is
    GAE(lambda) itself.
    """
    rewards = np.asarray(rewards, np.float64)
    ended = np.asarray(ended, dtype=bool)
    values = np.asarray(values, np.float64)
    next_values = np.concatenate([values[1:], np.asarray(bootstrap_value, np.float64)[None]], axis=0)
    next_values = np.where(ended, np.asarray(final_values, np.float64), next_values)
    deltas = rewards + gamma * next_values - values
    rho = np.ones_like(deltas) if rho is None else np.asarray(rho, np.float64)
    advantages = np.empty_like(deltas)
    running = np.zeros(deltas.shape[1:])
    for t in reversed(range(len(deltas))):
        running = rho[t] * (deltas[t] + gamma * lam * np.where(ended[t], 0.0, running))
        advantages[t] = running
    return (advantages + values).astype(np.float32), advantages.astype(np.float32)


def total_loss(losses: dict[str, torch.Tensor], config: A3CConfig, step: int = 0) -> torch.Tensor:
    """``policy + value_coef * value - entropy cost * entropy + depth and loop terms``.

    The entropy cost is ``config.entropy_coef_at(step)``, ``step`` the agent steps so far.
    """
    return (losses["policy"] + config.value_coef * losses["value"]
            - config.entropy_coef_at(step) * losses["entropy"]
            + config.depth1_coef * losses["depth1"] + config.depth2_coef * losses["depth2"]
            + config.loop_coef * losses["loop"])


def learn(model: NavA3C, ro, config: A3CConfig, step: int = 0):
    """The losses of rollout ``ro`` from one ``model.forward`` over its T + 1 observations.

    ``step``: the agent steps taken so far, for the scheduled entropy cost.

    The extra observation is the one after the rollout: its value is the bootstrap (detached);
    its other outputs are dropped.  In the returns the wall penalty is weighted by
    ``config.wall_penalty_weight``, steps into a cell new to their trip earn
    ``config.novelty_bonus_at(step)``, and the rewards are scaled by ``config.reward_scale``.
    ``losses["rho"]`` (not in ``total``) is the mean truncated importance weight
    ``min(1, pi / mu)`` of the actions, ``model``'s policy against the one that acted: 1 when
    on-policy, less for a later update group's rollout.  With ``config.vtrace`` the returns and
    advantages are corrected by these weights (:func:`gae_returns`).
    Returns ``(losses, returns, advantages)``: :func:`a3c_losses`' terms plus ``total`` (to
    backpropagate), and the (T, K) numpy targets used.
    """
    T = ro.actions.shape[0]
    net = model.config
    out = model(torch.from_numpy(ro.rgb), torch.from_numpy(ro.prev_action),
                torch.from_numpy(ro.prev_reward), ro.state0, done_mask=torch.from_numpy(ro.first),
                velocity=torch.from_numpy(ro.velocity) if net.velocity_input else None)
    values = out.value.detach().double().numpy()
    rewards = (ro.rewards + (config.wall_penalty_weight - 1.0) * WALL_PENALTY * ro.walls
               + config.novelty_bonus_at(step) * ro.novel)
    log_ratio = action_log_probs(out.logits[:T], ro.actions) - ro.behaviour_logp
    rho = np.minimum(1.0, np.exp(log_ratio.astype(np.float64)))
    returns, advantages = gae_returns(rewards * config.reward_scale, ro.ended, ro.final_values,
                                      values[:T], values[T], config.gamma, config.gae_lambda,
                                      rho if config.vtrace else None)
    head = NavA3COutput(*(None if v is None else v[:T] for v in out[:5]), state=out.state)
    depth = depth_targets(ro.depth[:T], net) if (net.depth1 or net.depth2) else None
    losses = a3c_losses(head, ro.actions, returns, advantages, depth, ro.loop[:T])
    losses["total"] = total_loss(losses, config, step)
    losses["rho"] = torch.tensor(rho.mean())
    return losses, returns, advantages


def sync_from(local: NavA3C, shared: NavA3C) -> None:
    """Copies the shared weights into the local model."""
    with torch.no_grad():
        for lp, sp in zip(local.parameters(), shared.parameters()):
            lp.copy_(sp)


def apply_gradients(local: NavA3C, shared: NavA3C, max_norm: float) -> float:
    """Clips the local gradients and hands them to the shared params; returns the norm before clipping.

    Assigns on EVERY update.  (The classic bug, ``if shared.grad is not None: return``, keeps the
    first update's gradient tensor, stale once ``zero_grad`` sets gradients to None.)
    """
    norm = float(torch.nn.utils.clip_grad_norm_(local.parameters(), max_norm))
    for lp, sp in zip(local.parameters(), shared.parameters()):
        sp.grad = lp.grad
    return norm


class NonFiniteUpdate(RuntimeError):
    """An update whose loss or gradient norm is not finite; it was not applied."""


def update(local: NavA3C, shared: NavA3C, optimizer, ro, config: A3CConfig, global_step,
           poison: bool = False) -> dict:
    """One A3C update of ``shared`` from rollout ``ro``, computed on ``local``; returns its stats.

    ``local`` holds the weights the gradient is taken at (the caller syncs it).  The gradient is
    clipped, handed to ``shared`` and stepped by ``optimizer`` at ``config.lr_at(step)``;
    ``global_step`` (a shared counter) then grows by the rollout's steps.  Stats: the loss terms,
    ``grad_norm`` (before clipping), ``steps``, ``clipped`` and ``loop_positive`` (the share of
    positive loop-closure labels).  ``poison`` makes the loss NaN (fault-injection tests).
    Raises :class:`NonFiniteUpdate`, naming non-finite weights if any, when the loss or the
    gradient norm is not finite; nothing is applied then.
    """
    step = global_step.value  # Before this update; both schedules read it.
    local.zero_grad(set_to_none=True)
    losses, _, _ = learn(local, ro, config, step)
    if poison:
        losses["total"] = losses["total"] * float("nan")
    losses["total"].backward()
    norm = apply_gradients(local, shared, config.max_grad_norm)
    loss_values = {k: v.item() for k, v in losses.items()}
    if not (math.isfinite(loss_values["total"]) and math.isfinite(norm)):
        # Weights that are not finite make the loss so; they are looked for only then (checking
        # every update cost 4% of a worker's time, profiled with py-spy).
        bad = non_finite_parameters(local)
        cause = f"the shared weights are not finite ({', '.join(bad[:3])}), " if bad else ""
        raise NonFiniteUpdate(f"{cause}loss {loss_values['total']}, gradient norm {norm}; "
                              "the update was not applied")
    optimizer.set_lr(config.lr_at(step))
    optimizer.step()
    with global_step.get_lock():
        global_step.value += ro.steps
    return {"losses": loss_values, "grad_norm": norm, "steps": ro.steps,
            "clipped": norm > config.max_grad_norm, "loop_positive": float(ro.loop[:-1].mean())}
