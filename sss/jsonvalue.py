"""Plain JSON values from the numbers, arrays and paths of results and reports."""

from __future__ import annotations

import math
import os
import pathlib
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["jsonable"]


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars and arrays as plain Python values, paths as strings
    and NaN and infinity as None, recursively through mappings, lists and tuples (what
    ``json.dumps(..., allow_nan=False)`` accepts).

    Parameters
    ----------
    value : Any
        A number, array, path, string, mapping or sequence of them.

    Returns
    -------
    Any
        The plain value.
    """
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        x = float(value)
        return x if math.isfinite(x) else None
    if isinstance(value, (pathlib.Path, os.PathLike)):
        return os.fspath(value)
    return value
