"""Reading a suite's results directory: its preset, its trials' results, its attention strips."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mjnav import experiments
from mjnav.experiments import ATTENTION_FILE, PRESET_FILE, Preset


class NotAResultsDir(ValueError):
    """The directory given is not a suite's results directory (no readable preset.toml)."""


@dataclass
class Results:
    """What :func:`load_results` reads from a results directory."""

    root: Path
    preset: Preset
    rows: list[dict]            # The finished trials' rows (summary.csv's, from result.json).
    trials: list                # experiments.Trial of the preset's grid.
    status: dict[str, dict]     # trial id -> its result.json (absent: never finished).
    strips: list[dict]          # attention.json's strips (checkpoint relative to root).

    def study_rows(self, study: str) -> list[dict]:
        """The finished trials' rows of one study."""
        return [r for r in self.rows if r["study"] == study]

    def trials_of(self, study: str) -> list:
        """The grid's trials that belong to one study, finished or not."""
        return [t for t in self.trials if study in t.studies]


def load_results(results_dir) -> Results:
    """Reads a results directory; :class:`NotAResultsDir` (a ValueError) when it is not one."""
    import json

    root = Path(results_dir)
    if not root.is_dir():
        raise NotAResultsDir(f"{root} is not a directory; give a results directory written by "
                             f"'mjnav suite --out DIR'")
    preset_path = root / PRESET_FILE
    if not preset_path.is_file():
        raise NotAResultsDir(f"{root} is not a results directory: it has no {PRESET_FILE} "
                             f"(write one with 'mjnav suite --preset NAME --out {root}')")
    try:
        preset = experiments.parse_preset(preset_path.read_text(), name=str(preset_path))
    except ValueError as exc:
        raise NotAResultsDir(f"{root} holds an unreadable {PRESET_FILE}: {exc}") from None
    trials = experiments.expand(preset)
    status = {t.id: r for t in trials if (r := experiments.read_result(root, t.id)) is not None}
    # The trials' own result.json files are the record; summary.csv is derived from them (by
    # the suite), so a lost or garbled summary.csv loses nothing here.
    rows = [row for t in trials if status.get(t.id, {}).get("status") == "done"
            for row in status[t.id].get("rows", [])]
    strips = []
    if (root / ATTENTION_FILE).is_file():
        try:
            strips = json.loads((root / ATTENTION_FILE).read_text()).get("strips", [])
        except ValueError as exc:
            raise ValueError(f"{root / ATTENTION_FILE} is not readable: {exc}") from None
    return Results(root, preset, rows, trials, status, strips)
