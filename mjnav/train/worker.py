"""The worker process: K environments, a local model, updates of the shared model until told to stop.

Messages to the supervisor, on ``messages``: ``("episode", rank, stats)`` per finished episode;
``("update", rank, stats)`` per update (loss terms, grad norm, steps; every
``RNG_REPORT_UPDATES`` updates its RNG streams and peak memory; with ``report_deltas`` the change
it made to every shared parameter, for tests); ``("done", rank, stats)`` at the end;
``("nonfinite", rank, text)`` when the loss or the weights stop being finite (the update is not
applied) and ``("error", rank, traceback)`` when it fails (then it exits with status 1).

A worker exits within about a second once its parent is gone, whatever it is doing
(:func:`mjnav.processes.exit_with_parent`): a killed supervisor never reads its queue, and a
worker flushing a message into that queue would otherwise wait forever.
"""

from __future__ import annotations

import os
import resource
import signal
import sys
import traceback

import numpy as np
import torch

from mjnav.agents.nav_a3c import NavA3C
from mjnav.processes import exit_with_parent
from mjnav.world.render import SharedContext
from mjnav.train.config import A3CConfig
from mjnav.train.learner import NonFiniteUpdate, sync_from, update
from mjnav.train.rollout import BatchedActor

RNG_REPORT_UPDATES = 10       # A worker sends its RNG streams every this many updates.
# "RANK:UPDATE" makes that worker raise at that update; "RANK:UPDATE:nan" makes its loss NaN
# there; "RANK:UPDATE:inf" puts an infinity into the first shared weight after that update's
# step (tests only).
FAULT_ENV = "MJNAV_A3C_FAULT"


def worker_seeds(seed: int, rank: int, incarnation: int, envs: int):
    """A worker's (env seeds, torch seed, action Generator) from ``(seed, rank, incarnation)``."""
    ss = np.random.SeedSequence([seed, rank, incarnation])
    torch_seed, *env_seeds = (int(v) for v in ss.generate_state(1 + envs))
    return env_seeds, torch_seed, np.random.default_rng(ss.spawn(1)[0])


def _legacy(state):
    name, keys, pos, has_gauss, cached = state
    return [str(name), [int(k) for k in keys], int(pos), int(has_gauss), float(cached)]


def _from_legacy(s):
    return (s[0], np.asarray(s[1], dtype=np.uint32), int(s[2]), int(s[3]), float(s[4]))


def capture_rng(rng: np.random.Generator, envs) -> dict:
    """A worker's RNG streams as checkpoint-safe values (lists, ints, strings).

    ``numpy``: the action-sampling Generator's bit generator state; ``numpy_global``: the legacy
    global RandomState; ``torch``: the global torch RNG (its bytes as ints: a tensor would cross
    the queue as a file descriptor, dead once the worker exits); ``envs``: each env task's
    RandomState.
    """
    return {"numpy": _plain(rng.bit_generator.state), "numpy_global": _legacy(np.random.get_state()),
            "torch": torch.get_rng_state().tolist(),
            "envs": [_legacy(env.task.random.get_state()) for env in envs]}


def restore_rng(state: dict, rng: np.random.Generator, envs) -> None:
    """Inverse of :func:`capture_rng`; ValueError when the number of environments differs."""
    rng.bit_generator.state = state["numpy"]
    np.random.set_state(_from_legacy(state["numpy_global"]))
    torch.set_rng_state(torch.as_tensor(state["torch"], dtype=torch.uint8))
    if len(state["envs"]) != len(envs):
        raise ValueError(f"the saved RNG streams are of {len(state['envs'])} environments, "
                         f"this worker has {len(envs)}")
    for s, env in zip(state["envs"], envs):
        env.task.random.set_state(_from_legacy(s))


def _plain(x):
    """Numpy scalars and containers as plain Python values (for weights_only checkpoints)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def peak_rss_mb() -> float:
    """This process's peak resident memory in MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _fault(rank: int, incarnation: int) -> tuple[int | None, str]:
    fault = os.environ.get(FAULT_ENV, "")
    if not fault or incarnation != 0:
        return None, ""
    parts = fault.split(":")
    if int(parts[0]) != rank:
        return None, ""
    return int(parts[1]), (parts[2] if len(parts) > 2 else "raise")


def worker_main(rank: int, incarnation: int, config_dict: dict, shared_model: NavA3C, optimizer,
                global_step, messages, stop_event, rng_state: dict | None = None,
                max_updates: int | None = None, report_deltas: bool = False) -> None:
    """One A3C worker: updates ``shared_model`` through ``optimizer`` until told to stop.

    Stops when ``stop_event`` is set, ``global_step`` reaches ``total_steps``, or after
    ``max_updates`` updates.  ``rng_state`` (from a checkpoint) replaces the streams seeded from
    ``(seed, rank, incarnation)``.  See the module docstring for its messages.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the supervisor's to handle.
    exit_with_parent()
    envs = []
    try:
        torch.set_num_threads(1)
        config = A3CConfig.from_dict(config_dict)
        env_seeds, torch_seed, rng = worker_seeds(config.seed, rank, incarnation, config.envs_per_worker)
        torch.manual_seed(torch_seed)
        np.random.seed(env_seeds[0])
        context = SharedContext()  # The K environments share one GL context.
        envs = [config.task.load(s, gl_context=context) for s in env_seeds]
        if rng_state is not None:
            restore_rng(rng_state, rng, envs)
        fault_update, fault_kind = _fault(rank, incarnation)
        local = NavA3C(config.net)
        actor = BatchedActor(envs, local, rng)
        shared_params = list(shared_model.parameters())
        updates, finished = 0, False
        while not finished and not stop_event.is_set() and global_step.value < config.total_steps:
            sync_from(local, shared_model)
            rollout = actor.collect(config.rollout)
            # One update per group of environments (config.update_groups), each from the shared
            # weights as they are then: the first group's gradient is on-policy, a later one's
            # lags its actions by the updates before it.
            for g, ro in enumerate(rollout.split(config.update_groups)):
                if g:
                    sync_from(local, shared_model)
                if updates == fault_update and fault_kind == "raise":
                    raise RuntimeError(f"injected fault ({FAULT_ENV}) in worker {rank} at update {updates}")
                before = [p.detach().clone() for p in shared_params] if report_deltas else None
                try:
                    stats = update(local, shared_model, optimizer, ro, config, global_step,
                                   poison=updates == fault_update and fault_kind == "nan")
                except NonFiniteUpdate as exc:
                    messages.put(("nonfinite", rank, f"update {updates}: {exc}"))
                    finished = True
                    break
                if updates == fault_update and fault_kind == "inf":
                    with torch.no_grad():
                        shared_params[0].view(-1)[0] = float("inf")   # After the step, as if it made it.
                updates += 1
                for episode in actor.pop_episodes():
                    messages.put(("episode", rank, episode))
                if updates % RNG_REPORT_UPDATES == 0:
                    stats["rng"] = capture_rng(rng, envs)
                    stats["peak_rss_mb"] = peak_rss_mb()
                if report_deltas:
                    stats["deltas"] = [(p.detach() - b).numpy() for p, b in zip(shared_params, before)]
                messages.put(("update", rank, stats))
                if max_updates is not None and updates >= max_updates:
                    finished = True
                    break
        messages.put(("done", rank, {"updates": updates, "rng": capture_rng(rng, envs),
                                     "peak_rss_mb": peak_rss_mb()}))
    except BaseException:
        messages.put(("error", rank, traceback.format_exc()))
        messages.close()
        messages.join_thread()
        sys.exit(1)
    finally:
        for env in envs:
            env.close()


def start_worker(ctx, rank: int, incarnation: int, config: A3CConfig, shared_model, optimizer,
                 global_step, messages, stop_event, rng_state=None, **kwargs):
    """Starts :func:`worker_main` in a new ``ctx`` (spawn) process; returns the process."""
    p = ctx.Process(target=worker_main, name=f"a3c-worker-{rank}", daemon=True,
                    args=(rank, incarnation, config.to_dict(), shared_model, optimizer, global_step,
                          messages, stop_event, rng_state), kwargs=kwargs)
    p.start()
    return p
