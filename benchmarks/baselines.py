"""The classical baselines on the paper's ten maps, every stage: a table and a bar plot.

    python benchmarks/baselines.py [--episodes 20] [--workers 2] [--runs results/baselines]

Writes ``benchmarks/results/baselines.md`` (a table per stage: the ten maps and their mean for
random, wall_follower, explorer and oracle, beside the paper's NavA3C+D1D2L numbers),
``benchmarks/results/baselines.png`` (reward, latency and distance-inefficiency per stage and
agent), ``benchmarks/results/baselines.csv`` (every summary row of the stages) and, in the
Markdown, the shortest-path rate on the paper's planning maps (goal on the left or right branch).  The per-episode records go
to ``--runs`` (not committed: trajectories are large); rerunning resumes from them.

The random agent and the oracle do not look at images, so they run at 16x16 pixels (their
metrics do not depend on it); the wall follower and the explorer read depth at 84x84.
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

import numpy as np

from mjnav import evaluate, paper
from mjnav.world import maps
from mjnav.suite import nav_maze

AGENTS = ("random", "wall_follower", "explorer", "oracle")
PLANNING_STAGE = "static_goal_static_spawn_static_map"  # Spawn at P, the goal on one branch.
PLANNING_GOALS = {"left": (1, 1), "right": (1, 7)}  # The top corners of all three maps.
IMAGE_SIZE = {"random": 16, "oracle": 16, "wall_follower": 84, "explorer": 84}
METRICS = ("reward", "goals", "latency_rom", "di")
OUT = Path(__file__).parent / "results"


def run_all(episodes: int, workers: int, runs: Path, seed: int) -> list[dict]:
    """Evaluates every agent on every stage over the paper's ten maps; returns the summary rows."""
    rows = []
    for stage in nav_maze.STAGES:
        for agent in AGENTS:
            start = time.perf_counter()
            got = evaluate.evaluate(agent, stage, "09x09-training", list(maps.PAPER_MAPS), episodes,
                                    runs / stage / agent, seed=seed, workers=workers,
                                    task_kwargs={"image_size": IMAGE_SIZE[agent]})
            minutes = (time.perf_counter() - start) / 60
            print(f"{stage} {agent}: {len(got)} maps in {minutes:.1f} min", flush=True)
            rows += got
    return rows


def run_planning(episodes: int, workers: int, runs: Path, seed: int) -> list[dict]:
    """Every agent on the paper's planning maps with the goal on the left or the right branch."""
    rows = []
    for name, map_id in maps.PLANNING_MAPS.items():
        for side, cell in PLANNING_GOALS.items():
            for agent in AGENTS:
                got = evaluate.evaluate(
                    agent, PLANNING_STAGE, "09x09-planning", [map_id], episodes,
                    runs / "planning" / f"{name}_{side}" / agent, seed=seed, workers=workers,
                    task_kwargs={"image_size": IMAGE_SIZE[agent], "goal_cell": list(cell)})
                rows += [{**r, "planning_map": name, "side": side} for r in got]
            print(f"planning {name} {side}: done", flush=True)
    return rows


def planning_markdown(rows: list[dict]) -> str:
    """The shortest-path rate per planning map and side, per agent, beside the paper's."""
    paper_rates = paper.results()["planning_maps"]
    lines = ["## Planning maps: shortest-path rate", "",
             f"Stage `{PLANNING_STAGE}` on 09x09-planning with `goal_cell` on the left (1, 1) or "
             "right (1, 7) branch; the rate is the fraction of post-discovery segments (respawn "
             "at P to the goal) whose cells all lie on a shortest path. The paper's number is its "
             "agent trained on 1000 maps.", "",
             "| map | side | " + " | ".join(AGENTS) + " | NavA3C (paper) |",
             "|---|---|" + "---|" * (len(AGENTS) + 1)]
    for name, map_id in maps.PLANNING_MAPS.items():
        for side in PLANNING_GOALS:
            cells = []
            for agent in AGENTS:
                r = [x for x in rows if x["planning_map"] == name and x["side"] == side
                     and x["agent"] == agent]
                cells.append(_fmt(float(r[0]["shortest_path_rate"])) if r else "not run")
            p = paper_rates[name]
            lines.append(f"| {name} ({map_id}) | {side} | " + " | ".join(cells) +
                         f" | {p['shortest_path_rate']:.2f} (both sides) |")
    return "\n".join(lines) + "\n"


def _fmt(x: float, digits: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _mean(values) -> float:
    values = [v for v in values if not math.isnan(v)]
    return float(np.mean(values)) if values else math.nan


def markdown(rows: list[dict], episodes: int, command: str) -> str:
    """The Markdown report: one table per stage, maps as rows, agents as column groups."""
    by = {(r["task"], r["agent"], int(r["map_id"])): r for r in rows}
    lines = [
        "# Classical baselines on the paper's ten maps",
        "",
        f"{episodes} episodes of 1200 steps per map, agent and stage; apples on 25% of the candidate "
        "cells; random wall textures. Each cell is reward / goals per episode / latency 1:>1 "
        "(ratio of means, as the paper) / distance-inefficiency (exact grid geodesic; the "
        "paper used Manhattan distances). `-` where a metric is undefined (fewer than two goals, "
        "or no complete segment).",
        "",
        "The baselines do not train, so on the random-map stage (evaluated on one map per row, "
        "as the paper tests its 1000-map agent on the ten maps) each row is the random-goal "
        "random-spawn stage on that map with the same seeds: the two tables agree by "
        "construction. The random agent reaches the goal twice in very few episodes (see "
        "`latency_n` in baselines.csv), so its latency is a mean over a handful of episodes.",
        "",
        "The last column is the paper's NavA3C+D1D2L (DeepMind Lab, mean over the ten maps, DI as "
        "its median). Regenerate with:",
        "",
        f"    {command}",
        "",
        "![baselines](baselines.png)",
        "",
    ]
    paper_stages = paper.results()["stages"]
    for stage in nav_maze.STAGES:
        lines += [f"## {stage}", "", "| map | " + " | ".join(AGENTS) + " | NavA3C (paper) |",
                  "|---|" + "---|" * (len(AGENTS) + 1)]
        for map_id in maps.PAPER_MAPS:
            cells = []
            for agent in AGENTS:
                r = by.get((stage, agent, map_id))
                cells.append(" / ".join(_fmt(float(r[m]), 1 if m == "reward" else 2) for m in METRICS)
                             if r else "not run")
            lines.append(f"| {map_id} | " + " | ".join(cells) + " | |")
        means = []
        for agent in AGENTS:
            got = [by[(stage, agent, m)] for m in maps.PAPER_MAPS if (stage, agent, m) in by]
            means.append(" / ".join(_fmt(_mean([float(r[m]) for r in got]), 1 if m == "reward" else 2)
                                    for m in METRICS) if got else "not run")
        p = paper_stages[stage]
        ours = " | ".join(f"**{m}**" for m in means)
        lines += [f"| **mean** | {ours} | {p['reward']:.1f} / {p['goals']:.1f} / {p['latency']:.2f} / "
                  f"{p['di_median']:.2f} (median DI) |", ""]
    return "\n".join(lines) + "\n"


def bar_plot(rows: list[dict], path: Path) -> None:
    """Reward, latency and distance-inefficiency per stage (groups) and agent (bars)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stages = list(nav_maze.STAGES)
    short = ["static goal\nstatic spawn", "static goal\nrandom spawn", "random goal\nstatic spawn",
             "random goal\nrandom spawn", "random goal\nrandom spawn\nrandom map"]
    paper_stages = paper.results()["stages"]
    series = list(AGENTS) + ["NavA3C (paper)"]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    width = 0.8 / len(series)
    for ax, (metric, paper_key, title) in zip(axes, (("reward", "reward", "reward per episode"),
                                                     ("latency_rom", "latency", "latency 1:>1"),
                                                     ("di", "di_median", "distance-inefficiency"))):
        for i, name in enumerate(series):
            if name in AGENTS:
                values = [_mean([float(r[metric]) for r in rows if r["task"] == s and r["agent"] == name])
                          for s in stages]
            else:
                values = [paper_stages[s][paper_key] for s in stages]
            ax.bar(np.arange(len(stages)) + (i - len(series) / 2 + 0.5) * width, values, width,
                   label=name, hatch="//" if name not in AGENTS else None)
        ax.set_xticks(np.arange(len(stages)), short, fontsize=7)
        ax.set_title(title)
        if metric == "latency_rom":
            ax.axhline(1.0, color="grey", lw=0.8, ls="--")
        if metric == "di":
            ax.axhline(1.0, color="grey", lw=0.8, ls="--")
            ax.set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.suptitle("Baselines on the paper's ten 9x9 maps (mean over maps)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    """Runs (or resumes) the evaluation, then writes the table, the CSV and the plot."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--runs", type=Path, default=Path("results/baselines"))
    args = parser.parse_args()
    start = time.perf_counter()
    rows = run_all(args.episodes, args.workers, args.runs, args.seed)
    planning = run_planning(args.episodes, args.workers, args.runs, args.seed)
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / "baselines.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    command = (f"python benchmarks/baselines.py --episodes {args.episodes} --workers {args.workers} "
               f"--seed {args.seed}")
    (OUT / "baselines.md").write_text(markdown(rows, args.episodes, command) + "\n" +
                                       planning_markdown(planning))
    bar_plot(rows, OUT / "baselines.png")
    print(f"wrote {OUT / 'baselines.md'} and baselines.png in {(time.perf_counter() - start) / 60:.1f} min")


if __name__ == "__main__":
    main()
