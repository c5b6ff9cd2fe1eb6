"""NavA3C+D1D2L's learning evidence: the curve of a training run and its evaluation beside baselines.

    python benchmarks/learning_curve.py runs/map127_static [--episodes 20] [--workers 2]

Reads ``RUN/progress.csv`` and ``RUN/checkpoint.pt``; evaluates the checkpoint, the random agent
and the oracle with :mod:`mjnav.evaluate` on the run's own map and stage (same seeds, so the
three face the same goals and spawns); writes into ``benchmarks/results/learning/``:
``NAME_progress.csv`` (a copy), ``NAME_curve.png`` (episode reward and goals against agent
steps, with the baselines and the paper's number as lines) and ``NAME.md`` (the table).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
from pathlib import Path

from mjnav import curves, evaluate

OUT = Path(__file__).parent / "results" / "learning"
# Dhiman et al. 2018 on map 127, static goal and spawn, after tens of millions of steps.
PAPER = {"reward": 111.0, "goals": 11.2}


def _plot(run: Path, rows: dict[str, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = curves.read_curve(run / "progress.csv")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, values, key, label in ((axes[0], c.reward, "reward", "episode reward"),
                                   (axes[1], c.goals, "goals", "goals per episode")):
        ax.plot(c.steps, values, color="tab:blue", alpha=0.35, lw=1)
        ax.plot(*curves.smoothed(c.steps, values), color="tab:blue", lw=2,
                label="NavA3C+D1D2L (training)")
        for name, style in (("random", ":"), ("oracle", "--"), ("nav_a3c", "-.")):
            if name in rows and not math.isnan(float(rows[name][key])):
                ax.axhline(float(rows[name][key]), ls=style, color="k" if name != "nav_a3c" else "tab:red",
                           lw=1, label=f"{name} (evaluation)")
        ax.axhline(PAPER[key], color="tab:green", lw=1, ls="--", label="paper, tens of millions of steps")
        ax.set_xlabel("agent steps")
        ax.set_title(label)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{run.name}: learning curve")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    """Evaluates the run's checkpoint and the two reference agents, then writes the files."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--evals", type=Path, default=Path("results/learning"))
    args = parser.parse_args()
    config = json.loads((args.run / "config.json").read_text())
    task, map_set, map_id = config["task"], config["map_set"], config["map_id"]
    task_kwargs = {"image_size": config["image_size"], "apple_prob": config["apple_prob"]}
    rows = {}
    for name, agent in (("nav_a3c", str(args.run / "checkpoint.pt")), ("random", "random"),
                        ("oracle", "oracle")):
        (row,) = evaluate.evaluate(agent, task, map_set, [map_id], args.episodes,
                                   args.evals / args.run.name / name, workers=args.workers,
                                   task_kwargs=task_kwargs)
        rows[name] = row
    OUT.mkdir(parents=True, exist_ok=True)
    shutil.copy(args.run / "progress.csv", OUT / f"{args.run.name}_progress.csv")
    _plot(args.run, rows, OUT / f"{args.run.name}_curve.png")
    trained = curves.read_curve(args.run / "progress.csv").last_step
    lines = [f"# {args.run.name}: {task}, map {map_id} of {map_set}", "",
             f"Trained for {trained} agent steps "
             f"({config['workers']} Hogwild workers, {config['image_size']}x{config['image_size']} RGB, "
             f"lr {config['lr']}); evaluated for {args.episodes} episodes of 1200 steps, apples on "
             f"{config['apple_prob']:.0%} of the candidate cells, sampled actions.", "",
             f"![curve]({args.run.name}_curve.png)", "",
             "| agent | reward | goals | latency 1:>1 | DI | SPL |", "|---|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {float(r['reward']):.1f} ± {float(r['reward_std']):.1f} | "
                     f"{float(r['goals']):.1f} | {float(r['latency_rom']):.2f} | {float(r['di']):.2f} | "
                     f"{float(r['spl']):.2f} |")
    lines += [f"| paper (NavA3C+D1D2L, DeepMind Lab) | {PAPER['reward']:.0f} | {PAPER['goals']} | | | |", "",
              f"Regenerate: `python benchmarks/learning_curve.py {args.run} --episodes {args.episodes}`", ""]
    (OUT / f"{args.run.name}.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
