"""Latency 1:>1 of trained agents against their training steps, beside the paper's and the baselines'.

    python benchmarks/latency_summary.py --setting "bonus 0.5 held" map127_stage3_novconst ... \\
        --setting "no bonus" map127_stage3_rollout40 ... --name stage3_latency_map127

Latency 1:>1 (Dhiman et al. 2018, "Evaluation Metrics", after Mirowski et al. 2017) is the time to
an episode's first goal over the mean time of each later trip to it: above 1 when an agent that
has found the goal returns to it faster than it found it, the paper's sign that it exploits map
information (1.55 on its random-goal, static-map stage), about 1 when every trip is a new
search.  This reads the
evaluation tables that ``benchmarks/learning_curve.py`` wrote under
``benchmarks/results/learning/`` (all of one stage and map), one series per ``--setting``, and
writes ``NAME.md`` (each seed's latency with its bootstrap 95% interval, goals, DI and SPL) and
``NAME.png`` (latency against steps, and goals as a fraction of the oracle's, with the paper's
figure and the explorer's, an agent that maps as it goes and then plans, from
``benchmarks/results/baselines.csv``) into the same folder.
"""

from __future__ import annotations

import argparse
import csv
import math
import statistics
from pathlib import Path

from common import (
    LEARNING,
    add_setting_option,
    check_settings,
    fmt,
    read_table,
    save_figure,
    setting_words,
)

from mjnav import paper
from mjnav.files import atomic_write_text

BASELINES = Path(__file__).parent / "results" / "baselines.csv"


def explorer_latency(task: str, map_set: str, map_id: int) -> float:
    """The explorer's latency 1:>1 on this stage and map in ``baselines.csv``; NaN if absent."""
    with open(BASELINES, newline="") as f:
        for row in csv.DictReader(f):
            if (row["agent"], row["task"], row["map_set"], row["map_id"]) == ("explorer", task, map_set,
                                                                             str(map_id)):
                return float(row["latency_rom"])
    return math.nan


def read_settings(settings: list[list[str]]) -> list[dict]:
    """One row per seed of every table named, labelled with its setting; ValueError if a table is
    missing or the tables are not all of one stage and map."""
    rows = []
    for label, *names in settings:
        for name in names:
            table = read_table(name)
            rows += [{**seed, "setting": label, "table": name, "task": table["task"],
                      "stage": table["stage"], "map_set": table["map_set"], "map_id": int(table["map_id"]),
                      "oracle": table["oracle"]} for seed in table["seeds"]]
    places = {(r["task"], r["map_set"], r["map_id"]) for r in rows}
    if len(places) > 1:
        raise ValueError(f"the tables are of more than one stage and map: {sorted(places)}")
    return rows


def _markdown(rows: list[dict], name: str, references: dict, command: str) -> str:
    r0 = rows[0]
    title = (f"# {name}: latency 1:>1 on stage {r0['stage']} ({r0['task']}), map {r0['map_id']} of "
             f"{r0['map_set']}")
    about = ("Each row is one trained seed of an evaluation table under `benchmarks/results/learning/` "
             "(apples off, sampled actions, the oracle on the same episode seeds); latency 1:>1 is the "
             "paper's ratio of means with a bootstrap 95% interval over episodes.")
    lines = [title, "", about, "",
             f"![latency against steps]({name}.png)", "",
             "| setting | steps | seed | goals | goals / oracle | latency 1:>1 [95% CI] | DI | SPL | table |",
             "|---" * 9 + "|"]
    order = list(dict.fromkeys(r["setting"] for r in rows))  # As the command gave them.
    for r in sorted(rows, key=lambda r: (order.index(r["setting"]), r["steps"], r["seed"])):
        lines.append(f"| {r['setting']} | {r['steps'] / 1e6:.1f}M | {r['seed']} | {fmt(r['goals'], 1)} | "
                     f"{fmt(r['ratio'])} | {fmt(r['latency'])} [{fmt(r['latency_lo'])}, "
                     f"{fmt(r['latency_hi'])}] | {fmt(r['di'])} | {fmt(r['spl'])} | "
                     f"[{r['table']}]({r['table']}.md) |")
    lines += ["", "For comparison: " + "; ".join(f"{k} {fmt(v)}" for k, v in references.items()) + ".",
              "", "Regenerate:", "", "```bash", command, "```", ""]
    return "\n".join(lines)


def _plot(rows: list[dict], references: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (lat, goals) = plt.subplots(1, 2, figsize=(11, 4.2))
    settings = list(dict.fromkeys(r["setting"] for r in rows))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    span = max(r["steps"] for r in rows) / 1e6
    for i, setting in enumerate(settings):
        chosen = [r for r in rows if r["setting"] == setting]
        shift = 0.01 * span * (i - (len(settings) - 1) / 2)  # So settings at one budget do not overlap.
        x = [r["steps"] / 1e6 + shift for r in chosen]
        y = [r["latency"] for r in chosen]
        below = [r["latency"] - r["latency_lo"] if math.isfinite(r["latency_lo"]) else 0 for r in chosen]
        above = [r["latency_hi"] - r["latency"] if math.isfinite(r["latency_hi"]) else 0 for r in chosen]
        colour = colours[i % len(colours)]
        lat.errorbar(x, y, yerr=[below, above], fmt="o", color=colour, capsize=3, label=setting)
        goals.scatter(x, [r["ratio"] for r in chosen], color=colour, label=setting)
    styles = {"paper": ("black", "--"), "explorer": ("tab:green", ":"), "oracle": ("grey", "-.")}
    for label, value in references.items():
        if math.isfinite(value):
            colour, ls = next(v for k, v in styles.items() if label.startswith(k))
            lat.axhline(value, color=colour, ls=ls, lw=1, label=f"{label}: {value:.2f}")
    r0 = rows[0]
    lat.set_xlabel("agent steps trained (M)")
    lat.set_ylabel("latency 1:>1 (bar: bootstrap 95% interval)")
    lat.set_ylim(0, max([r["latency_hi"] for r in rows if math.isfinite(r["latency_hi"])]
                        + [v for v in references.values() if math.isfinite(v)]) * 1.08)
    lat.set_title(f"stage {r0['stage']}, map {r0['map_id']}: latency 1:>1", fontsize=10)
    lat.legend(fontsize=7, loc="upper left")
    goals.axhline(1.0, color="grey", ls="-.", lw=1, label="the oracle")
    goals.set_xlabel("agent steps trained (M)")
    goals.set_ylabel("goals / oracle's goals")
    goals.set_ylim(0, 1.1)
    goals.set_title("goals per episode as a fraction of the oracle's", fontsize=10)
    goals.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    save_figure(fig, path)


def main() -> None:
    """Reads the named tables and writes the latency table and figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_setting_option(parser, required=True)
    parser.add_argument("--name", required=True, help="the summary's file name (without .md/.png)")
    args = parser.parse_args()
    check_settings(parser, args.setting)
    try:
        rows = read_settings(args.setting)
    except ValueError as exc:
        parser.error(str(exc))
    r0 = rows[0]
    stage_row = paper.results()["stages"].get(r0["task"], {})
    references = {"paper NavA3C+D1D2L (mean of its 10 maps)": stage_row.get("latency", math.nan),
                  "explorer (maps, then plans)": explorer_latency(r0["task"], r0["map_set"], r0["map_id"]),
                  "oracle (median over the tables)": statistics.median(r["oracle"]["latency"] for r in rows)}
    command = " ".join(["python benchmarks/latency_summary.py",
                        *setting_words(args.setting),
                        f"--name {args.name}"])
    md = LEARNING / f"{args.name}.md"
    atomic_write_text(md, _markdown(rows, args.name, references, command))
    _plot(rows, references, LEARNING / f"{args.name}.png")
    for r in rows:
        print(f"{r['setting']:<24} {r['steps'] / 1e6:.1f}M seed {r['seed']}  latency {fmt(r['latency'])} "
              f"[{fmt(r['latency_lo'])}, {fmt(r['latency_hi'])}]  goals / oracle {fmt(r['ratio'])}")
    print(f"wrote {md} and {md.with_suffix('.png')}")


if __name__ == "__main__":
    main()
