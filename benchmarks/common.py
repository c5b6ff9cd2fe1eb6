"""Helpers shared by the benchmark scripts: fresh-process parts, peak memory, pass marks."""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time

import numpy as np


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
