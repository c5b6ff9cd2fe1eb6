"""Where an agent's goals go: the steps of each goal-to-goal trip in evaluated episodes.

    python benchmarks/trip_lengths.py results/learning/NAME/RUN [more evaluation dirs ...] \\
        [--lost 150] [--out benchmarks/results/learning/NAME_trips.md]

Each argument is an output directory of :func:`mjnav.evaluate.evaluate` (its ``episodes.jsonl``).
A trip runs from the respawn after goal ``i`` to goal ``i + 1`` (the same segments as latency
1:>1); the first trip, from the episode's spawn, is reported on its own.  With a static goal and
spawn (stage 1) every trip is the same path, so the spread of trip lengths separates a policy that
is slow on every trip from one that is fast on most and lost on some.  Prints (and with ``--out``
writes) one markdown row per directory: trips, median, 90th percentile, the fraction longer than
``--lost`` steps, and the median first trip; then the same for the trips grouped by the first cell
they enter after the respawn (with a random spawn heading, which way the agent first goes).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mjnav.evaluate import EPISODES_FILE, read_records
from mjnav.metrics import return_times

LOST = 150  # Steps: a trip longer than this is "lost" (on map 127 the oracle's median trip is 68).
HEADER = "| evaluation | episodes | trips | median trip | 90th pct | > {lost} steps | median first trip |"


def _stats(trips: np.ndarray, lost: int) -> str:
    """``trips | median | 90th pct | fraction > lost`` table cells."""
    if len(trips) == 0:
        return "0 | – | – | –"
    return f"{len(trips)} | {np.median(trips):.0f} | {np.percentile(trips, 90):.0f} | {np.mean(trips > lost):.2f}"


def row(name: str, records: list[dict], lost: int) -> str:
    """One markdown table row of the trip statistics of ``records``."""
    trips = np.concatenate([return_times(r["hit_steps"]) for r in records] + [np.zeros(0, np.int64)])
    firsts = np.asarray([r["hit_steps"][0] for r in records if r["hit_steps"]])
    first = f"{np.median(firsts):.0f}" if len(firsts) else "–"
    return f"| {name} | {len(records)} | {_stats(trips, lost)} | {first} |"


def rows_by_first_cell(name: str, records: list[dict], lost: int) -> list[str]:
    """Table rows of the trips of ``records`` grouped by the first cell entered after the respawn."""
    groups: dict[tuple, list[int]] = {}
    for r in records:
        for cells, steps in zip(r["segment_visited_cells"], return_times(r["hit_steps"])):
            first = tuple(cells[1]) if len(cells) > 1 else tuple(cells[0])
            groups.setdefault(first, []).append(int(steps))
    return [f"| {name} | {list(cell)} | {_stats(np.asarray(steps), lost)} |"
            for cell, steps in sorted(groups.items())]


def main() -> None:
    """Command line: see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dirs", nargs="+", type=Path, help="evaluation output directories")
    parser.add_argument("--lost", type=int, default=LOST, help="a trip longer than this is 'lost'")
    parser.add_argument("--out", type=Path, help="also write the table to this markdown file")
    args = parser.parse_args()
    lines = [HEADER.format(lost=args.lost), "|---|---|---|---|---|---|---|"]
    by_cell = ["", f"| evaluation | first cell after the respawn | trips | median trip | 90th pct | > {args.lost} steps |",
               "|---|---|---|---|---|---|"]
    for d in args.dirs:
        path = d / EPISODES_FILE
        if not path.is_file():
            raise SystemExit(f"{d} holds no {EPISODES_FILE}; pass an evaluation output directory")
        records = read_records(path)
        lines.append(row(str(d), records, args.lost))
        by_cell += rows_by_first_cell(str(d), records, args.lost)
    lines += by_cell
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
