"""Where an agent's goals go: the steps of each goal-to-goal trip in evaluated episodes.

    python benchmarks/trip_lengths.py results/learning/NAME/RUN [more evaluation dirs ...] \\
        [--lost 150] [--out benchmarks/results/learning/NAME_trips.md]

Each argument is an output directory of :func:`mjnav.evaluate.evaluate` (its ``episodes.jsonl``).
A trip runs from the respawn after goal ``i`` to goal ``i + 1`` (the same segments as latency
1:>1); the first trip, from the episode's spawn, is reported on its own.  With a static goal and
spawn (stage 1) every trip is the same path, so the spread of trip lengths separates a policy that
is slow on every trip from one that is fast on most and lost on some.  Prints (and with ``--out``
writes) one markdown row per directory: trips, median, 90th percentile, the fraction longer than
``--lost`` steps, and the median first trip.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mjnav.evaluate import EPISODES_FILE, read_records
from mjnav.metrics import return_times


def row(name: str, records: list[dict], lost: int) -> str:
    """One markdown table row of the trip statistics of ``records``."""
    trips = np.concatenate([return_times(r["hit_steps"]) for r in records] + [np.zeros(0, np.int64)])
    firsts = np.asarray([r["hit_steps"][0] for r in records if r["hit_steps"]])
    if len(trips) == 0:
        return f"| {name} | {len(records)} | 0 | – | – | – | – |"
    first = f"{np.median(firsts):.0f}" if len(firsts) else "–"
    return (f"| {name} | {len(records)} | {len(trips)} | {np.median(trips):.0f} | "
            f"{np.percentile(trips, 90):.0f} | {np.mean(trips > lost):.2f} | {first} |")


def main() -> None:
    """Command line: see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dirs", nargs="+", type=Path, help="evaluation output directories")
    parser.add_argument("--lost", type=int, default=150, help="a trip longer than this is 'lost'")
    parser.add_argument("--out", type=Path, help="also write the table to this markdown file")
    args = parser.parse_args()
    lines = [f"| evaluation | episodes | trips | median trip | 90th pct | > {args.lost} steps | median first trip |",
             "|---|---|---|---|---|---|---|"]
    for d in args.dirs:
        path = d / EPISODES_FILE
        if not path.is_file():
            raise SystemExit(f"{d} holds no {EPISODES_FILE}; pass an evaluation output directory")
        lines.append(row(str(d), read_records(path), args.lost))
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
