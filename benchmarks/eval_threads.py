"""Evaluation workers and torch threads: NavA3C episode steps/s with torch's default threads
against one thread per worker, two worker processes at once (as ``mjnav eval --workers 2``).

    python benchmarks/eval_threads.py [--steps 300]

Each process builds stage 1 on map 127 at 84x84 and a NavA3CAgent on a fresh checkpoint (the
speed does not depend on the weights), then acts and steps ``--steps`` times.  The ratio is
the one-thread rate over the default rate in the same run; mjnav.evaluate's workers use one.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import tempfile
import time


def _episode_rate(checkpoint: str, threads: int | None, steps: int, out) -> None:
    import torch

    if threads is not None:
        torch.set_num_threads(threads)
    from mjnav.agents.nav_a3c_agent import NavA3CAgent
    from mjnav.suite import TaskSpec

    env = TaskSpec().load(0)
    agent = NavA3CAgent(checkpoint, env, seed=0)
    ts = env.reset()
    agent.reset()
    start = time.perf_counter()
    for _ in range(steps):
        ts = env.step(agent.act(ts))
    out.put((torch.get_num_threads(), steps / (time.perf_counter() - start)))
    env.close()


def _two_processes(checkpoint: str, threads: int | None, steps: int) -> tuple[int, float]:
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=_episode_rate, args=(checkpoint, threads, steps, out)) for _ in range(2)]
    for p in procs:
        p.start()
    results = [out.get(timeout=600) for _ in procs]
    for p in procs:
        p.join()
    return results[0][0], sum(rate for _, rate in results)


def main() -> None:
    """Prints steps/s of two acting processes with default threads and with one thread each."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    import torch

    from mjnav.agents.nav_a3c import NavA3C
    from mjnav.train import A3CConfig, save_checkpoint
    from mjnav.train.optim import make_optimizer

    config = A3CConfig()
    torch.manual_seed(0)
    model = NavA3C(config.net)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "checkpoint.pt")
        save_checkpoint(path, config, model, make_optimizer(config, model.parameters()), 0, {}, {})
        default_threads, default = _two_processes(path, None, args.steps)
        _, single = _two_processes(path, 1, args.steps)
    print(f"{os.cpu_count()} cores, 2 processes x {args.steps} steps, NavA3C at 84x84 on map 127")
    print(f"torch default ({default_threads} threads each): {default:7.1f} steps/s")
    print(f"one thread each:                  {single:7.1f} steps/s   ratio {single / default:.2f}")


if __name__ == "__main__":
    sys.exit(main())
