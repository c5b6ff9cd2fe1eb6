"""Where a worker's time goes per agent step: one environment step against the network's share.

    python benchmarks/update_cost.py [--envs 2 8 16/8] [--rollout T] [--updates 20] [--bf16]

In one process with one thread (a worker's setting), times the parts of an A3C update on a
rollout of T steps (default: A3CConfig's) in K environments, each per agent step (divided by
T x K):

* ``act``: the T batched acting forwards (:func:`mjnav.agents.nav_a3c.policy_step`, batch K);
* ``learn``: :func:`mjnav.train.learner.learn`, the forward over (T + 1, K) and the losses
  (``K/G``: over each of the G groups of K / G environments in turn, as
  ``A3CConfig.update_groups`` learns);
* ``backward`` and ``adam`` (:class:`mjnav.train.optim.SharedAdam`'s step);

beside ``env``: one environment step (render, physics, task) of the same task (the default,
map 127 at 84x84) alone.  The network's parts run on a rollout of recorded frames, so no environment competes for the cache.
``bound`` = env / (env + act + learn + backward + adam) is the ratio to env-only that a worker
could reach if nothing else cost time; benchmarks/train_speed.py measures the real one.
``act beside env`` times the same acting forwards as a worker runs them, each after its K
environments have rendered their observations (``Task.get_observation``), less the renders
alone: what acting adds to a worker's step once the renderer has had the caches.
``bound beside env`` puts that figure in place of ``act``.
``MFLOP`` is the network's arithmetic per agent step (acting forward, learner forward and
backward; ``torch.utils.flop_counter`` for convolutions and linear layers, the fused ``nn.LSTM``
counted by hand), ``GFLOP/s`` the rate the network ran at, and ``for 0.70`` the rate it would
need for a worker to reach 0.70 of env-only with nothing else costing time.
``--bf16`` adds the learner's forward under ``torch.autocast("cpu", torch.bfloat16)``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode
from common import envs_and_groups, k_and_groups, random_steps

from mjnav.agents.nav_a3c import NavA3C, policy_step
from mjnav.train.config import A3CConfig
from mjnav.train.learner import learn
from mjnav.train.optim import SharedAdam
from mjnav.train.rollout import BatchedActor

def _env_ms(seconds: float) -> float:
    """Milliseconds per step of one environment of the default task with random actions."""
    env = A3CConfig().task.load(0)
    env.reset()
    n, elapsed = random_steps(env, np.random.default_rng(0), seconds=seconds)
    env.close()
    return 1e3 * elapsed / n


def _renders(envs) -> None:
    """Renders every environment's observation once, as a worker's step does."""
    for env in envs:
        env.task.get_observation(env.physics)


def _act(model: NavA3C, ro, envs=()) -> None:
    """The T batched acting forwards of rollout ``ro``, from its first state, as a worker acts;
    with ``envs``, each forward right after their renders (:func:`_renders`)."""
    with torch.no_grad():
        state = ro.state0
        for t in range(ro.actions.shape[0]):
            _renders(envs)
            _, _, state = policy_step(model, ro.rgb[t], ro.prev_action[t], ro.prev_reward[t], state)


def _act_beside_renders(model: NavA3C, ro, envs) -> float:
    """Seconds that the T acting forwards of ``ro`` add to the K renders of ``envs`` before each:
    the renders and forwards together, less the same renders alone."""
    t0 = time.perf_counter()
    for _ in range(ro.actions.shape[0]):
        _renders(envs)
    t1 = time.perf_counter()
    _act(model, ro, envs)
    return (time.perf_counter() - t1) - (t1 - t0)


def _lstm_forward_flops(model: NavA3C, samples: int) -> int:
    """Forward FLOPs of the two ``nn.LSTM`` layers over ``samples`` steps: 2 x 4h x (in + h) each.

    FlopCounterMode does not see the fused CPU LSTM kernel (``mkldnn_rnn_layer``).
    """
    return sum(2 * samples * 4 * m.hidden_size * (m.input_size + m.hidden_size)
               for m in (model.lstm1, model.lstm2))


def _flops_per_step(model: NavA3C, ro, config: A3CConfig) -> float:
    """The network's FLOPs per agent step of rollout ``ro``: T acting forwards, then each group's
    learner forward and backward (the LSTMs' backward counted as twice their forward)."""
    T, K = ro.actions.shape
    with FlopCounterMode(display=False) as counter:
        _act(model, ro)
        for part in ro.split(config.update_groups):
            losses, _, _ = learn(model, part, config)
            losses["total"].backward()
    model.zero_grad(set_to_none=True)
    return (counter.get_total_flops() + 3 * _lstm_forward_flops(model, (T + 1) * K)) / (T * K)


def _parts_ms(K: int, G: int, T: int, updates: int, bf16: bool) -> tuple[dict[str, float], float]:
    """Milliseconds per agent step of each part of an update, K environments in G groups, T
    steps, and the network's FLOPs per agent step."""
    config = A3CConfig(envs_per_worker=K, update_groups=G, rollout=T)
    envs = [config.task.load(seed) for seed in range(K)]
    model = NavA3C(config.net)
    actor = BatchedActor(envs, model, np.random.default_rng(0))
    ro = actor.collect(T)  # Real frames, depth and labels for the learner.
    optimizer = SharedAdam(model.parameters(), lr=config.lr)
    times = {"act": 0.0, "learn": 0.0, "backward": 0.0, "adam": 0.0, "act beside env": 0.0}
    for i in range(updates + 2):  # The first two warm up.
        t0 = time.perf_counter()
        _act(model, ro)
        t1 = time.perf_counter()
        spent = {"act": t1 - t0, "learn": 0.0, "backward": 0.0, "adam": 0.0,
                 "act beside env": _act_beside_renders(model, ro, envs)}
        for part in ro.split(G):
            t1 = time.perf_counter()
            model.zero_grad(set_to_none=True)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                losses, _, _ = learn(model, part, config)
            t2 = time.perf_counter()
            losses["total"].backward()
            t3 = time.perf_counter()
            optimizer.step()
            t4 = time.perf_counter()
            for name, dt in (("learn", t2 - t1), ("backward", t3 - t2), ("adam", t4 - t3)):
                spent[name] += dt
        if i >= 2:
            for name, dt in spent.items():
                times[name] += dt
    for env in envs:
        env.close()
    return ({name: 1e3 * total / (updates * T * K) for name, total in times.items()},
            _flops_per_step(model, ro, config))


def main() -> None:
    """Prints the table of per-step costs and the bound they set on the ratio to env-only."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=envs_and_groups, nargs="+", default=["2", "8"],
                        help="environments per worker, one row each; K/G learns each rollout in G updates")
    parser.add_argument("--rollout", type=int, default=A3CConfig().rollout,
                        help="steps per environment per update (default: A3CConfig's)")
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--env-seconds", type=float, default=10.0)
    parser.add_argument("--bf16", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env = _env_ms(args.env_seconds)
    print(f"one environment step: {env:.3f} ms (torch {torch.__version__}, "
          f"CPU capability {torch.backends.cpu.get_cpu_capability()})\n")
    print(f"rollout T = {args.rollout}")
    print("K/G   precision  act ms  learn ms  backward ms  adam ms  network ms  bound env/(env+network)"
          "  MFLOP  GFLOP/s  for 0.70  act beside env ms  bound beside env")
    budget_ms = env * (1 / 0.70 - 1)  # Network time per agent step that leaves a ratio of 0.70.
    for text in args.envs:
        for bf16 in ([False, True] if args.bf16 else [False]):
            p, flops = _parts_ms(*k_and_groups(text), args.rollout, args.updates, bf16)
            beside = p.pop("act beside env")
            net = sum(p.values())
            net_beside = net - p["act"] + beside
            print(f"{text:<5} {'bf16' if bf16 else 'fp32':<10} {p['act']:6.3f}  {p['learn']:8.3f}  "
                  f"{p['backward']:11.3f}  {p['adam']:7.3f}  {net:10.3f}  {env / (env + net):23.2f}"
                  f"  {flops / 1e6:5.1f}  {flops / 1e6 / net:7.1f}  {flops / 1e6 / budget_ms:8.1f}"
                  f"  {beside:17.3f}  {env / (env + net_beside):16.2f}")


if __name__ == "__main__":
    main()
