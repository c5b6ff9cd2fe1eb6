"""A training run's progress: ``progress.csv``, TensorBoard event files and a progress bar."""

from __future__ import annotations

import csv
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

from mjnav.agents.nav_a3c import LOSS_TERMS

LOSS_NAMES = ("total", *LOSS_TERMS)

PROGRESS_FIELDS = ("step", "wall_time", "steps_per_s", "updates", "episodes", "episode_reward",
                   "goals", "wall_steps", "episode_length", "novel_cells",
                   *(f"loss_{k}" for k in LOSS_NAMES),
                   "grad_norm", "grad_clipped", "loop_positive", "rho", "worker_restarts")


def format_duration(seconds: float) -> str:
    """``seconds`` as ``"45 s"``, ``"12 min"`` or ``"2 h 05 min"`` (rounded to the unit shown)."""
    seconds = max(0, round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    minutes = round(seconds / 60)
    return f"{minutes} min" if minutes < 60 else f"{minutes // 60} h {minutes % 60:02d} min"


def log_line(row: dict, total_steps: int, eta_s: float | None) -> str:
    """The one-line summary of a progress.csv ``row`` that a run prints when it has no progress bar."""
    step = row["step"]
    fields = [f"step {step}/{total_steps} ({100 * step / total_steps:.0f}%)",
              f"{row['steps_per_s']:.0f} steps/s"]
    if eta_s is not None and step < total_steps:
        fields.append(f"eta {format_duration(eta_s)}")
    fields.append("episode reward " + ("-" if row["episode_reward"] == "" else f"{row['episode_reward']:.2f}"))
    fields.append("goals " + ("-" if row["goals"] == "" else f"{row['goals']:.1f}"))
    fields.append("loss " + ("-" if row["loss_total"] == "" else f"{row['loss_total']:.3f}"))
    fields.append("entropy " + ("-" if row["loss_entropy"] == "" else f"{row['loss_entropy']:.2f}"))
    return " | ".join(fields)


class RunLog:
    """progress.csv, TensorBoard and the progress bar (or a line per interval off a terminal).

    One row per log interval: the interval's mean episode reward, goals, steps touching a wall,
    length and steps into a cell new to their trip (``novel_cells``: what a novelty bonus pays),
    mean loss terms, mean gradient norm and the fraction of updates the clip shortened, the
    fraction of positive loop-closure labels, the mean truncated importance weight ``rho`` of
    the actions learned from (1: on-policy) and agent steps/s.
    """

    def __init__(self, out: Path, total_steps: int, start_step: int, wall_offset: float,
                 show_bar: bool | None):
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        self.path = out / "progress.csv"
        rows = []
        if start_step > 0 and self.path.exists():  # Resume: drop rows after the checkpoint.
            with open(self.path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if r.get("step") and int(float(r["step"])) <= start_step]
        with open(self.path, "w", newline="") as f:
            w = csv.DictWriter(f, PROGRESS_FIELDS)
            w.writeheader()
            w.writerows({k: r.get(k, "") for k in PROGRESS_FIELDS} for r in rows)
        self.writer = SummaryWriter(log_dir=str(out), purge_step=start_step if start_step else None)
        show_bar = sys.stderr.isatty() if show_bar is None else show_bar
        self.bar = tqdm(total=total_steps, initial=start_step, unit="step", smoothing=0.1,
                        dynamic_ncols=True, disable=not show_bar)
        self.show_bar = show_bar
        self.recent = deque(maxlen=20)
        self.wall_offset = wall_offset
        self.t0 = time.monotonic()
        self.total_steps, self.start_step = total_steps, start_step
        self.last_time, self.last_step, self.bar_step = self.t0, start_step, start_step
        self._reset_interval()

    def _reset_interval(self):
        self.ep = {"reward": [], "goals": [], "wall_steps": [], "length": [], "novel_cells": []}
        self.loss_sums = dict.fromkeys(LOSS_NAMES, 0.0)
        self.norm_sum = self.clipped = self.loop_sum = self.rho_sum = 0.0
        self.n_updates = 0

    def wall_time(self) -> float:
        """Seconds of training so far, across resumes."""
        return self.wall_offset + time.monotonic() - self.t0

    def episode(self, stats: dict):
        """Adds a finished episode (its reward, goals, wall steps, length, novel cells) to the interval."""
        for k in self.ep:
            self.ep[k].append(stats[k])
        self.recent.append(stats["reward"])

    def update(self, stats: dict):
        """Adds a worker's update (loss terms, gradient norm, clip, loop labels) to the interval."""
        for k in LOSS_NAMES:
            self.loss_sums[k] += stats["losses"].get(k, 0.0)
        self.norm_sum += stats["grad_norm"]
        self.clipped += float(stats["clipped"])
        self.loop_sum += stats["loop_positive"]
        self.rho_sum += stats["losses"]["rho"]
        self.n_updates += 1

    def tick(self, step: int):
        """Moves the progress bar to ``step``."""
        if step > self.bar_step:
            self.bar.update(step - self.bar_step)
            self.bar_step = step
        if self.recent:
            self.bar.set_postfix_str(f"R(20 ep)={np.mean(self.recent):.1f}", refresh=False)

    def write(self, msg: str):
        """Prints a message to stderr without breaking the progress bar."""
        self.bar.write(msg, file=sys.stderr)

    def row(self, step: int, totals: dict) -> dict:
        """Writes the interval's row at ``step`` (progress.csv, TensorBoard, a log line); returns it."""
        now = time.monotonic()
        sps = (step - self.last_step) / max(now - self.last_time, 1e-9)
        mean = lambda xs: float(np.mean(xs)) if xs else ""  # noqa: E731
        n = self.n_updates
        row = {"step": step, "wall_time": round(self.wall_time(), 3), "steps_per_s": round(sps, 2),
               "updates": totals["updates"], "episodes": totals["episodes"],
               "episode_reward": mean(self.ep["reward"]), "goals": mean(self.ep["goals"]),
               "wall_steps": mean(self.ep["wall_steps"]),
               "episode_length": mean(self.ep["length"]), "novel_cells": mean(self.ep["novel_cells"]),
               **{f"loss_{k}": (self.loss_sums[k] / n if n else "") for k in LOSS_NAMES},
               "grad_norm": self.norm_sum / n if n else "", "grad_clipped": self.clipped / n if n else "",
               "loop_positive": self.loop_sum / n if n else "", "rho": self.rho_sum / n if n else "",
               "worker_restarts": totals["restarts"]}
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, PROGRESS_FIELDS).writerow(row)
        tb = self.writer
        tb.add_scalar("charts/steps_per_s", sps, step)
        if self.ep["reward"]:
            tb.add_scalar("charts/episode_reward", row["episode_reward"], step)
            tb.add_scalar("charts/goals", row["goals"], step)
        if n:
            for k in LOSS_NAMES:
                tb.add_scalar(f"losses/{k}", row[f"loss_{k}"], step)
            tb.add_scalar("losses/grad_norm", row["grad_norm"], step)
        tb.flush()
        if not self.show_bar:
            # The ETA from the mean rate since this process started (resumes included).
            done = step - self.start_step
            eta = (self.total_steps - step) * (now - self.t0) / done if done > 0 else None
            print(log_line(row, self.total_steps, eta), flush=True)
        self.last_time, self.last_step = now, step
        self._reset_interval()
        return row

    def close(self):
        """Closes the progress bar and the TensorBoard writer."""
        self.bar.close()
        self.writer.close()
