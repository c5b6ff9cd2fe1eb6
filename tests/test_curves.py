"""mjnav.curves: a hand-written progress.csv with known curve values."""

import math

import numpy as np
import pytest

from mjnav import curves

# Five log intervals; in the 2nd and 4th no episode ended (empty episode columns).
PROGRESS = """step,wall_time,steps_per_s,updates,episodes,episode_reward,goals,episode_length
1000,10.0,100.0,50,1,-10.0,0.0,1200.0
2000,20.0,100.0,100,1,,,
3000,30.0,100.0,150,2,20.0,2.0,1200.0
4000,40.0,100.0,200,2,,,
5000,50.0,100.0,250,3,50.0,5.0,1200.0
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
