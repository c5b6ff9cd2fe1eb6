"""NavA3C+D1D2L's learning evidence: training curves of one or more runs (seeds) and their evaluation.

    python benchmarks/learning_curve.py runs/map127_s0 [runs/map127_s1 ...] --name map127_stage1 \\
        [--episodes 20] [--workers 2] [--target reward=100 | --target goals_vs_oracle=0.65]

Every run must train the same stage and map.  Each run's ``checkpoint.pt`` is evaluated with
:mod:`mjnav.evaluate` on the run's own stage and map, **apples off** (the paper's evaluation),
sampled actions, for ``--episodes`` episodes; so are the random agent and the privileged oracle,
with the same seeds, so all face the same goals and spawns and ``goals / oracle`` is a paired
ratio.  Writes into ``benchmarks/results/learning/``: ``NAME_SEED_progress.csv`` (copies),
``NAME_curve.png`` (episode reward and goals against agent steps, every seed, with the
evaluations and the paper's number as lines) and ``NAME.md`` (the table, the median over seeds,
the target check, each agent's goal-to-goal trips as :mod:`trip_lengths` counts them, and the
commands).  Latency 1:>1 is the paper's ratio of means with a bootstrap 95% interval over episodes.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import statistics
import sys
from pathlib import Path

import numpy as np
import trip_lengths
from common import fmt

from mjnav import curves, evaluate, paper
from mjnav.files import atomic_write_text
from mjnav.train import A3CConfig

OUT = Path(__file__).parent / "results" / "learning"
STAGE_NUMBER = {"static_goal_static_spawn_static_map": 1, "static_goal_random_spawn_static_map": 2,
                "random_goal_static_spawn_static_map": 3, "random_goal_random_spawn_static_map": 4,
                "random_goal_random_spawn_random_map": 5}


def _paper_row(task: str) -> dict | None:
    """The paper's NavA3C+D1D2L numbers for this stage: means over its ten static-map maps."""
    return paper.results()["stages"].get(task)


# Settings the train command above spells out, or that do not change what is learned.
_SPELLED_OUT = {"task", "net", "total_steps", "workers", "envs_per_worker", "update_groups", "rollout",
                "lr_schedule", "novelty_bonus", "novelty_schedule", "seed", "eval_episodes", "eval_greedy",
                "log_interval_s", "checkpoint_interval_s", "stall_timeout_s", "max_worker_restarts"}


def _other_settings(cfg: A3CConfig) -> str:
    """``--set``/``--net`` options for every setting of ``cfg`` that differs from the default config."""
    default = A3CConfig(task=cfg.task)
    ours, theirs = cfg.to_dict(), default.to_dict()
    options = [f" --set {k}={json.dumps(v)}" for k, v in ours.items()
               if k not in _SPELLED_OUT and v != theirs[k]]
    options += [f" --net {k}={json.dumps(v)}" for k, v in ours["net"].items() if v != theirs["net"][k]]
    return "".join(options)


def _evaluate(agent: str, config: A3CConfig, episodes: int, workers: int, out: Path) -> dict:
    """One agent's summary row (latency 1:>1 with its interval included) on the run's task, apples off."""
    task = config.task.replace(apple_prob=0.0)
    (row,) = evaluate.evaluate(agent, task, task.map_set, task.map_ids[:1], episodes, out,
                               workers=workers)
    return dict(row)


def _plot(runs: list[Path], run_curves: list[curves.Curve], rows: dict[str, dict], name: str, paper_row: dict | None,
          path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("reward", "episode reward"), ("goals", "goals per episode")]
    # Runs trained before progress.csv had the column have no novel-cell curve.
    if any(np.isfinite(c.novel_cells).any() for c in run_curves):
        panels.append(("novel_cells", "steps into a cell new to the trip, per episode"))
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (key, label) in zip(axes, panels):
        for i, (run, c) in enumerate(zip(runs, run_curves)):
            values = getattr(c, key)
            ax.plot(c.steps, values, color=colours[i % len(colours)], alpha=0.25, lw=1)
            ax.plot(*curves.smoothed(c.steps, values), color=colours[i % len(colours)], lw=2,
                    label=f"{run.name} (training, apples on)")
        for agent, style in (("random", ":"), ("oracle", "--")):
            if key in rows[agent]:
                ax.axhline(float(rows[agent][key]), ls=style, color="k", lw=1, label=f"{agent} (evaluation)")
        if paper_row is not None and key in paper_row:
            ax.axhline(float(paper_row[key]), color="tab:green", lw=1, ls="--",
                       label="paper NavA3C+D1D2L, mean of its 10 maps")
        ax.set_xlabel("agent steps")
        ax.set_title(label)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{name}: learning curves")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# The metrics --target can name: medians over the seeds' evaluations.
TARGET_METRICS = ("reward", "goals", "goals_vs_oracle")


def _target(text: str) -> tuple[str, float]:
    """``--target METRIC=VALUE`` parsed, or an argparse error naming what is allowed."""
    metric, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not sep or metric not in TARGET_METRICS or not math.isfinite(number):
        raise argparse.ArgumentTypeError(
            f"{text!r}: give METRIC=VALUE with METRIC one of {', '.join(TARGET_METRICS)} and a number")
    return metric, number


def _window_table(run_curves: list[curves.Curve], configs: list[A3CConfig], metric: str = "goals",
                  windows: int = 10, per: str | None = None) -> list[str]:
    """Markdown rows: each run's training ``metric`` per episode over each tenth of its steps;
    with ``per``, that mean over the mean of ``per`` in the same tenth (e.g. new cells per goal)."""
    spans = [c.window_means(metric, windows) for c in run_curves]
    lines = ["| steps | " + " | ".join(f"{a / 1e6:.1f}-{b / 1e6:.1f}M" for a, b, _ in spans[0]) + " |",
             "|---|" + "---|" * len(spans[0])]
    for cfg, curve, run_spans in zip(configs, run_curves, spans):
        values = [m for _, _, m in run_spans]
        if per is not None:
            values = [m / d if d > 0 else math.nan
                      for m, (_, _, d) in zip(values, curve.window_means(per, windows))]
        lines.append(f"| seed {cfg.seed} | " + " | ".join(fmt(v, 1) for v in values) + " |")
    return lines


def main() -> None:
    """Evaluates every run's checkpoint beside the random agent and the oracle, then writes the files."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="run directories of `mjnav train` (one per seed)")
    parser.add_argument("--name", required=True, help="name of the result files, e.g. map127_stage1")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--evals", type=Path, default=Path("results/learning"))
    parser.add_argument("--target", default=None, metavar="METRIC=VALUE", type=_target,
                        help="e.g. reward=100 or goals_vs_oracle=0.65: checked on the median over seeds")
    args = parser.parse_args()

    configs = [A3CConfig.from_dict(json.loads((run / "config.json").read_text())) for run in args.runs]
    if len({c.task for c in configs}) != 1:
        sys.exit(f"the runs train different tasks: {sorted({str(c.task) for c in configs})}")
    run_curves = [curves.read_curve(run / "progress.csv") for run in args.runs]
    config = configs[0]
    task = config.task
    rows = {agent: _evaluate(agent, config, args.episodes, args.workers, args.evals / args.name / agent)
            for agent in ("random", "oracle")}
    learned = []
    for run, cfg, curve in zip(args.runs, configs, run_curves):
        row = _evaluate(str(run / "checkpoint.pt"), cfg, args.episodes, args.workers,
                        args.evals / args.name / run.name)
        row["run"], row["seed"] = run.name, cfg.seed
        row["trained_steps"] = curve.last_step
        row["goals_vs_oracle"] = float(row["goals"]) / float(rows["oracle"]["goals"])
        learned.append(row)

    OUT.mkdir(parents=True, exist_ok=True)
    for run, cfg in zip(args.runs, configs):
        shutil.copy(run / "progress.csv", OUT / f"{args.name}_seed{cfg.seed}_progress.csv")
    stage = STAGE_NUMBER[task.stage]
    paper_row = _paper_row(task.stage)
    _plot(args.runs, run_curves, rows, args.name, paper_row, OUT / f"{args.name}_curve.png")

    head = ("| agent | steps | reward | goals | goals / oracle | latency 1:>1 [95% CI] | DI | SPL |\n"
            "|---|---|---|---|---|---|---|---|")
    groups = f" learned in {config.update_groups} updates per rollout" if config.update_groups > 1 else ""
    lines = [f"# {args.name}: stage {stage} ({task.stage}), map {task.map_ids[0]} of {task.map_set}",
             "",
             f"Trained with `mjnav train` ({config.workers} Hogwild workers x "
             f"{config.envs_per_worker} environments{groups}, {task.image_size}x{task.image_size} RGB, "
             f"apples {task.apple_prob:.0%} while training); evaluated with apples off, "
             f"{args.episodes} episodes of {task.episode_steps} steps, sampled actions, the same "
             "episode seeds for every agent.",
             "", f"![curves]({args.name}_curve.png)", "", head]

    def line(label, steps, r):
        ratio = float(r["goals"]) / float(rows["oracle"]["goals"])
        return (f"| {label} | {steps} | {fmt(r['reward'], 1)} ± {fmt(r['reward_std'], 1)} | "
                f"{fmt(r['goals'], 1)} | {fmt(ratio)} | {fmt(r['latency_rom'])} "
                f"[{fmt(r['latency_rom_low'])}, {fmt(r['latency_rom_high'])}] | {fmt(r['di'])} | {fmt(r['spl'])} |")

    for r in learned:
        lines.append(line(f"NavA3C+D1D2L seed {r['seed']}", r["trained_steps"], r))
    medians = {m: statistics.median(float(r[m]) for r in learned) for m in ("reward", "goals", "goals_vs_oracle")}
    if len(learned) > 1:
        lines.append(f"| **median of {len(learned)} seeds** | | {medians['reward']:.1f} | "
                     f"{medians['goals']:.1f} | {medians['goals_vs_oracle']:.2f} | | | |")
    lines += [line("random", "", rows["random"]), line("oracle (privileged)", "", rows["oracle"])]
    if paper_row is not None:
        lines.append(f"| paper NavA3C+D1D2L, DeepMind Lab, mean of its 10 maps | up to 1e8 | "
                     f"{paper_row['reward']} | {paper_row['goals']} | | {paper_row['latency']} | "
                     f"{paper_row['di_median']} (median, Manhattan) | |")
    if args.target:
        metric, value = args.target
        got = medians[metric]
        lines += ["", f"Target: median {metric} >= {value:g}: **{got:.2f} "
                      f"{'met' if got >= value else 'not met'}**."]
    lines += ["", "Goal-to-goal trips of the evaluation (`benchmarks/trip_lengths.py`; a trip runs from the "
                  "respawn after a goal to the next goal, the first trip from the episode's spawn):", "",
              trip_lengths.HEADER.format(lost=trip_lengths.LOST), "|---|---|---|---|---|---|---|"]
    for label, agent_dir in [(f"seed {r['seed']}", r["run"]) for r in learned] + [("oracle", "oracle")]:
        records = evaluate.read_records(args.evals / args.name / agent_dir / evaluate.EPISODES_FILE)
        lines.append(trip_lengths.row(label, records, trip_lengths.LOST))
    lines += ["", "Training goals per episode (apples on), the mean over the episodes that ended in "
                  "each tenth of the run:", "", *_window_table(run_curves, configs)]
    if all(np.isfinite(c.novel_cells).any() for c in run_curves):
        lines += ["", "Training steps into a cell new to the trip (what the novelty bonus pays), per "
                      "episode, over the same tenths:", "", *_window_table(run_curves, configs, "novel_cells")]
        lines += ["", "The same per goal (the two tables above divided; with a static goal, near the "
                      "spawn-to-goal path's cells once the way is learned):", "",
                  *_window_table(run_curves, configs, "novel_cells", per="goals")]
    runs = " ".join(str(r) for r in args.runs)
    lines += ["", "Regenerate:", "", "```bash"]
    for run, cfg in zip(args.runs, configs):
        lines.append(f"mjnav train --task {cfg.task.stage} --map {cfg.task.map_ids[0]} --steps {cfg.total_steps} "
                     f"--workers {cfg.workers} --envs-per-worker {cfg.envs_per_worker} "
                     f"--update-groups {cfg.update_groups} "
                     f"--rollout {cfg.rollout} --lr-schedule {cfg.lr_schedule} "
                     f"--novelty-bonus {cfg.novelty_bonus:g} --novelty-schedule {cfg.novelty_schedule} "
                     f"--seed {cfg.seed} --eval-episodes 0"
                     f"{_other_settings(cfg)} --out {run}")
    target = f" --target {args.target[0]}={args.target[1]:g}" if args.target else ""
    lines += [f"python benchmarks/learning_curve.py {runs} --name {args.name} --episodes {args.episodes}{target}",
              "```", ""]
    atomic_write_text(OUT / f"{args.name}.md", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
