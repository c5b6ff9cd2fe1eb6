"""Helpers shared by the benchmark scripts: fresh-process parts, peak memory, pass marks, how far
a map's goal lies from its spawn, and reading the learning tables back."""

from __future__ import annotations

import argparse
import json
import math
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from mjnav.files import atomic_write
from mjnav.world import maps

LEARNING = Path(__file__).parent / "results" / "learning"
# learning_curve.py's title line: "# NAME: stage S (TASK), map ID of MAP_SET".
_TITLE = re.compile(r"^# (?P<name>\S+): stage (?P<stage>\d) \((?P<task>\w+)\), "
                    r"map (?P<map_id>\d+) of (?P<map_set>\S+)$")
# Its table's rows: "| AGENT | STEPS | REWARD ± SD | GOALS | RATIO | LATENCY [LO, HI] | DI | SPL |",
# "–" where a figure is undefined; a trained agent is "NavA3C+D1D2L seed S".
_NUMBER = r"(?:-?[\d.]+|–)"
_ROW = re.compile(rf"^\| (?P<agent>NavA3C\+D1D2L seed (?P<seed>\d+)|random|oracle \(privileged\)) \| "
                  rf"(?P<steps>\d*) \| (?P<reward>{_NUMBER}) ± {_NUMBER} \| (?P<goals>{_NUMBER}) \| "
                  rf"(?P<ratio>{_NUMBER}) \| (?P<latency>{_NUMBER}) \[(?P<latency_lo>{_NUMBER}), "
                  rf"(?P<latency_hi>{_NUMBER})\] \| (?P<di>{_NUMBER}) \| (?P<spl>{_NUMBER}) \|")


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



def _number(text: str) -> float:
    return math.nan if text == "–" else float(text)


def read_table(name: str) -> dict:
    """One table of ``benchmarks/learning_curve.py`` (``results/learning/NAME.md``): its map and
    stage, each trained seed's figures (``seeds``) and the oracle's (``oracle``); NaN where the
    table has "–".  ValueError naming the file if there is no such table or it is not one."""
    path = LEARNING / f"{name}.md"
    if not path.is_file():
        known = sorted(p.stem for p in LEARNING.glob("*.md"))
        raise ValueError(f"no table {path}; the tables under {LEARNING} are: {', '.join(known)}")
    lines = path.read_text().splitlines()
    title = _TITLE.match(lines[0]) if lines else None
    rows = [m.groupdict() for m in map(_ROW.match, lines) if m]
    seeds = [r for r in rows if r["seed"] is not None]
    oracle = [r for r in rows if r["agent"] == "oracle (privileged)"]
    if title is None or not seeds or not oracle:
        raise ValueError(f"{path} is not a table written by benchmarks/learning_curve.py (no title "
                         "line naming the map, or no 'NavA3C+D1D2L seed' or oracle rows)")
    figures = ("reward", "goals", "ratio", "latency", "latency_lo", "latency_hi", "di", "spl")

    def parsed(r):
        return {k: _number(r[k]) for k in figures}

    return {"name": name, **title.groupdict(), "oracle": parsed(oracle[0]),
            "seeds": [{"seed": int(r["seed"]), "steps": int(r["steps"]), **parsed(r)} for r in seeds]}


def add_setting_option(parser: argparse.ArgumentParser, required: bool = False) -> None:
    """Adds ``--setting LABEL TABLE [TABLE ...]``, given once per labelled series of learning tables."""
    parser.add_argument("--setting", nargs="+", action="append", required=required,
                        default=None if required else [], metavar=("LABEL", "TABLE"),
                        help="a labelled series: LABEL then its tables' names; give it once per setting")


def setting_words(settings: list[list[str]]) -> list[str]:
    """The ``--setting "LABEL" TABLE ...`` words that give ``settings`` back, for a table's command."""
    return [f'--setting "{label}" ' + " ".join(tables) for label, *tables in settings]


def fmt(x, digits: int = 2) -> str:
    """A number for a table: ``digits`` decimals, "–" where it is not finite."""
    x = float(x)
    return "–" if not math.isfinite(x) else f"{x:.{digits}f}"


def check_settings(parser: argparse.ArgumentParser, settings: list[list[str]]) -> None:
    """Ends the program with a usage error if a ``--setting`` lacks a label or a table."""
    if any(len(group) < 2 for group in settings):
        parser.error(f"--setting takes a label and at least one table, got {settings}")


def save_figure(fig, path: Path) -> None:
    """Writes ``fig`` as a PNG at ``path`` atomically and closes it."""
    import matplotlib.pyplot as plt

    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110))
    plt.close(fig)
