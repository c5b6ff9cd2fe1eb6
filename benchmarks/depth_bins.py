"""Depth bins: how NavA3C's per-cell depths spread, and how often each default depth class occurs.

    python benchmarks/depth_bins.py [--episodes 2] [--seed 0] [--image-size 84] \
        [--out benchmarks/results/depth_bins.md]

A wall-avoiding random walk runs ``--episodes`` episodes of 1200 steps on nav_maze
``random_goal_random_spawn_static_map`` (09x09 map 445) and on
``random_goal_random_spawn_random_map`` (its default pool of training maps).  Each step's depth
image gives the 4x16 cell depths that :func:`~mjnav.agents.nav_a3c.depth_targets` classifies;
per setting the script prints the octiles from ``quantile_bin_edges(samples, 8)`` and the class
frequencies under the default ``NavA3CConfig().depth_bin_edges``, and writes them as Markdown.
Every random choice comes from ``--seed``, so a run is reproducible.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from mjnav.agents.nav_a3c import NavA3CConfig, depth_targets, quantile_bin_edges
from mjnav.suite import TaskSpec

SETTINGS = (("09x09 map 445", "random_goal_random_spawn_static_map", 445),
            ("random maps", "random_goal_random_spawn_random_map", None))
BLOCKED = 0.6  # Metres: turn away when a central cell is nearer than this.
CENTRE_COLS = slice(6, 10)  # The grid's central 4 of 16 columns (about the body's width ahead).
WANDER_PROB = 0.1  # Chance per free step of a random turn, so the walk does not only run straight.


def cell_depths(depth: np.ndarray, config: NavA3CConfig) -> np.ndarray:
    """Cell depths (rows, cols) of one depth image, by ``depth_targets``'s rule.

    The image is cropped to ``config.depth_crop`` (non-finite depth counts as ``max_depth``) and
    split into ``depth_grid`` blocks; each cell is its block's median.  nav_a3c exposes only the
    classes, so the rule is repeated here and :func:`walk` checks it against ``depth_targets``.
    """
    r0, r1, c0, c1 = config.depth_crop
    rows, cols = config.depth_grid
    crop = np.asarray(depth, np.float32)[r0:r1, c0:c1]
    crop = np.where(np.isfinite(crop), crop, np.float32(config.max_depth))
    blocks = crop.reshape(rows, (r1 - r0) // rows, cols, (c1 - c0) // cols).swapaxes(1, 2)
    return np.median(blocks.reshape(rows, cols, -1), axis=-1)


def walk(spec: TaskSpec, config: NavA3CConfig, episodes: int, seed: int) -> np.ndarray:
    """Cell depths (frames, rows * cols) of a wall-avoiding random walk, one frame per step.

    The walker goes forward unless a central cell is nearer than ``BLOCKED``: then it turns a
    random way for 2-8 steps (45-180 degrees); after touching a wall it first steps back once.
    On a free step it starts a random 1-4 step turn with probability ``WANDER_PROB``.
    """
    rng = np.random.default_rng(seed)
    env = spec.load(seed)
    names = env.task.action_names
    forward, backward = names.index("forward"), names.index("backward")
    turns = (names.index("turn_left"), names.index("turn_right"))
    frames = []
    for _ in range(episodes):
        timestep, plan = env.reset(), []
        cells = cell_depths(timestep.observation["depth"], config)
        while not timestep.last():
            if not plan:
                turn = turns[rng.integers(2)]
                if env.task.last_events.wall:
                    plan = [backward] + [turn] * int(rng.integers(2, 9))
                elif cells[:, CENTRE_COLS].min() < BLOCKED:
                    plan = [turn] * int(rng.integers(2, 9))
                elif rng.random() < WANDER_PROB:
                    plan = [turn] * int(rng.integers(1, 5))
            timestep = env.step(plan.pop(0) if plan else forward)
            depth = timestep.observation["depth"]
            cells = cell_depths(depth, config)
            if not np.array_equal(np.digitize(cells.reshape(-1), config.depth_bin_edges),
                                  depth_targets(depth, config)):
                raise AssertionError("cell_depths() no longer follows depth_targets()'s rule")
            frames.append(cells.reshape(-1))
    env.close()
    return np.stack(frames)


def main() -> None:
    """Runs the walk on each setting, prints the octiles and class frequencies, writes Markdown."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2, help="1200-step episodes per setting")
    parser.add_argument("--seed", type=int, default=0, help="seeds the environments and the walk")
    parser.add_argument("--image-size", type=int, default=84, help="camera image side in pixels")
    parser.add_argument("--out", default="benchmarks/results/depth_bins.md",
                        help="where to write the results as Markdown")
    args = parser.parse_args()

    started = time.perf_counter()
    config = NavA3CConfig(image_size=args.image_size)
    edges = config.depth_bin_edges
    print(f"depth bins: {args.episodes} x 1200 steps per setting, seed {args.seed}, "
          f"{args.image_size} px, crop {config.depth_crop}, default edges "
          f"{' '.join(f'{e:g}' for e in edges)} m")
    header = f"{'setting':16s} {'octiles (m)':42s} class frequencies, default edges (%)"
    print(f"\n{header}")
    rows = []
    for label, stage, map_id in SETTINGS:
        spec = TaskSpec(stage, map_id=map_id, image_size=args.image_size)
        cells = walk(spec, config, args.episodes, args.seed)
        octiles = quantile_bin_edges(cells, 8)
        freqs = np.bincount(np.digitize(cells.reshape(-1), edges),
                            minlength=config.depth_bins) / cells.size * 100
        rows.append((label, stage, len(cells), octiles, freqs))
        print(f"{label:16s} {' '.join(f'{q:5.2f}' for q in octiles):42s} "
              f"{' '.join(f'{f:4.1f}' for f in freqs)}")
    low = min(r[4].min() for r in rows)
    high = max(r[4].max() for r in rows)
    elapsed = time.perf_counter() - started
    print(f"\nclass frequencies {low:.1f}-{high:.1f}% (equal would be {100 / config.depth_bins:.1f}%); "
          f"{elapsed:.0f} s")

    defaults = {name: parser.get_default(name) for name in ("episodes", "seed", "image_size")}
    changed = [f"--{name.replace('_', '-')} {getattr(args, name)}"
               for name, value in defaults.items() if getattr(args, name) != value]
    if args.out != parser.get_default("out"):
        changed += ["--out", args.out]
    command = " ".join(["python benchmarks/depth_bins.py", *changed])
    lines = ["# Depth bins: cell-depth octiles and default class frequencies", "",
             f"Regenerate with `{command}` (this run took {elapsed / 60:.1f} min).", "",
             f"A wall-avoiding random walk (seed {args.seed}), {args.episodes} episodes of 1200 "
             f"steps per setting, {args.image_size} px depth images; per step the "
             f"{config.depth_grid[0]}x{config.depth_grid[1]} cell depths of `depth_targets` "
             f"(block medians of the crop {config.depth_crop}).  Octiles: "
             "`quantile_bin_edges(samples, 8)`.  Class frequencies: the share of cell depths in "
             f"each class of the default `NavA3CConfig().depth_bin_edges` = "
             f"({', '.join(f'{e:g}' for e in edges)}) m.", "",
             "| setting | stage | frames | octiles (m) | class frequencies (%), classes 0-7 |",
             "|---|---|---:|---|---|"]
    for label, stage, frames, octiles, freqs in rows:
        lines.append(f"| {label} | `{stage}` | {frames} | {' '.join(f'{q:.2f}' for q in octiles)} "
                     f"| {' '.join(f'{f:.1f}' for f in freqs)} |")
    lines += ["", f"Class frequencies range over {low:.1f}-{high:.1f}% (equal classes would be "
              f"{100 / config.depth_bins:.1f}% each).", ""]
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        f.write("\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
