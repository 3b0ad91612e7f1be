"""sss: Monte Carlo subsurface scattering in Hanrahan-Krueger layered media.

Importing the package is cheap: numba and the kernels load on first use of
:func:`simulate` (compiled once, then taken from numba's on-disk cache).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

__version__ = "0.1.0"

from pathlib import Path  # noqa: E402

from . import jitcache  # noqa: E402

jitcache.refresh(Path(__file__).parent)  # before any compiled function is loaded

from .stack import Layer, Stack  # noqa: E402

if TYPE_CHECKING:  # pragma: no cover
    from .engine import simulate
    from .result import Result

__all__ = ["Layer", "Stack", "Result", "simulate", "__version__"]


def __getattr__(name: str):
    if name == "simulate":
        from .engine import simulate

        return simulate
    if name == "Result":
        from .result import Result

        return Result
    raise AttributeError(f"module 'sss' has no attribute {name!r}")
