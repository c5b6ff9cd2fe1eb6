"""The results directory's layout and its per-trial records."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Sequence

from mjnav import evaluate as evaluation
from mjnav.files import atomic_write_text


PRESET_FILE, SUMMARY_FILE, ATTENTION_FILE, LOG_FILE = (
    "preset.toml", "summary.csv", "attention.json", "suite.log")
TRIALS_DIR, RESULT_FILE, TRIAL_LOG = "trials", "result.json", "log.txt"

ROW_TAGS = ("study", "trial_id", "eval_label", "agent", "seed", "stage", "train_maps",
            "train_steps", "random_textures", "apple_prob", "planning_map", "planning_side",
            "goal_cell")
ROW_COLUMNS = ROW_TAGS + tuple(c for c in evaluation.SUMMARY_COLUMNS if c != "agent")


def trial_dir(root, trial_id: str) -> Path:
    """``ROOT/trials/ID``."""
    return Path(root) / TRIALS_DIR / trial_id


def read_result(root, trial_id: str) -> dict | None:
    """A trial's result.json, or None when it has none (or an unreadable one)."""
    path = trial_dir(root, trial_id) / RESULT_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def write_summary(path, rows: Sequence[dict]) -> None:
    """``summary.csv``: the rows with :data:`ROW_COLUMNS` (None as an empty cell), atomically."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=ROW_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: round(v, evaluation.FLOAT_DECIMALS) if isinstance(v, float) else v
                         for k, v in row.items()})
    atomic_write_text(Path(path), buffer.getvalue())
