r"""Surface reflection models of the lecture notes as vectorized BRDFs.

The lecture notes on local reflection models the project started from list a perfectly
diffuse surface, the empirical Phong specular lobe
and the physically based microfacet specular term of Cook and Torrance. This module
writes each of them as a BRDF ``f(theta_i, theta_o, phi, **params)`` in 1/sr, the
quantity that the Monte Carlo tables of sss estimate (PHYSICS.md section 2), so that a
table can be fitted by, or compared with, a cheap closed form.

Geometry (PHYSICS.md section 1)
-------------------------------
Angles are in degrees and broadcast like numpy arrays; scalar angles give a float. The
normal is :math:`N = (0, 0, 1)`; the light direction :math:`L` (toward the light) and the
viewer direction :math:`V` both point away from the surface,

.. math::

    L = (\sin\theta_i, 0, \cos\theta_i), \qquad
    V = (\sin\theta_o \cos\phi, \sin\theta_o \sin\phi, \cos\theta_o),

with the relative azimuth :math:`\phi = \phi_o - \phi_i`: :math:`\phi = 0` puts the
viewer on the light's side, :math:`\phi = 180` on the mirror side. The derived cosines are

.. math::

    L \cdot V &= \sin\theta_i \sin\theta_o \cos\phi + \cos\theta_i \cos\theta_o, \\
    R \cdot V &= \cos\theta_i \cos\theta_o - \sin\theta_i \sin\theta_o \cos\phi, \\
    N \cdot H &= \frac{\cos\theta_i + \cos\theta_o}{\sqrt{2 (1 + L \cdot V)}}, \qquad
    V \cdot H = L \cdot H = \sqrt{(1 + L \cdot V) / 2},

where :math:`R = 2 (N \cdot L) N - L = (-\sin\theta_i, 0, \cos\theta_i)` is the mirror
direction of the light and :math:`H = (L + V) / |L + V|` the half vector. Every model
depends on :math:`\phi` only through :math:`\cos\phi` (isotropic surfaces).

The code does not form these dot products directly: near the mirror direction
:math:`R \cdot V` and :math:`N \cdot H` round to 1 for offsets below about 1e-8 rad, wider
than a sharp lobe. It computes :math:`1 - R \cdot V = |R - V|^2/2`,
:math:`\tan^2\alpha_h = |(L + V)_{xy}|^2 / (\cos\theta_i + \cos\theta_o)^2`
(:math:`\alpha_h` the angle between :math:`N` and :math:`H`) and :math:`|L + V|^2` as sums
of non-negative terms in the sines and cosines of the polar angles, the tangent of half
their difference and :math:`1 + \cos\phi` (:class:`_Geometry`), each of these from
tangents of half angles in degrees (exactly 0 at 0 and 90 deg), all to full relative
precision (and :math:`R \cdot V` itself from them where it is below 1/2), and evaluates
the lobes (:math:`(R \cdot V)^n`, :math:`(N \cdot H)^n`, Beckmann's exponential) in log
space. So the models stay exact to rounding for any exponent ``n`` and roughness ``m`` in
their ranges, at and next to the mirror direction and at grazing angles. Quantities that
depend on fewer angles than the result are computed at their own shape: on a grid of
angles (as in :mod:`sss.fit`) the trigonometric functions run on the axes and the
:math:`(\theta_i, \theta_o)` plane only.

Units and normalization
-----------------------
The BRDF is :math:`f_r = dL_o / (L_i \cos\theta_i\, d\omega_i)` in 1/sr; a white
Lambertian surface has :math:`f_r = 1/\pi`. The directional albedo
:math:`\rho(\theta_i) = \int f_r \cos\theta_o\, d\omega_o` (:func:`directional_albedo`)
is the fraction of the light incident from :math:`\theta_i` that the surface reflects;
energy conservation is :math:`\rho(\theta_i) \le 1` for every :math:`\theta_i`.

Every Fresnel factor comes from :func:`sss.fresnel.reflectance` (dielectrics) or
:func:`sss.fresnel.conductor_reflectance` (conductors), with the ambient index 1.

Contents
--------
- :func:`lambert`, :func:`phong`, :func:`blinn_phong`, :func:`cook_torrance`: the BRDFs.
- :func:`microfacet_distribution`, :func:`gaussian_norm`, :func:`shadowing_masking`: the
  D and G factors of the microfacet model.
- :func:`directional_albedo`: the hemispherical integral of ``f cos(theta_o)``.
- :class:`ModelSpec`, :data:`MODELS`: parameter names, bounds and initial guesses for
  fitting.
"""

from __future__ import annotations

import functools
import math
import reprlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.polynomial.legendre import leggauss
from numpy.typing import ArrayLike, NDArray

from .checks import check_int
from .fresnel import conductor_reflectance, reflectance
from .stack import _numbers, _real

__all__ = [
    "lambert",
    "phong",
    "blinn_phong",
    "cook_torrance",
    "cook_torrance_mixture",
    "microfacet_distribution",
    "gaussian_norm",
    "shadowing_masking",
    "directional_albedo",
    "ModelSpec",
    "MODELS",
    "DISTRIBUTIONS",
]

#: The microfacet distributions :func:`cook_torrance` accepts.
DISTRIBUTIONS = ("beckmann", "gaussian")

#: A BRDF ``f(theta_i, theta_o, phi, **params)`` of angles in degrees, in 1/sr.
BRDF = Callable[..., ArrayLike]

_INV_PI = 1.0 / np.pi


# --------------------------------------------------------------------------------------
# Argument checks
# --------------------------------------------------------------------------------------

#: Allowed roughness range, round bounds with a margin: the peak of D, ``1/(pi m^2)`` for
#: small m (a delta as m -> 0, no finite limit), times the ``1/cos`` factors of
#: Cook-Torrance near grazing incidence (up to about 1e32) leaves the float range below
#: m of about 1e-139 (D alone below 4e-155); the Beckmann peak ``4 m^2 / (pi e^2)`` (near
#: grazing facets) does so above about 1e139. The Gaussian D tends to ``1/pi`` for large
#: m: no upper bound.
_M_MIN = 1e-100
_M_MAX_BECKMANN = 1e100

#: Bound of the indices of :func:`cook_torrance`: ``n_ior`` in [1/_INDEX_MAX, _INDEX_MAX],
#: ``k_complex`` in [0, _INDEX_MAX]. Beyond, the squared index ratio (``1/n_ior^2`` below
#: about 1e-154) or ``|n + i k|^2`` of the Fresnel factor overflows: NaN.
_INDEX_MAX = 1e100

#: Largest classic (per-cos(theta_i)) ``k_s``: ``k_s / cos(theta_i)`` stays finite for every
#: float ``theta_i < 90`` degrees (``cos(theta_i) >= 2.5e-16``, the sine of one float step
#: below 90 degrees, in radians).
_KS_MAX = 1e290

#: Largest Gauss-Legendre rule of :func:`directional_albedo` (its nodes cost O(n^3); a
#: sharper integrand takes ``levels``), and the most graded levels: beyond about 26 the
#: panels near the mirror azimuth (180 degrees) are narrower than the float spacing there.
_N_QUAD_MAX = 1000
_LEVELS_MAX = 30


def _float_array(name: str, value: ArrayLike, allowed: str) -> NDArray[np.float64]:
    """``value`` as a float array: a real number or an array of them (an integer or float
    dtype); ValueError naming ``name`` for strings, bools, complex numbers, None, ragged
    nesting or integers beyond the float range (``np.asarray(..., float)`` read ``"10"``
    as 10 and ``True`` as 1)."""
    arr = _numbers(value, "iuf")
    if arr is None:
        raise ValueError(
            f"{name} must be real numbers in the allowed range {allowed}, got {reprlib.repr(value)}"
        )
    return np.asarray(arr, dtype=np.float64)


def _check_theta(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """Polar angles in degrees as a float array; ValueError outside [0, 90] (and NaN)."""
    x = _float_array(name, value, "[0, 90] degrees")
    bad = ~((x >= 0.0) & (x <= 90.0))
    if np.any(bad):
        raise ValueError(
            f"{name} must lie in the allowed range [0, 90] degrees, got {x[bad].ravel()[0]!r}"
        )
    return x


def _check_phi(value: ArrayLike) -> NDArray[np.float64]:
    """Relative azimuths in degrees as a float array; ValueError if not finite."""
    x = _float_array("phi", value, "(-inf, inf) degrees")
    if not np.all(np.isfinite(x)):
        raise ValueError("phi must be finite: allowed range (-inf, inf) degrees")
    return x


def _check_range(
    name: str,
    value: float,
    lo: float,
    hi: float,
    lo_open: bool = False,
    hi_open: bool = False,
    why: str = "",
) -> float:
    """A scalar parameter as a float; ValueError naming it and its range when outside.

    The number check is :func:`sss.stack._real` (the one of the layer parameters): a
    real number, not a bool, a string or NaN; an int beyond the float range is named by
    its size. ``why`` is appended to the message (for example the option the range
    depends on).
    """
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    allowed = f"{left}{lo:g}, {hi:g}{right}{why}"
    x = _real("", name, value, allowed)
    above = x > lo if lo_open else x >= lo
    below = x < hi if hi_open else x <= hi
    if not (above and below):
        raise ValueError(f"{name} = {x!r} outside allowed range {allowed}")
    return x


def _check_roughness(m: float, distribution: str) -> float:
    """The distribution name and the roughness ``m`` in its range for that distribution."""
    if distribution not in DISTRIBUTIONS:
        raise ValueError(f"distribution = {distribution!r} not one of {DISTRIBUTIONS}")
    if distribution == "beckmann":
        return _check_range("m", m, _M_MIN, _M_MAX_BECKMANN, why=" for distribution='beckmann'")
    return _check_range("m", m, _M_MIN, np.inf, hi_open=True, why=" for distribution='gaussian'")


def _shaped(x: NDArray[np.float64]) -> float | NDArray[np.float64]:
    """A float for a 0-d result, otherwise the array (as :mod:`sss.fresnel` does)."""
    return float(x) if x.ndim == 0 else x


# --------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------


_RAD = np.pi / 180.0


def _sin_cos_deg(theta: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """sin and cos of angles in [0, 90] degrees, each to full relative precision.

    From the tangents of half the angle and of half its complement, ``t = tan(theta/2)``
    and ``u = tan((90 - theta)/2)``, both in [0, 1]: ``sin = 2t/(1 + t^2)`` and
    ``cos = 2u/(1 + u^2)``, exactly 0 at 0 and at 90 degrees (about 2 ulp; ``90 - theta``
    is exact above 45 degrees, where the cosine is small). ``np.cos(np.radians(theta))``
    loses the relative precision near 90 (``np.cos(pi/2)`` is 6e-17). Tangents, not sines:
    numpy's vectorized tan is several times faster than its sin (6x measured with AVX-512).
    """
    t = np.tan(theta * (0.5 * _RAD))
    u = np.tan((90.0 - theta) * (0.5 * _RAD))
    return 2.0 * t / (1.0 + t * t), 2.0 * u / (1.0 + u * u)


def _one_plus_cos_deg(phi: NDArray[np.float64]) -> NDArray[np.float64]:
    """``1 + cos(phi)`` of any finite ``phi`` in degrees, to full relative precision.

    With ``q`` in [0, 180] the distance of ``phi`` from 180 degrees (modulo 360; ``fmod``
    is exact, and so is the difference with 180 where it is below 90),
    ``1 + cos(phi) = 2 sin^2(q/2)`` and ``sin(q/2) = 2w/(1 + w^2)``, ``w = tan(q/4)``. So no
    digit is lost next to the mirror azimuth, where ``1 + np.cos(phi)`` keeps none.
    """
    q = np.abs(180.0 - np.abs(np.fmod(phi, 360.0)))
    w = np.tan(q * (0.25 * _RAD))
    sin_half = 2.0 * w / (1.0 + w * w)
    return 2.0 * sin_half * sin_half


@dataclass(frozen=True)
class _Geometry:
    r"""The angles of one call as the pieces of :math:`L + V` and :math:`R - V`.

    The quantities the models need are sums of non-negative terms in them (so none loses
    digits to cancellation), with :math:`B = (\theta_i - \theta_o)/2`:

    .. math::

        1 - R \cdot V &= 2 \sin^2 B + \sin\theta_i \sin\theta_o (1 + \cos\phi), \\
        \tan^2\alpha_h &= \tan^2 B + \frac{2 \sin\theta_i \sin\theta_o}
                          {(\cos\theta_i + \cos\theta_o)^2} (1 + \cos\phi), \\
        |L + V|^2 &= (\cos\theta_i + \cos\theta_o)^2 (1 + \tan^2 B)
                     + 2 \sin\theta_i \sin\theta_o (1 + \cos\phi),

    from :math:`\sin\theta_i - \sin\theta_o = (\cos\theta_i + \cos\theta_o) \tan B` and
    :math:`|(L + V)_{xy}|^2 = (\sin\theta_i - \sin\theta_o)^2
    + 2 \sin\theta_i \sin\theta_o (1 + \cos\phi)`. The fields keep the shapes of the angles
    they depend on (``phi`` enters only through ``one_plus_cos_phi``), so for a grid of
    angles only the final sums above have its full size.
    """

    n_l: NDArray[np.float64]  # N.L = cos(theta_i)
    n_v: NDArray[np.float64]  # N.V = cos(theta_o)
    z_sum: NDArray[np.float64]  # N.L + N.V = (L + V)_z, 0 only where both are grazing
    sin_sin: NDArray[np.float64]  # sin(theta_i) sin(theta_o)
    tan2_b: NDArray[np.float64]  # tan^2 B, B = (theta_i - theta_o)/2, in [0, 1]
    one_plus_cos_phi: NDArray[np.float64]  # 1 + cos(phi), in [0, 2]

    def log_r_v(self) -> NDArray[np.float64]:
        """``log(R.V)``: -inf (or NaN) where ``R.V <= 0``, outside the Phong lobe.

        Where ``R.V > 1/2`` as ``log1p(-(1 - R.V))`` with ``1 - R.V`` of the class docstring
        (``R.V`` itself rounds to 1 next to the mirror direction); elsewhere from
        ``R.V = cos(theta_i - theta_o) - sin(theta_i) sin(theta_o) (1 + cos(phi))``,
        ``cos(theta_i - theta_o) = cos(theta_i) cos(theta_o) + sin(theta_i) sin(theta_o)``,
        which keeps the digits of a small ``R.V`` that ``1 - (1 - R.V)`` loses: where
        ``theta_i`` or ``theta_o`` is 0 it is ``cos(theta_i) cos(theta_o)``, exact, and
        exactly 0 at the lobe's edge.
        """
        s_a = self.sin_sin * self.one_plus_cos_phi
        one_minus = 2.0 * self.tan2_b / (1.0 + self.tan2_b) + s_a
        r_v = (self.n_l * self.n_v + self.sin_sin) - s_a
        with np.errstate(divide="ignore", invalid="ignore"):  # log of R.V <= 0
            return np.where(one_minus < 0.5, np.log1p(-one_minus), np.log(r_v))

    def tan2_h(self) -> NDArray[np.float64]:
        """tan^2 of the angle between N and H: inf where N.H = 0, NaN where L = -V."""
        with np.errstate(divide="ignore", invalid="ignore"):  # z_sum = 0: both grazing
            coefficient = 2.0 * self.sin_sin / (self.z_sum * self.z_sum)
            return self.tan2_b + coefficient * self.one_plus_cos_phi

    def norm2(self) -> NDArray[np.float64]:
        """``|L + V|^2 = 4 (V.H)^2``, in [0, 4]; 0 only where L = -V."""
        z2 = self.z_sum * self.z_sum * (1.0 + self.tan2_b)
        return z2 + 2.0 * self.sin_sin * self.one_plus_cos_phi


def _check_angles(
    theta_i: ArrayLike, theta_o: ArrayLike, phi: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], tuple[int, ...]]:
    """The checked angles (degrees) as float arrays, and their broadcast shape."""
    ti = _check_theta("theta_i", theta_i)
    to = _check_theta("theta_o", theta_o)
    ph = _check_phi(phi)
    return ti, to, ph, np.broadcast_shapes(ti.shape, to.shape, ph.shape)


def _geometry(theta_i: ArrayLike, theta_o: ArrayLike, phi: ArrayLike) -> _Geometry:
    """Validate the angles (degrees) and return their :class:`_Geometry`."""
    ti, to, ph, _ = _check_angles(theta_i, theta_o, phi)
    s_i, n_l = _sin_cos_deg(ti)
    s_o, n_v = _sin_cos_deg(to)
    tan_b = np.tan((ti - to) * (0.5 * _RAD))  # ti - to is exact where it is small
    return _Geometry(n_l, n_v, n_l + n_v, s_i * s_o, tan_b * tan_b, _one_plus_cos_deg(ph))


def _lobe(log_cos: NDArray[np.float64], n: float, log_scale: float) -> NDArray[np.float64]:
    """``exp(log_scale) cos^n`` from ``log(cos)``, 0 outside the lobe (also for ``n = 0``).

    Evaluated as ``exp(log_scale + n log cos)``: no overflow of the scale, no precision
    lost to a subnormal ``cos^n``, and ``cos^n`` for ``n`` up to the float maximum.
    ``log_cos`` is -inf (or NaN) outside the lobe: ``n log cos`` is then -inf, or NaN
    for ``n = 0``, and ``fmax`` maps NaN to the 0 there.
    """
    with np.errstate(invalid="ignore", over="ignore"):
        y = n * log_cos
    y += log_scale
    return np.fmax(np.exp(y), 0.0)


def _per_cos_i(value: NDArray[np.float64], n_l: NDArray[np.float64]) -> NDArray[np.float64]:
    """``value / cos(theta_i)`` of ``value >= 0``: +inf at grazing incidence where value > 0,
    else 0 there (``fmax`` maps the NaN of 0/0 to 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.fmax(value / n_l, 0.0)


# --------------------------------------------------------------------------------------
# Lambert, Phong, Blinn-Phong
# --------------------------------------------------------------------------------------


def lambert(
    theta_i: ArrayLike, theta_o: ArrayLike, phi: ArrayLike, albedo: float
) -> float | NDArray[np.float64]:
    r"""Perfectly diffuse (Lambertian) BRDF, :math:`f_r = a / \pi` in 1/sr.

    The notes' "perfect diffuse" surface (Lambert 1760): the reflected radiance is the same
    in every direction, and :math:`\int f_r \cos\theta_o\, d\omega_o = a` for every
    :math:`\theta_i`. Reciprocal and energy conserving for :math:`0 \le a \le 1`.

    Parameters
    ----------
    theta_i, theta_o : array_like
        Polar angles of the light and the viewer from the normal, degrees in [0, 90].
    phi : array_like
        Relative azimuth ``phi_o - phi_i`` in degrees (0: light's side, 180: mirror side).
    albedo : float
        Diffuse albedo (hemispherical reflectance) ``a`` in [0, 1].

    Returns
    -------
    float or numpy.ndarray
        BRDF in 1/sr, of the broadcast shape of the angles.

    Raises
    ------
    ValueError
        When an angle or parameter is outside its allowed range.

    Examples
    --------
    >>> round(lambert(30.0, 60.0, 90.0, albedo=1.0) * 3.141592653589793, 12)
    1.0
    """
    a = _check_range("albedo", albedo, 0.0, 1.0)
    shape = _check_angles(theta_i, theta_o, phi)[3]
    return _shaped(np.full(shape, a * _INV_PI))


def _check_lobe_params(k_d: float, k_s: float, n: float, normalized: bool) -> tuple[float, ...]:
    """Validate the (k_d, k_s, n, normalized) of the Phong-type models."""
    if not isinstance(normalized, (bool, np.bool_)):  # "no" would be true
        raise ValueError(f"normalized = {normalized!r} outside allowed range: True or False")
    kd = _check_range("k_d", k_d, 0.0, 1.0)
    ks = _check_range("k_s", k_s, 0.0, _KS_MAX)
    n_ = _check_range("n", n, 0.0, np.inf, hi_open=True)
    if normalized and kd + ks > 1.0 + 1e-12:
        raise ValueError(
            f"k_d + k_s = {kd + ks!r} outside allowed range [0, 1] for normalized=True "
            "(energy conservation)"
        )
    return kd, ks, n_


def phong(
    theta_i: ArrayLike,
    theta_o: ArrayLike,
    phi: ArrayLike,
    k_d: float,
    k_s: float,
    n: float,
    normalized: bool = False,
) -> float | NDArray[np.float64]:
    r"""Phong BRDF: Lambertian diffuse plus a specular lobe around the mirror direction.

    The notes quote Phong's (1975) illumination model as an intensity,

    .. math::

        I = I_a k_a O_d + f_{att} I_p [k_d O_d (N \cdot L) + k_s (R \cdot V)^n],

    and note that "the amount of specular light doesn't vary with :math:`\Theta_{in}`".
    Reading :math:`I_p` as the irradiance of the source on a surface facing it, the
    reflected radiance is :math:`L_o = f_r I_p \cos\theta_i`, so a term written without
    the factor :math:`N \cdot L` becomes a BRDF divided by :math:`\cos\theta_i`. With the
    diffuse coefficient read as the diffuse albedo (the :math:`1/\pi` that graphics
    intensities fold into :math:`I_p`), the classic BRDF (``normalized=False``; e.g.
    Lewis 1994, "Making shaders more physically plausible") is

    .. math::

        f_r = \frac{k_d}{\pi} + k_s \frac{\max(R \cdot V, 0)^n}{\cos\theta_i}.

    It is **not reciprocal** (the :math:`1/\cos\theta_i` is not symmetric in
    :math:`i, o`), diverges at :math:`\theta_i = 90` (returned as ``inf`` where the lobe is
    non-zero) and does not conserve energy: its specular directional albedo at normal
    incidence is :math:`2\pi k_s / (n + 2)`.

    The energy-normalized variant (``normalized=True``; Lafortune and Willems 1994, "Using
    the modified Phong reflectance model for physically based rendering") is

    .. math::

        f_r = \frac{k_d}{\pi} + k_s \frac{n + 2}{2\pi} \max(R \cdot V, 0)^n,

    reciprocal (:math:`R \cdot V` is symmetric in :math:`L, V`), with specular directional
    albedo exactly :math:`k_s` at normal incidence and below it elsewhere (tending to
    :math:`k_s \cos\theta_i` as :math:`n \to \infty`: the lobe becomes a mirror of
    reflectance :math:`k_s \cos\theta_i`); energy conserving for :math:`k_d + k_s \le 1`.
    Its angular width about :math:`R` shrinks like :math:`\sqrt{2/n}` (rms, radians).

    Parameters
    ----------
    theta_i, theta_o : array_like
        Polar angles of the light and the viewer, degrees in [0, 90].
    phi : array_like
        Relative azimuth in degrees (0: light's side, 180: mirror side).
    k_d : float
        Diffuse albedo in [0, 1].
    k_s : float
        Specular coefficient in [0, 1e290], in 1/sr for the classic form (the bound keeps
        ``k_s / cos(theta_i)`` finite for every ``theta_i`` below 90 deg, where
        ``cos(theta_i) >= 2.5e-16``). With ``normalized=True``: specular albedo at normal
        incidence (dimensionless), and ``k_d + k_s`` must lie in [0, 1].
    n : float
        Phong exponent (shininess, dimensionless), in [0, inf): any finite value. For large
        ``n`` the normalized lobe tends to the mirror above (a delta about :math:`R`); at a
        finite ``n`` its value is exact to rounding: :math:`(n + 2) k_s / (2\pi)` at the
        exact mirror direction (finite for every finite ``n``), and 0 (below the float
        range) from a few tens of :math:`1/\sqrt{n}` rad away from it.
    normalized : bool
        False: the classic form above (the notes'); True: the Lafortune-Willems form.

    Returns
    -------
    float or numpy.ndarray
        BRDF in 1/sr, of the broadcast shape of the angles.

    Raises
    ------
    ValueError
        When an angle or parameter is outside its allowed range.

    Examples
    --------
    >>> f = phong(0.0, 0.0, 0.0, k_d=0.0, k_s=0.5, n=10.0, normalized=True)
    >>> round(f * 2 * 3.141592653589793 / 12, 12)  # k_s at the mirror direction
    0.5
    """
    kd, ks, n_ = _check_lobe_params(k_d, k_s, n, normalized)
    g = _geometry(theta_i, theta_o, phi)
    log_rv = g.log_r_v()
    if normalized:
        specular = ks * _lobe(log_rv, n_, math.log((n_ + 2.0) / (2.0 * math.pi)))
    else:
        specular = _per_cos_i(ks * _lobe(log_rv, n_, 0.0), g.n_l)
    return _shaped(kd * _INV_PI + specular)


def blinn_phong(
    theta_i: ArrayLike,
    theta_o: ArrayLike,
    phi: ArrayLike,
    k_d: float,
    k_s: float,
    n: float,
    normalized: bool = False,
) -> float | NDArray[np.float64]:
    r"""Blinn-Phong BRDF: Lambertian diffuse plus a lobe in the half vector.

    Blinn (1977, "Models of light reflection for computer synthesized pictures") replaces
    :math:`R \cdot V` of :func:`phong` by :math:`N \cdot H`, :math:`H = (L + V)/|L + V|`.
    Mapped to a BRDF exactly as :func:`phong` (``normalized=False``):

    .. math::

        f_r = \frac{k_d}{\pi} + k_s \frac{(N \cdot H)^n}{\cos\theta_i},

    not reciprocal and not energy conserving. The normalized form (``normalized=True``;
    Akenine-Moeller, Haines and Hoffman, "Real-Time Rendering", 3rd ed., 2008, eq. 7.47)

    .. math::

        f_r = \frac{k_d}{\pi} + k_s \frac{n + 8}{8\pi} (N \cdot H)^n

    is reciprocal. Its factor :math:`(n + 8)/(8\pi)` is an approximation (not an exact
    normalization): the specular directional albedo is close to, and can slightly exceed,
    :math:`k_s`. Its maximum is at normal incidence, where :math:`N \cdot H = \cos(\theta_o/2)`
    gives the closed form

    .. math::

        \rho_s(0) = k_s (n + 8) \left[\frac{2 (1 - 2^{-(n+4)/2})}{n + 4}
                     - \frac{1 - 2^{-(n+2)/2}}{n + 2}\right],

    1 for :math:`n = 0`, 1.024 for :math:`n = 1`, at most 1.0752 (near :math:`n = 9`), 1.027
    for :math:`n = 64`, tending to 1 as :math:`n \to \infty`. So ``k_d + k_s <= 1`` bounds
    the albedo by 1.0752, not by 1, for this model.

    Parameters
    ----------
    theta_i, theta_o : array_like
        Polar angles of the light and the viewer, degrees in [0, 90].
    phi : array_like
        Relative azimuth in degrees (0: light's side, 180: mirror side).
    k_d : float
        Diffuse albedo in [0, 1].
    k_s : float
        Specular coefficient in [0, 1e290] (1/sr in the classic form, as for
        :func:`phong`; dimensionless, with ``k_d + k_s`` in [0, 1], for
        ``normalized=True``).
    n : float
        Exponent of :math:`N \cdot H` (dimensionless), in [0, inf): any finite value, exact
        to rounding also next to :math:`H = N` for huge ``n`` (as for :func:`phong`).
    normalized : bool
        False: the classic per-:math:`\cos\theta_i` form; True: the normalized form.

    Returns
    -------
    float or numpy.ndarray
        BRDF in 1/sr, of the broadcast shape of the angles.

    Raises
    ------
    ValueError
        When an angle or parameter is outside its allowed range.
    """
    kd, ks, n_ = _check_lobe_params(k_d, k_s, n, normalized)
    g = _geometry(theta_i, theta_o, phi)
    # log(N.H) = -log(sqrt(1 + tan^2)): -inf where N.H = 0 (tan^2 = inf), NaN where L = -V
    log_nh = -0.5 * np.log1p(g.tan2_h())
    if normalized:
        specular = ks * _lobe(log_nh, n_, math.log((n_ + 8.0) / (8.0 * math.pi)))
    else:
        specular = _per_cos_i(ks * _lobe(log_nh, n_, 0.0), g.n_l)
    return _shaped(kd * _INV_PI + specular)


# --------------------------------------------------------------------------------------
# Cook-Torrance: D, G, F
# --------------------------------------------------------------------------------------

_GAUSS_NODES, _GAUSS_WEIGHTS = leggauss(256)


@functools.lru_cache(maxsize=256)
def _gaussian_norm(m: float) -> float:
    """:func:`gaussian_norm` of a checked ``m`` (a float in its range), cached."""
    upper = min(0.5 * np.pi, 12.0 * m)
    alpha = 0.5 * upper * (_GAUSS_NODES + 1.0)
    integrand = np.exp(-((alpha / m) ** 2)) * np.cos(alpha) * np.sin(alpha)
    integral = 0.5 * upper * float(np.dot(_GAUSS_WEIGHTS, integrand))
    return 1.0 / (2.0 * np.pi * integral)


def gaussian_norm(m: float) -> float:
    r"""Constant :math:`k` of the notes' Gaussian facet distribution, per unit area.

    The notes give :math:`D = k \exp[-(\alpha/m)^2]`, :math:`\alpha` the angle (radians)
    between :math:`N` and :math:`H`, without :math:`k`. Here :math:`k` makes the projected
    facet area per unit surface area one,

    .. math::

        \int_{\Omega_+} D \cos\alpha\, d\omega_h
        = 2\pi k \int_0^{\pi/2} e^{-(\alpha/m)^2} \cos\alpha \sin\alpha\, d\alpha = 1,

    computed by a 256-point Gauss-Legendre rule on :math:`[0, \min(\pi/2, 12 m)]` (the
    integrand is below :math:`e^{-144}` beyond) and cached per ``m``. For small ``m``,
    :math:`k \to 1/(\pi m^2)`, the normalization of the Beckmann distribution; for large
    ``m``, :math:`k \to 1/\pi` (facets uniform over the hemisphere).

    Parameters
    ----------
    m : float
        Roughness (rms facet slope angle scale, radians), in [1e-100, inf), the range of
        :func:`microfacet_distribution` (as ``m`` -> 0, :math:`k \approx 1/(\pi m^2)`
        grows without bound, and the Cook-Torrance term built on it leaves the float range
        below about 1e-139).

    Returns
    -------
    float
        :math:`k` in 1/sr.

    Raises
    ------
    ValueError
        When ``m`` is not a real number in its allowed range.

    Examples
    --------
    >>> round(gaussian_norm(0.001) * 3.141592653589793 * 0.001**2, 5)
    1.0
    """
    return _gaussian_norm(_check_roughness(m, "gaussian"))


def _facet_density(tan2: NDArray[np.float64], m: float, distribution: str) -> NDArray[np.float64]:
    r"""D of :func:`microfacet_distribution` from :math:`\tan^2\alpha`.

    ``tan2`` in [0, inf] (inf: :math:`\alpha = 90` deg; NaN gives NaN), ``m`` already
    checked. The Beckmann D is evaluated as
    :math:`\exp[2 \log(1 + \tan^2\alpha) - \tan^2\alpha/m^2 - \log(\pi m^2)]`
    (:math:`1/\cos^4\alpha = (1 + \tan^2\alpha)^2`): finite and exact to rounding for all
    ``m`` in its range and all :math:`\alpha`, where the direct form divides an underflowed
    :math:`\cos^4\alpha` (NaN) or overflows; 0 at :math:`\alpha = 90` deg.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        if distribution == "gaussian":
            alpha_m = np.arctan(np.sqrt(tan2)) / m
            return _gaussian_norm(m) * np.exp(-alpha_m * alpha_m)
        log_d = 2.0 * np.log1p(tan2) - tan2 * (1.0 / (m * m)) - math.log(math.pi * m * m)
        return np.fmax(np.exp(log_d), 0.0)  # NaN (inf - inf) at alpha = 90 deg: 0


def microfacet_distribution(
    cos_alpha: ArrayLike, m: float, distribution: str = "beckmann"
) -> float | NDArray[np.float64]:
    r"""Facet-normal distribution :math:`D(\alpha)`, normalized per unit surface area.

    Both choices satisfy :math:`\int_{\Omega_+} D \cos\alpha\, d\omega_h = 1`:

    - ``"beckmann"`` (Beckmann and Spizzichino 1963; Walter et al. 2007, eq. 33):

      .. math:: D = \frac{\exp(-\tan^2\alpha / m^2)}{\pi m^2 \cos^4\alpha},

      0 at :math:`\alpha = 90` deg (and its limit, 0, wherever :math:`\cos^4\alpha`
      underflows). Cook and Torrance (1982) print it without the :math:`\pi` (that is,
      normalized to :math:`\pi`; see :func:`cook_torrance`). Its peak is
      :math:`1/(\pi m^2)` at :math:`\alpha = 0` for :math:`m \le 1/\sqrt 2`, and
      :math:`4 m^2 e^{1/m^2 - 2}/\pi` at :math:`\tan^2\alpha = 2m^2 - 1` above.
    - ``"gaussian"`` (the notes, after Blinn 1977): :math:`D = k \exp[-(\alpha/m)^2]`
      with :math:`k` = :func:`gaussian_norm` (m).

    Parameters
    ----------
    cos_alpha : array_like
        :math:`N \cdot H`, in [0, 1].
    m : float
        Roughness (rms slope for Beckmann, dimensionless; angle scale in radians for
        Gaussian), in [1e-100, 1e100] for Beckmann and [1e-100, inf) for Gaussian: the
        bounds keep the peak of D (and of :func:`cook_torrance`) inside the float range.
    distribution : {"beckmann", "gaussian"}
        Which distribution.

    Returns
    -------
    float or numpy.ndarray
        :math:`D` in 1/sr.

    Raises
    ------
    ValueError
        When ``cos_alpha``, ``m`` or ``distribution`` is outside its allowed range.
    """
    m_ = _check_roughness(m, distribution)
    c = _float_array("cos_alpha", cos_alpha, "[0, 1]")
    if not np.all((c >= 0.0) & (c <= 1.0)):
        raise ValueError("cos_alpha must lie in the allowed range [0, 1]")
    with np.errstate(divide="ignore"):  # c = 0 (or c^2 below the float range): tan^2 = inf
        tan2 = (1.0 - c) * (1.0 + c) / (c * c)
    return _shaped(np.asarray(_facet_density(tan2, m_, distribution)))


def shadowing_masking(
    n_h: ArrayLike, n_v: ArrayLike, n_l: ArrayLike, v_h: ArrayLike
) -> float | NDArray[np.float64]:
    r"""V-groove shadowing-masking factor of Torrance and Sparrow (1967), as in Blinn 1977.

    .. math::

        G = \min\left(1, \frac{2 (N \cdot H)(N \cdot V)}{V \cdot H},
                         \frac{2 (N \cdot H)(N \cdot L)}{V \cdot H}\right),

    the fraction of a symmetric V-groove facet that is both lit and seen (the notes'
    :math:`G = 1 - l_1/l_2`). Symmetric in :math:`L, V`. Where :math:`V \cdot H = 0`
    (light and viewer opposite at grazing) it returns 0.

    Parameters
    ----------
    n_h, n_v, n_l, v_h : array_like
        The cosines :math:`N \cdot H`, :math:`N \cdot V`, :math:`N \cdot L`,
        :math:`V \cdot H` (broadcast), each in [0, 1].

    Returns
    -------
    float or numpy.ndarray
        :math:`G` in [0, 1], dimensionless.

    Raises
    ------
    ValueError
        When a cosine is outside [0, 1] (or NaN).
    """
    cosines = {"n_h": n_h, "n_v": n_v, "n_l": n_l, "v_h": v_h}
    for name, value in cosines.items():
        x = cosines[name] = _float_array(name, value, "[0, 1]")
        if not np.all((x >= 0.0) & (x <= 1.0)):
            raise ValueError(f"{name} must lie in the allowed range [0, 1]")
    nh, nv, nl, vh = cosines.values()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        g = np.minimum(1.0, 2.0 * nh * np.minimum(nv, nl) / vh)
    return _shaped(np.where(vh > 0.0, g, 0.0))


def cook_torrance(
    theta_i: ArrayLike,
    theta_o: ArrayLike,
    phi: ArrayLike,
    m: float,
    n_ior: float = 1.5,
    k_complex: float | None = None,
    s: float = 1.0,
    d: float = 0.0,
    albedo: float = 0.0,
    distribution: str = "beckmann",
) -> float | NDArray[np.float64]:
    r"""Cook-Torrance BRDF: a microfacet specular term mixed with a Lambertian diffuse one.

    The notes' mixture (Cook and Torrance 1982, "A reflectance model for computer
    graphics", ACM ToG 1(1)) is :math:`f_r = s R_s + d R_d` with :math:`s + d = 1` ("metal
    d = 0, s = 1; plastic d = 0.9, s = 0.1"), :math:`R_d = a/\pi` and, as used here, the
    normalized microfacet specular term (Walter et al. 2007, "Microfacet models for
    refraction through rough surfaces", eq. 20)

    .. math::

        R_s = \frac{D\, G\, F}{4 (N \cdot L)(N \cdot V)},

    where :math:`D` (:func:`microfacet_distribution`) is normalized so that
    :math:`\int D \cos\alpha\, d\omega_h = 1`, :math:`G` is the V-groove
    shadowing-masking factor (:func:`shadowing_masking`) and :math:`F` the unpolarized
    Fresnel reflectance at the facet, at incidence cosine :math:`V \cdot H`, from ambient
    index 1 into ``n_ior`` (:func:`sss.fresnel.reflectance`) or into the conductor
    ``n_ior + i k_complex`` (:func:`sss.fresnel.conductor_reflectance`).

    **Forms of the specular term.** Cook and Torrance (1982) print

    .. math::

        R_s^{CT} = \frac{F}{\pi} \frac{D_{CT}\, G}{(N \cdot L)(N \cdot V)}, \qquad
        D_{CT} = \frac{\exp(-\tan^2\alpha/m^2)}{m^2 \cos^4\alpha},

    (the notes shorten it further to "specular component = DGF/N.V", an intensity with the
    :math:`N \cdot L` and the constants absorbed). Their :math:`D_{CT}` integrates to
    :math:`\pi` (:math:`\int D_{CT} \cos\alpha\, d\omega_h = \pi`), so
    :math:`D_{CT}/\pi = D` and :math:`R_s^{CT} = DGF/((N \cdot L)(N \cdot V)) = 4 R_s`.
    The 4 is the Jacobian :math:`d\omega_h / d\omega_o = 1/(4\, V \cdot H)` of the
    reflection about a facet, which the derivation of Torrance and Sparrow (1967) contains
    and the printed formula does not (where the constants sit differs between printings
    and later texts: :math:`\pi` in the denominator goes with a D normalized to
    :math:`\pi`, 4 with a D normalized to 1). The code uses the normalized form :math:`R_s`: with
    :math:`F = G = 1` and :math:`m \to 0` it becomes a mirror of reflectance
    :math:`F(\theta_i)`, its directional albedo can be checked to be :math:`\le 1`
    (:func:`directional_albedo`), and ``s`` then is the specular weight the notes intend.
    The printed form reflects up to 4 times the incident light.

    At :math:`\theta_i = 90` the ratio :math:`G/(N \cdot L)` is finite and is evaluated as
    such; at :math:`\theta_i = \theta_o = 90` (no half-vector limit) the specular term is 0.

    Parameters
    ----------
    theta_i, theta_o : array_like
        Polar angles of the light and the viewer, degrees in [0, 90].
    phi : array_like
        Relative azimuth in degrees (0: light's side, 180: mirror side).
    m : float
        Roughness (Beckmann rms slope; Gaussian angle scale in radians), in
        [1e-100, 1e100] for Beckmann and [1e-100, inf) for Gaussian (the ranges of
        :func:`microfacet_distribution`, which keep this BRDF inside the float range).
    n_ior : float
        Refractive index of the surface (real part for a conductor), dimensionless, in
        [1e-100, 1e100].
    k_complex : float or None
        Extinction coefficient ``k`` of a conductor (``n_ior + i k``), dimensionless, in
        [0, 1e100]; None for a dielectric. (Beyond these bounds the squared index ratios
        of the Fresnel factor leave the float range.)
    s, d : float
        Specular and diffuse weights, each in [0, 1], with ``s + d = 1``.
    albedo : float
        Diffuse albedo ``a`` of :math:`R_d = a/\pi`, in [0, 1].
    distribution : {"beckmann", "gaussian"}
        Facet distribution: the normalized Beckmann one or the notes' Gaussian.

    Returns
    -------
    float or numpy.ndarray
        BRDF in 1/sr, of the broadcast shape of the angles.

    Raises
    ------
    ValueError
        When an angle or parameter is outside its allowed range.

    Examples
    --------
    >>> f = cook_torrance(0.0, 0.0, 0.0, m=0.2, n_ior=1.5)  # D(0) G F / 4
    >>> round(f * 4 * 3.141592653589793 * 0.2**2 / 0.04, 10)
    1.0
    """
    m_ = _check_roughness(m, distribution)
    n_ = _check_range("n_ior", n_ior, 1.0 / _INDEX_MAX, _INDEX_MAX)
    k_ = None
    if k_complex is not None:
        k_ = _check_range("k_complex", k_complex, 0.0, _INDEX_MAX)
    s_ = _check_range("s", s, 0.0, 1.0)
    d_ = _check_range("d", d, 0.0, 1.0)
    if abs(s_ + d_ - 1.0) > 1e-9:
        raise ValueError(f"s + d = {s_ + d_!r} outside allowed range: must equal 1")
    a_ = _check_range("albedo", albedo, 0.0, 1.0)

    diffuse = d_ * a_ * _INV_PI
    if s_ == 0.0:
        return _shaped(np.full(_check_angles(theta_i, theta_o, phi)[3], diffuse))

    g = _geometry(theta_i, theta_o, phi)
    # D from tan(alpha) of the geometry, not from N.H (which rounds to 1 within about
    # 1e-8 rad of the mirror direction, wider than the lobe for small m)
    D = _facet_density(g.tan2_h(), m_, distribution)
    norm2 = g.norm2()  # |L + V|^2 = 4 (V.H)^2
    cos_f = np.minimum(0.5 * np.sqrt(norm2), 1.0)  # V.H, 0 only where L = -V
    if k_ is None:
        F = np.asarray(reflectance(cos_f, 1.0, n_))
    else:
        F = np.asarray(conductor_reflectance(cos_f, 1.0, complex(n_, k_)))
    # G / ((N.L)(N.V)) = min(1/(NL NV), 2 NH/(VH NL), 2 NH/(VH NV))
    #                  = min(1/(NL NV), 4 (NL + NV)/(|L + V|^2 max(NL, NV))),
    # finite as NL -> 0 or NV -> 0 (NL NV >= 6e-32 where both are positive); where both
    # vanish it is NaN (0/0) and so is the specular term, which fmax maps to its 0 there
    with np.errstate(divide="ignore", invalid="ignore"):
        g_ratio = np.minimum(
            1.0 / (g.n_l * g.n_v), 4.0 * g.z_sum / np.maximum(g.n_l, g.n_v) / norm2
        )
        specular = np.fmax(0.25 * D * F * g_ratio, 0.0)
    return _shaped(s_ * specular + diffuse)


def cook_torrance_mixture(
    theta_i: ArrayLike,
    theta_o: ArrayLike,
    phi: ArrayLike,
    m: float,
    n_ior: float,
    s: float,
    albedo: float,
) -> float | NDArray[np.float64]:
    r"""Dielectric Beckmann :func:`cook_torrance` with ``d = 1 - s``, for fitting.

    :math:`f_r = s R_s + (1 - s)\, a/\pi`. The notes' constraint :math:`s + d = 1` is
    built in, so the four parameters ``(m, n_ior, s, albedo)`` are free within box bounds
    (fitting ``d`` and ``albedo`` separately would leave only their product identifiable).

    Parameters
    ----------
    theta_i, theta_o : array_like
        Polar angles of the light and the viewer, degrees in [0, 90].
    phi : array_like
        Relative azimuth in degrees (0: light's side, 180: mirror side).
    m : float
        Roughness (Beckmann rms slope, dimensionless), in [1e-100, 1e100].
    n_ior : float
        Refractive index of the surface (dimensionless), in [1e-100, 1e100].
    s : float
        Specular weight in [0, 1]; the diffuse weight is ``d = 1 - s``.
    albedo : float
        Diffuse albedo ``a`` of :math:`R_d = a/\pi` (dimensionless), in [0, 1].

    Returns
    -------
    float or numpy.ndarray
        BRDF in 1/sr, of the broadcast shape of the angles.

    Raises
    ------
    ValueError
        When an angle or parameter is outside its allowed range.
    """
    s_ = _check_range("s", s, 0.0, 1.0)
    return cook_torrance(theta_i, theta_o, phi, m=m, n_ior=n_ior, s=s_, d=1.0 - s_, albedo=albedo)


# --------------------------------------------------------------------------------------
# Directional albedo
# --------------------------------------------------------------------------------------


def _graded_rule(
    lo: float, peak: float, hi: float, n: int, levels: int, ratio: float = 0.25
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Composite Gauss-Legendre nodes/weights on [lo, hi], panels graded toward ``peak``.

    ``levels = 0``: one ``n``-point panel. Otherwise each side of ``peak`` is split into
    ``levels`` panels whose widths shrink geometrically (factor ``ratio``) toward it.
    """
    x, w = leggauss(n)
    edges = [lo, hi]
    if levels > 0:
        edges = [peak]
        for side in (lo, hi):
            width = side - peak
            if abs(width) > 0.0:
                edges += [peak + width * ratio**k for k in range(levels)]
        edges = sorted(set(edges))
    nodes, weights = [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        half = 0.5 * (b - a)
        nodes.append(a + half * (x + 1.0))
        weights.append(half * w)
    return np.concatenate(nodes), np.concatenate(weights)


def directional_albedo(
    model: str | BRDF,
    theta_i: ArrayLike,
    n_theta: int = 64,
    n_phi: int = 64,
    levels: int = 0,
    **params: object,
) -> float | NDArray[np.float64]:
    r"""Directional albedo :math:`\rho(\theta_i) = \int_{\Omega_+} f_r \cos\theta_o\, d\omega_o`.

    .. math::

        \rho(\theta_i) = 2 \int_0^1 d\mu_o\, \mu_o \int_0^{\pi} d\phi\;
        f_r(\theta_i, \arccos\mu_o, \phi),

    the fraction of the light incident from :math:`\theta_i` that is reflected
    (dimensionless). The azimuth integral runs over [0, 180] deg and is doubled, since the
    models are isotropic (even in :math:`\phi`). Both integrals are Gauss-Legendre
    quadratures, in :math:`\mu_o = \cos\theta_o` and in :math:`\phi`. With ``levels = 0``
    each is a single ``n_theta`` / ``n_phi`` point rule: exact for Lambert, about 1e-10
    relative with the defaults for smooth lobes (Phong and Blinn-Phong with
    :math:`n \gtrsim 4`; 1e-9 at grazing incidence). Integrands with kinks converge
    algebraically only: the clamp :math:`\max(R \cdot V, 0)^n` for :math:`n \sim 1` and
    the min of the Cook-Torrance :math:`G` give errors of about 2e-5 to 5e-5 relative with
    the defaults (1e-5 with 128 points); at :math:`n = 2` the clamp's second derivative
    jumps (3e-8 to 3e-7 relative). For sharp lobes (large Phong exponents,
    small roughness) pass ``levels > 0``: each axis is then split into ``levels``
    geometrically graded panels (width ratio 1/4) on each side of the mirror direction
    (:math:`\mu_o = \cos\theta_i`, :math:`\phi = 180` deg), each with ``n_theta`` /
    ``n_phi`` points, which resolves lobes down to about ``4**-levels`` radians wide.

    Parameters
    ----------
    model : str or callable
        A key of :data:`MODELS` or any ``f(theta_i, theta_o, phi, **params)`` in 1/sr.
    theta_i : array_like
        Incidence angles, degrees in [0, 90].
    n_theta, n_phi : int
        Gauss-Legendre points (per panel) in :math:`\cos\theta_o` and in :math:`\phi`,
        integers in [1, 1000] (the rule's nodes cost O(n^3); for sharper integrands raise
        ``levels``).
    levels : int
        Graded panels per side of the mirror direction on each axis (0: none), an integer
        in [0, 30] (beyond about 26 the panels at 180 deg azimuth are narrower than the
        float spacing there).
    **params
        Parameters of the model.

    Returns
    -------
    float or numpy.ndarray
        :math:`\rho` of the shape of ``theta_i``.

    Raises
    ------
    ValueError
        When ``model``, ``theta_i``, ``n_theta``, ``n_phi`` or ``levels`` is outside its
        allowed range (the model checks its own parameters).

    Examples
    --------
    >>> round(directional_albedo("lambert", 40.0, albedo=0.3), 12)
    0.3
    """
    if isinstance(model, str):
        if model not in MODELS:
            raise ValueError(f"model = {model!r} is not one of the allowed names {sorted(MODELS)}")
        func = MODELS[model].func
    elif callable(model):
        func = model
    else:
        raise ValueError(f"model must be one of {sorted(MODELS)} or a callable, got {model!r}")
    ti = _check_theta("theta_i", theta_i)
    n_theta = check_int("n_theta", n_theta, 1, _N_QUAD_MAX)
    n_phi = check_int("n_phi", n_phi, 1, _N_QUAD_MAX)
    levels = check_int("levels", levels, 0, _LEVELS_MAX)
    phi, w_phi = _graded_rule(0.0, np.pi, np.pi, n_phi, levels)
    phi_deg = np.degrees(phi)
    out = np.empty(ti.shape)
    for idx, t in np.ndenumerate(ti):
        mu, w_mu = _graded_rule(0.0, float(_sin_cos_deg(t)[1]), 1.0, n_theta, levels)
        theta_o = np.degrees(np.arccos(np.clip(mu, 0.0, 1.0)))
        f = np.asarray(func(float(t), theta_o[:, None], phi_deg[None, :], **params))
        f = np.broadcast_to(f, (mu.size, phi.size))
        out[idx] = 2.0 * float(np.einsum("i,ij,j->", w_mu * mu, f, w_phi))
    return _shaped(out)


# --------------------------------------------------------------------------------------
# Registry for fitting
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelSpec:
    """A BRDF and the parameters a fit varies.

    Attributes
    ----------
    name : str
        Registry key.
    func : callable
        ``func(theta_i, theta_o, phi, **dict(zip(params, values)))`` in 1/sr; the keyword
        options not in ``params`` keep their defaults.
    params : tuple of str
        Names of the fitted parameters, in order.
    bounds : tuple of (float, float)
        ``(low, high)`` box bound for each parameter (within its allowed range).
    initial : tuple of float
        Default initial guess for each parameter, inside ``bounds``.
    """

    name: str
    func: BRDF
    params: tuple[str, ...]
    bounds: tuple[tuple[float, float], ...]
    initial: tuple[float, ...]

    def __post_init__(self) -> None:
        if not len(self.params) == len(self.bounds) == len(self.initial):
            raise ValueError("params, bounds and initial must have the same length")
        for p, (lo, hi), x0 in zip(self.params, self.bounds, self.initial, strict=True):
            if not lo <= x0 <= hi:
                raise ValueError(f"initial {p} = {x0!r} outside its bounds [{lo}, {hi}]")


#: The models of the notes, keyed by name. "phong" and "blinn-phong" fit the classic
#: forms (``normalized=False``; for the normalized ones pass ``normalized=True`` and
#: enforce ``k_d + k_s <= 1``, which box bounds cannot express). "cook-torrance" is
#: :func:`cook_torrance_mixture` (dielectric, Beckmann, ``d = 1 - s``).
MODELS: dict[str, ModelSpec] = {
    spec.name: spec
    for spec in (
        ModelSpec("lambert", lambert, ("albedo",), ((0.0, 1.0),), (0.5,)),
        ModelSpec(
            "phong",
            phong,
            ("k_d", "k_s", "n"),
            ((0.0, 1.0), (0.0, 1.0), (0.0, 1000.0)),
            (0.5, 0.1, 10.0),
        ),
        ModelSpec(
            "blinn-phong",
            blinn_phong,
            ("k_d", "k_s", "n"),
            ((0.0, 1.0), (0.0, 1.0), (0.0, 1000.0)),
            (0.5, 0.1, 40.0),
        ),
        ModelSpec(
            "cook-torrance",
            cook_torrance_mixture,
            ("m", "n_ior", "s", "albedo"),
            ((0.01, 1.0), (1.0, 3.0), (0.0, 1.0), (0.0, 1.0)),
            (0.3, 1.5, 0.5, 0.5),
        ),
    )
}
