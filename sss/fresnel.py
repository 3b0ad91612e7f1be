"""Fresnel reflection and Snell refraction at a planar interface.

Every Fresnel and Snell evaluation in sss (the random-walk kernel, the analytic
single-scattering module, the HDF5 boundary terms and the plots) goes through the
functions of this module.

Conventions
-----------
``cos_i`` is the cosine of the angle between the incident propagation direction and
the interface normal, taken in the medium of index ``n1`` (so ``0 <= cos_i <= 1``);
the light crosses into the medium of index ``n2``.

The stable cosine form (PHYSICS.md section 3) is

.. math::

    r_s = \\frac{n_1 c_1 - n_2 c_2}{n_1 c_1 + n_2 c_2}, \\qquad
    r_p = \\frac{n_2 c_1 - n_1 c_2}{n_2 c_1 + n_1 c_2}, \\qquad
    F = \\tfrac12 (r_s^2 + r_p^2),

with :math:`c_2 = \\sqrt{1 - (n_1/n_2)^2 (1 - c_1^2)}` (Snell). Past the critical angle
the radicand is negative and :math:`F = 1` (total internal reflection). The form has no
0/0 points: at normal incidence it gives :math:`((n_1-n_2)/(n_1+n_2))^2`, at grazing
incidence 1, and 0 for matched indices. The power transmittance is :math:`1 - F`.

The scalar functions (:func:`refracted_cos`, :func:`fresnel_crossing`,
:func:`fresnel_fraction`, :func:`fresnel_sp`, :func:`fresnel_reflectance`) check their
arguments and run a compiled twin of the same name with a leading underscore; compiled
code (the walk, :mod:`sss.analytic`) calls the twins, which do not check. Index ratios
anywhere in the float range give finite results: at normal incidence the square of a ratio
beyond about 1e154 (and in :func:`fresnel_fraction` the fourth power of one beyond about
1e77) overflows, and the functions take the limits there instead of returning NaN.
"""

from __future__ import annotations

import sys

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from .stack import _numbers, _real_array, _real_in

__all__ = [
    "fresnel_sp",
    "fresnel_crossing",
    "fresnel_fraction",
    "fresnel_reflectance",
    "refracted_cos",
    "reflectance",
    "reflectance_sp",
    "transmittance",
    "refracted_cosine",
    "critical_angle",
    "conductor_reflectance",
    "seed_fresnel",
]

# Allowed ranges of the arguments: the text of the messages and the test, for a float or
# elementwise for an array (False for NaN).
_COS_I = ("[0, 1]", lambda x: (x >= 0.0) & (x <= 1.0))
_INDEX = ("(0, inf)", lambda x: (x > 0.0) & (x < np.inf))
_THETA_I = ("[0, pi/2]", lambda x: (x >= 0.0) & (x <= 0.5 * np.pi))

#: Half the largest float: indices up to it keep the sums ``n1 c_1 + n2 c_2`` of
#: :func:`_amplitudes` finite.
_HALF_MAX = 0.5 * sys.float_info.max

#: Smallest denominator ``2 B^2 D^2`` of :func:`fresnel_fraction` taken as it is (2**22
#: times the smallest normal float): above it neither square has lost digits to underflow.
_DEN_MIN = 2.0**-1000


def _scalars(cos_i, n1, n2) -> tuple[float, float, float]:
    """The arguments of a scalar function as floats: ``cos_i`` in [0, 1], ``n1`` and
    ``n2`` in (0, inf); ValueError naming the first one that is not."""
    return (
        _real_in("cos_i", cos_i, *_COS_I),
        _real_in("n1", n1, *_INDEX),
        _real_in("n2", n2, *_INDEX),
    )


@njit(cache=True, error_model="numpy", fastmath=False)
def _refracted_cos(cos_i: float, n1: float, n2: float) -> float:
    """:func:`refracted_cos` without the argument checks, for compiled callers."""
    if n1 == n2:
        return cos_i
    sin2_i = 1.0 - cos_i * cos_i
    if sin2_i == 0.0:  # normal incidence, any ratio (eta * eta is inf past 1e154, inf * 0 NaN)
        return 1.0
    eta = n1 / n2
    sin2_t = eta * eta * sin2_i
    if sin2_t > 1.0:
        return -1.0
    return np.sqrt(1.0 - sin2_t)


def refracted_cos(cos_i: float, n1: float, n2: float) -> float:
    """Cosine of the refracted direction (Snell), or -1.0 under total internal reflection.

    Parameters
    ----------
    cos_i : float
        Cosine of the incidence angle in the medium of index ``n1``, in [0, 1].
    n1, n2 : float
        Refractive indices of the incident and the transmitting medium (dimensionless),
        in (0, inf).

    Returns
    -------
    float
        ``cos_t = sqrt(1 - (n1/n2)^2 (1 - cos_i^2))``; -1.0 when the radicand is negative;
        ``cos_i`` itself for ``n1 == n2`` (the formula would lose it near grazing
        incidence: ``1 - (1 - cos_i^2)`` is 0 for ``cos_i`` below about 1e-8); 1.0 at
        normal incidence for every ratio.

    Raises
    ------
    ValueError
        When an argument is outside its range (NaN included) or not a number, naming it.
        For arrays use :func:`refracted_cosine`.
    """
    return _refracted_cos(*_scalars(cos_i, n1, n2))


@njit(cache=True, error_model="numpy", fastmath=False)
def _fresnel_crossing(cos_i: float, n1: float, n2: float) -> tuple[float, float]:
    """:func:`fresnel_crossing` without the argument checks, for compiled callers."""
    cos_t = _refracted_cos(cos_i, n1, n2)
    if cos_t < 0.0:
        return 1.0, -1.0
    r_s, r_p = _amplitudes(cos_i, cos_t, n1, n2)
    return 0.5 * (r_s * r_s + r_p * r_p), cos_t


def fresnel_crossing(cos_i: float, n1: float, n2: float) -> tuple[float, float]:
    """Unpolarized reflectance and refracted cosine in one evaluation (kernel helper).

    Parameters
    ----------
    cos_i : float
        Cosine of the incidence angle in the medium of index ``n1``, in [0, 1].
    n1, n2 : float
        Refractive indices of the incident and the transmitting medium (dimensionless),
        in (0, inf).

    Returns
    -------
    tuple of float
        ``(F, cos_t)``: power reflectance (dimensionless) and cosine of the refracted
        direction; ``(1.0, -1.0)`` under total internal reflection.

    Raises
    ------
    ValueError
        When an argument is outside its range (NaN included) or not a number, naming it.
    """
    return _fresnel_crossing(*_scalars(cos_i, n1, n2))


@njit(cache=True, error_model="numpy", inline="always", fastmath={"contract"})
def _fresnel_fraction(cos_i: float, eta: float) -> tuple[float, float, float]:
    """:func:`fresnel_fraction` without the argument checks, for compiled callers (the
    walk, where it is inlined)."""
    cos_t = _refracted_cos(cos_i, eta, 1.0)  # Snell with n1 / n2 = eta
    if cos_t < 0.0:
        return 1.0, 1.0, -1.0
    a = eta * cos_i - cos_t
    b = eta * cos_i + cos_t
    c = cos_i - eta * cos_t
    d = cos_i + eta * cos_t
    b2 = b * b
    d2 = d * d
    den = 2.0 * b2 * d2
    if not _DEN_MIN <= den < np.inf:  # the squares left the float range
        f, _ = _fresnel_crossing(cos_i, eta, 1.0)
        return f, 1.0, cos_t
    return a * a * d2 + c * c * b2, den, cos_t


def fresnel_fraction(cos_i: float, eta: float) -> tuple[float, float, float]:
    """The unpolarized reflectance as a fraction, for a test without division (kernel).

    The stable cosine form divided through by ``n2`` (``eta = n1 / n2``): with
    ``A, B = eta c_1 -+ c_2`` and ``C, D = c_1 -+ eta c_2``, ``r_s = A / B``,
    ``r_p = C / D`` and ``F = (A^2 D^2 + C^2 B^2) / (2 B^2 D^2)``, so that a uniform
    ``xi`` reflects when ``xi * den < num``.

    Parameters
    ----------
    cos_i : float
        Cosine of the incidence angle in the incident medium, in [0, 1].
    eta : float
        Index ratio ``n1 / n2`` of the incident over the transmitting medium
        (dimensionless), in (0, inf).

    Returns
    -------
    tuple of float
        ``(num, den, cos_t)`` with ``F = num / den`` and ``den > 0``; ``(1.0, 1.0, -1.0)``
        under total internal reflection. Where the squares leave the float range (``den``
        past the largest float, for ratios beyond about 1e77, or below ``2**-1000``, for
        ``B D`` below about 1e-151: tiny cosines, as for matched indices at grazing
        incidence), ``(F, 1.0, cos_t)`` with ``F`` from :func:`fresnel_crossing`, whose
        terms stay in range.

    Raises
    ------
    ValueError
        When an argument is outside its range (NaN included) or not a number, naming it.
    """
    return _fresnel_fraction(_real_in("cos_i", cos_i, *_COS_I), _real_in("eta", eta, *_INDEX))


@njit(cache=True, error_model="numpy", fastmath=False)
def _amplitudes(cos_i: float, cos_t: float, n1: float, n2: float) -> tuple[float, float]:
    """Fresnel amplitude ratios ``(r_s, r_p)`` for a transmitted cosine ``cos_t >= 0``;
    0 for matched indices (no interface), also at grazing incidence."""
    if n1 == n2:
        return 0.0, 0.0
    if n1 > _HALF_MAX or n2 > _HALF_MAX:  # a + b could overflow; r_s, r_p need n1 / n2 only
        n1 *= 0.5
        n2 *= 0.5
    a = n1 * cos_i
    b = n2 * cos_t
    c = n2 * cos_i
    d = n1 * cos_t
    if a + b == 0.0 or c + d == 0.0:  # both cosines vanish: the grazing limit F = 1
        return 1.0, 1.0
    return (a - b) / (a + b), (c - d) / (c + d)


@njit(cache=True, error_model="numpy", fastmath=False)
def _fresnel_sp(cos_i: float, n1: float, n2: float) -> tuple[float, float]:
    """:func:`fresnel_sp` without the argument checks, for compiled callers."""
    cos_t = _refracted_cos(cos_i, n1, n2)
    if cos_t < 0.0:
        return 1.0, 1.0
    r_s, r_p = _amplitudes(cos_i, cos_t, n1, n2)
    return r_s * r_s, r_p * r_p


def fresnel_sp(cos_i: float, n1: float, n2: float) -> tuple[float, float]:
    """s- and p-polarized power reflectances ``(R_s, R_p)`` in the stable cosine form.

    Parameters
    ----------
    cos_i : float
        Cosine of the incidence angle in the medium of index ``n1``, in [0, 1].
    n1, n2 : float
        Refractive indices (dimensionless), in (0, inf).

    Returns
    -------
    tuple of float
        ``(R_s, R_p)``; both 1 under total internal reflection.

    Raises
    ------
    ValueError
        When an argument is outside its range (NaN included) or not a number, naming it.
        For arrays use :func:`reflectance_sp`.
    """
    return _fresnel_sp(*_scalars(cos_i, n1, n2))


@njit(cache=True, error_model="numpy", fastmath=False)
def _fresnel_reflectance(cos_i: float, n1: float, n2: float) -> float:
    """:func:`fresnel_reflectance` without the argument checks, for compiled callers."""
    if n1 == n2:
        return 0.0
    r_s, r_p = _fresnel_sp(cos_i, n1, n2)
    return 0.5 * (r_s + r_p)


def fresnel_reflectance(cos_i: float, n1: float, n2: float) -> float:
    """Unpolarized power reflectance ``F = (R_s + R_p) / 2`` (dimensionless, 0..1).

    Parameters
    ----------
    cos_i : float
        Cosine of the incidence angle in the medium of index ``n1``, in [0, 1].
    n1, n2 : float
        Refractive indices of the incident and the transmitting medium (dimensionless),
        in (0, inf).

    Returns
    -------
    float
        Reflectance; 1 under total internal reflection, 0 for ``n1 == n2``.

    Raises
    ------
    ValueError
        When an argument is outside its range (NaN included) or not a number, naming it.
        For arrays use :func:`reflectance`.
    """
    return _fresnel_reflectance(*_scalars(cos_i, n1, n2))


@njit(cache=True, error_model="numpy", fastmath=False)
def _reflectance_loop(cos_i, n1, n2, out):
    for k in range(cos_i.size):
        out[k] = _fresnel_reflectance(cos_i[k], n1[k], n2[k])


@njit(cache=True, error_model="numpy", fastmath=False)
def _reflectance_sp_loop(cos_i, n1, n2, out_s, out_p):
    for k in range(cos_i.size):
        out_s[k], out_p[k] = _fresnel_sp(cos_i[k], n1[k], n2[k])


@njit(cache=True, error_model="numpy", fastmath=False)
def _refracted_cos_loop(cos_i, n1, n2, out):
    for k in range(cos_i.size):
        out[k] = _refracted_cos(cos_i[k], n1[k], n2[k])


def _broadcast(cos_i, n1, n2):
    c, a, b = np.broadcast_arrays(
        _real_array("cos_i", cos_i, *_COS_I),
        _real_array("n1", n1, *_INDEX),
        _real_array("n2", n2, *_INDEX),
    )
    shape = c.shape
    return c.ravel().copy(), a.ravel().copy(), b.ravel().copy(), shape


def _shaped(out: np.ndarray, shape: tuple[int, ...]):
    return float(out[0]) if shape == () else out.reshape(shape)


def reflectance(cos_i, n1, n2):
    """Unpolarized Fresnel reflectance for array arguments (broadcast).

    Parameters
    ----------
    cos_i : array_like
        Cosine of the incidence angle in medium ``n1`` (0..1).
    n1, n2 : array_like
        Refractive indices of the incident and transmitting media (dimensionless, > 0).

    Returns
    -------
    float or numpy.ndarray
        Power reflectance (dimensionless), the broadcast shape of the inputs.

    Raises
    ------
    ValueError
        When a cosine is outside [0, 1] or an index outside (0, inf) (NaN included), or
        an argument is not an array of numbers, naming it and the first value outside.

    Examples
    --------
    >>> round(reflectance(1.0, 1.0, 1.5), 6)
    0.04
    """
    c, a, b, shape = _broadcast(cos_i, n1, n2)
    out = np.empty(c.size)
    _reflectance_loop(c, a, b, out)
    return _shaped(out, shape)


def reflectance_sp(cos_i, n1, n2):
    """s- and p-polarized Fresnel reflectances for array arguments (broadcast).

    Parameters
    ----------
    cos_i : array_like
        Cosine of the incidence angle in medium ``n1`` (0..1).
    n1, n2 : array_like
        Refractive indices of the incident and transmitting media (dimensionless, > 0).

    Returns
    -------
    tuple
        ``(R_s, R_p)``, each of the broadcast shape (dimensionless); both 1 under total
        internal reflection.

    Raises
    ------
    ValueError
        When a cosine is outside [0, 1] or an index outside (0, inf) (NaN included), or
        an argument is not an array of numbers, naming it and the first value outside.
    """
    c, a, b, shape = _broadcast(cos_i, n1, n2)
    out_s = np.empty(c.size)
    out_p = np.empty(c.size)
    _reflectance_sp_loop(c, a, b, out_s, out_p)
    return _shaped(out_s, shape), _shaped(out_p, shape)


def transmittance(cos_i, n1, n2):
    """Fresnel power transmittance ``1 - F`` for array arguments (dimensionless).

    Parameters
    ----------
    cos_i : array_like
        Cosine of the incidence angle in medium ``n1`` (0..1).
    n1, n2 : array_like
        Refractive indices of the incident and transmitting media (dimensionless, > 0).

    Returns
    -------
    float or numpy.ndarray
        ``1 - reflectance(cos_i, n1, n2)``, of the broadcast shape; 0 under total
        internal reflection.

    Raises
    ------
    ValueError
        When a cosine is outside [0, 1] or an index outside (0, inf) (NaN included), or
        an argument is not an array of numbers, naming it and the first value outside.
    """
    r = reflectance(cos_i, n1, n2)
    return 1.0 - r


def refracted_cosine(cos_i, n1, n2):
    """Cosine of the refracted direction for array arguments; NaN-free, -1 under TIR.

    Parameters
    ----------
    cos_i : array_like
        Cosine of the incidence angle in medium ``n1`` (0..1).
    n1, n2 : array_like
        Refractive indices of the incident and transmitting media (dimensionless, > 0).

    Returns
    -------
    float or numpy.ndarray
        ``cos_t`` (0..1) of the broadcast shape; -1 under total internal reflection.

    Raises
    ------
    ValueError
        When a cosine is outside [0, 1] or an index outside (0, inf) (NaN included), or
        an argument is not an array of numbers, naming it and the first value outside.
    """
    c, a, b, shape = _broadcast(cos_i, n1, n2)
    out = np.empty(c.size)
    _refracted_cos_loop(c, a, b, out)
    return _shaped(out, shape)


def critical_angle(n1: float, n2: float) -> float:
    """Critical angle in degrees for light going from index ``n1`` into ``n2``.

    Parameters
    ----------
    n1, n2 : float
        Refractive indices of the incident and the transmitting medium (dimensionless),
        in (0, inf).

    Returns
    -------
    float
        ``arcsin(n2 / n1)`` in degrees, in [0, 90) (0 where ``n2 / n1`` underflows); 90.0
        when ``n1 <= n2`` (no total internal reflection).

    Raises
    ------
    ValueError
        When an index is outside (0, inf) (NaN included) or not a number, naming it.
    """
    n1 = _real_in("n1", n1, *_INDEX)
    n2 = _real_in("n2", n2, *_INDEX)
    if n1 <= n2:
        return 90.0
    return float(np.degrees(np.arcsin(n2 / n1)))


def _complex_index(value) -> NDArray[np.complex128]:
    """``value`` as a complex128 array of indices ``n + i k`` with ``n`` in (0, inf) and
    ``k`` in [0, inf); ValueError naming the first one outside, or a value that is not
    (an array of) numbers."""
    allowed = "n in (0, inf), k in [0, inf)"
    arr = _numbers(value, "iufc")
    if arr is None:
        raise ValueError(
            f"complex index n2 = n + i k must be a number or an array of numbers with "
            f"{allowed}, got {value!r}"
        )
    n2 = arr.astype(np.complex128)
    bad = n2[~(np.isfinite(n2) & (n2.real > 0.0) & (n2.imag >= 0.0))]
    if bad.size:
        raise ValueError(f"complex index n2 = n + i k must have {allowed}, got {complex(bad[0])!r}")
    return n2


def conductor_reflectance(
    cos_i: ArrayLike, n1: float, n2_complex: complex | ArrayLike
) -> float | NDArray[np.float64]:
    """Unpolarized reflectance of a conductor (complex index ``n + i k``).

    Parameters
    ----------
    cos_i : array_like
        Cosine of the incidence angle in the dielectric of real index ``n1``, in [0, 1].
    n1 : float
        Real index of the incident medium (dimensionless), in (0, inf).
    n2_complex : complex or array_like of complex
        Complex index ``n + i k`` of the conductor (dimensionless, ``n`` in (0, inf),
        ``k`` in [0, inf): ``k > 0`` absorbs).

    Returns
    -------
    float or numpy.ndarray
        ``(|r_s|^2 + |r_p|^2) / 2`` with the complex cosine form of the Fresnel
        amplitudes, of the broadcast shape; reduces to :func:`reflectance` for ``k = 0``
        below the critical angle, and is 0 for ``n2 == n1`` (no interface). Evaluated
        with the relative index ``m = n2 / n1`` (exact for ``n1 = 1``); where
        ``(n1 / n2)^2`` overflows (``|m|`` below about 1e-154, off normal incidence) or
        ``m`` does, it is their limit 1 (a perfect mirror), not NaN.

    Raises
    ------
    ValueError
        When a cosine is outside [0, 1], ``n1`` outside (0, inf) or an ``n2`` outside its
        range (NaN included), or an argument is not (an array of) numbers, naming it.
    """
    c1 = _real_array("cos_i", cos_i, *_COS_I)
    n1 = _real_in("n1", n1, *_INDEX)
    n2 = _complex_index(n2_complex)
    s1_sq = 1.0 - c1 * c1
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        m = n2 / n1  # inf for ratios beyond the float range
        q = (1.0 / m) ** 2 * s1_sq  # (n1 / n2)^2 sin^2: inf for |m| below about 1e-154
        q = np.where(s1_sq == 0.0, 0.0, q)  # normal incidence: c2 = 1 (not inf * 0)
        c2 = np.sqrt(1.0 - q + 0j)
        r_s = (c1 - m * c2) / (c1 + m * c2)
        r_p = (m * c1 - c2) / (m * c1 + c2)
        f = 0.5 * (np.abs(r_s) ** 2 + np.abs(r_p) ** 2)
    # where m or q left the float range, the limit |m| -> inf or 0: |r_s| = |r_p| = 1
    out = np.where(m == 1.0, 0.0, np.where(np.isfinite(m) & np.isfinite(q), f, 1.0))
    return float(out) if np.ndim(out) == 0 else out


def seed_fresnel(theta_i, mu):
    """Takes ``theta_i`` in RADIANS (unlike the rest of sss): the notes' Fresnel formula.

    The lecture notes' formula, kept as a reference:
    ``F = 1/2 [sin^2(p - t)/sin^2(p + t) + tan^2(p - t)/tan^2(p + t)]`` with ``p`` the
    incidence angle (radians) and ``sin t = sin p / mu``. It is 0/0 at normal incidence
    (limit ``((mu - 1)/(mu + 1))^2``, also for ``mu = 1``); this function evaluates it
    literally and returns NaN there. Use :func:`reflectance` instead.

    Parameters
    ----------
    theta_i : float or array_like
        Incidence angle ``p`` in **radians** (not degrees), in [0, pi/2].
    mu : float or array_like
        Relative index ``n2 / n1`` of the transmitting over the incident medium
        (dimensionless), in (0, inf).

    Returns
    -------
    float or numpy.ndarray
        Unpolarized power reflectance (dimensionless), the broadcast shape of ``theta_i``
        and ``mu``; NaN at normal incidence and past the critical angle (``sin p > mu``).

    Raises
    ------
    ValueError
        When an angle is outside [0, pi/2] or ``mu`` outside (0, inf) (NaN included), or
        either is not (an array of) numbers, naming it.
    """
    p = _real_array("theta_i", theta_i, *_THETA_I)
    mu = _real_array("mu", mu, *_INDEX)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.arcsin(np.sin(p) / mu)
        out = 0.5 * (
            np.sin(p - t) ** 2 / np.sin(p + t) ** 2 + np.tan(p - t) ** 2 / np.tan(p + t) ** 2
        )
    return float(out) if np.ndim(out) == 0 else out
