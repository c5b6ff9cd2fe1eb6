"""Aggregates over maps and episodes, and their formatting as Markdown tables."""

from __future__ import annotations

import math
import statistics
from typing import Callable, Sequence

from mjnav.experiments import LEARNER, RANDOM_MAP_STAGE

PAPER_AGENT = "paper: NavA3C+D1D2L"


PAPER_VARIANT = (True, 0.0)          # The paper's tables: random textures on, apples off.


# The count each metric's mean is over (see the module docstring).
N_COLUMN = {"reward": "episodes", "goals": "episodes", "spl": "episodes", "latency": "latency_n",
            "di": "di_n", "di_manhattan": "di_n", "shortest_path_rate": "shortest_path_rate_n"}


METRIC_LABELS = {"reward": "reward", "latency_rom": "latency 1:>1",
                  "di_manhattan": "DI (Manhattan)"}


def is_finite(v) -> bool:
    """Whether ``v`` is a finite int or float (not a bool, None or nan)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def pooled(rows: Sequence[dict], metric: str) -> tuple[float, float, int]:
    """``(mean, std, n)`` of ``metric`` over all the episodes of ``rows`` where it is defined:
    the per-map means weighted by their counts, the pooled sample std (nan below 2)."""
    parts = []
    for r in rows:
        n = r.get(N_COLUMN[metric]) or 0
        if n > 0 and is_finite(r.get(metric)):
            s = r.get(f"{metric}_std")
            parts.append((n, r[metric], s if is_finite(s) else 0.0))
    total = sum(n for n, _, _ in parts)
    if not total:
        return math.nan, math.nan, 0
    mean = sum(n * m for n, m, _ in parts) / total
    if total < 2:
        return mean, math.nan, total
    ss = sum((n - 1) * s * s + n * (m - mean) ** 2 for n, m, s in parts)
    return mean, math.sqrt(max(ss, 0.0) / (total - 1)), total


def map_mean(rows: Sequence[dict], metric: str) -> float:
    """The mean over rows (maps) of a metric's finite values (nan if none)."""
    values = [r[metric] for r in rows if is_finite(r.get(metric))]
    return sum(values) / len(values) if values else math.nan


def map_median(rows: Sequence[dict], metric: str) -> float:
    """The median over rows (maps) of a metric's finite values (nan if none)."""
    values = [r[metric] for r in rows if is_finite(r.get(metric))]
    return statistics.median(values) if values else math.nan


def fmt(value, digits: int = 2) -> str:
    """A number for a table: ``digits`` decimals, "–" for None or nan."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}"


def fmt_pm(mean: float, std: float) -> str:
    """``mean ± std`` for a table; the mean alone where std is not finite, "–" where the mean is
    not."""
    if not is_finite(mean):
        return "–"
    return fmt(mean) + (f" ± {fmt(std)}" if is_finite(std) else "")


def fmt_ci(value: float, low: float | None, high: float | None) -> str:
    """``value [low, high]``, or ``value`` alone where the interval is missing (rows written before
    evaluate() gave one) or undefined; "–" where ``value`` is."""
    if not is_finite(value):
        return "–"
    return fmt(value) + (f" [{fmt(low)}, {fmt(high)}]" if is_finite(low) and is_finite(high) else "")


def md_table(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    """A GitHub-flavoured markdown table (cells are str()-ed; "|" escaped)."""
    cell = lambda v: str(v).replace("|", "\\|")  # noqa: E731
    lines = ["| " + " | ".join(cell(h) for h in header) + " |",
             "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def agent_order(rows: Sequence[dict]) -> list[str]:
    """Agents in a stable order: the learner first, then as they appear."""
    names = list(dict.fromkeys(r["agent"] for r in rows))
    return sorted(names, key=lambda a: (a != LEARNER, names.index(a)))


def group_by(rows: Sequence[dict], key: Callable) -> dict:
    """``rows`` grouped by ``key(row)``, in first-seen order."""
    groups: dict = {}
    for r in rows:
        groups.setdefault(key(r), []).append(r)
    return groups


def steps_label(rows: Sequence[dict]) -> str:
    """The rows' training budgets for a table cell ("– (not trained)" for baselines)."""
    steps = sorted({r["train_steps"] for r in rows if r.get("train_steps") is not None})
    return ", ".join(f"{s:,}" for s in steps) if steps else "– (not trained)"


def episodes_label(rows: Sequence[dict]) -> str:
    """The rows' episodes per map for a table cell ("10", or "5/10" when they differ)."""
    eps = sorted({r["episodes"] for r in rows if r.get("episodes") is not None})
    return "/".join(str(e) for e in eps) if eps else "–"


def variant_of(r: dict) -> tuple[bool, float]:
    """A study-2 row's evaluation variant: (random textures, apple probability)."""
    return (bool(r["random_textures"]), float(r["apple_prob"] or 0.0))


def variant_label(v: tuple[bool, float]) -> str:
    """A variant as the tables name it, e.g. "textures on, apples 0"."""
    return f"textures {fmt(v[0])}, apples {v[1]:g}"


def model_label(train) -> str:
    """The model a TrainSpec trains, in the paper's words: its map, or how many maps."""
    if train.stage == RANDOM_MAP_STAGE:
        n = len(train.map_ids)
        return f"{n} map{'s' if n != 1 else ''}"
    return f"map {train.map_ids[0]}"
