"""Aggregates over maps with stratified-bootstrap confidence intervals (rliable).

Dhiman et al. 2018 report the mean (and for DI the median) over maps of per-map means, without
intervals.  Agarwal et al. 2021 ("Deep RL at the Edge of the Statistical Precipice", the
``rliable`` library) recommend the interquartile mean (IQM) with stratified-bootstrap
confidence intervals as well: the IQM is the mean of the middle 50% of all scores, robust to a
few outlying maps, and the stratified bootstrap resamples scores within each map (task).

Here a score matrix has one column per map and one row per episode (the episodes of every
seed of that map, in seed then episode order): the intervals express the evaluation's
episode-to-episode spread, given the trained models.  Where maps have different episode counts,
each column keeps the first ``min`` of them, so the matrix is rectangular as rliable requires.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from mjnav.evaluate import EPISODES_FILE, read_records

AGGREGATES = ("iqm", "mean", "median")
BOOTSTRAP_REPS = 2000
CONFIDENCE = 0.95


def episode_scores(root, rows: Sequence[dict], metric: str = "reward") -> np.ndarray:
    """The (episodes, maps) matrix of ``metric`` for the evaluation rows ``rows`` of one agent.

    Reads each row's ``trials/ID/eval/LABEL/episodes.jsonl`` under ``root``; maps in
    ascending id order.  Raises ValueError when a row's episodes file holds no episode of its map.
    """
    columns: dict[int, list[float]] = {}
    for row in sorted(rows, key=lambda r: (r["map_id"], r["seed"])):
        path = Path(root) / "trials" / row["trial_id"] / "eval" / row["eval_label"] / EPISODES_FILE
        records = sorted((r for r in read_records(path) if r["map_id"] == row["map_id"]),
                         key=lambda r: r["episode"])
        if not records:
            raise ValueError(f"{path} holds no episode of map {row['map_id']}")
        columns.setdefault(row["map_id"], []).extend(float(r[metric]) for r in records)
    n = min(len(v) for v in columns.values())
    return np.array([columns[m][:n] for m in sorted(columns)]).T


def interval_estimates(scores: Mapping[str, np.ndarray], seed: int = 0) -> dict[str, dict]:
    """IQM, mean and median over maps of each agent's score matrix, with 95% CIs.

    Returns ``{agent: {"iqm": (point, low, high), "mean": ..., "median": ...}}``.  The mean
    and median are of the per-map means (the paper's aggregates); the intervals are rliable's
    stratified percentile bootstrap over episodes within each map, with ``seed``.
    """
    from rliable import library as rly
    from rliable import metrics

    def aggregate(x):
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x),
                         metrics.aggregate_median(x)])

    # rliable 1.2's StratifiedBootstrap draws its indices from numpy's global RNG (its
    # random_state reaches only arch's unused generator), so the global state is seeded here
    # and restored after.
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        points, intervals = rly.get_interval_estimates(
            dict(scores), aggregate, reps=BOOTSTRAP_REPS, confidence_interval_size=CONFIDENCE)
    finally:
        np.random.set_state(saved)
    return {agent: {name: (float(points[agent][i]), float(intervals[agent][0, i]),
                           float(intervals[agent][1, i])) for i, name in enumerate(AGGREGATES)}
            for agent in scores}
