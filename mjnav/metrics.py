"""Navigation metrics of Dhiman et al. (2018), plus SPL, as pure functions of recorded episodes.

An episode with goal hits at steps ``t1 < t2 < ... < tN`` (1-based) splits into

* the *exploration* segment, steps ``1 .. t1``, before the goal is first found, and
* ``N - 1`` *post-discovery* segments: segment ``i`` runs from the respawn after hit ``i`` to
  hit ``i + 1``, i.e. steps ``t_i + 1 .. t_{i+1}``.

Steps after the last hit form a segment cut by the episode end; it is never complete, so no
metric uses it.  The metrics:

* :func:`latency_ratio` -- Latency 1:>1, time to the first hit over the mean time between later
  hits (per episode); :func:`latency_ratio_of_means` aggregates over episodes the paper's way.
* :func:`distance_inefficiency` -- metres travelled over shortest metres, summed over the
  post-discovery segments, with the exact grid geodesic of :func:`geodesic_distance`;
  :func:`distance_inefficiency_manhattan` is the paper's approximation with
  :func:`manhattan_distance`, kept under its own name to compare with the paper's table.
* :func:`spl` -- Success weighted by Path Length (Anderson et al. 2018).
* :func:`shortest_path_rate` -- the fraction of segments that stay on a shortest path.
* :func:`summarize` -- mean, std and a seeded percentile-bootstrap 95% CI of the mean.

Everything here is numpy only and has no state.
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import numpy as np

from mjnav.world.geometry import GEOMETRY
from mjnav.world.maze import Cell, Maze

# ---- validation helpers ----


def _hit_array(hit_steps: Sequence[int], name: str = "hit_steps") -> np.ndarray:
    """``hit_steps`` as a 1-D int64 array; raises ValueError unless 1-based, integral, increasing."""
    arr = np.asarray(hit_steps)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D sequence of steps, got shape {arr.shape}")
    if arr.size == 0:
        return arr.astype(np.int64)
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{name} must hold integer steps, got dtype {arr.dtype}")
    for t in arr.tolist():
        if not math.isfinite(t) or t != math.floor(t):
            raise ValueError(f"{name} must hold integer steps, got {t!r}")
        if t < 1:
            raise ValueError(f"{name} are 1-based steps, got {t!r}")
    arr = arr.astype(np.int64)
    bad = np.nonzero(np.diff(arr) <= 0)[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{name} must be strictly increasing, got {int(arr[i])} then {int(arr[i + 1])} "
            f"at index {i + 1}")
    return arr


def _lengths(values: Sequence[float], name: str) -> np.ndarray:
    """``values`` as a 1-D float array; raises ValueError naming any negative or non-finite value."""
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D sequence, got shape {arr.shape}")
    for i, v in enumerate(arr.tolist()):
        if not math.isfinite(v):
            raise ValueError(f"{name}[{i}] = {v!r} is not finite")
        if v < 0:
            raise ValueError(f"{name}[{i}] = {v!r} is negative; lengths must be >= 0")
    return arr


def _same_length(a: np.ndarray, a_name: str, b: np.ndarray, b_name: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{a_name} has {a.size} values but {b_name} has {b.size}; they must match")


# ---- latency ----


def latency_ratio(hit_steps: Sequence[int]) -> float:
    """Latency 1:>1 of one episode: ``(N - 1) * t1 / (tN - t1)``.

    ``hit_steps`` are the 1-based steps at which the goal reward arrived, in increasing order.
    The ratio is the time to find the goal divided by the mean time to return to it afterwards;
    a value above 1 means the agent got faster once it knew where the goal was.  With fewer than
    two hits there is no return time and the result is ``nan``.
    """
    t = _hit_array(hit_steps)
    if t.size < 2:
        return math.nan
    return float((t.size - 1) * t[0] / (t[-1] - t[0]))


def return_times(hit_steps: Sequence[int]) -> np.ndarray:
    """Steps from each goal to the next in one episode: ``t[i+1] - t[i]``, int64, one fewer than the hits.

    These are the return trips whose mean is latency 1:>1's denominator; their spread tells an
    agent that is slow on every return from one that is fast on most and lost on a few.
    """
    return np.diff(_hit_array(hit_steps))


def _first_and_later_trips(hit_steps_per_episode: Iterable[Sequence[int]]):
    """Per episode: ``t1`` and the mean later trip ``(tN - t1) / (N - 1)``, and whether it has
    ``N >= 2`` hits (else both are 0), as three arrays over the episodes."""
    episodes = [_hit_array(steps, name=f"hit_steps_per_episode[{k}]")
                for k, steps in enumerate(hit_steps_per_episode)]
    counted = np.array([t.size >= 2 for t in episodes], dtype=bool)
    firsts = np.array([t[0] if c else 0.0 for t, c in zip(episodes, counted)], dtype=float)
    later = np.array([(t[-1] - t[0]) / (t.size - 1) if c else 0.0
                      for t, c in zip(episodes, counted)], dtype=float)
    return firsts, later, counted


def latency_ratio_of_means(hit_steps_per_episode: Iterable[Sequence[int]]) -> float:
    """The paper's aggregate latency: mean first-hit time over the mean later inter-hit time.

    Only episodes with at least two hits count.  Over those, the result is
    ``mean(t1) / mean((tN - t1) / (N - 1))``, a ratio of means rather than the mean of the
    per-episode :func:`latency_ratio`.  ``nan`` when no episode has two hits.
    """
    firsts, later, counted = _first_and_later_trips(hit_steps_per_episode)
    if not counted.any():
        return math.nan
    return float(firsts[counted].mean() / later[counted].mean())


def latency_ratio_of_means_ci(hit_steps_per_episode: Iterable[Sequence[int]], seed: int = 0,
                              n_resamples: int = 1000) -> tuple[float, float, float]:
    """:func:`latency_ratio_of_means` and its 95% percentile-bootstrap interval over episodes.

    Each resample draws as many episodes as given, with replacement (``numpy``'s generator seeded
    by ``seed``, so equal inputs and seeds give equal outputs); a resample without an episode of
    two hits has no ratio and is dropped.  Returns ``(value, low, high)``, all ``nan`` when no
    episode has two hits.
    """
    firsts, later, counted = _first_and_later_trips(hit_steps_per_episode)
    if not counted.any():
        return math.nan, math.nan, math.nan
    value = float(firsts[counted].mean() / later[counted].mean())
    # Uncounted episodes hold 0 in both arrays, so a resample's ratio of means is that of its sums.
    rng = np.random.default_rng(seed)
    draws = rng.integers(len(counted), size=(n_resamples, len(counted)))
    draws = draws[counted[draws].any(axis=1)]
    if not len(draws):
        return value, math.nan, math.nan
    low, high = np.percentile(firsts[draws].sum(axis=1) / later[draws].sum(axis=1), [2.5, 97.5])
    return value, float(low), float(high)


# ---- segments and distances ----


def segment_path_lengths(step_distances: Sequence[float], hit_steps: Sequence[int]) -> list[float]:
    """Metres travelled in each completed post-discovery segment of one episode.

    ``step_distances[t - 1]`` is the distance moved during step ``t`` (teleports excluded: the
    respawn jump after a goal step is not travel).  Segment ``i`` is the sum over steps
    ``hit_steps[i] + 1 .. hit_steps[i + 1]``, so an episode with ``N`` hits gives ``N - 1``
    segments.  The exploration before the first hit is excluded, and so are the steps after the
    last hit: that segment is cut by the episode end, not completed.  Pair the result with the
    shortest distances from the respawn points after hits ``1 .. N - 1``.
    """
    d = _lengths(step_distances, "step_distances")
    t = _hit_array(hit_steps)
    if t.size and t[-1] > d.size:
        raise ValueError(f"hit step {int(t[-1])} is past the episode's {d.size} steps")
    return [float(d[a:b].sum()) for a, b in zip(t[:-1], t[1:])]


def geodesic_distance(maze: Maze, start_xy: Sequence[float], goal_cell: Cell) -> float:
    """Exact shortest-path distance in metres from world point ``start_xy`` to ``goal_cell``.

    Defined on the cell grid: the BFS number of 4-connected moves from the cell containing
    ``start_xy`` to ``goal_cell``, times the cell size.  The agent respawns at a cell centre and
    the goal counts at its cell centre, so with cell-to-cell motion this is the exact length of a
    shortest route.  A continuously moving agent can cut corners in open areas and beat it, so a
    distance inefficiency slightly below 1 is possible.  Raises MazeError (a ValueError) when the
    start is in a wall or the goal is unreachable.
    """
    start = maze.cell_at(float(start_xy[0]), float(start_xy[1]))
    return float(maze.shortest_path_length(start, tuple(goal_cell)) * GEOMETRY.cell_size)


def manhattan_distance(maze: Maze, start_cell: Cell, goal_cell: Cell) -> float:
    """The paper's approximate shortest distance: ``(|dr| + |dc|) * cell_size``, walls ignored.

    Walls never make it longer, so it is at most :func:`geodesic_distance` and a distance
    inefficiency measured with it reads higher than the exact one whenever a wall is in the way.
    It still exceeds the straight line, so an agent cutting diagonally across open floor can
    score below 1.  ``maze`` supplies the grid; both cells must lie inside it.
    """
    h, w = maze.shape
    for name, (r, c) in (("start_cell", start_cell), ("goal_cell", goal_cell)):
        if not (0 <= r < h and 0 <= c < w):
            raise ValueError(f"{name} {(r, c)} is outside the {h}x{w} grid")
    dr = abs(int(start_cell[0]) - int(goal_cell[0]))
    dc = abs(int(start_cell[1]) - int(goal_cell[1]))
    return float((dr + dc) * GEOMETRY.cell_size)


def _inefficiency(path_lengths, shortest_lengths, shortest_name: str) -> float:
    paths = _lengths(path_lengths, "path_lengths")
    shortest = _lengths(shortest_lengths, shortest_name)
    _same_length(paths, "path_lengths", shortest, shortest_name)
    total = shortest.sum()
    if paths.size == 0 or total == 0:
        return math.nan
    return float(paths.sum() / total)


def distance_inefficiency(path_lengths: Sequence[float], shortest_lengths: Sequence[float]) -> float:
    """Distance inefficiency of one episode: ``sum(path_lengths) / sum(shortest_lengths)``.

    One entry per post-discovery segment (see :func:`segment_path_lengths`): metres travelled and
    the :func:`geodesic_distance` from that segment's respawn point to the goal.  The
    exploration segment is excluded, as in the paper.  ``nan`` when there is no segment, or when
    every shortest length is 0 (nothing to be efficient about).  Raises ValueError for
    mismatched lengths or a negative or non-finite value.
    """
    return _inefficiency(path_lengths, shortest_lengths, "shortest_lengths")


def distance_inefficiency_manhattan(path_lengths: Sequence[float],
                                    manhattan_lengths: Sequence[float]) -> float:
    """:func:`distance_inefficiency` with :func:`manhattan_distance` as the shortest length.

    This is the paper's own approximation, kept apart so results compare with its table.
    """
    return _inefficiency(path_lengths, manhattan_lengths, "manhattan_lengths")


def spl(successes: Sequence[bool], path_lengths: Sequence[float],
        shortest_lengths: Sequence[float]) -> float:
    """Success weighted by Path Length (Anderson et al. 2018): ``mean(S_i * l_i / max(p_i, l_i))``.

    ``S_i`` is 1 for a success and 0 otherwise, ``p_i`` the metres travelled and ``l_i`` the
    shortest metres.  A success with ``l_i == 0`` (started on the goal) scores 1.  ``nan`` for
    empty input.
    """
    s = np.asarray(successes)
    if s.ndim != 1:
        raise ValueError(f"successes must be a 1-D sequence, got shape {s.shape}")
    for i, v in enumerate(s.tolist()):
        if v not in (0, 1):
            raise ValueError(f"successes[{i}] = {v!r}; expected a bool or 0/1")
    s = s.astype(float)
    p = _lengths(path_lengths, "path_lengths")
    l = _lengths(shortest_lengths, "shortest_lengths")
    _same_length(s, "successes", p, "path_lengths")
    _same_length(s, "successes", l, "shortest_lengths")
    if s.size == 0:
        return math.nan
    denom = np.maximum(p, l)
    terms = np.where(l == 0, s, s * l / np.where(denom == 0, 1.0, denom))
    return float(terms.mean())


# ---- shortest-path rate (planning maps) ----


def shortest_path_cells(maze: Maze, spawn_cell: Cell, goal_cell: Cell) -> frozenset[Cell]:
    """Every cell on at least one shortest path: ``d(spawn, c) + d(c, goal) == d(spawn, goal)``.

    Distances are grid BFS moves.  Raises MazeError when the goal is unreachable.
    """
    spawn, goal = tuple(spawn_cell), tuple(goal_cell)
    total = maze.shortest_path_length(spawn, goal)
    d_s, d_g = maze.distances_from(spawn), maze.distances_from(goal)
    on = (d_s >= 0) & (d_g >= 0) & (d_s + d_g == total)
    return frozenset((int(r), int(c)) for r, c in zip(*np.nonzero(on)))


def shortest_path_rate(maze: Maze, segments: Sequence[tuple[Cell, Sequence[Cell]]],
                       goal_cell: Cell) -> float:
    """Fraction of segments whose visited cells all lie on a shortest spawn-to-goal path.

    ``segments`` holds ``(spawn_cell, visited_cells)`` pairs, ``visited_cells`` being the cells
    the agent occupied from the respawn to the goal.  A segment counts when every visited cell
    is in :func:`shortest_path_cells`.  This tests membership, not order: stepping back along
    the shortest path still counts.  ``nan`` when there is no segment.
    """
    if len(segments) == 0:
        return math.nan
    goal = tuple(goal_cell)
    on_path = 0
    for k, (spawn, visited) in enumerate(segments):
        visited = [(int(r), int(c)) for r, c in visited]
        if not visited:
            raise ValueError(f"segments[{k}] visits no cell; it must include at least the spawn")
        cells = shortest_path_cells(maze, spawn, goal)
        on_path += all(c in cells for c in visited)
    return on_path / len(segments)


# ---- summaries ----


def summarize(values: Sequence[float], seed: int = 0, n_resamples: int = 1000) -> dict:
    """Mean, sample std (ddof=1) and a 95% percentile-bootstrap CI of the mean.

    ``nan`` values (e.g. a latency from an episode with one hit) are dropped first; ``n`` counts
    the rest.  The CI resamples the values ``n_resamples`` times with ``numpy``'s generator seeded
    by ``seed``, so equal inputs and seeds give equal outputs.  With ``n == 0`` every statistic
    is ``nan``; with ``n == 1`` the std is ``nan`` and the CI collapses to the value.
    Returns ``{"mean", "std", "ci_low", "ci_high", "n"}``.
    """
    arr = np.asarray(values, dtype=float).ravel()
    arr = arr[~np.isnan(arr)]
    if np.isinf(arr).any():
        raise ValueError("summarize got an infinite value; only finite values or nan are allowed")
    n = int(arr.size)
    if n == 0:
        return {"mean": math.nan, "std": math.nan, "ci_low": math.nan, "ci_high": math.nan, "n": 0}
    rng = np.random.default_rng(seed)
    means = arr[rng.integers(0, n, size=(n_resamples, n))].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return {
        "mean": float(arr.mean()),
        "std": float(arr.std(ddof=1)) if n > 1 else math.nan,
        "ci_low": float(low),
        "ci_high": float(high),
        "n": n,
    }
