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
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.polynomial.legendre import leggauss
from numpy.typing import ArrayLike, NDArray

from .fresnel import conductor_reflectance, reflectance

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


def _check_theta(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """Polar angles in degrees as a float array; ValueError outside [0, 90] (and NaN)."""
    x = np.asarray(value, dtype=np.float64)
    bad = ~((x >= 0.0) & (x <= 90.0))
    if np.any(bad):
        raise ValueError(
            f"{name} must lie in the allowed range [0, 90] degrees, got {x[bad].ravel()[0]!r}"
        )
    return x


def _check_phi(value: ArrayLike) -> NDArray[np.float64]:
    """Relative azimuths in degrees as a float array; ValueError if not finite."""
    x = np.asarray(value, dtype=np.float64)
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
) -> float:
    """A scalar parameter as a float; ValueError naming it and its range when outside."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    above = x > lo if lo_open else x >= lo
    below = x < hi if hi_open else x <= hi
    if not (above and below):  # also rejects NaN
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        raise ValueError(f"{name} = {x!r} outside allowed range {left}{lo:g}, {hi:g}{right}")
    return x


def _shaped(x: NDArray[np.float64]) -> float | NDArray[np.float64]:
    """A float for a 0-d result, otherwise the array (as :mod:`sss.fresnel` does)."""
    return float(x) if x.ndim == 0 else x


# --------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Cosines:
    """The cosines of one broadcast set of (theta_i, theta_o, phi)."""

    n_l: NDArray[np.float64]  # N.L = cos(theta_i)
    n_v: NDArray[np.float64]  # N.V = cos(theta_o)
    r_v: NDArray[np.float64]  # R.V, R the mirror direction of L
    n_h: NDArray[np.float64]  # N.H, H the half vector (0 where L = -V)
    v_h: NDArray[np.float64]  # V.H = L.H


def _cos_deg(theta: NDArray[np.float64]) -> NDArray[np.float64]:
    """cos of an angle in degrees, exactly 0 at 90 (np.cos(pi/2) is 6e-17)."""
    return np.where(theta == 90.0, 0.0, np.cos(np.radians(theta)))


def _cosines(theta_i: ArrayLike, theta_o: ArrayLike, phi: ArrayLike) -> _Cosines:
    """Validate the angles (degrees) and return the cosines of the module docstring."""
    ti = _check_theta("theta_i", theta_i)
    to = _check_theta("theta_o", theta_o)
    cp = np.cos(np.radians(_check_phi(phi)))
    ti, to, cp = np.broadcast_arrays(ti, to, cp)
    n_l = _cos_deg(ti)
    n_v = _cos_deg(to)
    sin_sin = np.sin(np.radians(ti)) * np.sin(np.radians(to)) * cp
    l_v = np.clip(sin_sin + n_l * n_v, -1.0, 1.0)
    r_v = np.clip(n_l * n_v - sin_sin, -1.0, 1.0)
    norm = np.sqrt(2.0 * (1.0 + l_v))  # |L + V|, 0 only for L = -V (both grazing)
    with np.errstate(divide="ignore", invalid="ignore"):
        n_h = np.where(norm > 0.0, (n_l + n_v) / norm, 0.0)
    n_h = np.clip(n_h, 0.0, 1.0)
    v_h = np.sqrt(0.5 * (1.0 + l_v))
    return _Cosines(n_l, n_v, r_v, n_h, v_h)


def _lobe(cos_x: NDArray[np.float64], n: float) -> NDArray[np.float64]:
    """``max(cos_x, 0)^n``, 0 where ``cos_x <= 0`` also for ``n = 0``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(cos_x > 0.0, np.abs(cos_x) ** n, 0.0)


def _per_cos_i(value: NDArray[np.float64], n_l: NDArray[np.float64]) -> NDArray[np.float64]:
    """``value / cos(theta_i)``: +inf at grazing incidence where value > 0, else 0 there."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(value > 0.0, value / n_l, 0.0)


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

    Examples
    --------
    >>> round(lambert(30.0, 60.0, 90.0, albedo=1.0) * 3.141592653589793, 12)
    1.0
    """
    a = _check_range("albedo", albedo, 0.0, 1.0)
    c = _cosines(theta_i, theta_o, phi)
    return _shaped(np.full(c.n_l.shape, a * _INV_PI))


def _check_lobe_params(k_d: float, k_s: float, n: float, normalized: bool) -> tuple[float, ...]:
    """Validate the (k_d, k_s, n) of the Phong-type models."""
    kd = _check_range("k_d", k_d, 0.0, 1.0)
    ks = _check_range("k_s", k_s, 0.0, np.inf, hi_open=True)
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
        Specular coefficient, >= 0 (with ``normalized=True``: specular albedo at normal
        incidence, and ``k_d + k_s`` must lie in [0, 1]).
    n : float
        Phong exponent (shininess), >= 0.
    normalized : bool
        False: the classic form above (the notes'); True: the Lafortune-Willems form.

    Returns
    -------
    float or numpy.ndarray
        BRDF in 1/sr, of the broadcast shape of the angles.

    Examples
    --------
    >>> f = phong(0.0, 0.0, 0.0, k_d=0.0, k_s=0.5, n=10.0, normalized=True)
    >>> round(f * 2 * 3.141592653589793 / 12, 12)  # k_s at the mirror direction
    0.5
    """
    kd, ks, n_ = _check_lobe_params(k_d, k_s, n, normalized)
    c = _cosines(theta_i, theta_o, phi)
    lobe = _lobe(c.r_v, n_)
    if normalized:
        specular = ks * (n_ + 2.0) / (2.0 * np.pi) * lobe
    else:
        specular = _per_cos_i(ks * lobe, c.n_l)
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
        Specular coefficient, >= 0 (``k_d + k_s`` in [0, 1] with ``normalized=True``).
    n : float
        Exponent of :math:`N \cdot H`, >= 0.
    normalized : bool
        False: the classic per-:math:`\cos\theta_i` form; True: the normalized form.

    Returns
    -------
    float or numpy.ndarray
        BRDF in 1/sr, of the broadcast shape of the angles.
    """
    kd, ks, n_ = _check_lobe_params(k_d, k_s, n, normalized)
    c = _cosines(theta_i, theta_o, phi)
    lobe = _lobe(c.n_h, n_)
    if normalized:
        specular = ks * (n_ + 8.0) / (8.0 * np.pi) * lobe
    else:
        specular = _per_cos_i(ks * lobe, c.n_l)
    return _shaped(kd * _INV_PI + specular)


# --------------------------------------------------------------------------------------
# Cook-Torrance: D, G, F
# --------------------------------------------------------------------------------------

_GAUSS_NODES, _GAUSS_WEIGHTS = leggauss(256)


@functools.lru_cache(maxsize=256)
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
    :math:`k \to 1/(\pi m^2)`, the normalization of the Beckmann distribution.

    Parameters
    ----------
    m : float
        Roughness (rms facet slope angle scale, radians), > 0.

    Returns
    -------
    float
        :math:`k` in 1/sr.

    Examples
    --------
    >>> round(gaussian_norm(0.001) * 3.141592653589793 * 0.001**2, 5)
    1.0
    """
    m_ = _check_range("m", m, 0.0, np.inf, lo_open=True, hi_open=True)
    upper = min(0.5 * np.pi, 12.0 * m_)
    alpha = 0.5 * upper * (_GAUSS_NODES + 1.0)
    integrand = np.exp(-((alpha / m_) ** 2)) * np.cos(alpha) * np.sin(alpha)
    integral = 0.5 * upper * float(np.dot(_GAUSS_WEIGHTS, integrand))
    return 1.0 / (2.0 * np.pi * integral)


def microfacet_distribution(
    cos_alpha: ArrayLike, m: float, distribution: str = "beckmann"
) -> float | NDArray[np.float64]:
    r"""Facet-normal distribution :math:`D(\alpha)`, normalized per unit surface area.

    Both choices satisfy :math:`\int_{\Omega_+} D \cos\alpha\, d\omega_h = 1`:

    - ``"beckmann"`` (Beckmann and Spizzichino 1963; Walter et al. 2007, eq. 33):

      .. math:: D = \frac{\exp(-\tan^2\alpha / m^2)}{\pi m^2 \cos^4\alpha},

      0 at :math:`\alpha = 90` deg. Cook and Torrance (1982) print it without the
      :math:`\pi` (that is, normalized to :math:`\pi`; see :func:`cook_torrance`).
    - ``"gaussian"`` (the notes, after Blinn 1977): :math:`D = k \exp[-(\alpha/m)^2]`
      with :math:`k` = :func:`gaussian_norm` (m).

    Parameters
    ----------
    cos_alpha : array_like
        :math:`N \cdot H`, in [0, 1].
    m : float
        Roughness, > 0 (rms slope for Beckmann, angle scale in radians for Gaussian).
    distribution : {"beckmann", "gaussian"}
        Which distribution.

    Returns
    -------
    float or numpy.ndarray
        :math:`D` in 1/sr.
    """
    m_ = _check_range("m", m, 0.0, np.inf, lo_open=True, hi_open=True)
    if distribution not in DISTRIBUTIONS:
        raise ValueError(f"distribution = {distribution!r} not one of {DISTRIBUTIONS}")
    c = np.asarray(cos_alpha, dtype=np.float64)
    if not np.all((c >= 0.0) & (c <= 1.0)):
        raise ValueError("cos_alpha must lie in the allowed range [0, 1]")
    if distribution == "beckmann":
        c2 = c * c
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            tan2 = (1.0 - c2) / c2
            d = np.where(c > 0.0, np.exp(-tan2 / (m_ * m_)) / (np.pi * m_ * m_ * c2 * c2), 0.0)
    else:
        alpha = np.arccos(c)
        d = gaussian_norm(m_) * np.exp(-((alpha / m_) ** 2))
    return _shaped(np.asarray(d, dtype=np.float64))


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
        :math:`V \cdot H` (broadcast).

    Returns
    -------
    float or numpy.ndarray
        :math:`G` in [0, 1], dimensionless.
    """
    nh, nv, nl, vh = (np.asarray(x, dtype=np.float64) for x in (n_h, n_v, n_l, v_h))
    with np.errstate(divide="ignore", invalid="ignore"):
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
        Roughness, > 0 (Beckmann rms slope; Gaussian angle scale in radians).
    n_ior : float
        Refractive index of the surface (real part for a conductor), > 0.
    k_complex : float or None
        Extinction coefficient ``k >= 0`` of a conductor (``n_ior + i k``); None for a
        dielectric.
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

    Examples
    --------
    >>> f = cook_torrance(0.0, 0.0, 0.0, m=0.2, n_ior=1.5)  # D(0) G F / 4
    >>> round(f * 4 * 3.141592653589793 * 0.2**2 / 0.04, 10)
    1.0
    """
    m_ = _check_range("m", m, 0.0, np.inf, lo_open=True, hi_open=True)
    n_ = _check_range("n_ior", n_ior, 0.0, np.inf, lo_open=True, hi_open=True)
    k_ = None
    if k_complex is not None:
        k_ = _check_range("k_complex", k_complex, 0.0, np.inf, hi_open=True)
    s_ = _check_range("s", s, 0.0, 1.0)
    d_ = _check_range("d", d, 0.0, 1.0)
    if abs(s_ + d_ - 1.0) > 1e-9:
        raise ValueError(f"s + d = {s_ + d_!r} outside allowed range: must equal 1")
    a_ = _check_range("albedo", albedo, 0.0, 1.0)
    if distribution not in DISTRIBUTIONS:
        raise ValueError(f"distribution = {distribution!r} not one of {DISTRIBUTIONS}")

    c = _cosines(theta_i, theta_o, phi)
    diffuse = d_ * a_ * _INV_PI
    if s_ == 0.0:
        return _shaped(np.full(c.n_l.shape, diffuse))

    D = np.asarray(microfacet_distribution(c.n_h, m_, distribution))
    cos_f = np.clip(c.v_h, 0.0, 1.0)
    if k_ is None:
        F = np.asarray(reflectance(cos_f, 1.0, n_))
    else:
        F = np.asarray(conductor_reflectance(cos_f, 1.0, complex(n_, k_)))
    # G / ((N.L)(N.V)) = min(1/(NL NV), 2 NH/(VH NL), 2 NH/(VH NV)): finite as NL -> 0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        g_ratio = np.fmin(
            1.0 / (c.n_l * c.n_v),
            np.fmin(2.0 * c.n_h / (c.v_h * c.n_l), 2.0 * c.n_h / (c.v_h * c.n_v)),
        )
        specular = 0.25 * D * F * g_ratio
    specular = np.where(np.isfinite(specular) & (D > 0.0), specular, 0.0)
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
        Roughness, > 0 (Beckmann rms slope, dimensionless).
    n_ior : float
        Refractive index of the surface (dimensionless), > 0.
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
        Gauss-Legendre points (per panel) in :math:`\cos\theta_o` and in :math:`\phi`.
    levels : int
        Graded panels per side of the mirror direction on each axis (0: none).
    **params
        Parameters of the model.

    Returns
    -------
    float or numpy.ndarray
        :math:`\rho` of the shape of ``theta_i``.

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
    for name, value in (("n_theta", n_theta), ("n_phi", n_phi)):
        if int(value) != value or value < 1:
            raise ValueError(f"{name} = {value!r} outside allowed range: integer >= 1")
    if int(levels) != levels or levels < 0:
        raise ValueError(f"levels = {levels!r} outside allowed range: integer >= 0")
    phi, w_phi = _graded_rule(0.0, np.pi, np.pi, int(n_phi), int(levels))
    phi_deg = np.degrees(phi)
    out = np.empty(ti.shape)
    for idx, t in np.ndenumerate(ti):
        mu, w_mu = _graded_rule(0.0, float(np.cos(np.radians(t))), 1.0, int(n_theta), int(levels))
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
