"""Independent pure-Python references shared by the tests (not sss code)."""

from __future__ import annotations

import math


def ref_fresnel(cos_p: float, n1: float, n2: float) -> float:
    """Seed formula 1/2 [sin^2(p-t)/sin^2(p+t) + tan^2(p-t)/tan^2(p+t)], with its limits."""
    if n1 == n2:
        return 0.0
    p = math.acos(min(max(cos_p, 0.0), 1.0))
    sin_t = n1 * math.sin(p) / n2
    if sin_t >= 1.0:
        return 1.0
    if p < 1e-7:
        return ((n1 - n2) / (n1 + n2)) ** 2
    t = math.asin(sin_t)
    return 0.5 * (
        math.sin(p - t) ** 2 / math.sin(p + t) ** 2 + math.tan(p - t) ** 2 / math.tan(p + t) ** 2
    )
