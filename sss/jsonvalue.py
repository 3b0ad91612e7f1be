"""Plain JSON values from the numbers, arrays and paths of results and reports."""

from __future__ import annotations

import math
import os
import pathlib
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["jsonable"]


def jsonable(value: Any, inf_as_text: bool = False) -> Any:
    """``value`` with numpy scalars and arrays as plain Python values, paths as strings
    and NaN and infinity as None, recursively through mappings, lists and tuples (what
    ``json.dumps(..., allow_nan=False)`` accepts).

    Parameters
    ----------
    value : Any
        A number, array, path, string, mapping or sequence of them.
    inf_as_text : bool
        Write infinity as ``"inf"`` / ``"-inf"`` (so that it reads back apart from NaN)
        instead of None.

    Returns
    -------
    Any
        The plain value.
    """
    if isinstance(value, Mapping):
        return {str(k): jsonable(v, inf_as_text) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v, inf_as_text) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist(), inf_as_text)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        x = float(value)
        if math.isinf(x) and inf_as_text:
            return "inf" if x > 0 else "-inf"
        return x if math.isfinite(x) else None
    if isinstance(value, (pathlib.Path, os.PathLike)):
        return os.fspath(value)
    return value
