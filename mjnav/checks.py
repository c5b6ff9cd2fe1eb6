"""The argument checks of every public entry point: clear errors before MuJoCo or torch is touched.

Each check returns the value normalised (a numpy integer becomes an ``int``, a tuple a list where
JSON needs one) or raises ValueError naming the argument, the value and what is allowed.  The
task description (:class:`mjnav.suite.TaskSpec`), the training config, presets and the
evaluation harness all validate through these, so one kind of bad value reads the same wherever
it is given.
"""

from __future__ import annotations

import json
import math
from typing import Iterable

import numpy as np


def is_int(value) -> bool:
    """Whether ``value`` is an integer (Python or numpy), not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_number(value) -> bool:
    """Whether ``value`` is a real number (Python or numpy), not a bool."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def check_int(name: str, value, low: int, high: int | None = None) -> int:
    """``value`` as an int in ``[low, high]`` (no upper bound when ``high`` is None)."""
    allowed = f"an int >= {low}" if high is None else f"an int in [{low}, {high}]"
    if not is_int(value) or (high is None and value < low):
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    if value < low or (high is not None and value > high):
        raise ValueError(f"{name}={value} is out of range; allowed {low}..{high}")
    return int(value)


def check_number(name: str, value, low: float, high: float = math.inf,
                 low_open: bool = False) -> float:
    """``value`` as a finite float in ``[low, high]`` (``(low, high]`` with ``low_open``)."""
    bracket = "(" if low_open else "["
    if low == -math.inf and high == math.inf:
        allowed = "a finite number"
    elif high == math.inf:
        allowed = f"a number > {low:g}" if low_open else f"a number >= {low:g}"
    else:
        allowed = f"a number in {bracket}{low:g}, {high:g}]"
    if not is_number(value) or not math.isfinite(value) or value > high or value < low \
            or (low_open and value == low):
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    return float(value)


def check_bool(name: str, value) -> bool:
    """``value`` as a bool; ints and strings are refused (``"false"`` would read as true)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def check_choice(name: str, value, allowed: Iterable[str]) -> str:
    """``value`` if it is one of ``allowed``."""
    allowed = tuple(allowed)
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"unknown {name} {value!r}; allowed: {', '.join(allowed)}")
    return value


def check_int_list(name: str, value, low: int = 0) -> list[int]:
    """``value`` as a non-empty list of ints >= ``low`` (a string or a scalar is refused)."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        raise ValueError(f"{name} must be a list of ints >= {low}, got {value!r}")
    items = list(value)
    if not items:
        raise ValueError(f"{name} is empty; give at least one")
    return [check_int(f"{name}[{i}]", v, low) for i, v in enumerate(items)]


def check_fields(name: str, given: Iterable[str], allowed: Iterable[str]) -> None:
    """Refuses keys of ``given`` that are not in ``allowed``, naming both."""
    allowed = sorted(allowed)
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ValueError(f"unknown {name} {unknown}; allowed: {', '.join(allowed)}")


def as_json(name: str, value):
    """``value`` as JSON stores it (tuples become lists), or a ValueError if it has no JSON form."""
    try:
        return json.loads(json.dumps(value))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be JSON-serialisable: {exc}") from None
