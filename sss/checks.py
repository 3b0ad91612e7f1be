"""Checks of the integer arguments of the package's functions (counts, seeds, indices).

One check and one wording for all of them: :func:`check_int`. The module imports only
the standard library and numpy, so that any module may use it without adding to the
cost of ``import sss``.
"""

from __future__ import annotations

import math
import reprlib

import numpy as np


def check_int(name: str, value: object, lo: int, hi: int | None = None) -> int:
    """``value`` as an int in ``[lo, hi]`` (``>= lo`` when ``hi`` is None).

    Parameters
    ----------
    name : str
        The argument's name, as the messages show it.
    value : object
        The value to check: an integer (a Python int or a numpy integer) or a finite
        real number (a float or a numpy floating) of integral value, such as the
        ``photons=1e5`` of a config. A bool or ``np.bool_`` is refused, as is anything
        else (a string, None, an array, NaN, inf, a fractional float).
    lo : int
        The smallest allowed value.
    hi : int or None, optional
        The largest allowed value; None (the default) for no upper bound.

    Returns
    -------
    int
        ``value`` as a Python int.

    Raises
    ------
    ValueError
        ``"{name} must be an integer in allowed range {rng}, got {value}"`` when
        ``value`` is not an integer, or ``"{name} = {v} outside allowed range {rng}"``
        when it is one outside the range; ``rng`` is ``[lo, hi]``, or ``>= lo`` when
        ``hi`` is None, and ``value`` is shown by :func:`reprlib.repr` (shortened), ``v``
        in full (a float as a float, an int of more than the 4300 digits that Python
        converts to text by its number of digits).
    """
    rng = f">= {lo}" if hi is None else f"[{lo}, {hi}]"
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        v = int(value)
    elif isinstance(value, (float, np.floating)) and math.isfinite(value) and value.is_integer():
        v = int(value)
    else:
        raise ValueError(
            f"{name} must be an integer in allowed range {rng}, got {reprlib.repr(value)}"
        )
    if v < lo or (hi is not None and v > hi):
        shown = repr(float(value)) if isinstance(value, (float, np.floating)) else _int_text(v)
        raise ValueError(f"{name} = {shown} outside allowed range {rng}")
    return v


def _int_text(v: int) -> str:
    """``v`` in decimal digits, or its number of digits when it has more than Python
    converts to text (``sys.get_int_max_str_digits()``, 4300 by default)."""
    try:
        return str(v)
    except ValueError:
        sign = "a negative" if v < 0 else "an"
        return f"{sign} integer of {math.floor(math.log10(abs(v))) + 1} digits"
