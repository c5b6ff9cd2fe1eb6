"""mjnav.curves: a hand-written progress.csv with known curve values."""

import math

import numpy as np
import pytest

from mjnav import curves

# Five log intervals; in the 2nd and 4th no episode ended (empty episode columns); two ended in
# the 3rd (the episodes column counts them since the run began).
PROGRESS = """step,wall_time,steps_per_s,updates,episodes,episode_reward,goals,episode_length
1000,10.0,100.0,50,1,-10.0,0.0,1200.0
2000,20.0,100.0,100,1,,,
3000,30.0,100.0,150,3,20.0,2.0,1200.0
4000,40.0,100.0,200,3,,,
5000,50.0,100.0,250,4,50.0,5.0,1200.0
"""


def test_read_curve_keeps_intervals_with_episodes(tmp_path):
    path = tmp_path / "progress.csv"
    path.write_text(PROGRESS)
    c = curves.read_curve(path)
    assert c.steps.tolist() == [1000, 3000, 5000]
    assert c.reward.tolist() == [-10.0, 20.0, 50.0]
    assert c.goals.tolist() == [0.0, 2.0, 5.0]
    assert (c.last_step, c.wall_time, c.steps_per_s) == (5000, 50.0, 100.0)
    assert c.final("reward", fraction=0.2) == 50.0          # round(0.6) = 1 row.
    assert c.final("reward", fraction=0.67) == 35.0         # round(2.01) = 2 rows.
    assert c.final("goals", fraction=1.0) == pytest.approx(7.0 / 3)
    assert c.episodes.tolist() == [1, 2, 1]
    assert np.isnan(c.novel_cells).all()                   # A file from before the column.


def test_novel_cells_follow_the_rows_with_episodes(tmp_path):
    path = tmp_path / "progress.csv"
    header, *rows = PROGRESS.splitlines()
    novel = ["12.5", "", "30.0", "", "41.0"]
    path.write_text("\n".join([header + ",novel_cells"] + [f"{r},{n}" for r, n in zip(rows, novel)]) + "\n")
    assert curves.read_curve(path).novel_cells.tolist() == [12.5, 30.0, 41.0]


def test_window_means_weigh_rows_by_their_episodes(tmp_path):
    path = tmp_path / "progress.csv"
    path.write_text(PROGRESS)
    c = curves.read_curve(path)
    (a, b) = c.window_means("goals", windows=2)              # (0, 2500], (2500, 5000].
    assert a == (0, 2500, 0.0)
    assert b[:2] == (2500, 5000) and b[2] == pytest.approx((2 * 2.0 + 5.0) / 3)
    spans = c.window_means("reward", windows=5)
    assert [s[:2] for s in spans] == [(0, 1000), (1000, 2000), (2000, 3000), (3000, 4000), (4000, 5000)]
    means = [s[2] for s in spans]
    assert means[0] == -10.0 and means[2] == 20.0 and means[4] == 50.0
    assert math.isnan(means[1]) and math.isnan(means[3])
    with pytest.raises(ValueError, match="windows must be a positive int, got 0"):
        c.window_means("goals", windows=0)


def test_a_resume_that_steps_the_episode_count_back_still_counts_each_row(tmp_path):
    path = tmp_path / "progress.csv"
    path.write_text(PROGRESS + "6000,60.0,100.0,300,2,30.0,3.0,1200.0\n")
    assert curves.read_curve(path).episodes.tolist() == [1, 2, 1, 1]


def test_smoothed_is_a_trailing_window_average():
    steps = np.arange(1, 7) * 100
    values = np.array([0.0, 3.0, 6.0, 9.0, 12.0, 15.0])
    xs, ys = curves.smoothed(steps, values, points=2)      # Window of 6 // 2 = 3 rows.
    assert xs.tolist() == [300, 400, 500, 600]
    assert ys.tolist() == pytest.approx([3.0, 6.0, 9.0, 12.0])
    xs, ys = curves.smoothed(steps, values, points=15)     # Fewer rows than points: window 1.
    assert xs.tolist() == steps.tolist() and ys.tolist() == values.tolist()
    xs, ys = curves.smoothed(steps[:0], values[:0])
    assert len(xs) == len(ys) == 0


def test_empty_and_missing_files(tmp_path):
    path = tmp_path / "progress.csv"
    path.write_text(PROGRESS.splitlines()[0] + "\n")
    c = curves.read_curve(path)
    assert len(c.steps) == 0 and c.last_step == 0
    assert math.isnan(c.final()) and math.isnan(c.steps_per_s)
    with pytest.raises(FileNotFoundError, match="nope.csv"):
        curves.read_curve(tmp_path / "nope.csv")
