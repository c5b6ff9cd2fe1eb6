"""Learning curves: a training run's ``progress.csv`` as arrays, and their moving average.

    from mjnav import curves
    c = curves.read_curve("runs/map127/progress.csv")
    steps, reward = curves.smoothed(c.steps, c.reward)

:mod:`mjnav.train` writes one ``progress.csv`` row per log interval; the episode columns
(``episode_reward``, ``goals``) hold the mean over the episodes that ended in that interval and
are empty when none did.  A curve keeps the rows that have them.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Curve:
    """The rows of a ``progress.csv`` in which at least one episode ended."""

    steps: np.ndarray        # Agent steps (summed over the workers) at the row.
    reward: np.ndarray       # Mean episode reward of the episodes that ended in the interval.
    goals: np.ndarray        # Their mean goals per episode.
    episodes: np.ndarray     # How many episodes ended in the interval (at least 1 per row).
    novel_cells: np.ndarray  # Their mean steps into a cell new to the trip (nan in files without the column).
    last_step: int           # The last row's step, episodes or not (0 for an empty file).
    wall_time: float         # The last row's wall time in seconds (0.0 for an empty file).

    @property
    def steps_per_s(self) -> float:
        """Mean training throughput over the run (nan before the first row)."""
        return self.last_step / self.wall_time if self.wall_time > 0 else float("nan")

    def final(self, metric: str = "reward", fraction: float = 0.2) -> float:
        """The mean of ``metric`` over the last ``fraction`` of the curve's rows (at least one
        row); nan for a curve without rows."""
        values = getattr(self, metric)
        if not len(values):
            return float("nan")
        return float(np.mean(values[-max(1, round(fraction * len(values))):]))

    def window_means(self, metric: str = "goals", windows: int = 10) -> list[tuple[int, int, float]]:
        """The run from step 0 to its last step cut into ``windows`` equal spans of agent steps:
        ``(start, end, mean)`` for each, ``mean`` being ``metric`` over the episodes that ended
        in ``(start, end]`` (each row weighted by its episode count), nan where none did."""
        if not isinstance(windows, int) or windows < 1:
            raise ValueError(f"windows must be a positive int, got {windows!r}")
        values = getattr(self, metric)
        edges = np.linspace(0, self.last_step, windows + 1).round().astype(np.int64)
        spans = []
        for start, end in zip(edges[:-1], edges[1:]):
            inside = (self.steps > start) & (self.steps <= end)
            mean = (float(np.average(values[inside], weights=self.episodes[inside]))
                    if inside.any() else float("nan"))
            spans.append((int(start), int(end), mean))
        return spans


def read_curve(progress) -> Curve:
    """Reads a ``progress.csv`` written by :mod:`mjnav.train`; a FileNotFoundError names a
    missing file."""
    steps, reward, goals, episodes, novel = [], [], [], [], []
    last_step, wall, total = 0, 0.0, 0
    with open(Path(progress), newline="") as f:
        for row in csv.DictReader(f):
            last_step, wall = int(float(row["step"])), float(row["wall_time"])
            if row["episode_reward"]:
                steps.append(last_step)
                reward.append(float(row["episode_reward"]))
                goals.append(float(row["goals"]))
                novel.append(float(row.get("novel_cells") or "nan"))
                # The column counts episodes since the run began; after a resume from an older
                # checkpoint it can step back, so a row counts at least its own one episode.
                episodes.append(max(1, int(row["episodes"]) - total))
            total = int(row["episodes"])
    return Curve(np.array(steps, dtype=np.int64), np.array(reward), np.array(goals),
                 np.array(episodes, dtype=np.int64), np.array(novel), last_step, wall)


def smoothed(steps: np.ndarray, values: np.ndarray, points: int = 15
             ) -> tuple[np.ndarray, np.ndarray]:
    """A trailing moving average over ``len(values) // points`` rows (at least 1, so about
    ``points`` windows fit the curve): ``(steps, averages)``, the steps of each window's last
    row."""
    k = max(1, len(values) // points)
    if not len(values):
        return steps[:0], values[:0]
    return steps[k - 1:], np.convolve(values, np.ones(k) / k, mode="valid")
