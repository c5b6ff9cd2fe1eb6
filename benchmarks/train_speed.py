"""Training speed: A3C agent steps/s for K environments per worker, beside env-only steps/s, and memory.

    python benchmarks/train_speed.py [--seconds 60] [--env-seconds 20] [--workers 2] [--envs 1 4 8 16]
                                     [--envs 2 8/4 --rollout 40]

In fresh processes of this same run:

* ``env``: N processes stepping the environment with random actions (no model), the ceiling
  that training is measured against;
* ``train``: :func:`mjnav.train.train` with N workers of K environments each (``K/G``: learned
  in G updates per rollout, ``A3CConfig.update_groups``) for ``--seconds`` at 84x84 on 09x09 map 127 (static goal, spawn and map), full NavA3C+D1D2L.  Agent steps/s is
  read from progress.csv between the first row with steps (workers started) and the last row
  before the stop; peak RSS is each worker's own (``ru_maxrss``).

Every figure comes from this run; ratios compare this run's figures only.  Run it on an idle
machine: a busy second core roughly halves the rates (the load average is printed).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import tempfile
import time

from common import envs_and_groups, k_and_groups, mark, peak_rss_mb, random_steps, run_part

TARGETS = {"ratio_to_env": 0.70, "worker_mb": 800.0}
IMAGE_SIZE = 84
MAP_ID = 127
STAGE = "static_goal_static_spawn_static_map"


def _env_process(rank: int, seconds: float, image_size: int, start_at: float, out) -> None:
    """Random actions in one env for ``seconds`` from wall time ``start_at``; puts (steps, s, MB)."""
    import numpy as np

    import mjnav.suite

    env = mjnav.suite.load("nav_maze", STAGE, {"map_id": MAP_ID, "image_size": image_size,
                                               "random": rank})
    rng = np.random.default_rng(rank)
    env.reset()
    random_steps(env, rng, steps=100)  # Warm-up.
    while time.time() < start_at:
        time.sleep(0.01)
    n, elapsed = random_steps(env, rng, seconds=seconds)
    out.put((n, elapsed, peak_rss_mb()))
    env.close()


def part_env(processes: int, seconds: float, image_size: int) -> dict:
    """Total env-only steps/s of ``processes`` processes stepping together (spawned)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    start_at = time.time() + 8.0 + 2.0 * processes  # Everyone imports and warms up first.
    procs = [ctx.Process(target=_env_process, args=(r, seconds, image_size, start_at, out))
             for r in range(processes)]
    for p in procs:
        p.start()
    results = [out.get(timeout=seconds + 120) for _ in procs]
    for p in procs:
        p.join()
    return {"steps_per_s": sum(n / s for n, s, _ in results),
            "peak_mb": max(mb for _, _, mb in results)}


def part_train(workers: int, envs: int, groups: int, rollout: int, seconds: float, image_size: int) -> dict:
    """A3C agent steps/s with ``workers`` workers of ``envs`` environments, and their peak RSS."""
    from mjnav.suite import TaskSpec
    from mjnav.train import A3CConfig, train

    config = A3CConfig(task=TaskSpec(STAGE, map_id=MAP_ID, image_size=image_size), workers=workers,
                       envs_per_worker=envs, update_groups=groups, rollout=rollout, total_steps=10**9, log_interval_s=5.0,
                       checkpoint_interval_s=10**6, eval_episodes=0)
    with tempfile.TemporaryDirectory() as tmp:
        summary = train(config, os.path.join(tmp, "run"), show_progress=False, time_limit_s=seconds)
        with open(os.path.join(tmp, "run", "progress.csv"), newline="") as f:
            rows = [(int(r["step"]), float(r["wall_time"])) for r in csv.DictReader(f)]
    rows = rows[:-1]  # The last row is written after the workers stopped.
    first = next(i for i, (step, _) in enumerate(rows) if step > 0)
    (s0, t0), (s1, t1) = rows[first], rows[-1]
    return {"steps_per_s": (s1 - s0) / (t1 - t0), "timed_s": t1 - t0,
            "worker_peak_mb": max(summary["worker_peak_rss_mb"].values()),
            "main_peak_mb": peak_rss_mb()}


def main() -> None:
    """Runs every part in a fresh process and prints one table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="training seconds per row")
    parser.add_argument("--env-seconds", type=float, default=20.0, help="env-only timed seconds")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--envs", type=envs_and_groups, nargs="+", default=["1", "4", "8", "16"],
                        help="environments per worker, one row each; K/G learns each rollout in "
                             "G updates")
    parser.add_argument("--rollout", type=int, default=None,
                        help="steps per environment per update (default: A3CConfig's)")
    parser.add_argument("--image-size", type=int, default=IMAGE_SIZE)
    parser.add_argument("--part", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.part:
        name, *numbers = args.part
        if name == "env":
            result = part_env(int(numbers[0]), float(numbers[1]), int(numbers[2]))
        else:
            result = part_train(int(numbers[0]), int(numbers[1]), int(numbers[2]), int(numbers[3]),
                                float(numbers[4]), int(numbers[5]))
        print(json.dumps(result))
        return

    from mjnav.train import A3CConfig

    n = args.workers
    rollout = args.rollout or A3CConfig().rollout
    load0 = os.getloadavg()
    print(f"A3C training speed at {args.image_size}x{args.image_size}, 09x09 map {MAP_ID}, {STAGE}; "
          f"{os.cpu_count()} CPUs; rollout {rollout}; load average before: "
          f"{load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}")
    env_before = run_part(__file__, "env", n, args.env_seconds, args.image_size)
    rows = [(k, run_part(__file__, "train", n, *k_and_groups(k), rollout, args.seconds, args.image_size))
            for k in args.envs]
    env_after = run_part(__file__, "env", n, args.env_seconds, args.image_size)
    env_sps = (env_before["steps_per_s"] + env_after["steps_per_s"]) / 2
    print(f"\nenv-only, {n} processes: {env_before['steps_per_s']:.0f} steps/s before the training rows, "
          f"{env_after['steps_per_s']:.0f} after (mean {env_sps:.0f}); {env_before['peak_mb']:.0f} MB each")
    print(f"\n{'K x workers':>11s} {'train steps/s':>14s} {'ratio to env':>13s} {'worker MB':>10s} "
          f"{'main MB':>8s}")
    for k, tr in rows:
        print(f"{f'{k} x {n}':>11s} {tr['steps_per_s']:14.0f} {tr['steps_per_s'] / env_sps:13.2f} "
              f"{tr['worker_peak_mb']:10.0f} {tr['main_peak_mb']:8.0f}")
    load1 = os.getloadavg()
    print(f"\nload average after: {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} "
          "(other work on the machine lowers every rate)")
    for k, tr in rows:
        ratio = tr["steps_per_s"] / env_sps
        print(f"K={k}: ratio {ratio:.2f} {mark(ratio >= TARGETS['ratio_to_env'])} (target >= 0.70); "
              f"worker {tr['worker_peak_mb']:.0f} MB {mark(tr['worker_peak_mb'] <= TARGETS['worker_mb'])} "
              "(target <= 800 MB)")


if __name__ == "__main__":
    main()
