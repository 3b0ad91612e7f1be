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
"""

from __future__ import annotations

import numpy as np
from numba import njit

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


@njit(cache=True, error_model="numpy", fastmath=False)
def refracted_cos(cos_i: float, n1: float, n2: float) -> float:
    """Cosine of the refracted direction (Snell), or -1.0 under total internal reflection.

    Parameters
    ----------
    cos_i : float
        Cosine of the incidence angle in the medium of index ``n1`` (0..1).
    n1, n2 : float
        Refractive indices of the incident and the transmitting medium (dimensionless).

    Returns
    -------
    float
        ``cos_t = sqrt(1 - (n1/n2)^2 (1 - cos_i^2))``; -1.0 when the radicand is negative;
        ``cos_i`` itself for ``n1 == n2`` (the formula would lose it near grazing
        incidence: ``1 - (1 - cos_i^2)`` is 0 for ``cos_i`` below about 1e-8).
    """
    if n1 == n2:
        return cos_i
    eta = n1 / n2
    sin2_t = eta * eta * (1.0 - cos_i * cos_i)
    if sin2_t > 1.0:
        return -1.0
    return np.sqrt(1.0 - sin2_t)


@njit(cache=True, error_model="numpy", fastmath=False)
def fresnel_crossing(cos_i: float, n1: float, n2: float) -> tuple[float, float]:
    """Unpolarized reflectance and refracted cosine in one evaluation (kernel helper).

    Parameters
    ----------
    cos_i : float
        Cosine of the incidence angle in the medium of index ``n1`` (0..1).
    n1, n2 : float
        Refractive indices of the incident and the transmitting medium (dimensionless).

    Returns
    -------
    tuple of float
        ``(F, cos_t)``: power reflectance (dimensionless) and cosine of the refracted
        direction; ``(1.0, -1.0)`` under total internal reflection.
    """
    cos_t = refracted_cos(cos_i, n1, n2)
    if cos_t < 0.0:
        return 1.0, -1.0
    r_s, r_p = _amplitudes(cos_i, cos_t, n1, n2)
    return 0.5 * (r_s * r_s + r_p * r_p), cos_t


@njit(cache=True, error_model="numpy", inline="always", fastmath={"contract"})
def fresnel_fraction(cos_i: float, eta: float) -> tuple[float, float, float]:
    """The unpolarized reflectance as a fraction, for a test without division (kernel).

    The stable cosine form divided through by ``n2`` (``eta = n1 / n2``): with
    ``A, B = eta c_1 -+ c_2`` and ``C, D = c_1 -+ eta c_2``, ``r_s = A / B``,
    ``r_p = C / D`` and ``F = (A^2 D^2 + C^2 B^2) / (2 B^2 D^2)``, so that a uniform
    ``xi`` reflects when ``xi * den < num``.

    Parameters
    ----------
    cos_i : float
        Cosine of the incidence angle in the incident medium (0..1).
    eta : float
        Index ratio ``n1 / n2`` of the incident over the transmitting medium
        (dimensionless).

    Returns
    -------
    tuple of float
        ``(num, den, cos_t)`` with ``F = num / den`` and ``den > 0``; ``(1.0, 1.0, -1.0)``
        under total internal reflection, and ``(1.0, 1.0, cos_t)`` in the grazing limit
        where both cosines vanish.
    """
    cos_t = refracted_cos(cos_i, eta, 1.0)  # Snell with n1 / n2 = eta
    if cos_t < 0.0:
        return 1.0, 1.0, -1.0
    a = eta * cos_i - cos_t
    b = eta * cos_i + cos_t
    c = cos_i - eta * cos_t
    d = cos_i + eta * cos_t
    b2 = b * b
    d2 = d * d
    den = 2.0 * b2 * d2
    if den == 0.0:
        return 1.0, 1.0, cos_t
    return a * a * d2 + c * c * b2, den, cos_t


@njit(cache=True, error_model="numpy", fastmath=False)
def _amplitudes(cos_i: float, cos_t: float, n1: float, n2: float) -> tuple[float, float]:
    """Fresnel amplitude ratios ``(r_s, r_p)`` for a transmitted cosine ``cos_t >= 0``;
    0 for matched indices (no interface), also at grazing incidence."""
    if n1 == n2:
        return 0.0, 0.0
    a = n1 * cos_i
    b = n2 * cos_t
    c = n2 * cos_i
    d = n1 * cos_t
    if a + b == 0.0 or c + d == 0.0:  # both cosines vanish: the grazing limit F = 1
        return 1.0, 1.0
    return (a - b) / (a + b), (c - d) / (c + d)


@njit(cache=True, error_model="numpy", fastmath=False)
def fresnel_sp(cos_i: float, n1: float, n2: float) -> tuple[float, float]:
    """s- and p-polarized power reflectances ``(R_s, R_p)`` in the stable cosine form.

    Parameters
    ----------
    cos_i : float
        Cosine of the incidence angle in the medium of index ``n1`` (0..1).
    n1, n2 : float
        Refractive indices (dimensionless, > 0).

    Returns
    -------
    tuple of float
        ``(R_s, R_p)``; both 1 under total internal reflection.
    """
    cos_t = refracted_cos(cos_i, n1, n2)
    if cos_t < 0.0:
        return 1.0, 1.0
    r_s, r_p = _amplitudes(cos_i, cos_t, n1, n2)
    return r_s * r_s, r_p * r_p


@njit(cache=True, error_model="numpy", fastmath=False)
def fresnel_reflectance(cos_i: float, n1: float, n2: float) -> float:
    """Unpolarized power reflectance ``F = (R_s + R_p) / 2`` (dimensionless, 0..1).

    Parameters
    ----------
    cos_i : float
        Cosine of the incidence angle in the medium of index ``n1`` (0..1).
    n1, n2 : float
        Refractive indices of the incident and the transmitting medium (dimensionless).

    Returns
    -------
    float
        Reflectance; 1 under total internal reflection, 0 for ``n1 == n2``.
    """
    if n1 == n2:
        return 0.0
    r_s, r_p = fresnel_sp(cos_i, n1, n2)
    return 0.5 * (r_s + r_p)


@njit(cache=True, error_model="numpy", fastmath=False)
def _reflectance_loop(cos_i, n1, n2, out):
    for k in range(cos_i.size):
        out[k] = fresnel_reflectance(cos_i[k], n1[k], n2[k])


@njit(cache=True, error_model="numpy", fastmath=False)
def _reflectance_sp_loop(cos_i, n1, n2, out_s, out_p):
    for k in range(cos_i.size):
        out_s[k], out_p[k] = fresnel_sp(cos_i[k], n1[k], n2[k])


@njit(cache=True, error_model="numpy", fastmath=False)
def _refracted_cos_loop(cos_i, n1, n2, out):
    for k in range(cos_i.size):
        out[k] = refracted_cos(cos_i[k], n1[k], n2[k])


def _broadcast(cos_i, n1, n2):
    c, a, b = np.broadcast_arrays(
        np.asarray(cos_i, dtype=np.float64),
        np.asarray(n1, dtype=np.float64),
        np.asarray(n2, dtype=np.float64),
    )
    # written as "not inside" so that NaN is rejected too
    if not np.all((c >= 0.0) & (c <= 1.0)):
        raise ValueError("cos_i must lie in [0, 1]")
    if not (np.all((a > 0.0) & (a < np.inf)) and np.all((b > 0.0) & (b < np.inf))):
        raise ValueError("refractive indices n1, n2 must lie in (0, inf)")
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
        When a cosine is outside [0, 1] or an index outside (0, inf).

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
        When a cosine is outside [0, 1] or an index outside (0, inf).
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
        When a cosine is outside [0, 1] or an index outside (0, inf).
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
        When a cosine is outside [0, 1] or an index outside (0, inf).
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
        Refractive indices of the incident and the transmitting medium (dimensionless,
        > 0).

    Returns
    -------
    float
        ``arcsin(n2 / n1)`` in degrees, in (0, 90); 90.0 when ``n1 <= n2`` (no total
        internal reflection).

    Raises
    ------
    ValueError
        When an index is outside (0, inf).
    """
    if not (0.0 < n1 < np.inf and 0.0 < n2 < np.inf):
        raise ValueError("refractive indices n1, n2 must lie in (0, inf)")
    if n1 <= n2:
        return 90.0
    return float(np.degrees(np.arcsin(n2 / n1)))


def conductor_reflectance(cos_i, n1, n2_complex):
    """Unpolarized reflectance of a conductor (complex index ``n + i k``).

    Parameters
    ----------
    cos_i : array_like
        Cosine of the incidence angle in the dielectric of real index ``n1`` (0..1).
    n1 : float
        Real index of the incident medium (dimensionless, > 0).
    n2_complex : complex or array_like of complex
        Complex index ``n + i k`` of the conductor (dimensionless, ``n > 0``;
        ``k >= 0`` absorbs).

    Returns
    -------
    float or numpy.ndarray
        ``(|r_s|^2 + |r_p|^2) / 2`` with the complex cosine form of the Fresnel
        amplitudes; reduces to :func:`reflectance` for ``k = 0`` below the critical angle.
    """
    c1 = np.asarray(cos_i, dtype=np.float64)
    if not np.all((c1 >= 0.0) & (c1 <= 1.0)):
        raise ValueError("cos_i must lie in [0, 1]")
    if not 0.0 < n1 < np.inf:
        raise ValueError("refractive index n1 must lie in (0, inf)")
    n2 = np.asarray(n2_complex, dtype=np.complex128)
    if not np.all(np.isfinite(n2) & (n2.real > 0.0) & (n2.imag >= 0.0)):
        raise ValueError("complex index n2 = n + i k must have n in (0, inf), k in [0, inf)")
    s1_sq = 1.0 - c1 * c1
    c2 = np.sqrt(1.0 - (n1 / n2) ** 2 * s1_sq + 0j)
    r_s = (n1 * c1 - n2 * c2) / (n1 * c1 + n2 * c2)
    r_p = (n2 * c1 - n1 * c2) / (n2 * c1 + n1 * c2)
    out = 0.5 * (np.abs(r_s) ** 2 + np.abs(r_p) ** 2)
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
    mu : float
        Relative index ``n2 / n1`` of the transmitting over the incident medium
        (dimensionless, > 0).

    Returns
    -------
    float or numpy.ndarray
        Unpolarized power reflectance (dimensionless), the shape of ``theta_i``; NaN at
        normal incidence and past the critical angle (``sin p > mu``).
    """
    p = np.asarray(theta_i, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.arcsin(np.sin(p) / mu)
        out = 0.5 * (
            np.sin(p - t) ** 2 / np.sin(p + t) ** 2 + np.tan(p - t) ** 2 / np.tan(p + t) ** 2
        )
    return float(out) if np.ndim(out) == 0 else out
