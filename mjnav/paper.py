"""The paper's own numbers (Dhiman et al. 2018), shipped for side-by-side tables and plots."""

from __future__ import annotations

import functools
import json
from importlib import resources


@functools.lru_cache(maxsize=None)
def results() -> dict:
    """The paper's result tables: ``stages``, ``unseen_maps``, ``planning_maps`` and ``source``."""
    return json.loads((resources.files("mjnav.assets") / "paper_results.json").read_text())
