"""Learning evidence across maps: goals as a fraction of the oracle's against how far the goal lies.

    python benchmarks/maps_summary.py map127_stage1_novelty05 map742_stage1_defaults_1M ... \\
        --name stage1_defaults_by_map [--title "..."]
    python benchmarks/maps_summary.py --setting "bonus fading" map127_stage1_novelty05 ... \\
        --setting "bonus constant" map127_stage1_novconst ... --name stage1_novelty_schedule_by_map

Reads the evaluation tables that ``benchmarks/learning_curve.py`` wrote under
``benchmarks/results/learning/`` (``NAME.md``, one per map and setting), takes each seed's
``goals / oracle`` and agent steps, and sets them beside the map's shortest spawn-to-goal path in
cells (:func:`common.goal_distance`).  Writes ``OUT.md`` (one row per map and budget, tables of
the same ones merged: map, path cells, steps, each seed's ratio and their median) and ``OUT.png``
(the ratios against the path length, one point per seed, the median marked, each labelled with
its map) into the same folder.  With ``--setting LABEL TABLE ...`` given more than once, each
setting is its own series, so two settings' runs on the same maps stand side by side.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from common import (
    LEARNING,
    add_setting_option,
    check_settings,
    goal_distance,
    read_table,
    save_figure,
    setting_words,
)

from mjnav.files import atomic_write_text
from mjnav.world import maps


def summary_rows(names: list[str], setting: str = "") -> list[dict]:
    """One row per map, stage and budget (tables of the same ones, e.g. one per seed, are merged):
    the seeds' figures, the tables' names, the map's spawn-to-goal path length and the median
    ratio over seeds; ``setting`` labels every row (what the tables' runs were trained with)."""
    groups: dict[tuple, dict] = {}
    for name in names:
        t = read_table(name)
        budget = round(max(s["steps"] for s in t["seeds"]) / 1e5)  # To 0.1M.
        key = (t["map_set"], int(t["map_id"]), t["task"], budget)
        row = groups.setdefault(key, {**t, "names": [], "seeds": [], "steps": budget * 100_000,
                                      "setting": setting})
        row["names"].append(name)
        row["seeds"] += t["seeds"]
    rows = [{**r, "path_cells": goal_distance(r["map_set"], int(r["map_id"])),
             "open_cells": len(maps.load(r["map_set"], int(r["map_id"])).open_cells),
             "median_ratio": statistics.median(s["ratio"] for s in r["seeds"])} for r in groups.values()]
    return sorted(rows, key=lambda r: (r["path_cells"], int(r["map_id"]), r["steps"]))


def _markdown(rows: list[dict], out: str, title: str, command: str) -> str:
    labelled = any(r["setting"] for r in rows)  # A column for the settings, where they are named.
    lines = [f"# {out}: {title}", "",
             "Each row is one evaluation table under `benchmarks/results/learning/` (20 episodes, apples "
             "off, sampled actions, the oracle on the same episode seeds); `path` is the map's shortest "
             "spawn-to-goal path in cells, `open cells` the cells not walls; the medians are of the tables' "
             "two-decimal ratios.", "", f"![goals against path length]({out}.png)", "",
             "| map | path cells | open cells |" + (" setting |" if labelled else "")
             + " steps | goals / oracle, each seed | median | reward, each seed | tables |",
             "|---" * (8 + labelled) + "|"]
    for r in rows:
        per_seed = ", ".join(f"{s['ratio']:.2f}" for s in r["seeds"])
        rewards = ", ".join(f"{s['reward']:.1f}" for s in r["seeds"])
        lines.append(f"| {r['map_id']} | {r['path_cells']} | {r['open_cells']} | "
                     + (f"{r['setting']} | " if labelled else "")
                     + f"{r['steps'] / 1e6:.1f}M | {per_seed} | {r['median_ratio']:.2f} | {rewards} | "
                     + ", ".join(f"[{n}]({n}.md)" for n in r["names"]) + " |")
    lines += ["", "Regenerate:", "", "```bash", command, "```", ""]
    return "\n".join(lines)


def _plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.5))
    # One series per setting (a colour, side by side) and budget (a marker; summary_rows rounds
    # budgets to 0.1M).
    settings = list(dict.fromkeys(r["setting"] for r in rows))
    budgets = sorted({r["steps"] for r in rows})
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    named_maps = set()
    for budget in budgets:
        for i, setting in enumerate(settings):
            chosen = [r for r in rows if (r["setting"], r["steps"]) == (setting, budget)]
            if not chosen:
                continue
            shift = 0.25 * (i - (len(settings) - 1) / 2)  # In cells, so settings do not overlap.
            colour, marker = colours[i % len(colours)], "osD^v"[budgets.index(budget) % 5]
            label = ", ".join(filter(None, (setting, f"{budget / 1e6:g}M steps", "each seed")))
            ax.scatter([r["path_cells"] + shift for r in chosen for _ in r["seeds"]],
                       [s["ratio"] for r in chosen for s in r["seeds"]],
                       color=colour, marker=marker, alpha=0.5, label=label)
            ax.scatter([r["path_cells"] + shift for r in chosen], [r["median_ratio"] for r in chosen],
                       color=colour, marker="_", s=300, linewidths=2)
            for r in chosen:
                if r["map_id"] not in named_maps:  # Each map labelled once.
                    named_maps.add(r["map_id"])
                    ax.annotate(f"map {r['map_id']}", (r["path_cells"], r["median_ratio"]),
                                textcoords="offset points", xytext=(8, 4), fontsize=8)
    ax.axhline(1.0, color="grey", lw=0.8, ls="--", label="the oracle's goals")
    ax.set_xlabel("shortest spawn-to-goal path (cells)")
    ax.set_ylabel("goals / oracle's goals (median: bar)")
    ax.set_title(title, fontsize=10)
    ax.set_ylim(-0.02, max(1.3, max(s["ratio"] for r in rows for s in r["seeds"]) + 0.1))
    # Beside the axes, not on them: inside, loc="best" hid a data point.
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    save_figure(fig, path)


def main() -> None:
    """Reads the named tables and writes the summary table and figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tables", nargs="*", help="names of tables under benchmarks/results/learning/")
    add_setting_option(parser)
    parser.add_argument("--name", required=True, help="the summary's file name (without .md/.png)")
    parser.add_argument("--title", default="NavA3C+D1D2L, stage 1, by map")
    args = parser.parse_args()
    check_settings(parser, args.setting)
    if not args.tables and not args.setting:
        parser.error("name at least one table (or --setting LABEL TABLE ...)")
    try:
        rows = summary_rows(args.tables) if args.tables else []
        for label, *tables in args.setting:
            rows += summary_rows(tables, setting=label)
    except ValueError as exc:
        parser.error(str(exc))
    rows.sort(key=lambda r: (r["path_cells"], int(r["map_id"]), r["steps"], r["setting"]))
    words = ["python benchmarks/maps_summary.py", *args.tables]
    words += setting_words(args.setting)
    words.append(f"--name {args.name}")
    if args.title != parser.get_default("title"):
        words.append(f'--title "{args.title}"')
    command = " ".join(words)
    md = LEARNING / f"{args.name}.md"
    atomic_write_text(md, _markdown(rows, args.name, args.title, command))
    _plot(rows, LEARNING / f"{args.name}.png", args.title)
    for r in rows:
        print(f"map {r['map_id']:>4}  path {r['path_cells']:>2} cells  {r['setting'] or '-':<16}  "
              f"{r['steps'] / 1e6:.1f}M  goals / oracle {r['median_ratio']:.2f}")
    print(f"wrote {md} and {md.with_suffix('.png')}")


if __name__ == "__main__":
    main()
