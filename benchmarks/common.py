"""Helpers shared by the benchmark scripts: fresh-process parts, peak memory, pass marks, and
how far a map's goal lies from its spawn."""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np

from mjnav.world import maps


def peak_rss_mb() -> float:
    """Peak resident memory of this process in MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_part(script: str, *args) -> dict:
    """Runs ``script --part ARGS`` in a fresh Python process; returns the JSON it printed last."""
    out = subprocess.run([sys.executable, script, "--part", *map(str, args)],
                         check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def random_steps(env, rng, steps: int | None = None, seconds: float | None = None) -> tuple[int, float]:
    """Steps ``env`` with random actions of ``rng`` (resetting at episode ends), for ``steps``
    steps or ``seconds`` of wall time; returns ``(steps taken, seconds)``."""
    actions = env.action_spec().num_values
    n, t0 = 0, time.perf_counter()
    while (n < steps) if steps is not None else (time.perf_counter() - t0 < seconds):
        if env.step(np.int32(rng.integers(actions))).last():
            env.reset()
        n += 1
    return n, time.perf_counter() - t0


def mark(ok: bool) -> str:
    """``ok`` or ``MISS`` beside a figure and its target."""
    return "ok" if ok else "MISS"


def k_and_groups(text: str) -> tuple[int, int]:
    """"K" -> (K, 1); "K/G" -> (K, G)."""
    k, _, g = text.partition("/")
    return int(k), int(g or 1)


def envs_and_groups(text: str) -> str:
    """argparse type of ``--envs K[/G]``: K environments per worker learned in G updates per
    rollout (``A3CConfig.update_groups``; default 1), positive integers with G dividing K."""
    try:
        k, g = k_and_groups(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not K or K/G (positive integers)") from None
    if k < 1 or g < 1 or k % g:
        raise argparse.ArgumentTypeError(f"{text!r}: K and G must be positive and G must divide K")
    return text


def goal_distance(map_set: str, map_id: int) -> int:
    """Cells on the shortest path from any of the map's spawn cells to its nearest goal cell."""
    maze = maps.load(map_set, map_id)
    return min(maze.shortest_path_length(s, g) for s in maze.spawn_cells for g in maze.goal_cells)
