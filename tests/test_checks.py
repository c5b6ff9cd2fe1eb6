"""The shared argument checks: normalised values, and messages that name the value and the rule."""

import math

import numpy as np
import pytest

from mjnav.checks import (as_json, check_bool, check_choice, check_fields, check_int, check_int_list,
                          check_number)


def test_values_come_back_normalised():
    assert type(check_int("n", np.int64(3), 0)) is int
    assert check_number("p", np.float32(0.5), 0.0, 1.0) == 0.5 and type(check_number("p", 1, 0, 1)) is float
    assert check_bool("b", np.bool_(True)) is True
    assert check_int_list("ids", (np.int32(2), 5)) == [2, 5]
    assert as_json("x", {"cell": (1, 2)}) == {"cell": [1, 2]}


@pytest.mark.parametrize("call, message", [
    (lambda: check_int("n", True, 0), "n must be an int >= 0, got True"),
    (lambda: check_int("n", -1, 0), "n must be an int >= 0, got -1"),
    (lambda: check_int("size", 2000, 8, 1024), "size=2000 is out of range; allowed 8..1024"),
    (lambda: check_int("size", 8.0, 8, 1024), r"size must be an int in \[8, 1024\], got 8.0"),
    (lambda: check_number("p", math.nan, 0.0, 1.0), r"p must be a number in \[0, 1\], got nan"),
    (lambda: check_number("lr", 0, 0.0, low_open=True), "lr must be a number > 0, got 0"),
    (lambda: check_number("s", math.inf, -math.inf), "s must be a finite number, got inf"),
    (lambda: check_bool("b", "false"), "b must be True or False, got 'false'"),
    (lambda: check_choice("action_set", "wasd", ("paper4",)), "unknown action_set 'wasd'; allowed: paper4"),
    (lambda: check_int_list("ids", "1-3"), "ids must be a list of ints >= 0"),
    (lambda: check_int_list("ids", []), "ids is empty"),
    (lambda: check_int_list("ids", [1, -2]), r"ids\[1\] must be an int >= 0, got -2"),
    (lambda: check_fields("keys", {"a": 1, "z": 2}, ("a", "b")), r"unknown keys \['z'\]; allowed: a, b"),
    (lambda: as_json("x", {"f": object()}), "x must be JSON-serialisable"),
])
def test_bad_values_are_named(call, message):
    with pytest.raises(ValueError, match=message):
        call()
