"""mjnav.aggregates: episode score matrices and rliable's IQM with stratified-bootstrap CIs."""

import json

import numpy as np
import pytest

from mjnav import aggregates


def _write_episodes(root, trial_id, label, map_id, rewards):
    folder = root / "trials" / trial_id / "eval" / label
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "episodes.jsonl", "a") as f:
        for e, reward in enumerate(rewards):
            f.write(json.dumps({"map_id": map_id, "episode": e, "reward": reward}) + "\n")


def test_episode_scores_are_maps_by_column_seeds_then_episodes_by_row(tmp_path):
    # Map 169 has two seeds (trials), map 127 one; map 127's episodes are written out of order.
    _write_episodes(tmp_path, "t-169-s0", "stage1", 169, [1.0, 2.0])
    _write_episodes(tmp_path, "t-169-s1", "stage1", 169, [3.0, 4.0])
    folder = tmp_path / "trials" / "t-127" / "eval" / "stage1"
    folder.mkdir(parents=True)
    (folder / "episodes.jsonl").write_text(
        "".join(json.dumps({"map_id": 127, "episode": e, "reward": r}) + "\n"
                for e, r in ((2, 30.0), (0, 10.0), (1, 20.0))))
    rows = [{"trial_id": "t-169-s1", "eval_label": "stage1", "map_id": 169, "seed": 1},
            {"trial_id": "t-127", "eval_label": "stage1", "map_id": 127, "seed": 0},
            {"trial_id": "t-169-s0", "eval_label": "stage1", "map_id": 169, "seed": 0}]
    scores = aggregates.episode_scores(tmp_path, rows)
    # Columns: maps 127, 169; rows: the first min(3, 4) = 3 scores of each.
    assert scores.tolist() == [[10.0, 1.0], [20.0, 2.0], [30.0, 3.0]]
    with pytest.raises(ValueError, match="holds no episode of map 5"):
        aggregates.episode_scores(tmp_path, [dict(rows[1], map_id=5)])


def test_interval_estimates_have_the_known_points():
    # One map with scores 1..8: the IQM is the mean of the middle half, (3 + 4 + 5 + 6) / 4.
    # Two maps with means 2 and 10: mean of maps 6, median of maps 6.
    one_map = np.arange(1.0, 9.0)[:, None]
    two_maps = np.array([[1.0, 9.0], [3.0, 11.0]])
    constant = np.full((4, 3), 7.0)
    est = aggregates.interval_estimates({"one": one_map, "two": two_maps, "flat": constant})
    assert est["one"]["iqm"][0] == pytest.approx(4.5)
    assert est["two"]["mean"][0] == pytest.approx(6.0)
    assert est["two"]["median"][0] == pytest.approx(6.0)
    for agent in est.values():
        for point, low, high in agent.values():
            assert low <= point <= high
    assert est["flat"]["iqm"] == pytest.approx((7.0, 7.0, 7.0))  # No spread, no interval.
    low, high = est["one"]["iqm"][1:]
    assert 1.0 < low < 4.5 < high < 8.0  # Resampling the 8 episodes moves the IQM, within range.
    again = aggregates.interval_estimates({"one": one_map, "two": two_maps, "flat": constant})
    assert again == est  # Seeded.
