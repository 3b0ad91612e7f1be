"""Exact analytic references: single scattering, Chandrasekhar H, unscattered light.

Every function here is a closed form (or a converged quadrature of one) that the Monte
Carlo kernel is tested against (PHYSICS.md sections 2, 5 and 6). Angles are in degrees,
BRDF/BTDF values in 1/sr, totals are fractions of the incident power.

Geometry (PHYSICS.md section 1). The light direction ``w_i`` has polar angle ``theta_i``
and azimuth 0, the viewer ``w_o`` polar angle ``theta_o`` and relative azimuth ``phi``
(``phi = 0``: viewer on the light's side, ``phi = 180``: mirror side). Both point away
from the surface. Below the stack ``theta_o`` is measured from the downward normal and
``phi`` is the azimuth of the outgoing propagation direction relative to the light's
azimuth, so that the unscattered forward beam leaves at ``phi = 180``.

Snell's law keeps ``n sin(theta)`` fixed, so an outside direction has one internal
direction in each layer, with cosine ``m_k`` and sine ``s_k = n_ext sin(theta) / n_k``,
or none (total internal reflection, TIR) past the critical angle ``arcsin(n_k / n_ext)``.
Cosines come from :func:`sss.fresnel.refracted_cos`, Fresnel factors from
:func:`sss.fresnel.fresnel_reflectance` and the phase function from
:func:`sss.phase.hg_density`, through their compiled forms (``_refracted_cos``,
``_fresnel_reflectance``, ``_hg_density``: the same code without the argument checks of
the public functions): the single-scattering integrand
is written once, as scalar numba kernels, and both the point functions and the tables
run it (the tables at their quadrature nodes, without a Python call per node).

Contents
--------
- :func:`single_scatter_brdf`, :func:`single_scatter_btdf`: direct order-1 paths through
  an N-layer stack, point values.
- :func:`omega_perp`, :func:`bin_average`: the projected solid angle of a table bin and
  the ``cos(theta) dw``-weighted average of a function over each bin.
- :func:`single_scatter_brdf_table`, :func:`single_scatter_btdf_table`: bin averages.
- :func:`chandrasekhar_h`, :func:`chandrasekhar_brdf`, :func:`chandrasekhar_reflectance`,
  :func:`chandrasekhar_brdf_table`, :func:`lommel_seeliger_brdf`: the semi-infinite,
  index-matched, isotropic medium (all orders, and its order-1 part).
- :func:`unscattered`: specular reflection, unscattered light leaving the top after
  internal reflections, and unscattered transmission.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
from numba import njit, prange
from numpy.polynomial.legendre import leggauss
from numpy.typing import ArrayLike, NDArray

from .checks import check_int
from .fresnel import _fresnel_reflectance, _refracted_cos, reflectance
from .phase import _hg_density
from .stack import Stack, _numbers, _real_in, check_stack

__all__ = [
    "single_scatter_brdf",
    "single_scatter_btdf",
    "omega_perp",
    "bin_average",
    "single_scatter_brdf_table",
    "single_scatter_btdf_table",
    "single_scatter_tables",
    "chandrasekhar_h",
    "chandrasekhar_brdf",
    "chandrasekhar_reflectance",
    "chandrasekhar_brdf_table",
    "lommel_seeliger_brdf",
    "unscattered",
]

_INV_4PI = 1.0 / (4.0 * np.pi)

#: A function ``f(theta_i, theta_o, phi)`` of broadcast angle arrays in degrees.
AngularFunction = Callable[[NDArray, NDArray, NDArray], ArrayLike]


# --------------------------------------------------------------------------------------
# Argument checks
# --------------------------------------------------------------------------------------


def _float_array(name: str, value: ArrayLike, unit: str = "degrees") -> NDArray[np.float64]:
    """``value`` as a float array: a real number or an array of them (an integer or float
    dtype); ValueError naming ``name`` for strings, bools, complex numbers, None or ragged
    nesting (``np.asarray(..., float)`` took ``"10"`` as 10 and ``True`` as 1, and raised a
    TypeError for a complex number)."""
    arr = _numbers(value, "iuf")
    if arr is None:
        raise ValueError(
            f"{name} must be a real number or an array of them ({unit}), got {value!r}"
        )
    return np.asarray(arr, dtype=np.float64)


def _check_theta(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """Polar angles in degrees as a float array; ValueError outside [0, 90]."""
    x = _float_array(name, value)
    bad = ~((x >= 0.0) & (x <= 90.0))  # also catches NaN
    if np.any(bad):
        raise ValueError(
            f"{name} must lie in the allowed range [0, 90] degrees, got {x[bad].ravel()[0]!r}"
        )
    return x


def _check_phi(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """Azimuths in degrees as a float array; ValueError if not finite."""
    x = _float_array(name, value)
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite (degrees)")
    return x


def _check_edges(name: str, value: ArrayLike, upper: float) -> NDArray[np.float64]:
    """Bin edges in degrees: 1-D, at least 2, strictly increasing, in [0, upper]."""
    x = _float_array(name, value)
    if x.ndim != 1 or x.size < 2:
        raise ValueError(f"{name} must be a 1-D array of at least 2 edges (degrees)")
    bad = ~((x >= 0.0) & (x <= upper))
    if np.any(bad):
        raise ValueError(
            f"{name} must lie in the allowed range [0, {upper:g}] degrees, got {x[bad][0]!r}"
        )
    if np.any(np.diff(x) <= 0.0):
        raise ValueError(f"{name} must be strictly increasing")
    return x


def _check_albedo(albedo: float) -> float:
    """Single-scattering albedo as a float; ValueError outside [0, 1] or for anything but a
    real number (a string or a bool included, as :class:`sss.Layer` has it)."""
    return _real_in("albedo", albedo, "[0, 1]", lambda a: 0.0 <= a <= 1.0)


def _shaped(x: NDArray[np.float64]) -> NDArray[np.float64] | float:
    """A float for a 0-d result, otherwise the array (as :mod:`sss.fresnel` does)."""
    return float(x) if x.ndim == 0 else x


# --------------------------------------------------------------------------------------
# Directions inside the stack (scalar kernels)
# --------------------------------------------------------------------------------------
#
# Everything below up to the table drivers is written for one outside direction (or one
# pair of them) at a time, as scalar numba functions. They are the only implementation:
# the public point functions run them through a small njit loop over the broadcast
# arrays, the table kernels call them at every quadrature node, and ``unscattered`` uses
# the direction and attenuation helpers.


def _outside_cos_sin(theta_deg: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """Cosine (clipped to [0, 1]) and sine of outside polar angles in degrees."""
    theta = np.radians(theta_deg)
    return np.clip(np.cos(theta), 0.0, 1.0), np.sin(theta)


@njit(cache=True, error_model="numpy")
def _directions(cos_ext, sin_ext, n_ext, n, from_top, cos, sin, exists):
    """Cosine and sine of one outside direction in every medium of ``n`` (Snell).

    Parameters
    ----------
    cos_ext, sin_ext : float
        Cosine (in [0, 1]) and sine of the direction in the outside medium.
    n_ext : float
        Index of the outside medium.
    n : numpy.ndarray
        Indices ``[n_above, n_0, ..., n_{L-1}, n_below]``, shape ``(M,)``.
    from_top : bool
        Whether the direction enters from above (True) or from below (False).
    cos, sin : numpy.ndarray
        Output, shape ``(M,)``; 0 where the direction does not exist in that medium.
    exists : numpy.ndarray of bool
        Output, shape ``(M,)``: the direction exists in that medium *and* in every medium
        between it and the outside (above it for ``from_top``, below it otherwise), i.e.
        it is reachable; False past a critical angle on the way (TIR).
    """
    m = n.size
    for j in range(m):
        # Same index: the outside cosine itself (refracted_cos would lose it near grazing).
        c = cos_ext if n[j] == n_ext else _refracted_cos(cos_ext, n_ext, n[j])
        if c >= 0.0:
            cos[j] = c
            sin[j] = min(n_ext * sin_ext / n[j], 1.0)
            exists[j] = True
        else:
            cos[j] = 0.0
            sin[j] = 0.0
            exists[j] = False
    if from_top:
        for j in range(1, m):
            exists[j] = exists[j] and exists[j - 1]
    else:
        for j in range(m - 2, -1, -1):
            exists[j] = exists[j] and exists[j + 1]


@njit(cache=True, error_model="numpy")
def _directions_loop(cos_ext, sin_ext, n_ext, n, from_top, cos, sin, exists):
    """:func:`_directions` for every element of 1-D ``cos_ext``; outputs ``(S, M)``."""
    for s in range(cos_ext.size):
        _directions(cos_ext[s], sin_ext[s], n_ext, n, from_top, cos[s], sin[s], exists[s])


def _internal_directions(
    theta_deg: NDArray[np.float64], n_ext: float, n: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Cosines, sines and reachability of outside directions entering from above.

    Parameters
    ----------
    theta_deg : numpy.ndarray
        Polar angles in the outside medium, degrees, shape ``(S,)``.
    n_ext : float
        Index of the outside medium.
    n : numpy.ndarray
        Indices ``[n_above, n_0, ..., n_{L-1}, n_below]``, shape ``(M,)``.

    Returns
    -------
    cos, sin : numpy.ndarray
        Shape ``(M, S)``; 0 where the direction does not exist in that medium.
    exists : numpy.ndarray of bool
        Shape ``(M, S)``; False in a medium and every medium below it once the direction
        is past a critical angle (see :func:`_directions`).
    """
    cos_ext, sin_ext = _outside_cos_sin(np.ravel(theta_deg))
    cos = np.empty((cos_ext.size, n.size))
    sin = np.empty((cos_ext.size, n.size))
    exists = np.empty((cos_ext.size, n.size), dtype=np.bool_)
    _directions_loop(cos_ext, sin_ext, float(n_ext), n, True, cos, sin, exists)
    return cos.T, sin.T, exists.T


@njit(cache=True, error_model="numpy")
def _transmittance(cos_from, n_from, n_to):
    """Unpolarized power transmittance ``1 - F`` of one crossing."""
    return 1.0 - _fresnel_reflectance(cos_from, n_from, n_to)


@njit(cache=True, error_model="numpy")
def _optical_path(tau, m):
    """Slant optical depth ``tau / m``: 0 for ``tau = 0``, inf for ``m = 0 < tau``."""
    if tau == 0.0:
        return 0.0
    if m > 0.0:
        return tau / m
    return np.inf


@njit(cache=True, error_model="numpy")
def _attenuation_loop(tau, cos, exists, out):
    """``exp(-tau_k / m)`` of layer ``k`` (medium ``k + 1``), 0 where unreachable.

    ``cos`` and ``exists`` have shape ``(M, S)`` (see :func:`_internal_directions`),
    ``out`` shape ``(L, S)``.
    """
    for k in range(tau.size):
        for s in range(cos.shape[1]):
            if exists[k + 1, s]:
                out[k, s] = np.exp(-_optical_path(tau[k], cos[k + 1, s]))
            else:
                out[k, s] = 0.0


@njit(cache=True, error_model="numpy")
def _reflection_depth_factor(tau, m_i, m_o):
    """``[1 - exp(-tau (1/m_i + 1/m_o))] / (m_i + m_o)``; bracket = 1 for ``tau = inf``.

    Written with ``expm1`` so that a thin layer keeps its digits. The value is ``inf`` only
    at ``m_i = m_o = 0`` with ``tau > 0`` (a true divergence of the matched-index law).
    """
    bracket = -np.expm1(-(_optical_path(tau, m_i) + _optical_path(tau, m_o)))
    if bracket == 0.0:
        return 0.0
    msum = m_i + m_o
    if msum > 0.0:
        return bracket / msum
    return np.inf


@njit(cache=True, error_model="numpy")
def _transmission_depth_factor(tau, m_i, m_o):
    """``(exp(-tau/m_o) - exp(-tau/m_i)) / (m_o - m_i)`` for a finite ``tau``, stably.

    The expression is symmetric in ``m_i, m_o``. With ``h = max``, ``l = min`` and
    ``x = tau (h - l) / (h l) >= 0``,

    .. math::

        \\frac{e^{-\\tau/l} - e^{-\\tau/h}}{l - h}
        = e^{-\\tau/h} \\, \\frac{\\tau}{h l} \\, \\frac{1 - e^{-x}}{x},

    and ``(1 - e^{-x})/x = -expm1(-x)/x`` keeps full relative precision down to ``x -> 0``,
    where it tends to 1: the limit ``tau exp(-tau/m) / m^2`` at ``m_i = m_o = m`` is then
    reached continuously, with no cancellation. At ``l = 0`` the value is
    ``exp(-tau/h) / h`` (and 0 when both cosines vanish). Where ``exp(-tau/h)``
    underflows to 0 the value is 0: for a huge finite ``tau`` (1e300 at the horizon,
    1.7e308 anywhere) ``tau / (h l)`` overflows to inf, and the product was ``0 * inf``,
    NaN.
    """
    if tau == 0.0:
        return 0.0
    hi = max(m_i, m_o)
    lo = min(m_i, m_o)
    attenuation = np.exp(-_optical_path(tau, hi))
    if attenuation == 0.0:
        return 0.0
    if lo > 0.0:
        x = tau * (hi - lo) / (hi * lo)
        ratio = -np.expm1(-x) / x if x > 0.0 else 1.0
        return attenuation * (tau / (hi * lo)) * ratio
    return attenuation / hi


def _prepare(
    theta_i: ArrayLike, theta_o: ArrayLike, phi: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    ti = _check_theta("theta_i", theta_i)
    to = _check_theta("theta_o", theta_o)
    ph = _check_phi("phi", phi)
    ti, to, ph = np.broadcast_arrays(ti, to, ph)
    return ti, to, ph


# --------------------------------------------------------------------------------------
# Single scattering: the integrand
# --------------------------------------------------------------------------------------
#
# For fixed theta_i and theta_o the contribution of layer k is
# ``coef_k * p(cos T_k; g_k)`` with ``cos T_k`` linear in ``cos(phi)``:
# ``cos T = -(P_k + Q_k cos(phi))`` above the stack and ``P_k - Q_k cos(phi)`` below it,
# ``P_k = m_ik m_ok``, ``Q_k = s_ik s_ok``. ``_brdf_layers`` / ``_btdf_layers`` compute
# ``coef, P, Q`` (everything but the phase function), ``_scatter_term`` one layer's value
# at one ``cos(phi)``. The integrand is even in phi and depends on it only through
# ``cos(phi)``, so a table needs ``cos`` of its phi nodes once and the ``theta_o`` part
# once per theta node.


@njit(cache=True, error_model="numpy")
def _brdf_layers(ci, si, exi, co, so, exo, tau, alb, n, coef, pp, qq):
    """Per-layer factors of :func:`single_scatter_brdf` for one ``(theta_i, theta_o)``.

    ``ci, si, exi`` and ``co, so, exo`` are the outputs of :func:`_directions` for the
    light and the viewer (both entering from above, outside index ``n[0]``). Fills
    ``coef[k]`` (0 where layer ``k`` contributes nothing), ``pp[k] = m_ik m_ok`` and
    ``qq[k] = s_ik s_ok``; returns whether some ``coef`` is non-zero.
    """
    t_in = 1.0  # product of transmittances of interfaces 0..k, way in
    t_out = 1.0  # the same, way out
    path_above = 0.0  # sum_{j<k} tau_j (1/m_ij + 1/m_oj)
    some = False
    for k in range(tau.size):
        j = k + 1  # medium index of layer k in n
        t_in = t_in * (_transmittance(ci[k], n[k], n[j]) if exi[k] else 0.0)
        t_out = t_out * (_transmittance(co[j], n[j], n[k]) if exo[j] else 0.0)
        weight = alb[k] * t_in * t_out * np.exp(-path_above)
        coef[k] = 0.0
        if exi[j] and exo[j] and weight > 0.0:
            ratio = n[0] / n[j]
            coef[k] = weight * _reflection_depth_factor(tau[k], ci[j], co[j]) * (ratio * ratio)
            some = some or coef[k] != 0.0
        pp[k] = ci[j] * co[j]
        qq[k] = si[j] * so[j]
        path_above = path_above + _optical_path(tau[k], ci[j]) + _optical_path(tau[k], co[j])
    return some


@njit(cache=True, error_model="numpy")
def _btdf_layers(ci, si, exi, co, so, exo, tau, alb, n, coef, pp, qq):
    """Per-layer factors of :func:`single_scatter_btdf` for one ``(theta_i, theta_o)``.

    As :func:`_brdf_layers`, with ``co, so, exo`` the viewer's direction entering from
    below (outside index ``n[-1]``). The way out of layer ``k`` (interfaces
    ``k+1 .. L``, layers ``k+1 .. L-1``) is accumulated from the bottom first, into
    ``coef`` (transmittance) and ``qq`` (optical path), which the second pass overwrites.
    """
    n_layers = tau.size
    t_acc = 1.0
    p_acc = 0.0
    for k in range(n_layers - 1, -1, -1):
        i = k + 1  # interface below layer k, from medium n[i] into n[i + 1]
        t_acc = t_acc * (_transmittance(co[i], n[i], n[i + 1]) if exo[i] else 0.0)
        coef[k] = t_acc
        qq[k] = p_acc
        p_acc = p_acc + _optical_path(tau[k], co[i])
    t_in = 1.0
    path_above = 0.0
    some = False
    n_out = n[n.size - 1]
    for k in range(n_layers):
        j = k + 1
        t_in = t_in * (_transmittance(ci[k], n[k], n[j]) if exi[k] else 0.0)
        weight = alb[k] * t_in * coef[k] * np.exp(-(path_above + qq[k]))
        coef[k] = 0.0
        if exi[j] and exo[j] and weight > 0.0:
            ratio = n_out / n[j]
            coef[k] = weight * _transmission_depth_factor(tau[k], ci[j], co[j]) * (ratio * ratio)
            some = some or coef[k] != 0.0
        pp[k] = ci[j] * co[j]
        qq[k] = si[j] * so[j]
        path_above = path_above + _optical_path(tau[k], ci[j])
    return some


@njit(cache=True, error_model="numpy")
def _scatter_term(coef, pp, qq, g, cos_phi, reflect):
    """One layer's value ``coef p(cos T; g)`` at azimuth cosine ``cos_phi``.

    ``cos T = -(pp + qq cos_phi)`` for reflection (``reflect``; backscatter gives -1) and
    ``pp - qq cos_phi`` for transmission (the forward beam at ``phi = 180`` gives 1).
    """
    cos_t = -(pp + qq * cos_phi) if reflect else pp - qq * cos_phi
    return coef * _hg_density(min(max(cos_t, -1.0), 1.0), g)


@njit(cache=True, error_model="numpy")
def _layer_factors(reflect, ci, si, exi, co, so, exo, tau, alb, n, coef, pp, qq):
    """:func:`_brdf_layers` (``reflect``) or :func:`_btdf_layers`."""
    if reflect:
        return _brdf_layers(ci, si, exi, co, so, exo, tau, alb, n, coef, pp, qq)
    return _btdf_layers(ci, si, exi, co, so, exo, tau, alb, n, coef, pp, qq)


@njit(cache=True, error_model="numpy")
def _point_loop(reflect, cos_i, sin_i, cos_o, sin_o, cos_phi, tau, alb, g, n, out):
    """Single-scatter BRDF (``reflect``) or BTDF at every element of the 1-D inputs.

    ``cos_*``, ``sin_*`` are the outside cosines and sines of the light (above the stack)
    and of the viewer (above for reflection, below for transmission), ``cos_phi`` the
    azimuth cosines; ``out`` receives the values in 1/sr.
    """
    m = n.size
    n_view = n[0] if reflect else n[m - 1]
    ci, si, exi = np.empty(m), np.empty(m), np.empty(m, dtype=np.bool_)
    co, so, exo = np.empty(m), np.empty(m), np.empty(m, dtype=np.bool_)
    coef, pp, qq = np.empty(tau.size), np.empty(tau.size), np.empty(tau.size)
    for s in range(out.size):
        _directions(cos_i[s], sin_i[s], n[0], n, True, ci, si, exi)
        _directions(cos_o[s], sin_o[s], n_view, n, reflect, co, so, exo)
        total = 0.0
        if _layer_factors(reflect, ci, si, exi, co, so, exo, tau, alb, n, coef, pp, qq):
            for k in range(tau.size):
                if coef[k] != 0.0:
                    total += _scatter_term(coef[k], pp[k], qq[k], g[k], cos_phi[s], reflect)
        out[s] = total


def _single_scatter(
    stack: Stack, theta_i: ArrayLike, theta_o: ArrayLike, phi: ArrayLike, reflect: bool
) -> NDArray[np.float64] | float:
    """Checked, broadcast driver of :func:`_point_loop`."""
    check_stack(stack)
    ti, to, ph = _prepare(theta_i, theta_o, phi)
    out = np.zeros(ti.size)
    if reflect or not stack.semi_infinite:
        tau, alb, g, n = stack.arrays()
        cos_i, sin_i = _outside_cos_sin(ti.ravel())
        cos_o, sin_o = _outside_cos_sin(to.ravel())
        cos_phi = np.cos(np.radians(ph.ravel()))
        _point_loop(reflect, cos_i, sin_i, cos_o, sin_o, cos_phi, tau, alb, g, n, out)
    return _shaped(out.reshape(ti.shape))


# --------------------------------------------------------------------------------------
# Single scattering
# --------------------------------------------------------------------------------------


def single_scatter_brdf(
    stack: Stack, theta_i: ArrayLike, theta_o: ArrayLike, phi: ArrayLike
) -> NDArray[np.float64] | float:
    """Direct single-scattering BRDF of an N-layer stack (Hanrahan-Krueger), in 1/sr.

    Paths with exactly one scattering event and no reflection inside the stack: the
    collimated beam refracts down to layer ``k``, scatters once there and the scattered
    radiance refracts up and out. The sum over layers is

    .. math::

        f_{r1} = \\sum_k a_k \\, \\prod_{i=0}^{k} t^{\\downarrow}_i(\\theta_i)
        \\prod_{i=0}^{k} t^{\\uparrow}_i(\\theta_o)
        \\, e^{-\\sum_{j<k} \\tau_j (1/m_{ij} + 1/m_{oj})}
        \\, p(\\cos T; g_k)
        \\, \\frac{1 - e^{-\\tau_k (1/m_{ik} + 1/m_{ok})}}{m_{ik} + m_{ok}}
        \\, \\Big(\\frac{n_\\mathrm{above}}{n_k}\\Big)^2 ,

    with ``cos T = -(m_i m_o + s_i s_o cos(phi))`` in layer ``k`` (backscatter gives
    ``cos T = -1``) and ``t = 1 - F`` the unpolarized Fresnel transmittance of interface
    ``i`` (between media ``n[i]`` and ``n[i+1]`` of :meth:`Stack.arrays`), evaluated with
    the incidence cosine on the side the light comes from. For a semi-infinite layer the
    bracket is 1.

    Derivation. Let ``E = L_i cos(theta_i) dw_i`` be the incident irradiance. The
    horizontal flux of the refracted beam is conserved at an interface except for the
    factor ``t``, and falls as ``exp(-tau/m)`` through a layer, so at optical depth ``t``
    (measured vertically) below the top of layer ``k`` it is ``E' e^{-t/m_i}`` with
    ``E' = E prod t_down exp(-sum_{j<k} tau_j/m_ij)``. A horizontal sheet of optical
    thickness ``dt`` is crossed along the slant path ``dt/m_i`` and so scatters the power
    ``a_k E' e^{-t/m_i} dt / m_i`` per unit area, with ``p(cos T)`` per steradian. Seen
    along ``w_o`` that sheet has radiance ``1/m_o`` times its intensity per unit area,
    and the radiance is attenuated by ``e^{-t/m_o}`` on the way up to the top of the layer:

    .. math::

        L_k = \\frac{a_k p E'}{m_i m_o} \\int_0^{\\tau_k} e^{-t(1/m_i + 1/m_o)} dt
            = a_k p E' \\frac{1 - e^{-\\tau_k (1/m_i + 1/m_o)}}{m_i + m_o}.

    On the way out each crossing multiplies radiance by ``t (n_to/n_from)^2``
    (PHYSICS.md section 3), the index ratios telescope to ``(n_above/n_k)^2``, and each
    layer above attenuates by ``exp(-tau_j/m_oj)``; dividing by ``E`` gives the formula.
    A layer whose internal direction (for ``w_i`` or ``w_o``) does not exist, or does not
    exist in some layer above it, contributes 0 (TIR). The result is reciprocal
    (symmetric in ``theta_i, theta_o``) because ``F`` is the same from both sides of an
    interface at Snell-corresponding angles. One layer under ``n_above = 1`` reduces to
    PHYSICS.md section 5.

    Implementation: the scalar numba kernels ``_brdf_layers`` (all factors but the phase
    function) and ``_scatter_term``, run over the broadcast arguments by ``_point_loop``;
    the tables call the same kernels at their quadrature nodes.

    Parameters
    ----------
    stack : Stack
        The layers (top first) and the ambient indices.
    theta_i, theta_o : array_like
        Polar angles of the light and of the viewer, degrees in [0, 90].
    phi : array_like
        Relative azimuth ``phi_o - phi_i``, degrees (0: light's side, 180: mirror side).

    Returns
    -------
    float or numpy.ndarray
        BRDF in 1/sr, the broadcast shape of the angle arguments.

    Raises
    ------
    ValueError
        If an angle is outside its allowed range.
    """
    return _single_scatter(stack, theta_i, theta_o, phi, True)


def single_scatter_btdf(
    stack: Stack, theta_i: ArrayLike, theta_o: ArrayLike, phi: ArrayLike
) -> NDArray[np.float64] | float:
    """Direct single-scattering BTDF below a finite stack, in 1/sr.

    The transmitted counterpart of :func:`single_scatter_brdf`: the beam refracts down to
    layer ``k``, scatters once and the scattered radiance continues down through layers
    ``k+1 .. L-1`` and leaves the bottom into ``n_below`` at polar angle ``theta_o`` from
    the downward normal. Only the depth integral changes: with ``t`` the optical depth
    below the top of layer ``k``, the way down from the scattering point has optical
    length ``(tau_k - t)/m_o``, and

    .. math::

        \\frac{1}{m_i m_o} \\int_0^{\\tau_k} e^{-t/m_i} e^{-(\\tau_k - t)/m_o} dt
        = \\frac{e^{-\\tau_k/m_o} - e^{-\\tau_k/m_i}}{m_o - m_i},

    with limit ``tau_k exp(-tau_k/m) / m^2`` at ``m_i = m_o = m`` (evaluated stably, see
    ``_transmission_depth_factor``). The contribution of layer ``k`` is

    .. math::

        a_k \\prod_{i=0}^{k} t^{\\downarrow}_i(\\theta_i)
        \\prod_{i=k+1}^{L} t^{\\downarrow}_i(\\theta_o)
        \\, e^{-\\sum_{j<k} \\tau_j/m_{ij} - \\sum_{j>k} \\tau_j/m_{oj}}
        \\, p(\\cos T; g_k) \\, D_k \\, \\Big(\\frac{n_\\mathrm{below}}{n_k}\\Big)^2,

    where the second product runs over the interfaces crossed on the way out, the bottom
    one included, each evaluated with the cosine on the side the light comes from. Both
    directions now propagate downward, so ``cos T = m_i m_o - s_i s_o cos(phi)`` with
    ``phi`` the azimuth of the outgoing propagation direction relative to the light's
    azimuth: the forward direction (``theta_o`` Snell-matched to ``theta_i``,
    ``phi = 180``) gives ``cos T = 1``. A layer that the incident direction cannot
    reach, or from which the outgoing direction cannot reach ``n_below`` (TIR),
    contributes 0.

    Implementation: the scalar numba kernels ``_btdf_layers`` and ``_scatter_term``, as
    for :func:`single_scatter_brdf`.

    Parameters
    ----------
    stack : Stack
        The layers (top first) and the ambient indices.
    theta_i : array_like
        Polar angle of the light above the stack, degrees in [0, 90].
    theta_o : array_like
        Polar angle of the exit direction below the stack from the downward normal,
        degrees in [0, 90].
    phi : array_like
        Azimuth of the outgoing propagation direction relative to the light's, degrees
        (180: the unscattered forward beam).

    Returns
    -------
    float or numpy.ndarray
        BTDF in 1/sr, the broadcast shape of the angle arguments; zeros for a
        semi-infinite stack.

    Raises
    ------
    ValueError
        If an angle is outside its allowed range.
    """
    return _single_scatter(stack, theta_i, theta_o, phi, False)


# --------------------------------------------------------------------------------------
# Table bins
# --------------------------------------------------------------------------------------


def omega_perp(theta_o_edges: ArrayLike, phi_edges: ArrayLike) -> NDArray[np.float64]:
    """Projected solid angle of every (theta_o, phi) table bin, in sr.

    .. math::

        \\Omega_{\\perp,b} = \\int_b \\cos\\theta \\, d\\omega
        = \\int_{p_0}^{p_1}\\int_{t_0}^{t_1} \\cos\\theta \\sin\\theta \\, d\\theta \\, d\\phi
        = \\tfrac12 (\\sin^2 t_1 - \\sin^2 t_0)(p_1 - p_0),

    angles in radians, doubled because the tables fold ``phi`` onto [0, 180] deg: a bin
    ``[p0, p1]`` also collects the directions at ``[-p1, -p0]`` (PHYSICS.md section 2).
    Over the hemisphere (``theta`` 0..90, ``phi`` 0..180) the bins sum to ``pi``. This is
    the one definition of the bin measure; the Monte Carlo tally divides by it.

    Parameters
    ----------
    theta_o_edges : array_like
        Polar bin edges, degrees, strictly increasing in [0, 90]; ``O + 1`` values.
    phi_edges : array_like
        Folded azimuth bin edges, degrees, strictly increasing in [0, 180]; ``P + 1``.

    Returns
    -------
    numpy.ndarray
        Shape ``(O, P)``, steradians.
    """
    t = np.radians(_check_edges("theta_o_edges", theta_o_edges, 90.0))
    p = np.radians(_check_edges("phi_edges", phi_edges, 180.0))
    sin2 = np.sin(t) ** 2
    return np.outer(0.5 * np.diff(sin2), 2.0 * np.diff(p))


@functools.lru_cache(maxsize=16)
def _unit_legendre(n_quad: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gauss-Legendre nodes ``u`` and weights on [0, 1] (cached, read-only)."""
    x, w = leggauss(n_quad)
    u = 0.5 * (x + 1.0)
    wu = 0.5 * w
    u.setflags(write=False)
    wu.setflags(write=False)
    return u, wu


def _gauss_bins(
    edges: NDArray[np.float64], n_quad: int, breakpoints: Sequence[float]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """Quadrature nodes (degrees), weights (radians) and the bin index of each node.

    Each bin ``[e0, e1]`` is split at the breakpoints strictly inside it (and at the bin
    edges that coincide with a breakpoint) and every piece ``[lo, hi]`` gets its own
    ``n_quad``-point Gauss-Legendre rule in a variable ``u`` in [0, 1]:

    - no breakpoint end: ``x = lo + (hi - lo) u`` (plain Gauss-Legendre);
    - breakpoint at ``hi``: ``x = hi - (hi - lo)(1 - u)^2``; at ``lo``:
      ``x = lo + (hi - lo) u^2``; at both: ``x = lo + (hi - lo)(3 v - v^3 + 2)/4`` with
      ``v = 2 u - 1``.

    The maps have zero derivative at a breakpoint end, so the typical critical-angle
    behaviour ``sqrt(|x - x_c|)`` (Fresnel transmittance and internal cosine of a layer at
    its critical angle) becomes a smooth function of ``u`` and the rule keeps its fast
    convergence; a smooth integrand stays smooth.
    """
    u, wu = _unit_legendre(n_quad)
    bps = np.unique(np.asarray(breakpoints, dtype=np.float64)).tolist()
    bp_set = set(bps)
    e = np.asarray(edges, dtype=np.float64).tolist()
    los: list[float] = []
    his: list[float] = []
    owner: list[int] = []
    for b in range(len(e) - 1):
        cuts = [e[b], *(x for x in bps if e[b] < x < e[b + 1]), e[b + 1]]
        los += cuts[:-1]
        his += cuts[1:]
        owner += [b] * (len(cuts) - 1)
    lo = np.array(los)[:, None]
    hi = np.array(his)[:, None]
    width = hi - lo
    at_lo = np.array([x in bp_set for x in los])[:, None]
    at_hi = np.array([x in bp_set for x in his])[:, None]
    both = at_lo & at_hi
    v = 2.0 * u - 1.0
    theta = np.where(
        both,
        lo + width * (3.0 * v - v**3 + 2.0) / 4.0,
        np.where(
            at_hi, hi - width * (1.0 - u) ** 2, np.where(at_lo, lo + width * u * u, lo + width * u)
        ),
    )
    jac = np.where(
        both,
        width * 1.5 * (1.0 - v * v),
        np.where(at_hi, 2.0 * width * (1.0 - u), np.where(at_lo, 2.0 * width * u, width)),
    )
    weights = np.radians(jac * wu)
    return theta.ravel(), weights.ravel(), np.repeat(np.array(owner, dtype=np.intp), n_quad)


@functools.lru_cache(maxsize=128)
def _axis_rule(
    edges: tuple[float, ...], n_quad: int, breakpoints: tuple[float, ...]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """Cached, read-only :func:`_gauss_bins` of checked edges (as a tuple)."""
    rule = _gauss_bins(np.array(edges), n_quad, breakpoints)
    for arr in rule:
        arr.setflags(write=False)
    return rule


class _TableRule(NamedTuple):
    """The tensor quadrature of a (theta_o, phi) table, precomputed once (read-only).

    ``theta``, ``phi``: nodes in degrees; ``cos_theta``, ``sin_theta``: outside cosine
    (clipped to [0, 1]) and sine of the theta nodes; ``w_theta``: theta weights times
    ``cos sin`` (the ``cos dw`` measure); ``bin_theta``, ``bin_phi``: the bin of every
    node; ``cos_phi``, ``w_phi``: azimuth cosines and weights; ``w_phi_bin``: the sum of
    ``w_phi`` over each phi bin (its width in radians, up to rounding); ``norm``:
    ``Omega'_b``, shape ``(O, P)``.
    """

    theta: NDArray[np.float64]
    cos_theta: NDArray[np.float64]
    sin_theta: NDArray[np.float64]
    w_theta: NDArray[np.float64]
    bin_theta: NDArray[np.intp]
    phi: NDArray[np.float64]
    cos_phi: NDArray[np.float64]
    w_phi: NDArray[np.float64]
    bin_phi: NDArray[np.intp]
    w_phi_bin: NDArray[np.float64]
    norm: NDArray[np.float64]


@functools.lru_cache(maxsize=128)
def _table_rule(
    theta_edges: tuple[float, ...],
    phi_edges: tuple[float, ...],
    n_quad: int,
    breakpoints: tuple[float, ...],
    phi_breakpoints: tuple[float, ...] = (),
) -> _TableRule:
    """Cached :class:`_TableRule` for checked edges (as tuples) and ``n_quad``; the
    ``theta`` pieces split at ``breakpoints``, the ``phi`` ones at ``phi_breakpoints``."""
    t_edges = np.array(theta_edges)
    p_edges = np.array(phi_edges)
    th, th_w, th_bin = _axis_rule(theta_edges, n_quad, breakpoints)
    ph, ph_w, ph_bin = _axis_rule(phi_edges, n_quad, phi_breakpoints)
    cos_th, sin_th = _outside_cos_sin(th)
    rad = np.radians(th)
    rule = _TableRule(
        theta=th,
        cos_theta=cos_th,
        sin_theta=sin_th,
        w_theta=th_w * np.cos(rad) * np.sin(rad),
        bin_theta=th_bin,
        phi=ph,
        cos_phi=np.cos(np.radians(ph)),
        w_phi=ph_w,
        bin_phi=ph_bin,
        w_phi_bin=np.bincount(ph_bin, weights=ph_w, minlength=p_edges.size - 1),
        norm=0.5 * omega_perp(t_edges, p_edges),
    )
    for arr in rule:
        arr.setflags(write=False)  # theta, phi, w_phi and the bins are _axis_rule's
    return rule


def _check_table_args(
    theta_i: ArrayLike, theta_o_edges: ArrayLike, phi_edges: ArrayLike, n_quad: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], int]:
    """Checked incident angles (1-D), polar and azimuth edges and ``n_quad`` of a table."""
    ti = np.atleast_1d(_check_theta("theta_i", theta_i))
    if ti.ndim != 1:
        raise ValueError("theta_i must be a scalar or a 1-D array (degrees)")
    t_edges = _check_edges("theta_o_edges", theta_o_edges, 90.0)
    p_edges = _check_edges("phi_edges", phi_edges, 180.0)
    return ti, t_edges, p_edges, check_int("n_quad", n_quad, 1)


def _rule_of(
    t_edges: NDArray[np.float64],
    p_edges: NDArray[np.float64],
    n_quad: int,
    breakpoints: Sequence[float] | None,
    phi_breakpoints: Sequence[float] = (),
) -> _TableRule:
    """The cached rule of checked edges (see :func:`_check_table_args`) and breakpoints."""
    bps = tuple(np.asarray(breakpoints if breakpoints is not None else (), np.float64).ravel())
    return _table_rule(
        tuple(t_edges.tolist()), tuple(p_edges.tolist()), n_quad, tuple(map(float, bps)),
        tuple(map(float, phi_breakpoints)),
    )  # fmt: skip


def _check_table(
    theta_i: ArrayLike,
    theta_o_edges: ArrayLike,
    phi_edges: ArrayLike,
    n_quad: int,
    breakpoints: Sequence[float] | None,
) -> tuple[NDArray[np.float64], _TableRule]:
    """Checked incident angles (1-D) and the cached rule of a table."""
    ti, t_edges, p_edges, n_quad = _check_table_args(theta_i, theta_o_edges, phi_edges, n_quad)
    return ti, _rule_of(t_edges, p_edges, n_quad, breakpoints)


def bin_average(
    func: AngularFunction,
    theta_i: ArrayLike,
    theta_o_edges: ArrayLike,
    phi_edges: ArrayLike,
    n_quad: int = 16,
    breakpoints: Sequence[float] | None = None,
) -> NDArray[np.float64]:
    """Average of ``f(theta_i, theta_o, phi)`` over every table bin, weighted by ``cos dw``.

    .. math::

        \\bar f_b(\\theta_i) = \\frac{1}{\\Omega'_b} \\int_{p_0}^{p_1} \\int_{t_0}^{t_1}
        f(\\theta_i, \\theta, \\phi) \\cos\\theta \\sin\\theta \\, d\\theta \\, d\\phi,
        \\qquad \\Omega'_b = \\tfrac12 (\\sin^2 t_1 - \\sin^2 t_0)(p_1 - p_0),

    which is what a Monte Carlo tally ``W_b / (N Omega_perp_b)`` estimates
    (PHYSICS.md section 2). ``f`` must be even in ``phi`` (isotropic media), so the
    average over the folded bin equals the average over ``[p0, p1]`` alone and
    ``Omega'_b = omega_perp / 2``. Both integrals use tensor Gauss-Legendre rules of
    ``n_quad`` points per bin in ``theta`` and in ``phi``; the ``theta`` interval is
    split at each breakpoint inside it (a kink or jump of ``f``, such as a critical
    angle) so that each rule sees a smooth integrand. The nodes and weights of a given
    set of edges, ``n_quad`` and breakpoints are computed once and cached.

    Parameters
    ----------
    func : callable
        ``func(theta_i, theta_o, phi)`` of broadcasting arrays in degrees, returning an
        array of their broadcast shape (a constant is broadcast).
    theta_i : array_like
        Incident polar angles, degrees in [0, 90]; ``T`` values.
    theta_o_edges : array_like
        Polar bin edges, degrees, strictly increasing in [0, 90]; ``O + 1`` values.
    phi_edges : array_like
        Folded azimuth bin edges, degrees, strictly increasing in [0, 180]; ``P + 1``.
    n_quad : int
        Gauss-Legendre points per bin (per piece) in each of ``theta`` and ``phi``.
    breakpoints : sequence of float, optional
        Polar angles (degrees, finite) at which the ``theta`` intervals are split; those
        outside the edges change nothing.

    Returns
    -------
    numpy.ndarray
        Shape ``(T, O, P)``, in the units of ``func``.
    """
    if breakpoints is not None:
        bps = _float_array("breakpoints", breakpoints)
        if bps.ndim > 1 or not np.all(np.isfinite(bps)):
            raise ValueError(
                f"breakpoints must be a 1-D sequence of finite polar angles (degrees), got "
                f"{breakpoints!r}"
            )
    ti, rule = _check_table(theta_i, theta_o_edges, phi_edges, n_quad, breakpoints)
    n_o, n_p = rule.norm.shape
    w_theta = np.zeros((n_o, rule.theta.size))  # (O, Qt), one non-zero per column
    w_theta[rule.bin_theta, np.arange(rule.theta.size)] = rule.w_theta
    w_phi = np.zeros((n_p, rule.phi.size))  # (P, Qp)
    w_phi[rule.bin_phi, np.arange(rule.phi.size)] = rule.w_phi
    th = rule.theta[:, None]
    ph = rule.phi[None, :]
    out = np.empty((ti.size, n_o, n_p))
    for row, theta in enumerate(ti):
        values = np.asarray(func(np.asarray(theta), th, ph), dtype=np.float64)
        values = np.broadcast_to(values, (th.size, ph.size))
        out[row] = (w_theta @ values @ w_phi.T) / rule.norm
    return out


def _critical_angles(n: NDArray[np.float64], n_ext: float) -> list[float]:
    """Outside polar angles (degrees) at which a medium's internal direction ceases."""
    return [float(np.degrees(np.arcsin(nk / n_ext))) for nk in n if nk < n_ext]


#: Layers with ``|g|`` at least this have their phase function's peak resolved by graded
#: quadrature pieces (:func:`_peak_breakpoints`); below it 16 points a bin are exact to
#: ~1e-15 on 5-degree bins (at g = 0.99: ~3e-6 of the table's largest value); coarser
#: tables also get them below it (:data:`PEAK_WIDTH`).
PEAK_G = 0.95
#: A layer whose phase-function peak, seen outside, has a half-width below this fraction
#: of the widest bin (radians) gets the graded pieces too, whatever its ``|g|``
#: (:func:`_peak_breakpoints`; coarse tables).
PEAK_WIDTH = 0.1
#: Ratio of the graded pieces' widths around a phase-function peak.
_PEAK_RATIO = 3.0


#: Ratio of the graded pieces' widths in ``cos theta_o`` toward the horizon at grazing
#: incidence (:func:`_grazing_breakpoints`).
_GRAZING_RATIO = 3.0
#: A bin edge with a branch point outside it closer than this fraction of the bin's width
#: (in ``cos theta_o``) gets pieces in that bin (:func:`_exit_breakpoints`).
_EDGE_FRACTION = 0.25
#: A layer gets pieces toward where the viewer's cosine in it vanishes when that cosine
#: reaches the layer's optical depth within this many widest bins (:func:`_thin_breakpoints`).
_THIN_SPANS = 10.0
#: The lowest of those pieces ends where the cosine is the optical depth over this.
_THIN_FLOOR = 27.0


def _widest_bin(t_edges: NDArray[np.float64]) -> float:
    """Width of the widest ``theta_o`` bin, radians (the scale the graded pieces end at)."""
    return float(np.radians(np.max(np.diff(t_edges))))


def _branch_square(n_e: float, nk: float) -> float:
    """``b^2 = 1 - (n_k / n_e)^2``, the square of the outside cosine at which the viewer's
    cosine in medium ``n_k`` vanishes (:func:`_exit_breakpoints`), as a product: no
    cancellation for a nearly matched layer."""
    return (n_e - nk) * (n_e + nk) / (n_e * n_e)


def _grazing_breakpoints(
    reflect: bool, cos_i: float, n: NDArray[np.float64], t_edges: NDArray[np.float64]
) -> tuple[float, ...]:
    """Breakpoints (degrees) in ``theta_o`` that resolve the horizon of a BRDF at grazing
    incidence on a layer of (nearly) the index of the medium above.

    Inside layer ``k`` the light runs at the cosine ``c_k`` (``= m_i`` when index-matched),
    and its single scattering leaves through the top with the factor ``1 / (c_k + c_o)``
    (PHYSICS.md section 5), ``c_o`` the viewer's cosine in the layer; weighted by the bin
    measure ``m_o dm_o`` it turns over within a few ``c_k`` of the horizon. At
    ``theta_i = 89.99`` deg on a matched layer (``c_k = 1.7e-4``) that is far below the
    first Gauss node of a 5-degree bin: 16 points left errors of 5e-4 there (1e-5 at 89.9
    deg, 1e-12 at 89 deg). For every layer with ``c_k`` below a tenth of the largest bin
    width (radians), pieces are placed where ``c_o = c_k 3^j`` (``j >= -1``), seen outside
    (``m_o^2 = 1 - (n_k / n_0)^2 (1 - c_o^2)``), and at ``m_o = c_k 3^j`` as well (the two
    agree for a matched layer; a nearly matched one needs both), out to that width. None
    for the BTDF, or where no light enters (``m_i = 0``).
    """
    span = _widest_bin(t_edges)
    if not reflect or not 0.0 < cos_i:
        return ()
    sin2 = 1.0 - cos_i * cos_i
    top = float(np.sin(span))
    out: set[float] = set()
    for nk in n[1:-1]:
        r2 = (nk / n[0]) ** 2
        inside = 1.0 - sin2 / r2  # c_k^2
        if not 0.0 < inside < (0.1 * span) ** 2:
            continue
        c = np.sqrt(inside) / _GRAZING_RATIO
        while c < top:
            outside = 1.0 - r2 * (1.0 - c * c)  # m_o^2 of the viewer's cosine c
            seen = np.sqrt(outside) if outside > 0.0 else 0.0
            # a matched layer sees c itself: one point, not two a rounding error apart
            for m in (c,) if abs(seen - c) <= 1e-9 * c else (c, seen):
                if 0.0 < m < top:
                    out.add(float(np.degrees(np.arccos(m))))
            c *= _GRAZING_RATIO
    return tuple(sorted(out))


def _exit_breakpoints(
    reflect: bool, n: NDArray[np.float64], t_edges: NDArray[np.float64]
) -> tuple[float, ...]:
    """Breakpoints (degrees) in ``theta_o`` that resolve the refraction on the way out
    where a layer has nearly the index of the medium the light leaves into, or where a
    critical angle lies just past a bin edge.

    The viewer's direction has the outside cosine ``m`` in the exit medium ``n_e``
    (``n_above`` for the BRDF, ``n_below`` for the BTDF) and, by Snell, the cosine
    ``c_l`` in medium ``l`` with ``(n_l c_l / n_e)^2 = m^2 - b_l^2``,
    ``b_l^2 = 1 - (n_l / n_e)^2``. The integrand (the transmittances of the interfaces
    on the way out, the depth factor, the attenuation, the phase angle) is analytic in
    ``m`` and in these square roots, so on the viewer's side its only singular points in
    the complex ``m`` plane are the branch points ``m = +-b_l``: real for a layer less
    dense than ``n_e`` (``b_l`` is its critical angle), ``+-i |b_l|`` for a denser one,
    none for ``n_l = n_e`` (``c_l = m``). A Gauss rule on a piece converges at a rate set
    by the distance of the nearest singular point relative to the piece's width. A
    branch point at an end of a piece is taken care of by the maps of
    :func:`_gauss_bins` (the critical angles are breakpoints); one off the piece but
    close to an end, at a distance ``h`` far below the piece's width, is not. A layer of
    ``n_l = n_e (1 + eps)`` has ``|b_l| ~ sqrt(2 eps)`` (0.0014 at ``eps = 1e-6``), and
    its exit transmittance rises from 0 at the horizon to nearly its full value over
    ``m ~ |b_l|``: with 16 points on 5-degree bins the bin averages at the horizon were
    off by up to 8e-6 at any ``theta_i``, in the BRDF and in the BTDF (2.6e-5 in the BRDF
    at 89 deg). Likewise where the integrand starts at a critical angle ``m = b_j``:
    there the branch point ``-b_j`` of the same layer is ``2 b_j`` away, that of a
    slightly denser layer (``b_l`` just below ``b_j``) ``b_j - b_l`` away.

    So for each lower end ``e`` of a piece where the integrand starts, the horizon
    (``e = 0``) and every critical angle (``e = b_j > 0``), ``h`` is the distance from
    ``e`` to the nearest branch point, other than ``e`` itself, of the media whose
    direction exists above ``e`` (``b_l^2 <= e^2``). Where ``h`` is below half the
    widest bin (``span``, in radians; a distance in ``m`` is at most the one in
    ``theta_o``), pieces are placed at ``m = e + h 3^j`` (``j >= -1``) while
    ``h 3^j < 2 span``, graded geometrically like :func:`_grazing_breakpoints`: every
    piece, and the rest of a bin beyond the last point, then has the branch point at
    least half its own width away (in ``m``), where a 16-point Gauss rule converges as
    ``rho^-32``, ``rho >= 2 + sqrt(3)``, i.e. to rounding. For the same reason no pieces
    are needed where ``h >= span / 2``: there are none when all ``|b_l|`` (and, for the
    layers less dense than ``n_e``, their differences) are at least half the widest
    bin, e.g. for layers of 1.3 and 1.5 under or over air on bins of up to 10 degrees, so
    that such tables keep their numbers exactly.

    A bin edge is such a lower end too, for the bin on its normal side: there the branch
    point ``b_l`` of a critical angle just past the edge (toward the horizon) lies outside
    the bin, at the distance ``h = e - b_l`` from its end ``e = cos(edge)``, and is no
    breakpoint of that bin. For ``n_l = 1.3`` under ``n_e = 1.5`` the critical angle is
    60.07 deg, ``h = 0.0011`` is 1.4 % of the width ``w = cos 55 - cos 60`` of the
    55-60 deg bin, and the 16-point rule left 9e-7 to 1.2e-6 there (3.4e-7 in a BTDF;
    ``tau = 1``, ``g = 0.5``). Measured against adaptive quadrature with the critical
    angle moved away from the edge, that error falls as the branch point recedes: 1e-11
    at ``h = 0.1 w``, 1e-14 at ``0.2 w``, rounding from ``0.3 w`` on. So an edge gets
    pieces, at ``m = e + h 3^j`` (``j >= -1``) inside its bin (``h 3^j < w``: every
    piece, and the rest of the bin, again sees the branch point at least half its width
    away), only where ``h < _EDGE_FRACTION w`` (0.25); a critical angle farther from
    every edge leaves the table's numbers as they were. The horizon (edge 90 deg) is
    the end ``e = 0`` above. ``h`` depends on the indices and edges alone, not on
    ``theta_i``.
    """
    n = np.ascontiguousarray(n, dtype=np.float64)
    t_edges = np.ascontiguousarray(t_edges, dtype=np.float64)
    return _exit_pieces(reflect, n.tobytes(), t_edges.tobytes())


@functools.lru_cache(maxsize=1024)
def _exit_pieces(reflect: bool, n_bytes: bytes, edges_bytes: bytes) -> tuple[float, ...]:
    """:func:`_exit_breakpoints` of the indices and edges given as float64 bytes (cached:
    the cases of a sweep mostly share them)."""
    n = np.frombuffer(n_bytes)
    t_edges = np.frombuffer(edges_bytes)
    n_e = float(n[0] if reflect else n[-1])
    span = _widest_bin(t_edges)
    b2 = [_branch_square(n_e, nk) for nk in n[1:-1] if nk != n_e]
    # (lower end e, largest h that gets pieces, extent of the pieces): the horizon and the
    # critical angles, then each edge below 90 deg as the lower end of the bin above it
    ends = [(e, 0.5 * span, 2.0 * span) for e in [0.0] + [float(np.sqrt(x)) for x in b2 if x > 0]]
    m_edges = np.cos(np.radians(t_edges))
    lows, widths = m_edges[1:], m_edges[:-1] - m_edges[1:]
    if b2:  # edges with a branch point nearer than their h_max (a lower bound of h below)
        b = np.sqrt(np.abs(b2))
        near = np.where(np.array(b2) > 0.0, np.abs(lows[:, None] - b), np.hypot(lows[:, None], b))
        candidate = (t_edges[1:] < 90.0) & (near.min(axis=1) < _EDGE_FRACTION * widths)
        for i in np.flatnonzero(candidate):
            ends.append((float(lows[i]), _EDGE_FRACTION * float(widths[i]), float(widths[i])))
    out: set[float] = set()
    for e, h_max, extent in ends:
        dists = []
        for x in b2:
            b = float(np.sqrt(abs(x)))
            if x < 0.0:
                dists.append(float(np.hypot(e, b)))  # +-i b, a denser layer
            elif b < e:
                dists.append(e - b)  # the critical angle of a layer that exists above e
            elif b == e:
                dists.append(2.0 * e)  # -e, the other branch point of e's own layer
        h = min(dists, default=np.inf)
        if not 0.0 < h < h_max:
            continue
        offset = h / _GRAZING_RATIO
        while offset < extent and e + offset < 1.0:
            out.add(float(np.degrees(np.arccos(e + offset))))
            offset *= _GRAZING_RATIO
    return tuple(sorted(out))


def _thin_breakpoints(
    reflect: bool,
    n: NDArray[np.float64],
    tau: NDArray[np.float64],
    t_edges: NDArray[np.float64],
) -> tuple[float, ...]:
    """Breakpoints (degrees) in ``theta_o`` that resolve the depth factors and the
    attenuation of a thin layer where the viewer's cosine in it goes to 0.

    On the way out the viewer's direction crosses layer ``k`` at the cosine ``c_k``, and
    ``tau_k`` enters the integrand only through ``exp(-tau_k / c_k)``: in the attenuation
    of the layers above (BRDF) or below (BTDF) the scattering layer, in the bracket
    ``1 - exp(-tau_k (1/m_i + 1/c_k))`` of the BRDF depth factor and in the
    ``exp(-tau_k / c_k)`` of the BTDF's (PHYSICS.md section 5). The incident side only
    brings ``exp(-tau_k / m_i)``, a constant of the table, however small ``m_i``. As a
    function of ``c_k``, ``exp(-tau_k / c_k)`` has an essential singularity at
    ``c_k = 0`` and turns over where ``c_k ~ tau_k``: with ``1 - exp(-tau/c) ~ tau/c``
    the depth factors fall like ``1/c_k`` down to ``c_k ~ tau_k`` and stay finite below.
    By Snell (see :func:`_exit_breakpoints`) the viewer's outside cosine is
    ``m^2 = b_k^2 + (n_k c_k / n_e)^2``, ``b_k^2 = 1 - (n_k / n_e)^2``, so ``c_k = 0``
    is reached at ``m = e_k``: the horizon ``e_k = 0`` for a layer of the exit index
    (``c_k = m``) and the critical angle ``e_k = b_k`` for a less dense one (``c_k``
    grows like ``sqrt(m - b_k)``). A denser layer never gets there: ``c_k`` is at least
    ``sqrt(1 - (n_e / n_k)^2)``, and ``exp(-tau_k / c_k)``, bounded by 1 where
    ``Re c_k > 0``, is analytic in ``m`` but at the branch points ``+-i |b_k|``, which
    :func:`_exit_breakpoints` resolves where they are near: such a layer needs no
    pieces here. For ``n_k = n_e``, 16 points on 5-degree bins left 7e-7 at
    ``tau = 0.01`` (7e-5 at 1e-3, 1.7e-9 at 0.1, 3e-12 at 0.3) in both tables at any
    ``theta_i``, and more in the BTDF at grazing incidence (2.7e-5 at ``tau = 0.01``,
    ``theta_i = 89.9`` deg); at a critical angle (``n_k = 1.3`` under 1.64) 2e-6 at
    0.01, 3e-10 at 0.3 and 1.7e-12 at ``tau = 1`` (errors against adaptive quadrature of
    the point functions). The scale that matters is ``d(tau)`` below, not ``tau``
    against the bin: ``tau = 0.1`` is wider than a 5-degree bin (0.087) and still left
    1.7e-9.

    So for every layer of finite ``tau_k > 0`` that is not denser than ``n_e``, with
    ``d(c) = m(c) - e_k = (n_k c / n_e)^2 / (m(c) + e_k)`` (no cancellation) the
    distance from ``e_k`` at which the cosine is ``c``, pieces are placed at
    ``m = e_k + d_0 3^j`` (``j >= 0``, ``d_0 = d(tau_k / 27)``) while
    ``d_0 3^j < 2 span`` (``span`` the widest bin in radians): graded geometrically
    toward the singular point ``m = e_k`` as in :func:`_exit_breakpoints`, every piece
    sees it at least half its own width away, and ``|exp(-tau/c)| <= 1`` there, so the
    16-point rule converges as ``(2 + sqrt 3)^-32`` on each; below ``d_0``,
    ``exp(-tau_k / c_k) < e^-27``. Only where ``d(tau_k) < 10 span`` (``_THIN_SPANS``):
    farther away the bins see a smooth enough function (without pieces: 1e-13 to 2e-13
    at ``d`` = 6 to 7 ``span``, 6e-15 at 11.5 for a matched layer of ``tau = 1`` and
    3e-15 at 21 at a critical angle), so thick layers keep their tables' numbers. At the
    other end, the region ``c_k < tau_k`` weighs about ``d(tau_k) / w`` of its bin
    (width ``w``) in the bin average: none are placed where ``d(tau_k) <= 1e-15 span``,
    and none closer to ``e_k`` than that (e.g. ``tau_k = 1e-300``, where ``d`` underflows).
    Points where the viewer's direction cannot reach layer ``k`` from the exit medium
    (below the critical angle of a layer between them, where every term that involves
    ``c_k`` vanishes) are left out. The pieces depend on the indices, depths and edges,
    not on ``theta_i``.
    """
    n = np.ascontiguousarray(n, dtype=np.float64)
    tau = np.ascontiguousarray(tau, dtype=np.float64)
    t_edges = np.ascontiguousarray(t_edges, dtype=np.float64)
    return _thin_pieces(reflect, n.tobytes(), tau.tobytes(), t_edges.tobytes())


@functools.lru_cache(maxsize=1024)
def _thin_pieces(
    reflect: bool, n_bytes: bytes, tau_bytes: bytes, edges_bytes: bytes
) -> tuple[float, ...]:
    """:func:`_thin_breakpoints` of indices, depths and edges as float64 bytes (cached)."""
    n = np.frombuffer(n_bytes)
    tau = np.frombuffer(tau_bytes)
    n_e = float(n[0] if reflect else n[-1])
    span = _widest_bin(np.frombuffer(edges_bytes))
    layers = [float(x) for x in n[1:-1]]
    b2 = [_branch_square(n_e, nk) for nk in layers]
    ends = [float(np.sqrt(x)) if x > 0.0 else 0.0 for x in b2]  # where c_k = 0 (denser: 0)
    out: set[float] = set()
    for k, (tk, nk) in enumerate(zip(tau.tolist(), layers, strict=True)):
        if not 0.0 < tk < np.inf or b2[k] < 0.0:
            continue
        e = ends[k]

        def dist(c: float, e: float = e, x2: float = b2[k], r: float = nk / n_e) -> float:
            y = r * c  # (e = 0 only for a matched layer, r = 1: there d = c exactly)
            return y if e == 0.0 else y * y / (float(np.sqrt(x2 + y * y)) + e)

        floor = 1e-15 * span  # a region of c_k < tau_k this narrow weighs below rounding
        if not floor < dist(tk) < _THIN_SPANS * span:
            continue
        # the media between layer k and the exit medium: below a critical angle of one of
        # them the viewer's direction does not reach layer k
        gate = max(ends[: k + 1] if reflect else ends[k:])
        d = max(dist(tk / _THIN_FLOOR), floor)
        while d < 2.0 * span and e + d < 1.0:
            if e + d > gate:
                out.add(float(np.degrees(np.arccos(e + d))))
            d *= _GRAZING_RATIO
    return tuple(sorted(out))


def _peak_breakpoints(
    reflect: bool,
    sin_i: float,
    g: NDArray[np.float64],
    n: NDArray[np.float64],
    t_edges: NDArray[np.float64],
    p_edges: NDArray[np.float64],
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Breakpoints (degrees) in ``theta_o`` and ``phi`` that resolve the phase-function
    peak of strongly anisotropic layers in a single-scattering table.

    A Henyey-Greenstein density with ``|g| -> 1`` has a peak of half-width about
    ``(1 - |g|)`` radians (at half maximum ``0.77 (1 - |g|) / sqrt(|g|)``). A table sees
    it around three directions:

    - forward (``g > 0``) in the BTDF, around the unscattered beam (outside angle
      ``arcsin(n_above sin theta_i / n_below)``, ``phi = 180``);
    - backward (``g < 0``) in the BRDF, around the retro-direction (``theta_i``,
      ``phi = 0``);
    - forward in the BRDF at grazing incidence, where a slight turn upward leaves an
      index-matched layer at ``theta_o -> 90``, ``phi = 180`` (only when the incident
      light runs within some 20 half-widths of the horizon inside the layer, and the
      layer's escape cone reaches the horizon that closely);
    - backward (``g < 0``) in the BTDF at grazing incidence, likewise: a slight turn
      downward of the backscattered light leaves the bottom of a layer index-matched to
      ``n_below`` at ``theta_o -> 90``, ``phi = 0``. It matters for a thin layer (the way
      out at ``m_o ~ 1 - |g|`` is ``exp(-tau / m_o)``): at ``g = -0.999``,
      ``tau = 1e-3``, ``theta_i = 89.99`` deg the plain rule was 3 % off in that bin
      (2.5e-4 at ``tau = 0.01``, 89.9 deg).

    A Gauss rule on a bin several degrees wide misses such a peak (7 % at ``g = 0.999`` on
    5-degree bins). Pieces graded geometrically toward the peak, of widths ``e, 3 e,
    9 e, ...`` out to the bin width with ``e`` the peak's half-width seen outside (a layer's
    internal angle ``d`` appears outside as ``d n_k m_k / n_ext`` or wider), make every
    piece see a smooth integrand, for any ``|g| < 1``, at a cost growing like
    ``log(bin width / e)``. In ``phi`` the half-width is ``e / sin(theta_peak)``; at
    normal incidence the peak sits at the pole and ``phi`` needs no pieces.

    The first two peaks get pieces where ``|g| >= PEAK_G`` and also, on coarse tables,
    where ``e`` is below ``PEAK_WIDTH`` (0.1) times the widest bin (in ``theta_o`` or
    ``phi``, radians): with the plain 16-point rule the error, relative to the table's
    largest value, grows as ``e / span`` falls, from rounding above 0.15 and 5e-11 at
    0.1 to 5e-8 at 0.05 (``g = 0.95`` on 30-degree ``phi`` bins) and 1e-3 to 1e-2 at
    0.005 (``g = 0.9`` or 0.95 in a table of one bin). On 5-by-10-degree bins the second
    condition needs ``e < 0.017``, which ``|g| < PEAK_G`` reaches only where the peak is
    compressed outside (``n_k m_k / n_ext < 0.7``: near grazing, or a layer less dense
    than the exit medium).

    Returns ``((), ())`` where no layer has such a peak.
    """
    n_ext = n[0] if reflect else n[-1]
    t_span = float(np.max(np.diff(t_edges)))
    p_span = float(np.max(np.diff(p_edges)))
    coarse = PEAK_WIDTH * np.radians(max(t_span, p_span))
    peaks: list[tuple[float, float, float]] = []  # (sin theta_peak outside, phi, e radians)
    s_out = sin_i if reflect else n[0] * sin_i / n[-1]
    if s_out < 1.0:  # a direction of the unscattered light leaves on this side
        widths = []
        for gk, nk in zip(g, n[1:-1], strict=True):
            s_k = n_ext * s_out / nk
            toward = -gk if reflect else gk  # > 0: the peak points toward this side
            if toward <= 0.0 or s_k >= 1.0:
                continue
            e = 0.5 * (1.0 - abs(gk)) * nk * np.sqrt(1.0 - s_k * s_k) / n_ext
            if toward >= PEAK_G or e < coarse:
                widths.append(e)
        if widths:
            peaks.append((s_out, 0.0 if reflect else 180.0, min(widths)))
    # grazing incidence: the forward peak (BRDF) or the backward one (BTDF) near the horizon
    widths = []
    for gk, nk in zip(g, n[1:-1], strict=True):
        s_k = n[0] * sin_i / nk
        if (gk if reflect else -gk) < PEAK_G or s_k >= 1.0:
            continue
        d = 0.5 * (1.0 - abs(gk))
        below = np.arccos(s_k)  # the light's angle below the horizon inside the layer
        above = np.arccos(min(1.0, n_ext / nk))  # the escape cone's gap to the horizon
        if below + above < 40.0 * d:
            widths.append(d)
    if widths:
        peaks.append((1.0, 180.0 if reflect else 0.0, min(widths)))
    if not peaks:
        return (), ()

    def graded(centre: float, e_deg: float, lo: float, hi: float, span: float) -> list[float]:
        out = [centre]
        d = e_deg
        while d < span:
            out += [x for x in (centre - d, centre + d) if lo < x < hi]
            d *= _PEAK_RATIO
        return out

    t_bps: set[float] = set()
    p_bps: set[float] = set()
    for s_p, phi_p, e in peaks:
        theta_p = float(np.degrees(np.arcsin(s_p)))
        t_bps.update(graded(theta_p, float(np.degrees(e)), 0.0, 90.0, t_span))
        if s_p > 0.0:
            e_phi = float(np.degrees(e / s_p))
            if e_phi < p_span:
                p_bps.update(graded(phi_p, e_phi, 0.0, 180.0, p_span))
    return tuple(sorted(t_bps)), tuple(sorted(p_bps))


@njit(cache=True, error_model="numpy")
def _table_kernel(
    reflect,
    cos_i,
    sin_i,
    cos_theta,
    sin_theta,
    w_theta,
    bin_theta,
    cos_phi,
    w_phi,
    bin_phi,
    w_phi_bin,
    tau,
    alb,
    g,
    n,
    out,
):
    """Add ``sum_a sum_b w_theta_a w_phi_b f(theta_i, theta_a, phi_b)`` into ``out[O, P]``.

    ``f`` is the single-scatter BRDF (``reflect``) or BTDF for the light at outside
    cosine/sine ``cos_i, sin_i``; the theta nodes are given by their outside cosines and
    sines and ``w_theta`` includes the ``cos sin`` measure. The light's internal
    directions are computed once, the viewer's once per theta node, and the phi nodes
    only enter through ``cos_phi`` in :func:`_scatter_term`. A layer term whose
    ``qq = s_i s_o`` vanishes (normal incidence) does not depend on phi: it is evaluated
    once per theta node and weighted with ``w_phi_bin``.
    """
    m = n.size
    n_layers = tau.size
    n_view = n[0] if reflect else n[m - 1]
    ci, si, exi = np.empty(m), np.empty(m), np.empty(m, dtype=np.bool_)
    co, so, exo = np.empty(m), np.empty(m), np.empty(m, dtype=np.bool_)
    coef, pp, qq = np.empty(n_layers), np.empty(n_layers), np.empty(n_layers)
    _directions(cos_i, sin_i, n[0], n, True, ci, si, exi)
    n_phi = cos_phi.size
    values = np.empty(n_phi)
    row = np.empty(out.shape[1])
    for a in range(cos_theta.size):
        _directions(cos_theta[a], sin_theta[a], n_view, n, reflect, co, so, exo)
        if not _layer_factors(reflect, ci, si, exi, co, so, exo, tau, alb, n, coef, pp, qq):
            continue  # the integrand vanishes at this theta node (e.g. past TIR)
        flat = 0.0  # the sum of the phi-independent layer terms
        varies = False
        for k in range(n_layers):
            if coef[k] == 0.0:
                continue
            ck, pk, qk, gk = coef[k], pp[k], qq[k], g[k]
            if qk == 0.0:
                flat += _scatter_term(ck, pk, qk, gk, 1.0, reflect)
            else:
                if not varies:  # the phi nodes are zeroed only where some term varies
                    values[:] = 0.0
                varies = True
                for b in range(n_phi):
                    values[b] += _scatter_term(ck, pk, qk, gk, cos_phi[b], reflect)
        for c in range(row.size):
            row[c] = flat * w_phi_bin[c]
        if varies:
            for b in range(n_phi):
                row[bin_phi[b]] += w_phi[b] * values[b]
        ob = bin_theta[a]
        for c in range(row.size):
            out[ob, c] += w_theta[a] * row[c]


def single_scatter_brdf_table(
    stack: Stack,
    theta_i: ArrayLike,
    theta_o_edges: ArrayLike,
    phi_edges: ArrayLike,
    n_quad: int = 16,
) -> NDArray[np.float64]:
    """Bin averages of :func:`single_scatter_brdf` over a (theta_o, phi) table, in 1/sr.

    The ``theta_o`` intervals are split at the critical angles ``arcsin(n_k / n_above)``
    of the layers with ``n_k < n_above``, where a layer's contribution switches off, and,
    for layers with ``|g| >= PEAK_G`` (on coarse tables also below it, where the peak is
    narrower than ``PEAK_WIDTH`` of the widest bin), into pieces graded toward the
    phase function's peak
    where the table sees it (backscattering; forward scattering at grazing incidence; in
    ``theta_o`` and ``phi``, :func:`_peak_breakpoints`), and, at grazing incidence on a
    layer index-matched to the medium above, into pieces graded toward the horizon
    (:func:`_grazing_breakpoints`), and, where a layer's index is so near ``n_above`` that
    ``|1 - (n_k / n_above)^2|`` is below a quarter of the squared widest bin (in radians;
    within about 0.1 % for 5-degree bins), into pieces graded toward the horizon or the
    critical angle next to which its refraction on the way out changes, and, for any
    index, from a bin edge just before a critical angle (:func:`_exit_breakpoints`), and,
    for a thin layer not denser than ``n_above``, into pieces graded toward where the
    viewer's cosine in it vanishes (:func:`_thin_breakpoints`). The result is
    :func:`bin_average` of :func:`single_scatter_brdf` with these breakpoints (same nodes
    and weights; to rounding), evaluated by a numba kernel that computes the
    light's internal directions once, the viewer's once per ``theta_o`` node and only the
    phase function per ``(theta_o, phi)`` node (a one-layer stack with unit albedo, the
    table then scaled by the albedo: see :func:`single_scatter_tables`).

    Parameters
    ----------
    stack : Stack
        The layers and the ambient indices.
    theta_i : array_like
        Incident polar angles, degrees in [0, 90]; ``T`` values.
    theta_o_edges, phi_edges : array_like
        Table edges in degrees (see :func:`bin_average`).
    n_quad : int
        Gauss-Legendre points per bin and dimension.

    Returns
    -------
    numpy.ndarray
        Shape ``(T, O, P)``, 1/sr.
    """
    check_stack(stack)
    return _tables([stack], theta_i, theta_o_edges, phi_edges, n_quad, (1,))[0, 1]


def single_scatter_btdf_table(
    stack: Stack,
    theta_i: ArrayLike,
    theta_o_edges: ArrayLike,
    phi_edges: ArrayLike,
    n_quad: int = 16,
) -> NDArray[np.float64]:
    """Bin averages of :func:`single_scatter_btdf` over a (theta_o, phi) table, in 1/sr.

    The ``theta_o`` intervals are split at the critical angles ``arcsin(n_k / n_below)``
    of the layers with ``n_k < n_below``, for layers with ``g >= PEAK_G`` (or a forward
    peak narrower than ``PEAK_WIDTH`` of the widest bin) into pieces graded toward the
    forward peak around the unscattered beam, and for ``g <= -PEAK_G`` toward the backward
    peak at the horizon at grazing incidence (:func:`_peak_breakpoints`),
    and, where a layer's index is as near ``n_below`` (about 0.1 % for 5-degree bins; see
    :func:`single_scatter_brdf_table`), into pieces graded toward the horizon or a
    critical angle, and, for any index, from a bin edge just before a critical angle
    (:func:`_exit_breakpoints`), and, for a thin layer not denser than ``n_below``,
    toward where the viewer's cosine in it vanishes (:func:`_thin_breakpoints`).
    Zeros for a semi-infinite stack. Evaluated as :func:`single_scatter_brdf_table` is.

    Parameters
    ----------
    stack : Stack
        The layers and the ambient indices.
    theta_i : array_like
        Incident polar angles, degrees in [0, 90]; ``T`` values.
    theta_o_edges, phi_edges : array_like
        Table edges in degrees (see :func:`bin_average`); ``theta_o`` from the downward
        normal, ``phi`` as in :func:`single_scatter_btdf`.
    n_quad : int
        Gauss-Legendre points per bin and dimension.

    Returns
    -------
    numpy.ndarray
        Shape ``(T, O, P)``, 1/sr.
    """
    check_stack(stack)
    return _tables([stack], theta_i, theta_o_edges, phi_edges, n_quad, (0,))[0, 0]


@njit(parallel=True, cache=True, error_model="numpy", nogil=True)
def _tables_many(
    task_case, task_angle, task_reflect, cos_i, sin_i, cos_theta, sin_theta, w_theta,
    bin_theta, cos_phi, w_phi, bin_phi, w_phi_bin, tau, alb, g, n, out,
):  # fmt: skip
    """:func:`_table_kernel` for many (case, angle, side) tasks in parallel.

    ``tau``, ``alb``, ``g`` are ``(C, L)``, ``n`` is ``(C, L + 2)``; task ``k`` adds the
    table of case ``task_case[k]`` at incidence ``task_angle[k]`` into
    ``out[task_case[k], task_reflect[k], task_angle[k]]`` of ``out[C, 2, T, O, P]``
    (side 1 = reflection). Every task writes its own slice.
    """
    for k in prange(task_case.size):
        c, t, r = task_case[k], task_angle[k], task_reflect[k]
        _table_kernel(
            r == 1, cos_i[t], sin_i[t], cos_theta, sin_theta, w_theta, bin_theta, cos_phi,
            w_phi, bin_phi, w_phi_bin, tau[c], alb[c], g[c], n[c], out[c, r, t],
        )  # fmt: skip


def single_scatter_tables(
    stacks: Sequence[Stack],
    theta_i: ArrayLike,
    theta_o_edges: ArrayLike,
    phi_edges: ArrayLike,
    n_quad: int = 16,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`single_scatter_brdf_table` and :func:`single_scatter_btdf_table` of many
    stacks at once (the cases of a sweep), computed in parallel on numba threads.

    The numbers are those of the two single-stack functions (the same code), whatever
    the other stacks of the call. The tables are linear in the albedo: one-layer stacks
    that differ only in albedo (an albedo sweep) share one integration, with unit
    albedo, and each table is its albedo times that one (equal, to rounding, to
    integrating it with its albedo). Stacks of several layers are integrated as they
    are, once per distinct stack.

    Parameters
    ----------
    stacks : sequence of Stack
        The stacks, all with the same number of layers.
    theta_i : array_like
        Incident polar angles, degrees in [0, 90]; ``T`` values.
    theta_o_edges, phi_edges : array_like
        Table edges in degrees (see :func:`bin_average`).
    n_quad : int
        Gauss-Legendre points per bin and dimension.

    Returns
    -------
    tuple of numpy.ndarray
        ``(brdf, btdf)``, each of shape ``(C, T, O, P)``, 1/sr.
    """
    out = _tables(stacks, theta_i, theta_o_edges, phi_edges, n_quad, (1, 0))
    return out[:, 1], out[:, 0]


def _rule_keys(
    reflect: bool,
    n: tuple[float, ...],
    tau: tuple[float, ...],
    g: tuple[float, ...],
    cos_i: tuple[float, ...],
    sin_i: tuple[float, ...],
    t_edges: tuple[float, ...],
    p_edges: tuple[float, ...],
    memo: dict,
) -> tuple[tuple, ...]:
    """The breakpoints of the rule of one side of a stack at each incident angle, as
    ``(theta_o breakpoints, phi breakpoints)`` (see :func:`_tables`).

    The search costs about as much per stack as the tables' kernel. Its parts depend on
    fewer of the stack's numbers: the critical angles and exit pieces on the indices
    only, the thin-layer pieces also on the depths, and the peak and grazing pieces of
    each angle on the indices and asymmetries. ``memo`` (a dict for one call of
    :func:`_tables`) keeps each part, so that it is searched once per distinct value of
    what it depends on: the cases of a sweep mostly share most of them (a sweep of
    depths, its indices and asymmetries).
    """
    te, pe = np.array(t_edges), np.array(p_edges)
    key_n = ("n", reflect, n, t_edges)
    if key_n not in memo:
        na = np.array(n)
        memo[key_n] = tuple(_critical_angles(na[1:-1], na[0] if reflect else na[-1]))
        memo[key_n] += _exit_breakpoints(reflect, na, te)
    key_tau = ("tau", reflect, n, tau, t_edges)
    if key_tau not in memo:
        memo[key_tau] = _thin_breakpoints(reflect, np.array(n), np.array(tau), te)
    key_g = ("g", reflect, n, g, cos_i, sin_i, t_edges, p_edges)
    if key_g not in memo:
        na, ga = np.array(n), np.array(g)
        per_angle = []
        for ci, si in zip(cos_i, sin_i, strict=True):
            peak_t, peak_p = _peak_breakpoints(reflect, si, ga, na, te, pe)
            per_angle.append((peak_t + _grazing_breakpoints(reflect, ci, na, te), peak_p))
        memo[key_g] = per_angle
    bps = memo[key_n] + memo[key_tau]
    return tuple((bps + angle_t, angle_p) for angle_t, angle_p in memo[key_g])


def _tables(
    stacks: Sequence[Stack],
    theta_i: ArrayLike,
    theta_o_edges: ArrayLike,
    phi_edges: ArrayLike,
    n_quad: int,
    sides: tuple[int, ...],
) -> NDArray[np.float64]:
    """Bin averages of the single-scatter BRDF (side 1) and/or BTDF (side 0) of stacks.

    The same quadrature as :func:`bin_average` of the point functions, with the
    ``theta_o`` intervals split at the critical angles of the exit side, at the exit
    pieces of nearly matched layers and of bin edges next to a critical angle
    (:func:`_exit_breakpoints`) and at the pieces of thin layers
    (:func:`_thin_breakpoints`), and, per incident
    angle, at the pieces of grazing incidence (:func:`_grazing_breakpoints`) and both
    axes at the graded pieces of a phase-function peak; the tables that share a rule
    run in one parallel call of :func:`_tables_many`. Returns
    ``out[C, 2, T, O, P]`` (the sides not asked for, and the BTDF of a semi-infinite
    stack, are zeros).
    """
    if isinstance(stacks, Stack) or not isinstance(stacks, Sequence):
        raise ValueError(f"stacks must be a sequence (list) of sss.Stack, got {stacks!r}")
    if not stacks:
        raise ValueError("stacks must hold at least one Stack")
    for k, stack in enumerate(stacks):
        check_stack(stack, f"stacks[{k}]")
    if len({len(s.layers) for s in stacks}) != 1:
        raise ValueError("stacks must all have the same number of layers")
    # the arrays of Stack.arrays, one row per stack
    tau, alb, g = (
        np.array([[getattr(lay, key) for lay in s.layers] for s in stacks], dtype=np.float64)
        for key in ("optical_depth", "albedo", "g")
    )
    n = np.array([[s.n_above, *(lay.n for lay in s.layers), s.n_below] for s in stacks],
                 dtype=np.float64)  # fmt: skip
    ti, t_edges, p_edges, n_quad = _check_table_args(theta_i, theta_o_edges, phi_edges, n_quad)
    cos_i, sin_i = _outside_cos_sin(ti)
    n_layers = tau.shape[1]
    # The tables are linear in each layer's albedo: it enters layer k's terms as a factor
    # (:func:`_brdf_layers`, :func:`_btdf_layers`) and nothing else. A one-layer stack is
    # integrated with unit albedo ("unit"), once per distinct (indices, depth, asymmetry):
    # the cases of an albedo sweep share it, and case c's table is alb[c] * unit. A stack
    # of several layers is integrated as it is, once per distinct stack (splitting it into
    # one unit per layer would repeat the directions' work per layer, for all but albedo
    # sweeps a loss). Which way a stack goes depends on it alone, so its numbers do not
    # depend on the other cases of a call (nor on how a run is split into waves or jobs).
    by_albedo = n_layers == 1
    # kinds: the distinct rows of (indices, depths, asymmetries[, albedos]), in order of
    # first use
    # (a dict of the rows' values, not np.unique(axis=0): numpy turns a Ctrl-C in the
    # Python helpers of its structured-array comparison into a TypeError)
    rows = np.concatenate([n, tau, g] if by_albedo else [n, tau, g, alb], axis=1)
    kind_by_row: dict[tuple[float, ...], int] = {}
    first_case: list[int] = []  # the first case of each kind
    kinds: list[int] = []
    for c, row in enumerate(rows.tolist()):
        kind = kind_by_row.setdefault(tuple(row), len(first_case))
        if kind == len(first_case):
            first_case.append(c)
        kinds.append(kind)
    kind_of = np.array(kinds, dtype=np.int64)
    first = np.array(first_case, dtype=np.int64)
    kind_layers = [
        (tuple(n[c].tolist()), tuple(tau[c].tolist()), tuple(g[c].tolist())) for c in first
    ]
    lit = np.zeros(first.size, dtype=bool)  # some albedo > 0 in some case of the kind
    np.logical_or.at(lit, kind_of, (alb > 0.0).any(axis=1))
    unit_of = np.full(first.size, -1, dtype=np.int64)  # the unit of each kind
    (kind_u,) = np.nonzero(lit)
    unit_of[kind_u] = np.arange(kind_u.size)
    u_kind = kind_u.tolist()
    u_tau, u_g, u_n = tau[first[kind_u]], g[first[kind_u]], n[first[kind_u]]
    out = np.zeros((len(stacks), 2, ti.size, t_edges.size - 1, p_edges.size - 1))
    if not u_kind:
        return out
    u_alb = np.ones((len(u_kind), 1)) if by_albedo else alb[first[kind_u]]
    units = np.zeros((len(u_kind), *out.shape[1:]))
    # the (unit, angle, side) tables that share a quadrature rule (the same critical
    # angles and exit pieces, and the same peak and grazing pieces if any) run together
    groups: dict[tuple, list[tuple[int, int, int]]] = {}
    grid = (tuple(cos_i.tolist()), tuple(sin_i.tolist()), tuple(t_edges.tolist()),
            tuple(p_edges.tolist()))  # fmt: skip
    memo: dict = {}  # the parts of the rules' breakpoints the kinds share
    for v, u in enumerate(u_kind):
        for side in sides:
            if side == 0 and math.isinf(u_tau[v, n_layers - 1]):  # no BTDF below
                continue
            for t, key in enumerate(_rule_keys(side == 1, *kind_layers[u], *grid, memo)):
                groups.setdefault(key, []).append((v, t, side))
    for (bps, phi_bps), tasks_list in groups.items():
        rule = _rule_of(t_edges, p_edges, n_quad, bps, phi_bps)
        tasks = np.array(tasks_list)
        _tables_many(
            tasks[:, 0], tasks[:, 1], tasks[:, 2], cos_i, sin_i, rule.cos_theta,
            rule.sin_theta, rule.w_theta, rule.bin_theta, rule.cos_phi, rule.w_phi,
            rule.bin_phi, rule.w_phi_bin, u_tau, u_alb, u_g, u_n, units,
        )  # fmt: skip
        for v, t, side in tasks_list:
            units[v, side, t] /= rule.norm
    v = unit_of[kind_of]
    has = v >= 0
    if by_albedo:
        out[has] = alb[has, 0, None, None, None, None] * units[v[has]]
    else:
        out[has] = units[v[has]]
    return out


# --------------------------------------------------------------------------------------
# Chandrasekhar: semi-infinite, index-matched, isotropic medium
# --------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _h_nodes(
    albedo: float, n_nodes: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Nodes ``mu_j``, weights ``w_j`` on [0, 1] and the solution ``H(mu_j)``.

    The rule is Gauss-Legendre in ``t`` on [0, 1] with ``mu = t^2`` (``w = 2 t w_t``),
    which clusters nodes at ``mu = 0`` where ``H`` behaves like ``1 + c mu ln(mu)``:
    plain Gauss-Legendre in ``mu`` leaves errors near 1e-7 at ``mu = 1e-4`` with 200
    nodes, the squared rule about 1e-15. The discrete equations
    ``G_i = H_i (sqrt(1-a) + sum_j K_ij H_j) - 1 = 0`` with
    ``K_ij = (a/2) w_j mu_j / (mu_i + mu_j)`` are solved by Newton's method from
    ``H = 1`` (Jacobian ``diag(D) + H_i K_ij``, ``D = sqrt(1-a) + K H``), to a step of
    ``1e-14 max(H)``; it takes at most about 7 steps for every albedo in [0, 1]. The
    fixed-point iteration ``H <- 1/D`` of the same form also converges for ``a < 1`` but
    needs about 500 sweeps at ``a = 0.999``, and at ``a = 1`` it has a period-two mode
    (``H -> c H`` maps to ``H / c``) and does not converge at all.
    """
    x, w = leggauss(n_nodes)
    t = 0.5 * (x + 1.0)
    mu = t * t
    wmu = w * t  # 0.5 w (dt/dx) * 2 t (dmu/dt)
    s = np.sqrt(1.0 - albedo)
    kernel = 0.5 * albedo * (wmu * mu)[None, :] / (mu[:, None] + mu[None, :])
    h = np.ones(n_nodes)
    for _ in range(100):
        d = s + kernel @ h
        step = np.linalg.solve(np.diag(d) + h[:, None] * kernel, 1.0 - h * d)
        h = h + step
        if np.max(np.abs(step)) <= 1e-14 * np.max(h):
            break
    else:  # pragma: no cover - Newton converges in a few steps for a in [0, 1]
        raise RuntimeError(f"H-function Newton iteration did not converge (albedo={albedo})")
    for arr in (mu, wmu, h):
        arr.setflags(write=False)
    return mu, wmu, h


def chandrasekhar_h(
    mu: ArrayLike, albedo: float, n_nodes: int = 200
) -> NDArray[np.float64] | float:
    """Chandrasekhar's H function for isotropic scattering, albedo ``a``.

    ``H`` solves (Bosma and de Rooij 1983 form; PHYSICS.md section 6)

    .. math::

        \\frac{1}{H(\\mu)} = \\sqrt{1 - a}
        + \\frac{a}{2} \\int_0^1 \\frac{\\mu' H(\\mu')}{\\mu + \\mu'} \\, d\\mu'.

    The equation is solved on ``n_nodes`` quadrature nodes (cached per albedo, see
    ``_h_nodes``) and extended to any ``mu`` by Nystrom interpolation, i.e. by evaluating
    the right-hand side with the node values, in the form

    .. math::

        \\frac{a}{2} \\int_0^1 \\frac{\\mu' H(\\mu')}{\\mu + \\mu'} d\\mu'
        = \\frac{a}{2} \\Big[1 - \\mu \\ln\\big(1 + \\tfrac{1}{\\mu}\\big)
        + \\int_0^1 \\frac{\\mu' (H(\\mu') - 1)}{\\mu + \\mu'} d\\mu'\\Big]:

    ``H(0) = 1`` is subtracted and its part integrated exactly, the rest by the rule. For
    ``mu`` near and below the smallest node (1.3e-9 for 200 nodes) the kernel
    ``1 / (mu + mu')`` peaks between the nodes; applied to ``H`` itself, the rule made the
    error ``(a/2) mu`` times its error for ``int_0^1 dmu' / (mu + mu')`` (2 % of that
    integral at ``mu = 1e-9``, 2e-10 in ``H``), whereas ``H(mu') - 1 = O(mu' ln mu')``
    all but vanishes under the peak. The result satisfies ``H(0) = 1`` and
    the zeroth-moment identity ``(a/2) int_0^1 H dmu = 1 - sqrt(1 - a)``; for
    ``n_nodes = 200`` it agrees with a 30-digit evaluation of Chandrasekhar's integral
    representation to 2e-15 (relative) for every ``mu`` in [0, 1] (1e-16 to 1) and ``a``
    in [0, 1].

    Parameters
    ----------
    mu : array_like
        Direction cosines in [0, 1].
    albedo : float
        Single-scattering albedo in [0, 1].
    n_nodes : int
        Number of quadrature nodes.

    Returns
    -------
    float or numpy.ndarray
        ``H(mu)`` (dimensionless, >= 1), the shape of ``mu``.
    """
    a = _check_albedo(albedo)
    m = _float_array("mu", mu, "direction cosines")
    bad = ~((m >= 0.0) & (m <= 1.0))  # also catches NaN
    if np.any(bad):
        raise ValueError(f"mu must lie in the allowed range [0, 1], got {m[bad].ravel()[0]!r}")
    s, q = _h_terms(m, a, check_int("n_nodes", n_nodes, 2))
    return _shaped(1.0 / (s + q))


def _h_terms(m: NDArray[np.float64], a: float, n_nodes: int = 200) -> tuple[float, np.ndarray]:
    """The two terms of ``1 / H(m) = s + q``: ``s = sqrt(1 - a)`` and the integral term
    ``q = (a/2) int_0^1 mu H(mu) / (m + mu) dmu``, evaluated as

    .. math::

        q = \\frac{a}{2} \\Big[1 - m \\ln\\big(1 + \\tfrac{1}{m}\\big)
            + \\sum_j w_j \\frac{\\mu_j (H_j - 1)}{m + \\mu_j}\\Big],

    i.e. ``H(0) = 1`` subtracted and its part integrated exactly (see
    :func:`chandrasekhar_h`)."""
    nodes, weights, h = _h_nodes(a, n_nodes)
    rest = np.sum((weights * nodes * (h - 1.0)) / (m[..., None] + nodes), axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):  # m ln(1 + 1/m) -> 0 at m = 0
        m_log = np.where(m > 0.0, m * (np.log1p(m) - np.log(m)), 0.0)
    return float(np.sqrt(1.0 - a)), 0.5 * a * ((1.0 - m_log) + rest)


def chandrasekhar_brdf(
    theta_i: ArrayLike, theta_o: ArrayLike, albedo: float
) -> NDArray[np.float64] | float:
    """BRDF of a semi-infinite, index-matched, isotropic medium, all orders, in 1/sr.

    .. math::

        f_r = \\frac{a}{4 \\pi} \\frac{H(m_i) H(m_o)}{m_i + m_o},
        \\qquad m = \\cos\\theta,

    independent of azimuth (Chandrasekhar 1960; PHYSICS.md section 6). Only valid for
    ``n = n_above``, ``g = 0`` and an infinitely thick layer; the caller sees to that.

    Parameters
    ----------
    theta_i, theta_o : array_like
        Polar angles of light and viewer, degrees in [0, 90].
    albedo : float
        Single-scattering albedo in [0, 1].

    Returns
    -------
    float or numpy.ndarray
        BRDF in 1/sr, the broadcast shape of the angles; it diverges as both angles go to
        90 deg (``cos(90 deg)`` is 6.1e-17 in floating point, so the value there is about
        ``a / (4 pi 1.2e-16)``, finite).
    """
    a = _check_albedo(albedo)
    ti, to = np.broadcast_arrays(_check_theta("theta_i", theta_i), _check_theta("theta_o", theta_o))
    m_i = np.clip(np.cos(np.radians(ti)), 0.0, 1.0)
    m_o = np.clip(np.cos(np.radians(to)), 0.0, 1.0)
    h_i = np.asarray(chandrasekhar_h(m_i, a))
    h_o = np.asarray(chandrasekhar_h(m_o, a))
    with np.errstate(divide="ignore", invalid="ignore"):
        value = a * _INV_4PI * h_i * h_o / (m_i + m_o)
    return _shaped(np.where(a == 0.0, 0.0, value))


def chandrasekhar_reflectance(theta_i: ArrayLike, albedo: float) -> NDArray[np.float64] | float:
    """Total (all orders) reflectance of the Chandrasekhar medium, fraction of incident power.

    Integrating :func:`chandrasekhar_brdf` over the outgoing hemisphere,

    .. math::

        R(m_i) = 2\\pi \\int_0^1 f_r \\, \\mu \\, d\\mu
        = H(m_i) \\frac{a}{2} \\int_0^1 \\frac{\\mu H(\\mu)}{m_i + \\mu} d\\mu
        = H(m_i) \\Big(\\frac{1}{H(m_i)} - \\sqrt{1 - a}\\Big) = 1 - H(m_i)\\sqrt{1 - a},

    by the defining equation of ``H``. It is evaluated as the middle form,
    ``q / (sqrt(1 - a) + q)`` with ``q = 1/H - sqrt(1 - a)`` the integral term: the same
    number without the cancellation of ``1 - H sqrt(1 - a)`` at small albedo (where
    ``R ~ (a/2) (1 - m ln(1 + 1/m))`` would keep only ``1e-16 / R`` relative accuracy).

    Parameters
    ----------
    theta_i : array_like
        Incident polar angle, degrees in [0, 90].
    albedo : float
        Single-scattering albedo in [0, 1].

    Returns
    -------
    float or numpy.ndarray
        Reflectance (dimensionless, 0..1), the shape of ``theta_i``.
    """
    a = _check_albedo(albedo)
    m = np.clip(np.cos(np.radians(_check_theta("theta_i", theta_i))), 0.0, 1.0)
    s, q = _h_terms(m, a)
    return _shaped(q / (s + q))


def chandrasekhar_brdf_table(
    theta_i: ArrayLike,
    theta_o_edges: ArrayLike,
    phi_edges: ArrayLike,
    albedo: float,
    n_quad: int = 16,
) -> NDArray[np.float64]:
    """Bin averages of :func:`chandrasekhar_brdf` over a (theta_o, phi) table, in 1/sr.

    :func:`bin_average` of :func:`chandrasekhar_brdf`, with the ``theta_o`` intervals of
    each incident angle split where :func:`single_scatter_brdf_table` splits them for an
    index-matched layer at grazing incidence (:func:`_grazing_breakpoints`): the factor
    ``1 / (m_i + m_o)`` weighted by ``m_o dm_o`` turns over within a few ``m_i`` of the
    horizon, far below the first Gauss node of a 5-degree bin at ``theta_i = 89.99`` deg
    (``m_i = 1.7e-4``), where the plain 16-point rule was off by 5e-4 in the bin at the
    horizon (1e-5 at 89.9 deg). Incident angles farther from grazing (``m_i`` above a
    tenth of the widest bin, in radians) get no pieces and keep their numbers.

    Parameters
    ----------
    theta_i : array_like
        Incident polar angles, degrees in [0, 90]; ``T`` values.
    theta_o_edges, phi_edges : array_like
        Table edges in degrees (see :func:`bin_average`).
    albedo : float
        Single-scattering albedo in [0, 1].
    n_quad : int
        Gauss-Legendre points per bin and dimension.

    Returns
    -------
    numpy.ndarray
        Shape ``(T, O, P)``, 1/sr (constant along ``P``).
    """
    a = _check_albedo(albedo)
    ti, t_edges, p_edges, n_quad = _check_table_args(theta_i, theta_o_edges, phi_edges, n_quad)
    cos_i, _ = _outside_cos_sin(ti)
    matched = np.ones(3)  # n_above, the layer and n_below: all index-matched

    def brdf(t_i, t_o, ph):
        return np.asarray(chandrasekhar_brdf(t_i, t_o, a)) + 0.0 * ph

    out = np.empty((ti.size, t_edges.size - 1, p_edges.size - 1))
    for row, (theta, c) in enumerate(zip(ti, cos_i, strict=True)):
        pieces = _grazing_breakpoints(True, float(c), matched, t_edges)
        out[row] = bin_average(brdf, [theta], t_edges, p_edges, n_quad, pieces)[0]
    return out


def lommel_seeliger_brdf(
    theta_i: ArrayLike, theta_o: ArrayLike, albedo: float
) -> NDArray[np.float64] | float:
    """Lommel-Seeliger BRDF ``a / (4 pi (m_i + m_o))``, in 1/sr.

    The order-1 part of :func:`chandrasekhar_brdf` (``H = 1 + O(a)``), and the
    ``n = 1``, ``g = 0``, semi-infinite case of :func:`single_scatter_brdf`.

    Parameters
    ----------
    theta_i, theta_o : array_like
        Polar angles of light and viewer, degrees in [0, 90].
    albedo : float
        Single-scattering albedo in [0, 1].

    Returns
    -------
    float or numpy.ndarray
        BRDF in 1/sr, the broadcast shape of the angles.
    """
    a = _check_albedo(albedo)
    ti, to = np.broadcast_arrays(_check_theta("theta_i", theta_i), _check_theta("theta_o", theta_o))
    msum = np.clip(np.cos(np.radians(ti)), 0.0, 1.0) + np.clip(np.cos(np.radians(to)), 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        value = a * _INV_4PI / msum
    return _shaped(np.where(a == 0.0, 0.0, value))


# --------------------------------------------------------------------------------------
# Unscattered light
# --------------------------------------------------------------------------------------


def unscattered(
    stack: Stack, theta_i: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Exact unscattered totals: ``(R_specular, R_direct, T_direct)``, each of shape ``(T,)``.

    Model (the one the Monte Carlo kernel uses). A collimated beam keeps its direction
    (up to sign) when it reflects specularly, so unscattered light in layer ``k`` always
    travels at the internal cosine ``m_k`` of ``theta_i``. It loses the fraction
    ``1 - A_k``, ``A_k = exp(-tau_k / m_k)``, on each traverse of layer ``k`` (absorbed or
    scattered: either way it is no longer unscattered), and at interface ``i`` (between
    media ``n[i]`` and ``n[i+1]``) it is reflected with the unpolarized Fresnel power
    reflectance ``r_i`` and transmitted with ``t_i = 1 - r_i``. ``r_i`` is the same from
    both sides at Snell-corresponding angles, and ``r_i = 1`` under TIR. Intensities add
    (no interference).

    Adding method. Let ``R_i`` and ``T_i`` be the reflectance and the transmittance (into
    ``n_below``) of the sub-stack made of interfaces ``i..L`` and layers ``i..L-1``, for
    light arriving on interface ``i`` from above. Then ``R_L = r_L``, ``T_L = t_L``, and
    summing the geometric series of bounces between interface ``i`` and the sub-stack
    ``i+1`` below layer ``i``,

    .. math::

        R_i = r_i + \\frac{t_i^2 A_i^2 R_{i+1}}{1 - r_i A_i^2 R_{i+1}}, \\qquad
        T_i = \\frac{t_i A_i T_{i+1}}{1 - r_i A_i^2 R_{i+1}}.

    The light leaving upward through interface ``i`` crosses it from below, with the
    same ``t_i``; the returning light reflected back down at it uses the same ``r_i``.
    Only the from-above quantities of each sub-stack are needed because the only thing
    above sub-stack ``i+1`` is interface ``i``. Then ``R_specular = r_0``,
    ``R_direct = R_0 - r_0`` (computed as the second term, without cancellation) and
    ``T_direct = T_0``. A semi-infinite last layer has ``A = 0``, so ``T_direct = 0``.
    For one layer under and over air (``r_0 = r_1 = r``) this gives the classic
    ``R = r + (1-r)^2 r A^2 / (1 - r^2 A^2)``, ``T = (1-r)^2 A / (1 - r^2 A^2)``.
    Where the direction does not exist in a medium (TIR), the interface above it has
    ``r = 1, t = 0`` and nothing below it matters.

    Parameters
    ----------
    stack : Stack
        The layers and the ambient indices.
    theta_i : array_like
        Incident polar angles, degrees in [0, 90]; ``T`` values.

    Returns
    -------
    R_specular, R_direct, T_direct : numpy.ndarray
        Fractions of the incident power, each of shape ``(T,)``.
    """
    check_stack(stack)
    ti = np.atleast_1d(_check_theta("theta_i", theta_i))
    if ti.ndim != 1:
        raise ValueError("theta_i must be a scalar or a 1-D array (degrees)")
    tau, _, _, n = stack.arrays()
    n_layers = tau.size
    cos, _, exists = _internal_directions(ti, n[0], n)  # exists: reachable from above
    # Interface i, light from medium n[i] (TIR -> r = 1); unreachable media get t = 0.
    r = np.ones((n_layers + 1, ti.size))
    for i in range(n_layers + 1):
        r[i] = np.where(exists[i], reflectance(cos[i], n[i], n[i + 1]), 1.0)
    t = 1.0 - r
    # Layer k (medium k + 1) round-trip factor; 0 where the direction does not exist.
    trans = np.empty((n_layers, ti.size))
    _attenuation_loop(tau, cos, exists, trans)
    sub_r = r[n_layers].copy()
    sub_t = t[n_layers].copy()
    bounce = np.zeros(ti.size)
    for i in range(n_layers - 1, -1, -1):
        a2r = trans[i] ** 2 * sub_r
        denom = 1.0 - r[i] * a2r  # > 0 wherever t_i > 0
        safe = np.where(t[i] > 0.0, denom, 1.0)
        bounce = np.where(t[i] > 0.0, t[i] ** 2 * a2r / safe, 0.0)
        sub_t = np.where(t[i] > 0.0, t[i] * trans[i] * sub_t / safe, 0.0)
        sub_r = r[i] + bounce
    return r[0].copy(), bounce, sub_t
