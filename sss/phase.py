"""Henyey-Greenstein phase function: density and cancellation-free sampling.

.. math::

    p(\\cos T) = \\frac{1 - g^2}{4 \\pi (1 + g^2 - 2 g \\cos T)^{3/2}}

in 1/sr, normalized over the sphere (PHYSICS.md section 4); mean cosine ``g``;
``g = 0`` is isotropic (``1 / (4 pi)``).

Sampling. Inverting the cumulative distribution gives the textbook
``cos T = (1 + g^2 - ((1 - g^2)/(1 - g + 2 g xi))^2) / (2 g)``, which divides by ``g``.
With ``s = 2 xi - 1`` and ``u = 1 + g s`` the square term is ``(1 - g^2)^2 / u^2``; putting
the numerator over ``u^2`` and dividing out the factor ``2 g`` analytically gives

.. math::

    \\cos T = \\frac{s + g (3 + s^2)/2 + g^2 s + g^3 (s^2 - 1)/2}{(1 + g s)^2},

which has no cancellation for small ``|g|`` and reduces to ``s`` (uniform) at ``g = 0``.

That form still cancels where ``1 + g s`` is small, i.e. near the backward pole for
``g -> 1`` (and the forward pole for ``g -> -1``): its numerator at ``s = -1`` is
``-(1 - g)^2``, a sum of O(1) terms, so the error there is ``~ eps / (1 - |g|)^2``
(3e-8 in ``cos T`` at ``g = 0.9999``). :func:`hg_sample` therefore evaluates the same
function through the distances to the poles, which are products with no cancellation.
With ``u = 1 + g s = 1 - g + 2 g xi`` and ``1 -+ s = 2 (1 - xi), 2 xi``, the textbook
formula gives ``1 + cos T = (1 + g)^2 (u^2 - (1 - g)^2) / (2 g u^2)`` and
``u^2 - (1 - g)^2 = (u - 1 + g)(u + 1 - g) = 2 g xi (2 - 2 g (1 - xi))``, so

.. math::

    1 + \\cos T = \\frac{2 (1 + g)^2 \\, \\xi \\, (1 - g (1 - \\xi))}{u^2}, \\qquad
    1 - \\cos T = \\frac{2 (1 - g)^2 (1 - \\xi)(1 + g \\xi)}{u^2},

the second one likewise from ``(1 + g)^2 - u^2 = 2 g (1 - xi)(2 + 2 g xi)``. Neither divides
by ``g``; ``cos T = -1 + (1 + cos T)`` is used for ``xi < 1/2`` and ``1 - (1 - cos T)``
otherwise, which keeps the absolute error of ``cos T`` at a few ulp for every ``g`` in
(-1, 1) and gives ``cos T = 2 xi - 1`` exactly at ``g = 0``, -1 at ``xi = 0`` and 1 at
``xi = 1``.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from .stack import _real_array, _real_in

__all__ = ["hg_density", "hg_sample", "hg_sample_array"]

_INV_4PI = 1.0 / (4.0 * np.pi)

# Allowed ranges of the arguments: the text of the messages and the test, for a float or
# elementwise for an array (False for NaN).
_G = ("(-1, 1)", lambda x: (x > -1.0) & (x < 1.0))
_XI = ("[0, 1]", lambda x: (x >= 0.0) & (x <= 1.0))
_COS_T = ("[-1, 1]", lambda x: (x >= -1.0) & (x <= 1.0))


@njit(cache=True, error_model="numpy", fastmath=False)
def _hg_density(cos_t, g):
    """:func:`hg_density` without the argument checks, for compiled callers (the walk's
    next-event tallies, :mod:`sss.analytic`); ``cos_t`` a float or an array."""
    a = np.abs(g)
    c = cos_t * np.sign(g)
    t = (1.0 - a) * (1.0 - a) + 2.0 * a * (1.0 - c)
    return (1.0 - a) * (1.0 + a) * _INV_4PI / (t * np.sqrt(t))  # t^1.5 without a pow()


def hg_density(cos_t: ArrayLike, g: float) -> float | NDArray[np.float64]:
    """Henyey-Greenstein density in 1/sr.

    Parameters
    ----------
    cos_t : float or array_like
        Cosine of the scattering angle (dimensionless), in [-1, 1].
    g : float
        Asymmetry parameter (mean cosine, dimensionless), in (-1, 1).

    Returns
    -------
    float or numpy.ndarray
        ``(1 - g^2) / (4 pi (1 + g^2 - 2 g cos_t)^(3/2))`` in 1/sr: a float for a number
        ``cos_t`` (or a 0-d array), an array of its shape for an array (or a list).

    Raises
    ------
    ValueError
        When ``g`` is outside (-1, 1) or a ``cos_t`` outside [-1, 1] (NaN included), or
        either is not a number (a string, a bool, a list for ``g``), naming it.

    Notes
    -----
    Evaluated without cancellation: with ``a = |g|`` and ``c = cos_t`` turned toward the
    peak (``c`` for ``g >= 0``, ``-c`` for ``g < 0``), ``1 + g^2 - 2 g cos_t =
    (1 - a)^2 + 2 a (1 - c)`` (both terms >= 0, and ``1 - c`` is exact near the peak) and
    ``1 - g^2 = (1 - a)(1 + a)``. The textbook form loses ``1e-16 / (1 - |g|)^2`` of its
    value at the peak (1e-10 at ``|g| = 0.999``) and gives inf for ``|g|`` within an ulp
    of 1, where this one stays finite.
    """
    gg = _real_in("g", g, *_G)
    if isinstance(cos_t, (np.ndarray, list, tuple)):
        return _hg_density(_real_array("cos_t", cos_t, *_COS_T), gg)
    return float(_hg_density(_real_in("cos_t", cos_t, *_COS_T), gg))


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _hg_sample(xi: float, g: float) -> float:
    """:func:`hg_sample` without the argument checks, for compiled callers (the walk's
    :func:`sss.kernel.scatter`)."""
    # u = 1 + g s with s = 2 xi - 1 (see the module docstring). For xi >= 1/2 the same
    # expressions are evaluated with (g, xi) -> (-g, 1 - xi) and the sign of the result
    # flipped, which is the second form of the docstring; the choice is made on the
    # inputs only, so the evaluation has no data-dependent branch. Each sum is grouped
    # so that its terms have the same sign for the g that makes it small.
    lower = xi < 0.5
    h = g if lower else -g
    t = xi if lower else 1.0 - xi  # 1 - xi is exact for xi >= 1/2
    u = (1.0 - h) + 2.0 * h * t
    a = (1.0 - h) + h * t
    q = 2.0 * (1.0 + h) * (1.0 + h) * t * a / (u * u)  # distance of cos T to the pole
    c = q - 1.0 if lower else 1.0 - q
    return min(1.0, max(-1.0, c))


def hg_sample(xi: float, g: float) -> float:
    """Cosine of a Henyey-Greenstein scattering angle from a uniform number ``xi``.

    Parameters
    ----------
    xi : float
        Uniform random number in [0, 1].
    g : float
        Asymmetry parameter (mean cosine, dimensionless), in (-1, 1).

    Returns
    -------
    float
        ``cos T`` in [-1, 1], distributed with density :func:`hg_density`.

    Raises
    ------
    ValueError
        When ``xi`` is outside [0, 1] or ``g`` outside (-1, 1) (NaN included), or either
        is not a number (arrays go to :func:`hg_sample_array`), naming it.
    """
    return _hg_sample(_real_in("xi", xi, *_XI), _real_in("g", g, *_G))


@njit(cache=True, error_model="numpy", fastmath=False)
def _sample_loop(xi, g, out):
    for k in range(xi.size):
        out[k] = _hg_sample(xi[k], g)


def hg_sample_array(xi: ArrayLike, g: float) -> NDArray[np.float64]:
    """Vectorized :func:`hg_sample` over an array of uniform numbers.

    Parameters
    ----------
    xi : array_like
        Uniform random numbers in [0, 1].
    g : float
        Asymmetry parameter in (-1, 1).

    Returns
    -------
    numpy.ndarray
        ``cos T`` in [-1, 1], the shape of ``xi``.

    Raises
    ------
    ValueError
        When a ``xi`` is outside [0, 1] (or NaN) or ``g`` outside (-1, 1), naming it.
    """
    gg = _real_in("g", g, *_G)
    x = _real_array("xi", xi, *_XI)
    out = np.empty(x.size)
    _sample_loop(x.ravel(), gg, out)
    return out.reshape(x.shape)
