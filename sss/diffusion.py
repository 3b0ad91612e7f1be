"""Diffusion approximation for totals: the dipole (semi-infinite) and the multipole (slab).

A cheap model of the multiply scattered light, for the ``"auto"`` method of sss to pick
where it is accurate (PHYSICS.md section 7: about 1% only for reduced albedo near 1 and
index-matched boundaries; 10-80% wrong at albedo 0.9, n = 1.5 or g = 0.75). Everything
here is a closed form or a converged quadrature: no Monte Carlo.

Units and conventions
---------------------
Totals are fractions of the incident power (dimensionless), BRDF values are in 1/sr,
angles are polar angles in degrees in [0, 90] (PHYSICS.md sections 1 and 2). Because the
media are laterally infinite, the totals depend only on optical quantities, so all
lengths are measured in *transport mean free paths* ``1/mu_t'`` with

.. math::

    \\mu_s' = \\mu_s (1 - g), \\qquad \\mu_t' = \\mu_a + \\mu_s' = \\mu_t (1 - a g), \\qquad
    \\alpha' = \\frac{\\mu_s'}{\\mu_t'} = \\frac{a (1 - g)}{1 - a g}, \\qquad
    \\tau' = \\mu_t' d = \\tau (1 - a g),

(reduced scattering coefficient, reduced extinction, reduced albedo and transport optical
depth of a layer of albedo ``a = mu_s/mu_t`` and optical depth ``tau = mu_t d``; the
Henyey-Greenstein phase function enters only through ``g``, the similarity relation of
diffusion theory). In these units the diffusion coefficient (Jensen et al. 2001's choice)
and the effective transport coefficient are

.. math::

    D = \\frac{1}{3 \\mu_t'} = \\frac13, \\qquad
    \\sigma_{tr} = \\sqrt{3 \\mu_a \\mu_t'} = \\sqrt{3 (1 - \\alpha')}.

Model (Jensen, Marschner, Levoy & Hanrahan 2001, "A Practical Model for Subsurface Light
Transport"; Donner & Jensen 2005, "Light Diffusion in Multi-Layered Translucent
Materials"). ``z`` is the depth below the top surface (pointing into the medium).

1. *Entry.* A collimated beam at ``theta_i`` enters with the Fresnel transmittance
   ``1 - F(theta_i)`` (``F`` from :func:`sss.fresnel.reflectance`, ambient ``n_above`` into
   the layer ``n``) and travels along the refracted direction, internal cosine
   ``m_t = cos(theta_t)``.
2. *Source.* The reduced collision density of the beam is ``mu_t' exp(-mu_t' s)`` along
   the path ``s``; the model replaces it by one isotropic point source of strength
   ``alpha'`` (the fraction of the collisions that scatter) at the mean collision
   distance ``s = 1/mu_t'``, i.e. at depth

   .. math:: z_r = \\cos\\theta_t / \\mu_t'  \\qquad (\\texttt{source\\_depth="refracted"}).

   At normal incidence this is the classic ``z_r = 1/mu_t'`` (one transport mean free path).
   ``source_depth="normal"`` keeps ``z_r = 1/mu_t'`` at every angle, which is Jensen's
   BSSRDF convention (his ``S_d`` ignores the incident direction). The default is
   ``"refracted"`` because it is where the collisions of an oblique beam actually are on
   average (only depth matters for totals; the lateral offset does not), and because it
   is the one that tracks the exact answer: for ``n = 1``, ``g = 0``, ``a = 0.99`` it is
   within 1.1% of Chandrasekhar's total reflectance from 0 to 89 deg, while the
   ``"normal"`` convention is 8% low at 60 deg and 17% low at 89 deg (tested). The price
   is that the BRDF built from it (:func:`dipole_brdf`) is not reciprocal.
3. *Boundary.* Light that diffuses up to the surface is partly reflected back inside. The
   diffusion boundary condition ``phi - 2 A D d(phi)/dz = 0`` (with ``z`` the inward
   normal) makes the fluence vanish on the *extrapolated boundary* a distance

   .. math::

       z_b = 2 A D, \\qquad A = \\frac{1 + F_{dr}}{1 - F_{dr}}, \\qquad
       F_{dr}(\\eta) = 2 \\int_0^1 F(\\mu; \\eta \\to 1) \\, \\mu \\, d\\mu

   outside the surface, with ``F_dr`` the diffuse (hemispherical, cosine-weighted)
   Fresnel reflectance on the *inside* of the interface, ``eta = n / n_above`` at the top
   and ``eta = n / n_below`` at the bottom of a slab (:func:`diffuse_fresnel_reflectance`).
   Matched indices give ``F_dr = 0``, ``A = 1``, ``z_b = 2/3`` transport mean free paths.
4. *Images.* In an infinite medium a unit isotropic point source gives the fluence
   ``phi = exp(-sigma_tr rho) / (4 pi D rho)`` at distance ``rho``. The zero of ``phi`` on
   a plane is enforced by a negative image mirrored in that plane. The flux through a
   plane at distance ``h`` from the source, integrated over the whole plane (Fick's law
   ``J = -D grad phi``, with ``r`` the lateral distance, ``rho^2 = r^2 + h^2`` and
   ``r dr = rho d rho``), is

   .. math::

       \\int_h^\\infty 2\\pi\\rho \\, \\frac{h (1 + \\sigma_{tr}\\rho)
       e^{-\\sigma_{tr}\\rho}}{4\\pi\\rho^3} \\, d\\rho = \\tfrac12 e^{-\\sigma_{tr} h},

   directed away from the source. Summing the sources with their signs gives the totals
   (the diffuse exitance of the dipole, as in Jensen's ``R_d``; PHYSICS.md's
   ``R_diffuse`` and ``T_diffuse`` after the entry factor ``1 - F(theta_i)``).

Semi-infinite medium (dipole): a real source at ``z_r`` and a negative image at
``-z_v``, ``z_v = z_r + 2 z_b = z_r + 4 A D``, so per unit transmitted power

.. math::

    \\rho_d = \\frac{\\alpha'}{2}\\Big(e^{-\\sigma_{tr} z_r} + e^{-\\sigma_{tr} z_v}\\Big)
    \\;\\overset{z_r = 1/\\mu_t'}{=}\\;
    \\frac{\\alpha'}{2}\\Big(1 + e^{-\\frac43 A \\sqrt{3(1-\\alpha')}}\\Big)
    e^{-\\sqrt{3(1-\\alpha')}},

Jensen et al.'s formula, and ``R_diffuse = (1 - F(theta_i)) rho_d``. Limits: ``rho_d -> 1``
as ``alpha' -> 1`` (no absorption: everything that enters comes back out), with
``1 - rho_d = (1 + 2A/3) sqrt(3 (1 - alpha')) + O(1 - alpha')`` at ``z_r = 1``; for ``n = 1``
this is ``2.887 sqrt(1 - a)``, against the exact ``H(1) sqrt(1 - a) = 2.908 sqrt(1 - a)``
(Chandrasekhar, PHYSICS.md section 6).

Finite slab (multipole, Donner & Jensen 2005): a slab of transport thickness ``d = tau'``
needs the fluence to vanish on both extrapolated boundaries, at ``z = -z_b0`` (top) and
``z = d + z_b1`` (bottom), ``L = d + z_b0 + z_b1`` apart. Mirroring in both planes gives
the doubly infinite lattice of images

.. math::

    z^+_k = z_r + 2 k L, \\qquad z^-_k = -2 z_{b0} - z_r - 2 k L, \\qquad k \\in \\mathbb{Z},

(positive and negative; for ``z_b0 = z_b1 = z_b`` these are Donner and Jensen's
``z_{r,i} = 2i(d + 2 z_b) + z_r``, ``z_{v,i} = 2i(d + 2z_b) - z_r - 2 z_b``). With the
signed plane fluxes ``sgn(h) exp(-sigma_tr |h|) / 2``,

.. math::

    R = \\frac{\\alpha'}{2} \\sum_k \\Big[\\operatorname{sgn}(z^+_k) e^{-\\sigma_{tr}|z^+_k|}
        - \\operatorname{sgn}(z^-_k) e^{-\\sigma_{tr}|z^-_k|}\\Big], \\qquad
    T = \\frac{\\alpha'}{2} \\sum_k \\Big[\\operatorname{sgn}(d - z^+_k)
        e^{-\\sigma_{tr}|d - z^+_k|} - \\operatorname{sgn}(d - z^-_k)
        e^{-\\sigma_{tr}|d - z^-_k|}\\Big].

For ``|k| >= 1`` every image lies on a fixed side of both surfaces, so each of the eight
sequences of terms is geometric with ratio ``q = exp(-2 sigma_tr L)``; the series is
summed in order of ``|k|`` and stopped when the bound on the rest, (the terms of the next
order) / (1 - q), is below ``1e-12``. Summing the geometric series in closed form gives

.. math::

    R = \\alpha' \\cosh(\\sigma_{tr} z_{b0})
        \\frac{\\sinh(\\sigma_{tr}(L - u))}{\\sinh(\\sigma_{tr} L)}, \\qquad
    T = \\alpha' \\cosh(\\sigma_{tr} z_{b1})
        \\frac{\\sinh(\\sigma_{tr} u)}{\\sinh(\\sigma_{tr} L)}, \\qquad u = z_r + z_{b0},

(``u`` is the distance of the source from the top extrapolated boundary), which is also the
one-dimensional diffusion solution for a plane source; at ``sigma_tr = 0`` (``alpha' = 1``)
it becomes ``R = (L - u)/L``, ``T = u/L``, ``R + T = 1``. The image sum needs
about ``14 / (sigma_tr L)`` orders, so for a nearly conservative medium (``sigma_tr L``
below about ``2e-3``, more than ``MAX_IMAGE_ORDER`` orders) :func:`dipole_slab` evaluates this
closed form, the exact limit of the series, instead. As ``L -> inf`` it tends to the
dipole (``sinh(x (L-u))/sinh(x L) -> exp(-x u)``) and ``T -> 0``.

Range (:func:`validity`; outside it every model function raises :class:`ModelRangeError`):

- one homogeneous layer: several layers are accepted only if they all have the same
  albedo, ``g`` and ``n`` (they are then one layer of the summed optical depth);
  otherwise "multi-layer diffusion is not implemented; use Monte Carlo";
- reduced albedo ``alpha' >= MIN_REDUCED_ALBEDO = 0.5``: diffusion needs scattering to
  dominate absorption; at ``alpha' = 0.5`` the dipole is already 24% below the exact
  total reflectance (isotropic, ``n = 1``, normal incidence), 30% at 0.3, 37% as
  ``alpha' -> 0``;
- transport optical depth ``tau' >= MIN_TRANSPORT_DEPTH = 2``: the source sits one
  transport mean free path deep, so a slab must be thicker than 1 for it to be inside at
  all, and below a couple of transport mean free paths the unscattered and the
  low-order light that diffusion does not describe dominate the transmission. Even at
  the threshold the model is poor for ``T``: at normal incidence with ``n = 1``, ``g = 0``
  and ``tau' = 2`` the source is in the middle of the slab, so ``R = T``, and against
  adding-doubling (iadpython, diffuse parts) ``T_diffuse`` is 44-50% high for
  ``alpha' = 0.9 .. 0.999``; with ``n = 1``, ``g = 0`` and ``alpha' >= 0.99`` it is within 8%
  at ``tau' = 4`` (``R`` within 1.2%) and within 1.5% at ``tau' = 10`` (numbers measured
  once while writing this module; the error map of PHYSICS.md section 7 is the authority);
- finite inputs (angles, indices, albedo, ``g``; ``tau = inf`` only for a semi-infinite
  last layer). Every result is checked to be finite before it is returned.
"""

from __future__ import annotations

import functools
import math
from typing import Literal, NamedTuple

import numpy as np
from numpy.polynomial.legendre import leggauss
from numpy.typing import ArrayLike, NDArray

from .fresnel import reflectance, refracted_cosine
from .stack import Stack

__all__ = [
    "ModelRangeError",
    "MIN_REDUCED_ALBEDO",
    "MIN_TRANSPORT_DEPTH",
    "MAX_IMAGE_ORDER",
    "SERIES_TOLERANCE",
    "DiffusionTotals",
    "diffuse_fresnel_reflectance",
    "reduced_albedo",
    "validity",
    "dipole_reflectance",
    "dipole_brdf",
    "dipole_btdf",
    "dipole_slab",
]

#: Smallest reduced albedo ``alpha' = mu_s' / (mu_a + mu_s')`` accepted (inclusive).
MIN_REDUCED_ALBEDO = 0.5
#: Smallest transport optical depth ``tau' = (mu_a + mu_s (1 - g)) d`` accepted (inclusive).
MIN_TRANSPORT_DEPTH = 2.0
#: Largest image order ``|k|`` summed before the slab series switches to its closed form.
MAX_IMAGE_ORDER = 10_000
#: Bound on the neglected tail of the image series (absolute, fraction of incident power).
SERIES_TOLERANCE = 1e-12

#: Gauss-Legendre nodes of the hemispherical Fresnel integrals (converged to ~1e-16).
_N_FRESNEL_NODES = 64

SourceDepth = Literal["refracted", "normal"]
FdrMethod = Literal["exact", "fit"]
SlabMethod = Literal["images", "closed"]


class ModelRangeError(ValueError):
    """The diffusion model does not apply to this input (the message says why and the range)."""


class DiffusionTotals(NamedTuple):
    """Diffuse totals of the diffusion model, fractions of the incident power.

    Attributes
    ----------
    R_diffuse : float or numpy.ndarray
        Diffuse reflectance (leaves the top), shape of ``theta_i``.
    T_diffuse : float or numpy.ndarray
        Diffuse transmittance (leaves the bottom; 0 for a semi-infinite medium).
    """

    R_diffuse: float | NDArray[np.float64]
    T_diffuse: float | NDArray[np.float64]


# --------------------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------------------


def _check_theta(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """Polar angles in degrees as a float array; ModelRangeError outside [0, 90] or NaN."""
    try:
        x = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ModelRangeError(f"{name} must be a number of degrees in [0, 90]") from None
    bad = ~((x >= 0.0) & (x <= 90.0))  # also catches NaN and inf
    if np.any(bad):
        raise ModelRangeError(
            f"{name} must be finite and lie in the allowed range [0, 90] degrees, "
            f"got {x[bad].ravel()[0]!r}"
        )
    return x


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} = {value!r}; allowed: {', '.join(map(repr, allowed))}")


def _finite(name: str, x: NDArray[np.float64] | float) -> None:
    """Guarantee: no NaN or inf ever leaves this module."""
    if not np.all(np.isfinite(x)):
        raise ModelRangeError(
            f"{name}: the diffusion model gave a non-finite value for this input "
            "(outside its numerical range); use Monte Carlo"
        )


def _shaped(x: NDArray[np.float64]) -> NDArray[np.float64] | float:
    """A float for a 0-d result, otherwise the array (as :mod:`sss.analytic` does)."""
    return float(x) if x.ndim == 0 else x


# --------------------------------------------------------------------------------------
# Diffuse Fresnel reflectance
# --------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=256)
def _fresnel_nodes(
    n1: float, n2: float, n_nodes: int = _N_FRESNEL_NODES
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """The rule of :func:`_hemispherical_reflectance` for integrals over ``mu`` in [0, 1]
    of functions with the square-root branch point of the crossing ``n1 -> n2`` at the
    critical cosine ``mu_c`` (0 for ``n1 <= n2``): ``(mu_c, mu, weights)`` on
    ``[mu_c, 1]`` (``mu = mu_c + s^2``, Gauss-Legendre in ``s``, the ``2 s`` of ``dmu``
    in the weights)."""
    mu_c = math.sqrt(1.0 - (n2 / n1) ** 2) if n1 > n2 else 0.0
    x, w = leggauss(n_nodes)
    s_max = math.sqrt(1.0 - mu_c)
    s = 0.5 * s_max * (x + 1.0)
    return mu_c, np.minimum(mu_c + s * s, 1.0), 0.5 * s_max * w * 2.0 * s


def _hemispherical_reflectance(n1: float, n2: float, n_nodes: int = _N_FRESNEL_NODES) -> float:
    """``2 int_0^1 F(mu; n1 -> n2) mu dmu`` for light in ``n1`` crossing into ``n2``.

    For ``n1 > n2`` the integrand is 1 (total internal reflection) for ``mu`` below the
    critical cosine ``mu_c = sqrt(1 - (n2/n1)^2)``, which contributes ``mu_c^2``. Above it
    the refracted cosine is ``sqrt(1 - (n1/n2)^2 (1 - mu^2))``, which behaves like
    ``sqrt(mu - mu_c)``: ``F`` has a square-root branch point at ``mu_c``. The substitution
    ``mu = mu_c + s^2`` (``dmu = 2 s ds``) removes it, the integrand is analytic in ``s`` on
    ``[0, sqrt(1 - mu_c)]`` and Gauss-Legendre converges geometrically (64 nodes: 1e-16).
    For ``n1 <= n2`` there is no critical angle (``mu_c = 0``) and the same rule is used.
    """
    if n1 == n2:
        return 0.0
    mu_c, mu, w = _fresnel_nodes(n1, n2, n_nodes)
    f = np.asarray(reflectance(mu, n1, n2), dtype=np.float64)
    return float(mu_c * mu_c + 2.0 * np.sum(w * f * mu))


def _fdr_fit(eta: float) -> float:
    """Polynomial fits of the internal diffuse Fresnel reflectance (see the public doc)."""
    if eta >= 1.0:
        return -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta
    return -0.4399 + 0.7099 / eta - 0.3319 / eta**2 + 0.0636 / eta**3


def diffuse_fresnel_reflectance(
    eta: ArrayLike, method: FdrMethod = "exact"
) -> NDArray[np.float64] | float:
    """Diffuse Fresnel reflectance ``F_dr`` on the inside of an interface (dimensionless).

    The fraction of a uniform (isotropic-radiance) field inside a medium of relative index
    ``eta = n_inside / n_outside`` that the interface reflects back inside: the
    cosine-weighted hemispherical average of the unpolarized Fresnel reflectance,

    .. math::

        F_{dr}(\\eta) = \\frac{\\int F \\cos\\theta \\, d\\omega}{\\int \\cos\\theta \\,
        d\\omega} = 2 \\int_0^1 F(\\mu; \\eta \\to 1) \\, \\mu \\, d\\mu,

    with ``F`` from :func:`sss.fresnel.reflectance` (``n1 = eta``, ``n2 = 1``; ``F`` depends
    on the ratio only). For ``eta > 1`` the range ``mu < sqrt(1 - 1/eta^2)`` is totally
    reflected and contributes ``1 - 1/eta^2``, so ``F_dr -> 1`` as ``eta -> inf``;
    ``F_dr(1) = 0``. The outside-incidence counterpart obeys
    ``1 - F_dr,ext = eta^2 (1 - F_dr)`` (Fresnel reciprocity and Snell's ``mu dmu`` relation).

    Parameters
    ----------
    eta : array_like
        Relative index ``n_inside / n_outside``, finite and > 0.
    method : {"exact", "fit"}
        ``"exact"``: the integral by Gauss-Legendre quadrature after removing the
        square-root branch point at the critical angle (accurate to ~1e-15).
        ``"fit"``: for ``eta >= 1`` the polynomial quoted by Jensen et al. 2001 (after
        Egan & Hilgeman), ``F_dr = -1.440/eta^2 + 0.710/eta + 0.668 + 0.0636 eta``; for
        ``eta < 1`` the companion fit
        ``-0.4399 + 0.7099/eta - 0.3319/eta^2 + 0.0636/eta^3``. Measured against "exact"
        the fit is within 1.6e-3 for ``1 <= eta <= 2`` (the worst point is ``eta = 1``,
        where it gives 0.0016 instead of 0), 5.1e-3 at 2.5 and 1.6e-2 at 3, and within
        1.7e-3 for ``0.5 <= eta < 1`` (0.29 off at 0.3: do not use it there; tested).

    Returns
    -------
    float or numpy.ndarray
        ``F_dr`` in [0, 1], the shape of ``eta``.

    Raises
    ------
    ModelRangeError
        If ``eta`` is not finite and positive.
    """
    _check_choice("method", method, ("exact", "fit"))
    try:
        e = np.asarray(eta, dtype=np.float64)
    except (TypeError, ValueError):
        raise ModelRangeError(f"eta must be a number in (0, inf), got {eta!r}") from None
    bad = ~((e > 0.0) & (e < np.inf))
    if np.any(bad):
        raise ModelRangeError(
            f"eta = {e[bad].ravel()[0]!r} outside allowed range (0, inf) (finite, positive)"
        )
    fn = _fdr_fit if method == "fit" else (lambda v: _hemispherical_reflectance(v, 1.0))
    out = np.array([fn(float(v)) for v in e.ravel()], dtype=np.float64).reshape(e.shape)
    _finite("diffuse_fresnel_reflectance", out)
    return _shaped(out)


def _boundary_a(eta: float, method: FdrMethod) -> float:
    """``A = (1 + F_dr) / (1 - F_dr)`` for the relative index ``eta`` (>= 1 for every eta)."""
    f = float(diffuse_fresnel_reflectance(eta, method))
    if not f < 1.0:
        raise ModelRangeError(
            f"diffuse Fresnel reflectance F_dr = {f} for eta = {eta}: the boundary is totally "
            "reflecting and the extrapolated boundary is at infinity; allowed eta keeps "
            "F_dr < 1"
        )
    return (1.0 + f) / (1.0 - f)


# --------------------------------------------------------------------------------------
# The medium the model sees
# --------------------------------------------------------------------------------------


def reduced_albedo(albedo: float, g: float) -> float:
    """Reduced albedo ``alpha' = mu_s (1-g) / (mu_a + mu_s (1-g)) = a (1-g) / (1 - a g)``.

    Parameters
    ----------
    albedo : float
        Single-scattering albedo ``a`` in [0, 1].
    g : float
        Henyey-Greenstein asymmetry in (-1, 1).

    Returns
    -------
    float
        ``alpha'`` in [0, 1] (dimensionless); equals ``a`` for ``g = 0`` and 1 for ``a = 1``.
    """
    a = float(albedo)
    gg = float(g)
    if not (0.0 <= a <= 1.0 and -1.0 < gg < 1.0):
        raise ModelRangeError(
            f"albedo = {albedo!r}, g = {g!r} outside allowed ranges [0, 1] and (-1, 1)"
        )
    return a * (1.0 - gg) / (1.0 - a * gg)


class _Medium(NamedTuple):
    """One homogeneous layer in transport units (see the module docstring)."""

    alpha: float  # reduced albedo alpha'
    depth: float  # transport optical depth tau' (inf: semi-infinite)
    n: float
    n_above: float
    n_below: float

    @property
    def semi_infinite(self) -> bool:
        return math.isinf(self.depth)


def _reduce(stack: Stack) -> _Medium:
    """The single homogeneous medium of ``stack``, or ModelRangeError naming the reason."""
    if not isinstance(stack, Stack):
        raise ModelRangeError(f"expected a sss.stack.Stack, got {type(stack).__name__}")
    layers = stack.layers
    top = layers[0]
    for i, lay in enumerate(layers[1:], start=1):
        differ = [
            name
            for name, u, v in (
                ("albedo", top.albedo, lay.albedo),
                ("g", top.g, lay.g),
                ("n", top.n, lay.n),
            )
            if not math.isclose(u, v, rel_tol=1e-12, abs_tol=0.0)
        ]
        if differ:
            raise ModelRangeError(
                f"multi-layer diffusion is not implemented; use Monte Carlo (layers 0 and {i} "
                f"differ in {', '.join(differ)}; the diffusion model allows one homogeneous "
                "layer, or several with equal albedo, g and n)"
            )
    values = {
        "albedo": top.albedo,
        "g": top.g,
        "n": top.n,
        "n_above": stack.n_above,
        "n_below": stack.n_below,
    }
    for name, v in values.items():
        if not math.isfinite(v):
            raise ModelRangeError(f"{name} = {v} is not finite; allowed: finite values")
    tau = math.fsum(lay.optical_depth for lay in layers)
    if math.isnan(tau) or (math.isinf(tau) and not stack.semi_infinite):
        raise ModelRangeError(f"optical depth = {tau} is not a number in [0, inf)")
    alpha = reduced_albedo(top.albedo, top.g)
    if not alpha >= MIN_REDUCED_ALBEDO:
        raise ModelRangeError(
            f"reduced albedo alpha' = a (1 - g) / (1 - a g) = {alpha:.6g} (albedo {top.albedo:g}, "
            f"g {top.g:g}) is below {MIN_REDUCED_ALBEDO:g}: absorption is too strong for the "
            f"diffusion approximation; allowed range [{MIN_REDUCED_ALBEDO:g}, 1]"
        )
    depth = math.inf if stack.semi_infinite else tau * (1.0 - top.albedo * top.g)
    if not depth >= MIN_TRANSPORT_DEPTH:
        raise ModelRangeError(
            f"transport optical depth tau' = tau (1 - a g) = {depth:.6g} is below "
            f"{MIN_TRANSPORT_DEPTH:g} transport mean free paths: the layer is too thin for "
            f"diffusion; allowed range [{MIN_TRANSPORT_DEPTH:g}, inf]"
        )
    return _Medium(alpha, depth, top.n, stack.n_above, stack.n_below)


def validity(stack: Stack) -> tuple[bool, str]:
    """Whether the diffusion model of this module applies to ``stack``, and why (not).

    The checks are those of the module docstring ("Range"): one homogeneous layer (or
    several with equal albedo, g and n), reduced albedo ``>= MIN_REDUCED_ALBEDO``,
    transport optical depth ``>= MIN_TRANSPORT_DEPTH``, finite inputs. "Applicable" means
    the model gives a finite, meaningful number, not that it is accurate: its error is to
    be read off the measured error map (PHYSICS.md section 7).

    Parameters
    ----------
    stack : Stack
        The layers and the ambient indices.

    Returns
    -------
    tuple of (bool, str)
        ``(True, summary)`` if every model function accepts the stack, else
        ``(False, reason)`` with the message the functions would raise.
    """
    try:
        med = _reduce(stack)
    except ModelRangeError as err:
        return False, str(err)
    kind = "semi-infinite" if med.semi_infinite else f"slab of tau' = {med.depth:.6g}"
    return True, (
        f"diffusion applicable: one homogeneous {kind} layer, reduced albedo "
        f"alpha' = {med.alpha:.6g} >= {MIN_REDUCED_ALBEDO:g}, relative index "
        f"{med.n / med.n_above:.6g}; accurate to ~1% only for alpha' near 1 and matched "
        "indices (PHYSICS.md section 7)"
    )


# --------------------------------------------------------------------------------------
# Entry and source
# --------------------------------------------------------------------------------------


def _entry(
    med: _Medium, theta_i: NDArray[np.float64], source_depth: SourceDepth
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Fresnel transmittance ``1 - F(theta_i)`` and the source depth ``z_r`` (transport units).

    Under total reflection from outside (``n < n_above`` past the critical angle) the
    transmittance is 0 and ``z_r`` is set to 1 (it then multiplies nothing).
    """
    cos_i = np.clip(np.cos(np.radians(theta_i)), 0.0, 1.0)
    t_in = 1.0 - np.asarray(reflectance(cos_i, med.n_above, med.n), dtype=np.float64)
    if source_depth == "normal":
        return t_in, np.ones_like(cos_i)
    if med.n == med.n_above:
        m_t = cos_i
    else:
        m_t = np.asarray(refracted_cosine(cos_i, med.n_above, med.n), dtype=np.float64)
    tir = m_t < 0.0
    return np.where(tir, 0.0, t_in), np.where(tir, 1.0, m_t)


def _closed_slab(
    alpha: float, sigma: float, z_r: NDArray[np.float64], d: float, zb0: float, zb1: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Closed form of the image series (module docstring), per unit transmitted power.

    Written with exponentials of non-positive arguments and ``expm1`` so that nothing
    overflows for thick slabs or large ``A`` and nothing cancels for small ``sigma``:
    ``cosh(s z_b0) sinh(s (L-u)) / sinh(s L)
    = (e^{-s z_r} + e^{-s (z_r + 2 z_b0)})/2 * expm1(-2 s (L-u)) / expm1(-2 s L)``, and
    ``cosh(s z_b1) sinh(s u) / sinh(s L)
    = (e^{-s (d - z_r)} + e^{-s (d - z_r + 2 z_b1)})/2 * expm1(-2 s u) / expm1(-2 s L)``.
    """
    u = z_r + zb0
    if math.isinf(d):
        if sigma == 0.0:
            return np.full_like(z_r, alpha), np.zeros_like(z_r)
        r = 0.5 * alpha * (np.exp(-sigma * z_r) + np.exp(-sigma * (z_r + 2.0 * zb0)))
        return r, np.zeros_like(z_r)
    big_l = d + zb0 + zb1
    if sigma == 0.0:
        return alpha * (big_l - u) / big_l, alpha * u / big_l
    den = np.expm1(-2.0 * sigma * big_l)
    r = (
        0.5
        * alpha
        * (np.exp(-sigma * z_r) + np.exp(-sigma * (z_r + 2.0 * zb0)))
        * np.expm1(-2.0 * sigma * (big_l - u))
        / den
    )
    t = (
        0.5
        * alpha
        * (np.exp(-sigma * (d - z_r)) + np.exp(-sigma * (d - z_r + 2.0 * zb1)))
        * np.expm1(-2.0 * sigma * u)
        / den
    )
    return r, t


def _image_terms(
    sigma: float, d: float, z: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Signed total fluxes of unit sources at depths ``z``: up through 0, down through d."""
    up = np.sign(z) * 0.5 * np.exp(-sigma * np.abs(z))
    h = d - z
    down = np.sign(h) * 0.5 * np.exp(-sigma * np.abs(h))
    return up, down


def _image_slab(
    alpha: float, sigma: float, z_r: NDArray[np.float64], d: float, zb0: float, zb1: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], int] | None:
    """The image series summed to a tail bound ``SERIES_TOLERANCE``, per transmitted power.

    Returns ``(R, T, K)`` with ``K`` the highest image order summed, or None when more than
    ``MAX_IMAGE_ORDER`` orders would be needed (then the caller uses the closed form).
    """
    big_l = d + zb0 + zb1
    q = math.exp(-2.0 * sigma * big_l)
    if q >= 1.0:  # sigma = 0: the series does not converge absolutely
        return None
    # orders needed: the |k| = K + 1 terms are about exp(-2 sigma K L) (times <= 4)
    needed = math.log(4.0 * alpha / (SERIES_TOLERANCE * (1.0 - q))) / (2.0 * sigma * big_l)
    if needed > MAX_IMAGE_ORDER:
        return None

    def order(k: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        ks = (k,) if k == 0 else (k, -k)
        r = np.zeros_like(z_r)
        t = np.zeros_like(z_r)
        size = np.zeros_like(z_r)
        for kk in ks:
            pos = z_r + 2.0 * kk * big_l
            neg = -2.0 * zb0 - z_r - 2.0 * kk * big_l
            up_p, dn_p = _image_terms(sigma, d, pos)
            up_n, dn_n = _image_terms(sigma, d, neg)
            r += up_p - up_n
            t += dn_p - dn_n
            size += np.abs(up_p) + np.abs(up_n) + np.abs(dn_p) + np.abs(dn_n)
        return r, t, size

    r_sum, t_sum, _ = order(0)
    for k in range(1, MAX_IMAGE_ORDER + 1):
        r_k, t_k, size = order(k)
        r_sum += r_k
        t_sum += t_k
        # from |k| = 1 on each sequence is geometric with ratio q: bound the rest by it
        if alpha * float(np.max(size)) * q / (1.0 - q) < SERIES_TOLERANCE:
            return alpha * r_sum, alpha * t_sum, k
    return None  # pragma: no cover - excluded by the estimate of the orders needed


def _per_transmitted(
    med: _Medium,
    z_r: NDArray[np.float64],
    fdr_method: FdrMethod,
    method: SlabMethod,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Diffuse ``(R, T)`` per unit power transmitted into the medium (transport units)."""
    sigma = math.sqrt(3.0 * (1.0 - med.alpha))
    zb0 = 2.0 * _boundary_a(med.n / med.n_above, fdr_method) / 3.0  # z_b = 2 A D, D = 1/3
    if med.semi_infinite:
        return _closed_slab(med.alpha, sigma, z_r, math.inf, zb0, 0.0)
    zb1 = 2.0 * _boundary_a(med.n / med.n_below, fdr_method) / 3.0
    if method == "images":
        summed = _image_slab(med.alpha, sigma, z_r, med.depth, zb0, zb1)
        if summed is not None:
            return summed[0], summed[1]
    return _closed_slab(med.alpha, sigma, z_r, med.depth, zb0, zb1)


# --------------------------------------------------------------------------------------
# Public model functions
# --------------------------------------------------------------------------------------


def dipole_slab(
    stack: Stack,
    theta_i: ArrayLike = 0.0,
    *,
    source_depth: SourceDepth = "refracted",
    fdr_method: FdrMethod = "exact",
    method: SlabMethod = "images",
) -> DiffusionTotals:
    """Diffuse reflectance and transmittance of one layer by the multipole (image) sum.

    ``R_diffuse = (1 - F(theta_i)) R`` and ``T_diffuse = (1 - F(theta_i)) T`` with ``R, T``
    the image sums of the module docstring (Donner & Jensen 2005's multipole for a slab,
    with the extrapolated boundaries ``z_b0 = 2 A(n/n_above) D`` on top and
    ``z_b1 = 2 A(n/n_below) D`` at the bottom, source at ``z_r`` per ``source_depth``). A
    semi-infinite stack gives the dipole (:func:`dipole_reflectance`) and ``T_diffuse = 0``.
    The model has no unscattered light: compare ``R_diffuse``, ``T_diffuse`` with the
    diffuse totals of PHYSICS.md section 2, not with ``T_direct``. Bounds (from the closed
    form): ``0 <= R <= R_semi-infinite``, ``R + T <= alpha'`` per transmitted power for equal
    boundaries, with equality at ``alpha' = 1``.

    Parameters
    ----------
    stack : Stack
        One homogeneous layer (or several equal ones) over ``n_below``; see :func:`validity`.
    theta_i : array_like
        Incident polar angles, degrees in [0, 90].
    source_depth : {"refracted", "normal"}
        Source depth ``cos(theta_t)/mu_t'`` (default) or ``1/mu_t'`` at every angle.
    fdr_method : {"exact", "fit"}
        How ``F_dr`` of the boundary term is computed (:func:`diffuse_fresnel_reflectance`).
    method : {"images", "closed"}
        ``"images"``: the image series, truncated when the bound on its tail is below
        ``SERIES_TOLERANCE`` (the closed form is used instead when that needs more than
        ``MAX_IMAGE_ORDER`` orders, i.e. for a nearly conservative medium);
        ``"closed"``: the closed form of the series (equal to 1e-12).

    Returns
    -------
    DiffusionTotals
        ``(R_diffuse, T_diffuse)``, fractions of the incident power, shape of ``theta_i``.

    Raises
    ------
    ModelRangeError
        Outside the model's range (see :func:`validity`) or for a non-finite input.
    """
    _check_choice("source_depth", source_depth, ("refracted", "normal"))
    _check_choice("fdr_method", fdr_method, ("exact", "fit"))
    _check_choice("method", method, ("images", "closed"))
    med = _reduce(stack)
    ti = _check_theta("theta_i", theta_i)
    t_in, z_r = _entry(med, ti, source_depth)
    r, t = _per_transmitted(med, z_r, fdr_method, method)
    r_out = t_in * np.asarray(r)
    t_out = t_in * np.asarray(t)
    _finite("dipole_slab R_diffuse", r_out)
    _finite("dipole_slab T_diffuse", t_out)
    return DiffusionTotals(_shaped(r_out), _shaped(t_out))


def dipole_reflectance(
    stack: Stack,
    theta_i: ArrayLike = 0.0,
    *,
    source_depth: SourceDepth = "refracted",
    fdr_method: FdrMethod = "exact",
) -> NDArray[np.float64] | float:
    """Total diffuse reflectance of a semi-infinite medium by the classical dipole.

    .. math::

        R_d(\\theta_i) = \\big(1 - F(\\theta_i)\\big) \\, \\frac{\\alpha'}{2}
        \\Big(e^{-\\sigma_{tr} z_r} + e^{-\\sigma_{tr} (z_r + 4 A D)}\\Big),

    (Jensen et al. 2001; derivation in the module docstring) with ``sigma_tr =
    sqrt(3 (1 - alpha'))``, ``D = 1/3``, ``A = (1 + F_dr)/(1 - F_dr)``, ``F_dr`` the
    internal diffuse Fresnel reflectance at ``eta = n / n_above``, ``F(theta_i)`` the
    Fresnel reflectance of the entry, and ``z_r = cos(theta_t)`` (``source_depth=
    "refracted"``) or 1 (``"normal"``), all lengths in transport mean free paths. At
    normal incidence it is Jensen's
    ``(alpha'/2)(1 + exp(-(4/3) A sqrt(3(1-alpha')))) exp(-sqrt(3(1-alpha')))`` times
    ``1 - F(0)``. ``R_d -> 1 - F(theta_i)`` as ``alpha' -> 1``.

    Parameters
    ----------
    stack : Stack
        A semi-infinite homogeneous medium (last layer infinitely thick; layers above it,
        if any, with the same albedo, g and n). Use :func:`dipole_slab` for a finite layer.
    theta_i : array_like
        Incident polar angles, degrees in [0, 90].
    source_depth : {"refracted", "normal"}
        Source depth convention (module docstring, point 2).
    fdr_method : {"exact", "fit"}
        How ``F_dr`` is computed (:func:`diffuse_fresnel_reflectance`).

    Returns
    -------
    float or numpy.ndarray
        ``R_diffuse`` (fraction of the incident power), the shape of ``theta_i``.

    Raises
    ------
    ModelRangeError
        For a finite stack, outside the model's range (:func:`validity`), or for a
        non-finite input.
    """
    med = _reduce(stack)
    if not med.semi_infinite:
        raise ModelRangeError(
            f"dipole_reflectance models a semi-infinite medium, but this stack is a finite "
            f"slab (tau' = {med.depth:.6g}); use dipole_slab, or an infinitely thick last layer"
        )
    out = np.asarray(
        dipole_slab(
            stack, theta_i, source_depth=source_depth, fdr_method=fdr_method, method="closed"
        ).R_diffuse
    )
    return _shaped(out)


def dipole_brdf(
    stack: Stack,
    theta_i: ArrayLike,
    theta_o: ArrayLike,
    phi: ArrayLike = 0.0,
    *,
    source_depth: SourceDepth = "refracted",
    fdr_method: FdrMethod = "exact",
) -> NDArray[np.float64] | float:
    """Diffuse BRDF implied by the diffusion model (Jensen's form, normalized), in 1/sr.

    .. math::

        f_r(\\theta_i, \\theta_o) = \\frac{1}{\\pi} \\,
        \\big(1 - F(\\theta_i)\\big) \\, \\rho_d(\\theta_i) \\,
        \\frac{1 - F(\\theta_o)}{C}, \\qquad
        C = 2 \\int_0^1 \\big(1 - F(\\mu)\\big) \\mu \\, d\\mu = 1 - F_{dr,ext}
          = \\eta^2 \\big(1 - F_{dr}(\\eta)\\big),

    with ``F`` the Fresnel reflectance for light arriving from the ambient medium
    (``n_above -> n``; by reciprocity the same as for light leaving at the
    Snell-corresponding internal angle), ``rho_d(theta_i)`` the diffuse reflectance per
    unit transmitted power (the dipole, or the slab's ``R`` for a finite layer; see
    :func:`dipole_slab`) and ``eta = n / n_above``.

    Derivation and normalization. Diffusion makes the radiance just inside the surface
    isotropic to leading order; crossing out multiplies it by ``(1 - F(theta_o))
    (n_above/n)^2`` (PHYSICS.md section 3), so the outgoing radiance has the angular shape
    ``1 - F(theta_o)`` and no azimuth dependence. Its constant is fixed by requiring the
    exitance to be the model's diffuse reflectance:
    ``int f_r cos(theta_o) dw_o = (1 - F(theta_i)) rho_d(theta_i)``, i.e. the
    :func:`dipole_reflectance` (or :func:`dipole_slab` ``R_diffuse``) at that ``theta_i``.
    Since ``int (1 - F) cos dw = pi C``, that requires the ``1/C``. Jensen et al. 2001 write
    ``S_d = (1/pi) F_t(theta_i) R_d F_t(theta_o)`` without it; its hemispherical integral is
    ``C`` times too small (``C = 0.939`` for ``eta = 1.3``, ``0.908`` for 1.5). ``C`` is
    always computed by quadrature (``fdr_method`` affects only the boundary term). With
    ``source_depth="normal"`` ``rho_d`` does not depend on ``theta_i`` and ``f_r`` is
    reciprocal; with the default ``"refracted"`` it is not (``rho_d`` grows toward
    grazing incidence, which is what makes the totals right, see the module docstring).

    Parameters
    ----------
    stack : Stack
        As for :func:`dipole_slab` (semi-infinite or one finite layer).
    theta_i, theta_o : array_like
        Polar angles of the light and of the viewer, degrees in [0, 90].
    phi : array_like
        Relative azimuth in degrees (finite; the model does not depend on it).
    source_depth, fdr_method
        As for :func:`dipole_slab`.

    Returns
    -------
    float or numpy.ndarray
        BRDF in 1/sr, the broadcast shape of the angle arguments.

    Raises
    ------
    ModelRangeError
        Outside the model's range (:func:`validity`) or for a non-finite input.
    """
    med = _reduce(stack)
    ti, to = _lobe_angles(theta_i, theta_o, phi)
    r_d = np.asarray(
        dipole_slab(stack, ti, source_depth=source_depth, fdr_method=fdr_method).R_diffuse
    )
    out = r_d * _exit_lobe(to, med.n_above, med.n)
    _finite("dipole_brdf", out)
    return _shaped(np.asarray(out, dtype=np.float64))


def _lobe_angles(
    theta_i: ArrayLike, theta_o: ArrayLike, phi: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Checked ``theta_i``, ``theta_o`` (degrees), broadcast with the (unused) ``phi``."""
    ti = _check_theta("theta_i", theta_i)
    to = _check_theta("theta_o", theta_o)
    try:
        ph = np.asarray(phi, dtype=np.float64)
    except (TypeError, ValueError):
        raise ModelRangeError(f"phi must be a finite number of degrees, got {phi!r}") from None
    if not np.all(np.isfinite(ph)):
        raise ModelRangeError("phi must be finite (degrees)")
    ti, to, _ = np.broadcast_arrays(ti, to, ph)
    return ti, to


def _exit_lobe(
    theta_o: NDArray[np.float64], n_out: float, n: float, flux: float = 0.0
) -> NDArray[np.float64]:
    """``(1 - F(theta_o)) (1 + flux mu_in) / (pi C)`` in 1/sr: the diffusion exit lobe
    into ``n_out``.

    ``F`` is the Fresnel reflectance between the outside medium ``n_out`` and the layer
    ``n``, ``mu_in`` the cosine inside the layer of the direction that leaves at
    ``theta_o`` (Snell), and ``C = 2 int_0^1 (1 - F) (1 + flux mu_in) mu dmu`` (over the
    outside cosine ``mu``), so that the lobe's integral of ``cos dw`` over the hemisphere
    is 1. ``flux = 0`` is the isotropic radiance inside (:func:`dipole_brdf`);
    :func:`dipole_btdf` adds the flux term of the diffusion radiance.
    """
    cos_o = np.clip(np.cos(np.radians(theta_o)), 0.0, 1.0)
    t_out = 1.0 - np.asarray(reflectance(cos_o, n_out, n), dtype=np.float64)
    c = 1.0 - _hemispherical_reflectance(n_out, n)
    if flux == 0.0:
        return t_out / (np.pi * c)
    _, mu, w = _fresnel_nodes(n_out, n)  # (1 - F) vanishes below the critical cosine
    t_nodes = 1.0 - np.asarray(reflectance(mu, n_out, n), dtype=np.float64)
    c += flux * 2.0 * float(np.sum(w * t_nodes * _inside_cos(mu, n_out, n) * mu))
    return t_out * (1.0 + flux * _inside_cos(cos_o, n_out, n)) / (np.pi * c)


def _inside_cos(cos_o: NDArray[np.float64], n_out: float, n: float) -> NDArray[np.float64]:
    """Cosine inside the layer ``n`` of the direction at cosine ``cos_o`` in ``n_out``
    (Snell; 0 past the critical angle, where nothing crosses)."""
    sin2 = (n_out / n) ** 2 * (1.0 - cos_o * cos_o)
    return np.sqrt(np.maximum(1.0 - sin2, 0.0))


def dipole_btdf(
    stack: Stack,
    theta_i: ArrayLike,
    theta_o: ArrayLike,
    phi: ArrayLike = 0.0,
    *,
    source_depth: SourceDepth = "refracted",
    fdr_method: FdrMethod = "exact",
) -> NDArray[np.float64] | float:
    """Diffuse BTDF implied by the diffusion model of a finite slab, in 1/sr.

    .. math::

        f_t(\\theta_i, \\theta_o) = T_{diffuse}(\\theta_i) \\,
        \\frac{\\big(1 - F_b(\\theta_o)\\big)\\big(1 + \\tfrac{3}{2 A_b}\\mu_{in}\\big)}
             {\\pi C_b}, \\qquad
        C_b = 2 \\int_0^1 \\big(1 - F_b(\\mu)\\big)
              \\big(1 + \\tfrac{3}{2 A_b}\\mu_{in}(\\mu)\\big) \\mu \\, d\\mu,

    at the *bottom* interface: ``F_b`` is the Fresnel reflectance between ``n_below`` and
    the layer ``n`` (``theta_o`` is the polar angle in the medium below, from the downward
    normal), ``mu_in`` the cosine inside the layer of the direction that leaves at
    ``theta_o``, ``A_b = (1 + F_dr)/(1 - F_dr)`` the boundary coefficient of the bottom
    (:func:`dipole_slab`) and ``T_diffuse`` the slab's diffuse transmittance. The
    ``1/(pi C_b)`` makes ``int f_t cos(theta_o) dw_o = T_diffuse(theta_i)``. A
    semi-infinite stack transmits nothing (0).

    Derivation. Below the slab the light has crossed many mean free paths: it is the
    diffusion regime, whose radiance is ``L = (phi + 3 F_z mu) / (4 pi)`` with the net flux
    ``F_z`` toward the boundary, and the boundary condition ``phi = 2 A_b F_z`` makes the
    radiance arriving at the bottom ``phi (1 + 3 mu / (2 A_b)) / (4 pi)``; crossing out
    multiplies it by ``1 - F_b``. At an index-matched bottom (``A_b = 1``) this is the
    Eddington law ``1 + 1.5 mu``. Against Monte Carlo (one layer in air, ``g = 0``,
    ``a = 0.999``, ``tau = 10``, 9 x 6 bins) the RMS relative error of the BTDF table is
    3.0 % with this term and 17.8 % without it (the isotropic lobe, which makes the matched
    bottom Lambertian); at ``n = 1.4``, 3.1 % against 4.0 %. :func:`dipole_brdf` keeps the
    isotropic lobe: the light reflected at the top is mostly of low orders, not
    diffuse, and the same term makes its table worse (semi-infinite, ``a = 0.999``, ``n =
    1``: 14 % against 4 %).

    Parameters
    ----------
    stack : Stack
        As for :func:`dipole_slab`.
    theta_i, theta_o : array_like
        Polar angles of the light (above) and of the viewer (below), degrees in [0, 90].
    phi : array_like
        Relative azimuth in degrees (finite; the model does not depend on it).
    source_depth, fdr_method
        As for :func:`dipole_slab`.

    Returns
    -------
    float or numpy.ndarray
        BTDF in 1/sr, the broadcast shape of the angle arguments.

    Raises
    ------
    ModelRangeError
        Outside the model's range (:func:`validity`) or for a non-finite input.
    """
    med = _reduce(stack)
    ti, to = _lobe_angles(theta_i, theta_o, phi)
    if med.semi_infinite:
        out = np.zeros(ti.shape)
    else:
        t_d = np.asarray(
            dipole_slab(stack, ti, source_depth=source_depth, fdr_method=fdr_method).T_diffuse
        )
        flux = 1.5 / _boundary_a(med.n / med.n_below, fdr_method)  # 3 / (2 A_b)
        out = t_d * _exit_lobe(to, med.n_below, med.n, flux)
    _finite("dipole_btdf", out)
    return _shaped(np.asarray(out, dtype=np.float64))
