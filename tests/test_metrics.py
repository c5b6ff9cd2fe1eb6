"""Known answers, computed by hand, for every function of mjnav.metrics."""

import math

import pytest

from mjnav import metrics
from mjnav.world.maze import Maze, MazeError

# P at (1, 1) and G at (1, 3), a wall at (1, 2) between them: Manhattan 2 cells, geodesic 6
# (down, along the bottom corridor, up).
WALLED = Maze.from_text(
    "*****\n"
    "*P*G*\n"
    "* * *\n"
    "*   *\n"
    "*****\n")

# A square loop: from P (1, 1) to G (1, 5) the top branch is 4 moves, the bottom one 8.
LOOP = Maze.from_text(
    "*******\n"
    "*P   G*\n"
    "* *** *\n"
    "*     *\n"
    "*******\n")
TOP = [(1, 1), (1, 2), (1, 3), (1, 4), (1, 5)]
BOTTOM = [(1, 1), (2, 1), (3, 1), (3, 2), (3, 3), (3, 4), (3, 5), (2, 5), (1, 5)]

# An open 3x3 room: every cell lies on some shortest path from P (1, 1) to G (3, 3).
ROOM = Maze.from_text(
    "*****\n"
    "*P  *\n"
    "*   *\n"
    "*  G*\n"
    "*****\n")


# ---- latency ----

def test_latency_ratio_needs_two_hits():
    assert math.isnan(metrics.latency_ratio([]))
    assert math.isnan(metrics.latency_ratio([42]))


def test_latency_ratio_known_values():
    assert metrics.latency_ratio([100, 150]) == pytest.approx(2.0)  # 1 * 100 / 50
    assert metrics.latency_ratio([100, 130, 160]) == pytest.approx(200 / 60)
    assert metrics.latency_ratio([30, 50, 120]) == pytest.approx(60 / 90)  # slower later: < 1


def test_return_times_are_the_steps_between_goals():
    assert metrics.return_times([30, 50, 120]).tolist() == [20, 70]
    assert metrics.return_times([40]).tolist() == [] and metrics.return_times([]).tolist() == []
    # Their mean is latency 1:>1's denominator.
    assert metrics.latency_ratio([30, 50, 120]) == pytest.approx(30 / metrics.return_times([30, 50, 120]).mean())
    with pytest.raises(ValueError, match="strictly increasing"):
        metrics.return_times([50, 20])


def test_latency_ratio_rejects_bad_steps():
    with pytest.raises(ValueError, match="strictly increasing"):
        metrics.latency_ratio([50, 20])
    with pytest.raises(ValueError, match="1-based"):
        metrics.latency_ratio([0, 10])
    with pytest.raises(ValueError, match="integer"):
        metrics.latency_ratio([1.5, 10])


def test_latency_ratio_of_means_is_not_mean_of_ratios():
    episodes = [[100, 150], [50, 70, 90], [10], []]
    # Episodes with >= 2 hits: t1 = 100, 50 -> mean 75; intervals 50, 20 -> mean 35.
    assert metrics.latency_ratio_of_means(episodes) == pytest.approx(75 / 35)
    # The mean of the per-episode ratios (2.0 and 2.5) would be 2.25.
    assert metrics.latency_ratio_of_means(episodes) != pytest.approx(2.25)


def test_latency_ratio_of_means_without_returns_is_nan():
    assert math.isnan(metrics.latency_ratio_of_means([]))
    assert math.isnan(metrics.latency_ratio_of_means([[5], [], [7]]))


def test_latency_ratio_of_means_ci_over_two_known_episodes():
    # Episode A: t1 = 10, interval 20 (ratio 0.5); B: t1 = 30, interval 10 (ratio 3).  A resample
    # of two is AA (ratio 0.5), AB or BA ((10 + 30) / (20 + 10)) or BB (3), a quarter of the draws
    # at each end, so the 2.5th and 97.5th percentiles are the two ends.
    value, low, high = metrics.latency_ratio_of_means_ci([[10, 30], [30, 40]])
    assert value == pytest.approx(metrics.latency_ratio_of_means([[10, 30], [30, 40]]))
    assert value == pytest.approx(20 / 15)
    assert (low, high) == (pytest.approx(0.5), pytest.approx(3.0))


def test_latency_ratio_of_means_ci_collapses_where_every_resample_agrees():
    assert metrics.latency_ratio_of_means_ci([[10, 30]] * 5) == (pytest.approx(0.5),) * 3
    # Episodes with fewer than two hits add nothing: resamples without episode 0 are dropped.
    assert metrics.latency_ratio_of_means_ci([[10, 30], [5], []], seed=3) == (pytest.approx(0.5),) * 3


def test_latency_ratio_of_means_ci_without_returns_is_nan_and_seeded():
    assert all(math.isnan(v) for v in metrics.latency_ratio_of_means_ci([[5], [], [7]]))
    episodes = [[10, 30], [30, 40], [12, 40, 60], [25, 31]]
    assert metrics.latency_ratio_of_means_ci(episodes, seed=7) == metrics.latency_ratio_of_means_ci(episodes, seed=7)


# ---- segments ----

def test_segment_path_lengths_excludes_exploration_and_cut_segment():
    steps = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]  # T = 10 steps, distinct distances.
    # Hits at 2, 5, 9: segments are steps 3..5 (3+4+5) and 6..9 (6+7+8+9); step 10 is cut.
    assert metrics.segment_path_lengths(steps, [2, 5, 9]) == pytest.approx([12.0, 30.0])


def test_segment_path_lengths_no_hit_and_one_hit_give_no_segment():
    steps = [0.5] * 6
    assert metrics.segment_path_lengths(steps, []) == []
    assert metrics.segment_path_lengths(steps, [3]) == []


def test_segment_path_lengths_two_hits_and_zero_movement():
    assert metrics.segment_path_lengths([0.2, 0.3, 0.0, 0.0, 0.4], [2, 4]) == [0.0]
    assert metrics.segment_path_lengths([0.2, 0.3, 0.1, 0.6], [1, 4]) == pytest.approx([1.0])


def test_segment_path_lengths_validates():
    with pytest.raises(ValueError, match="past the episode"):
        metrics.segment_path_lengths([1.0, 1.0], [1, 3])
    with pytest.raises(ValueError, match=r"step_distances\[1\] = -0.5"):
        metrics.segment_path_lengths([1.0, -0.5], [1, 2])


# ---- distances ----

def test_manhattan_and_geodesic_with_a_wall_in_the_way():
    p, g = WALLED.spawn_cells[0], WALLED.goal_cells[0]
    assert (p, g) == ((1, 1), (1, 3))
    assert metrics.manhattan_distance(WALLED, p, g) == 2.0
    assert metrics.geodesic_distance(WALLED, WALLED.cell_center(*p), g) == 6.0


def test_geodesic_distance_uses_the_cell_of_the_start_point():
    # (1.1, 3.9) is off-centre but inside cell (1, 1) of the 5-row maze.
    assert WALLED.cell_at(1.1, 3.9) == (1, 1)
    assert metrics.geodesic_distance(WALLED, (1.1, 3.9), (1, 3)) == 6.0
    assert metrics.geodesic_distance(WALLED, WALLED.cell_center(3, 2), (1, 3)) == 3.0
    assert metrics.geodesic_distance(WALLED, WALLED.cell_center(1, 3), (1, 3)) == 0.0
    with pytest.raises(MazeError):
        metrics.geodesic_distance(WALLED, WALLED.cell_center(1, 2), (1, 3))  # Start in a wall.


def test_manhattan_distance_rejects_cells_outside_the_grid():
    with pytest.raises(ValueError, match="outside"):
        metrics.manhattan_distance(WALLED, (1, 1), (9, 9))


def test_distance_inefficiency_known_values():
    assert metrics.distance_inefficiency([3.0, 5.0], [2.0, 2.0]) == pytest.approx(2.0)
    assert metrics.distance_inefficiency([4.0], [4.0]) == pytest.approx(1.0)


def test_distance_inefficiency_zero_movement_and_empty():
    assert metrics.distance_inefficiency([0.0], [4.0]) == 0.0
    assert math.isnan(metrics.distance_inefficiency([], []))
    assert math.isnan(metrics.distance_inefficiency([0.0], [0.0]))


def test_distance_inefficiency_validates():
    with pytest.raises(ValueError, match="2 values but shortest_lengths has 1"):
        metrics.distance_inefficiency([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match=r"path_lengths\[1\] = -3.0"):
        metrics.distance_inefficiency([1.0, -3.0], [1.0, 1.0])
    with pytest.raises(ValueError, match=r"shortest_lengths\[0\] = -1.0"):
        metrics.distance_inefficiency([1.0], [-1.0])
    with pytest.raises(ValueError, match=r"manhattan_lengths\[0\] = nan"):
        metrics.distance_inefficiency_manhattan([1.0], [float("nan")])


def test_manhattan_inefficiency_reads_higher_than_exact_behind_a_wall():
    # The agent walks the 6 m corridor route from P to G: exact DI 1, the paper's DI 3.
    g = (1, 3)
    exact = metrics.geodesic_distance(WALLED, WALLED.cell_center(1, 1), g)
    approx = metrics.manhattan_distance(WALLED, (1, 1), g)
    assert metrics.distance_inefficiency([6.0], [exact]) == pytest.approx(1.0)
    assert metrics.distance_inefficiency_manhattan([6.0], [approx]) == pytest.approx(3.0)


def test_diagonal_motion_can_beat_both_shortest_lengths():
    # Straight from the centre of (1, 1) to the centre of (3, 3): 2 * sqrt(2) m, vs 4 m on the grid.
    path = 2 * math.sqrt(2)
    assert metrics.manhattan_distance(ROOM, (1, 1), (3, 3)) == 4.0
    assert metrics.distance_inefficiency_manhattan([path], [4.0]) == pytest.approx(math.sqrt(2) / 2)
    assert metrics.distance_inefficiency([path], [4.0]) < 1.0


def test_end_to_end_episode_to_distance_inefficiency():
    # Hits at 2, 4 and 7 of 8 steps; respawns at (3, 2) after hit 1 and at (1, 1) after hit 2.
    step_distances = [1.0, 1.0, 1.5, 2.0, 2.0, 2.0, 2.5, 9.0]
    paths = metrics.segment_path_lengths(step_distances, [2, 4, 7])
    assert paths == pytest.approx([3.5, 6.5])
    shortest = [metrics.geodesic_distance(WALLED, WALLED.cell_center(*c), (1, 3))
                for c in [(3, 2), (1, 1)]]
    assert shortest == [3.0, 6.0]
    assert metrics.distance_inefficiency(paths, shortest) == pytest.approx(10.0 / 9.0)


# ---- SPL ----

def test_spl_known_values():
    # Terms: 1 * 4 / 4, failure 0, 1 * 5 / 10.
    assert metrics.spl([1, 0, 1], [4.0, 3.0, 10.0], [4.0, 2.0, 5.0]) == pytest.approx(0.5)
    # A path shorter than the shortest length (corner cutting) is capped at 1.
    assert metrics.spl([True], [3.0], [4.0]) == pytest.approx(1.0)


def test_spl_zero_shortest_length_and_empty():
    assert metrics.spl([True], [0.0], [0.0]) == 1.0
    assert metrics.spl([True], [2.0], [0.0]) == 1.0
    assert metrics.spl([False], [0.0], [0.0]) == 0.0
    assert math.isnan(metrics.spl([], [], []))


def test_spl_validates():
    with pytest.raises(ValueError, match="successes"):
        metrics.spl([0.5], [1.0], [1.0])
    with pytest.raises(ValueError, match="must match"):
        metrics.spl([1, 1], [1.0], [1.0])


# ---- shortest-path rate ----

def test_shortest_path_cells_on_a_loop_is_the_short_branch():
    assert metrics.shortest_path_cells(LOOP, (1, 1), (1, 5)) == frozenset(TOP)
    # From (3, 3) the short way is right and up: 4 moves against 8.
    assert metrics.shortest_path_cells(LOOP, (3, 3), (1, 5)) == frozenset(
        [(3, 3), (3, 4), (3, 5), (2, 5), (1, 5)])


def test_shortest_path_cells_in_an_open_room_is_every_cell():
    assert metrics.shortest_path_cells(ROOM, (1, 1), (3, 3)) == frozenset(ROOM.open_cells)
    assert len(ROOM.open_cells) == 9


def test_shortest_path_rate_on_a_loop():
    g = (1, 5)
    segments = [
        ((1, 1), TOP),  # On the short branch.
        ((1, 1), BOTTOM),  # The long branch.
        ((3, 3), [(3, 3), (3, 4), (3, 5), (2, 5), (1, 5)]),  # Short way from another respawn.
        ((1, 1), [(1, 1), (2, 1), (1, 1), (1, 2), (1, 3), (1, 4), (1, 5)]),  # A peek off the path.
    ]
    assert metrics.shortest_path_rate(LOOP, segments, g) == pytest.approx(2 / 4)
    assert metrics.shortest_path_rate(LOOP, segments[:1], g) == 1.0
    assert metrics.shortest_path_rate(LOOP, segments[1:2], g) == 0.0


def test_shortest_path_rate_empty_and_invalid():
    assert math.isnan(metrics.shortest_path_rate(LOOP, [], (1, 5)))
    with pytest.raises(ValueError, match="visits no cell"):
        metrics.shortest_path_rate(LOOP, [((1, 1), [])], (1, 5))


# ---- summaries ----

def test_summarize_known_mean_std_and_ci():
    out = metrics.summarize([1.0, 2.0, 3.0, 4.0, 5.0])
    assert set(out) == {"mean", "std", "ci_low", "ci_high", "n"}
    assert out["n"] == 5
    assert out["mean"] == pytest.approx(3.0)
    assert out["std"] == pytest.approx(math.sqrt(2.5))  # Sample std, ddof=1.
    assert 1.0 <= out["ci_low"] < out["mean"] < out["ci_high"] <= 5.0


def test_summarize_is_deterministic_with_the_seed():
    values = [0.3, 1.7, 2.2, 0.9, 4.1, 3.3, 0.0, 2.8]
    assert metrics.summarize(values, seed=3) == metrics.summarize(values, seed=3)
    assert metrics.summarize(values) == metrics.summarize(values, seed=0)
    assert metrics.summarize(values, seed=0)["ci_low"] != metrics.summarize(values, seed=1)["ci_low"]


def test_summarize_drops_nan():
    out = metrics.summarize([1.0, float("nan"), 3.0])
    assert out["n"] == 2
    assert out["mean"] == pytest.approx(2.0)
    assert out["ci_low"] >= 1.0 and out["ci_high"] <= 3.0


def test_summarize_all_nan_empty_and_single():
    for values in ([], [float("nan"), float("nan")]):
        out = metrics.summarize(values)
        assert out["n"] == 0
        assert all(math.isnan(out[k]) for k in ("mean", "std", "ci_low", "ci_high"))
    one = metrics.summarize([7.0])
    assert one["n"] == 1 and one["mean"] == 7.0
    assert one["ci_low"] == one["ci_high"] == 7.0
    assert math.isnan(one["std"])


def test_summarize_of_latencies_skips_episodes_without_returns():
    latencies = [metrics.latency_ratio(h) for h in ([100, 150], [10], [], [50, 70, 90])]
    out = metrics.summarize(latencies)
    assert out["n"] == 2
    assert out["mean"] == pytest.approx((2.0 + 2.5) / 2)
