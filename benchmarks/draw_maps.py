"""Maps drawn at random from a map set, for learning runs on maps no target names.

    python benchmarks/draw_maps.py [--map-set 09x09-training] [--count 4] [--seed 20261218]

Prints, for each drawn map in the order drawn, its shortest spawn-to-goal path (in cells) and its
open cells, then the same path length over the whole set (median, 10th and 90th percentiles), so a
run on a drawn map can be read against how hard the set's maps are.  The draw is
``numpy.random.default_rng(seed).choice(ids, count, replace=False)``: the same seed, the same maps.
"""

from __future__ import annotations

import argparse

import numpy as np

from common import goal_distance

from mjnav.world import maps


def main() -> None:
    """Draws the maps and prints the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map-set", default="09x09-training", choices=maps.map_sets())
    parser.add_argument("--count", type=int, default=4)
    parser.add_argument("--seed", type=int, default=20261218)
    args = parser.parse_args()
    ids = maps.ids(args.map_set)
    if not 1 <= args.count <= len(ids):
        parser.error(f"--count {args.count}: the map set {args.map_set} has {len(ids)} maps; "
                     f"give 1 to {len(ids)}")
    drawn = np.random.default_rng(args.seed).choice(ids, args.count, replace=False)
    print(f"{args.count} of {args.map_set}'s {len(ids)} maps, drawn with seed {args.seed}:\n")
    print("| map | spawn-to-goal cells | open cells |\n|---|---|---|")
    for map_id in map(int, drawn):
        print(f"| {map_id} | {goal_distance(args.map_set, map_id)} | "
              f"{len(maps.load(args.map_set, map_id).open_cells)} |")
    lengths = [goal_distance(args.map_set, i) for i in ids]
    p10, p50, p90 = np.percentile(lengths, [10, 50, 90])
    print(f"\nspawn-to-goal cells over the set: median {p50:g}, 10th percentile {p10:g}, "
          f"90th {p90:g}")


if __name__ == "__main__":
    main()
