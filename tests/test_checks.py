"""sss.checks.check_int: the one check (and wording) of the package's integer arguments."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from sss.checks import check_int

ACCEPTED = [
    # value, lo, hi, expected
    (3, 1, 10, 3),
    (np.int64(3), 1, 10, 3),
    (3.0, 1, 10, 3),
    (np.float32(3.0), 1, 10, 3),
    (10**20, 0, None, 10**20),
    (1, 1, 1, 1),  # both ends of the range are allowed
    (-5, -5, None, -5),
    (1e300, 0, None, int(1e300)),
]


@pytest.mark.parametrize("value, lo, hi, expected", ACCEPTED)
def test_accepted_values_come_back_as_int(value, lo, hi, expected):
    got = check_int("n", value, lo, hi)
    assert got == expected
    assert type(got) is int


NOT_INT = "n must be an integer in allowed range [1, 100], got "
OUTSIDE = " outside allowed range [1, 100]"

REFUSED = [
    # value, lo, hi, message (the whole of it)
    (True, 1, 100, NOT_INT + "True"),
    (np.bool_(True), 1, 100, NOT_INT + repr(np.bool_(True))),
    ("3", 1, 100, NOT_INT + "'3'"),
    (None, 1, 100, NOT_INT + "None"),
    (3.5, 1, 100, NOT_INT + "3.5"),
    (math.nan, 1, 100, NOT_INT + "nan"),
    (math.inf, 1, 100, NOT_INT + "inf"),
    (-math.inf, 1, 100, NOT_INT + "-inf"),
    (np.array([3]), 1, 100, NOT_INT + "array([3])"),
    ([3], 1, 100, NOT_INT + "[3]"),
    (0, 1, 100, "n = 0" + OUTSIDE),
    (101, 1, 100, "n = 101" + OUTSIDE),
    (np.int64(-7), 1, 100, "n = -7" + OUTSIDE),
    (0.0, 1, 100, "n = 0.0" + OUTSIDE),
    (np.float32(200.0), 1, 100, "n = 200.0" + OUTSIDE),
    (10**400, 1, 100, f"n = {10**400}" + OUTSIDE),
    (1e300, 1, 100, "n = 1e+300" + OUTSIDE),  # a float as a float, not 301 digits
    (-(10**400), 1, None, f"n = {-(10**400)} outside allowed range >= 1"),
    (0, 1, None, "n = 0 outside allowed range >= 1"),
    (2.5, 1, None, "n must be an integer in allowed range >= 1, got 2.5"),
]


@pytest.mark.parametrize("value, lo, hi, message", REFUSED)
def test_refused_values_name_the_argument_and_the_range(value, lo, hi, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        check_int("n", value, lo, hi)


def test_exact_messages():
    with pytest.raises(ValueError) as info:
        check_int("photons", 1.5, 1, 2**44)
    assert str(info.value) == (
        "photons must be an integer in allowed range [1, 17592186044416], got 1.5"
    )
    with pytest.raises(ValueError) as info:
        check_int("seed", -1, 0)
    assert str(info.value) == "seed = -1 outside allowed range >= 0"


def test_long_values_are_shortened():
    """A long string is shown shortened (reprlib), and an int with more digits than
    Python converts to text by its number of digits (not str()'s ValueError)."""
    with pytest.raises(
        ValueError, match=r"^n must be an integer in allowed range >= 1, got 'x+\.\.\.x+'$"
    ):
        check_int("n", "x" * 5000, 1)
    with pytest.raises(
        ValueError, match=r"^n = an integer of 5001 digits outside allowed range \[1, 100\]$"
    ):
        check_int("n", 10**5000, 1, 100)
    with pytest.raises(ValueError, match=r"^n = a negative integer of 5001 digits outside"):
        check_int("n", -(10**5000), 1, 100)
