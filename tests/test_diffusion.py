"""Tests of sss.diffusion: dipole and multipole totals, the diffusion BRDF, refusals.

Fast and without Monte Carlo. The references are written out again here: the seed Fresnel
formula integrated by scipy.integrate.quad, Jensen et al.'s closed-form R_d, the closed
form of the image series, and Chandrasekhar's exact total reflectance (sss.analytic).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from ref_formulas import ref_fresnel
from scipy.integrate import quad

from sss import diffusion as df
from sss.analytic import chandrasekhar_reflectance
from sss.fresnel import reflectance
from sss.stack import Layer, Stack

INF = math.inf


def slab(tau, a, g=0.0, n=1.0, n_above=1.0, n_below=1.0) -> Stack:
    return Stack([Layer(optical_depth=tau, albedo=a, g=g, n=n)], n_above=n_above, n_below=n_below)


def ref_hemispherical(n1: float, n2: float) -> float:
    """2 int_0^{pi/2} F cos sin dtheta by adaptive quadrature, split at the critical angle."""
    pts = [math.asin(n2 / n1)] if n1 > n2 else None
    val, _ = quad(
        lambda th: 2.0 * ref_fresnel(math.cos(th), n1, n2) * math.cos(th) * math.sin(th),
        0.0,
        0.5 * math.pi,
        points=pts,
        epsabs=1e-14,
        epsrel=1e-13,
        limit=200,
    )
    return val


def jensen_rd(alpha: float, fdr: float) -> float:
    """Jensen et al. 2001: R_d = (a'/2)(1 + exp(-(4/3) A s)) exp(-s), s = sqrt(3(1-a'))."""
    big_a = (1.0 + fdr) / (1.0 - fdr)
    s = math.sqrt(3.0 * (1.0 - alpha))
    return 0.5 * alpha * (1.0 + math.exp(-4.0 / 3.0 * big_a * s)) * math.exp(-s)


# ---------------------------------------------------------------------------------------
# Diffuse Fresnel reflectance
# ---------------------------------------------------------------------------------------


def test_fdr_matched_index_is_zero():
    assert df.diffuse_fresnel_reflectance(1.0) == 0.0
    # the polynomial fit does not vanish there: that is its known error at eta = 1
    assert df.diffuse_fresnel_reflectance(1.0, "fit") == pytest.approx(0.0016, abs=1e-12)


@pytest.mark.parametrize("eta", [0.5, 0.8, 0.95, 1.05, 1.2, 1.33, 1.4, 1.5, 2.0, 3.0])
def test_fdr_exact_against_seed_formula_quadrature(eta):
    assert df.diffuse_fresnel_reflectance(eta) == pytest.approx(
        ref_hemispherical(eta, 1.0), abs=1e-11
    )


def test_fdr_fit_agrees_with_exact_to_its_known_accuracy():
    eta = np.linspace(1.0, 1.6, 301)
    err = np.abs(
        np.asarray(df.diffuse_fresnel_reflectance(eta, "fit"))
        - np.asarray(df.diffuse_fresnel_reflectance(eta))
    )
    assert err.max() < 2e-3  # ~1e-2 or better, as published; 1.6e-3 measured
    eta = np.linspace(1.6, 2.0, 101)
    err = np.abs(
        np.asarray(df.diffuse_fresnel_reflectance(eta, "fit"))
        - np.asarray(df.diffuse_fresnel_reflectance(eta))
    )
    assert err.max() < 2e-3
    eta = np.linspace(0.5, 0.999, 101)  # the companion fit for eta < 1
    err = np.abs(
        np.asarray(df.diffuse_fresnel_reflectance(eta, "fit"))
        - np.asarray(df.diffuse_fresnel_reflectance(eta))
    )
    assert err.max() < 2e-3


def test_fdr_identities():
    eta = np.linspace(1.01, 3.0, 40)
    f = np.asarray(df.diffuse_fresnel_reflectance(eta))
    assert np.all(np.diff(f) > 0.0)  # more total internal reflection as eta grows
    assert np.all(f > 1.0 - 1.0 / eta**2)  # at least the totally reflected part
    assert np.all(f < 1.0)
    for e in (0.7, 1.3, 1.5, 2.4):
        # reciprocity: 1 - F_dr,ext = eta^2 (1 - F_dr)
        ext = ref_hemispherical(1.0, e)
        assert 1.0 - ext == pytest.approx(e**2 * (1.0 - df.diffuse_fresnel_reflectance(e)), 1e-11)


def test_fdr_shape_and_bad_input():
    out = df.diffuse_fresnel_reflectance([[1.0, 1.3], [1.4, 1.5]])
    assert np.shape(out) == (2, 2)
    assert isinstance(df.diffuse_fresnel_reflectance(1.3), float)
    for bad in (math.nan, math.inf, 0.0, -1.3):
        with pytest.raises(df.ModelRangeError, match="eta"):
            df.diffuse_fresnel_reflectance(bad)
    with pytest.raises(ValueError, match="method"):
        df.diffuse_fresnel_reflectance(1.3, "polynomial")


# ---------------------------------------------------------------------------------------
# Semi-infinite dipole
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1.0, 1.33, 1.5])
@pytest.mark.parametrize("alpha", [0.5, 0.9, 0.99, 0.9999, 1.0])
def test_dipole_normal_incidence_is_jensen_formula(n, alpha):
    fdr = df.diffuse_fresnel_reflectance(n)
    expected = (1.0 - reflectance(1.0, 1.0, n)) * jensen_rd(alpha, fdr)
    st = slab(INF, alpha, n=n)
    assert df.dipole_reflectance(st) == pytest.approx(expected, rel=1e-13)
    # normal incidence: both source-depth conventions coincide
    assert df.dipole_reflectance(st, 0.0, source_depth="normal") == pytest.approx(expected, 1e-13)
    fdr_fit = df.diffuse_fresnel_reflectance(n, "fit")
    assert df.dipole_reflectance(st, fdr_method="fit") == pytest.approx(
        (1.0 - reflectance(1.0, 1.0, n)) * jensen_rd(alpha, fdr_fit), rel=1e-13
    )


def test_dipole_relative_index_uses_n_above():
    # only n / n_above matters (for the boundary and for the entry Fresnel factor)
    a = df.dipole_reflectance(slab(INF, 0.95, n=1.5), [0.0, 30.0, 70.0])
    b = df.dipole_reflectance(slab(INF, 0.95, n=1.8, n_above=1.2), [0.0, 30.0, 70.0])
    np.testing.assert_allclose(a, b, rtol=1e-12)


@pytest.mark.parametrize("n", [1.0, 1.4])
def test_dipole_increases_with_albedo_and_limits(n):
    alphas = np.linspace(0.5, 1.0, 101)
    for theta in (0.0, 45.0, 80.0):
        r = np.array([df.dipole_reflectance(slab(INF, a, n=n), theta) for a in alphas])
        assert np.all(np.diff(r) > 0.0)
        t_in = 1.0 - reflectance(math.cos(math.radians(theta)), 1.0, n)
        # alpha' -> 1: no absorption, everything that entered comes back out
        assert r[-1] == pytest.approx(t_in, rel=1e-14)
        assert np.all(r <= alphas * t_in * (1.0 + 1e-14))
    # 1 - rho_d = (1 + 2A/3) sqrt(3 (1 - alpha')) + O(1 - alpha') at normal incidence
    fdr = df.diffuse_fresnel_reflectance(n)
    big_a = (1.0 + fdr) / (1.0 - fdr)
    eps = 1e-10
    rho = df.dipole_reflectance(slab(INF, 1.0 - eps, n=n)) / (1.0 - reflectance(1.0, 1.0, n))
    assert (1.0 - rho) / math.sqrt(3.0 * eps) == pytest.approx(1.0 + 2.0 * big_a / 3.0, rel=1e-4)


def test_dipole_depends_on_albedo_and_g_only_through_reduced_albedo():
    for a, g in ((0.99, 0.5), (0.999, 0.9), (0.95, -0.3)):
        ap = df.reduced_albedo(a, g)
        assert ap == pytest.approx(a * (1 - g) / (1 - a * g), rel=1e-15)
        np.testing.assert_allclose(
            df.dipole_reflectance(slab(INF, a, g=g, n=1.3), [0.0, 50.0]),
            df.dipole_reflectance(slab(INF, ap, g=0.0, n=1.3), [0.0, 50.0]),
            rtol=1e-12,
        )


@pytest.mark.parametrize("albedo", [0.99, 0.999])
def test_dipole_close_to_chandrasekhar_at_high_albedo(albedo):
    """Index-matched, isotropic: within a few percent of the exact total (PHYSICS.md 7)."""
    exact = chandrasekhar_reflectance(0.0, albedo)
    rel = abs(df.dipole_reflectance(slab(INF, albedo)) - exact) / exact
    assert rel < 0.05
    assert rel < 0.01  # measured: 0.8% at 0.99, 0.04% at 0.999


def test_dipole_far_from_chandrasekhar_at_low_albedo():
    exact = chandrasekhar_reflectance(0.0, 0.5)
    rel = abs(df.dipole_reflectance(slab(INF, 0.5)) - exact) / exact
    assert rel > 0.10  # measured: 24% low


def test_refracted_source_depth_tracks_exact_angular_dependence():
    """The documented reason for source depth cos(theta_t)/mu_t' at oblique incidence."""
    theta = np.arange(0.0, 90.0, 1.0)
    exact = np.asarray(chandrasekhar_reflectance(theta, 0.99))
    st = slab(INF, 0.99)
    refr = np.asarray(df.dipole_reflectance(st, theta))
    norm = np.asarray(df.dipole_reflectance(st, theta, source_depth="normal"))
    assert np.max(np.abs(refr / exact - 1.0)) < 0.012
    assert abs(norm[60] / exact[60] - 1.0) > 0.05
    assert abs(norm[89] / exact[89] - 1.0) > 0.15
    assert np.all(np.abs(refr / exact - 1.0)[30:] < np.abs(norm / exact - 1.0)[30:])


def test_dipole_shapes_and_grazing():
    st = slab(INF, 0.9, n=1.4)
    assert isinstance(df.dipole_reflectance(st, 10.0), float)
    assert np.shape(df.dipole_reflectance(st, [[0.0, 10.0, 20.0]])) == (1, 3)
    assert df.dipole_reflectance(st, 90.0) == pytest.approx(0.0, abs=1e-12)


def test_dipole_entry_total_reflection_from_denser_ambient():
    # n_above > n: past the critical angle nothing enters
    st = slab(INF, 0.99, n=1.0, n_above=1.5)
    crit = math.degrees(math.asin(1.0 / 1.5))
    r = np.asarray(df.dipole_reflectance(st, [0.0, crit - 1.0, crit + 1.0, 89.0]))
    assert r[0] > 0.0 and r[1] > 0.0
    assert r[2] == 0.0 and r[3] == 0.0


# ---------------------------------------------------------------------------------------
# Finite slab: multipole
# ---------------------------------------------------------------------------------------


def closed_form(alpha, tau_p, zr, fdr0, fdr1):
    """R, T per transmitted power: a' cosh(s zb) sinh(s(L-u))/sinh(sL), a' cosh sinh(su)/..."""
    s = math.sqrt(3.0 * (1.0 - alpha))
    zb0 = 2.0 * (1 + fdr0) / (1 - fdr0) / 3.0
    zb1 = 2.0 * (1 + fdr1) / (1 - fdr1) / 3.0
    big_l = tau_p + zb0 + zb1
    u = zr + zb0
    if s == 0.0:
        return (big_l - u) / big_l, u / big_l
    return (
        alpha * math.cosh(s * zb0) * math.sinh(s * (big_l - u)) / math.sinh(s * big_l),
        alpha * math.cosh(s * zb1) * math.sinh(s * u) / math.sinh(s * big_l),
    )


@pytest.mark.parametrize(
    "alpha,tau_p,n,n_below",
    [
        (0.5, 2.0, 1.0, 1.0),
        (0.9, 3.0, 1.4, 1.4),
        (0.99, 2.0, 1.4, 1.0),
        (0.999, 10.0, 1.33, 1.5),
        (0.9999, 50.0, 1.0, 1.0),
        (0.99999, 5.0, 1.5, 1.2),
    ],
)
def test_image_sum_equals_closed_form(alpha, tau_p, n, n_below):
    st = slab(tau_p, alpha, n=n, n_below=n_below)
    theta = np.array([0.0, 30.0, 60.0, 85.0])
    img = df.dipole_slab(st, theta)
    clo = df.dipole_slab(st, theta, method="closed")
    np.testing.assert_allclose(img.R_diffuse, clo.R_diffuse, rtol=0, atol=1e-12)
    np.testing.assert_allclose(img.T_diffuse, clo.T_diffuse, rtol=0, atol=1e-12)
    # and against the hyperbolic form written out here, at normal incidence
    r, t = closed_form(
        alpha,
        tau_p,
        1.0,
        df.diffuse_fresnel_reflectance(n),
        df.diffuse_fresnel_reflectance(n / n_below),
    )
    t_in = 1.0 - reflectance(1.0, 1.0, n)
    assert img.R_diffuse[0] == pytest.approx(t_in * r, abs=1e-12)
    assert img.T_diffuse[0] == pytest.approx(t_in * t, abs=1e-12)


def test_image_series_truncation_is_reported_and_tight():
    # a direct look at the private series: the tail bound is met with few orders
    out = df._image_slab(0.9, math.sqrt(0.3), np.array([1.0]), 4.0, 2 / 3, 2 / 3)
    assert out is not None and 1 <= out[2] <= 20
    # nearly conservative: too many orders, the caller gets the closed form instead
    assert df._image_slab(1 - 1e-14, math.sqrt(3e-14), np.array([1.0]), 4.0, 2 / 3, 2 / 3) is None


def test_slab_tends_to_semi_infinite_dipole():
    for alpha, n in ((0.9, 1.0), (0.99, 1.4), (0.7, 1.5)):
        semi = np.asarray(df.dipole_reflectance(slab(INF, alpha, n=n), [0.0, 40.0, 80.0]))
        thick = df.dipole_slab(slab(400.0, alpha, n=n), [0.0, 40.0, 80.0])
        np.testing.assert_allclose(thick.R_diffuse, semi, rtol=0, atol=1e-8)
        assert np.all(np.asarray(thick.T_diffuse) < 1e-12)
        # the semi-infinite stack through dipole_slab: same R, no T
        si = df.dipole_slab(slab(INF, alpha, n=n), [0.0, 40.0, 80.0])
        np.testing.assert_allclose(si.R_diffuse, semi, rtol=1e-15)
        assert np.all(np.asarray(si.T_diffuse) == 0.0)


def test_slab_monotone_in_thickness_and_bounded():
    taus = np.array([2.0, 2.5, 3.0, 4.0, 6.0, 10.0, 20.0, 50.0])
    for alpha, n, nb in ((0.9, 1.0, 1.0), (0.99, 1.4, 1.4), (0.999, 1.33, 1.0), (0.95, 1.5, 1.8)):
        res = [df.dipole_slab(slab(t, alpha, n=n, n_below=nb), [0.0, 50.0]) for t in taus]
        r = np.array([x.R_diffuse for x in res])
        t = np.array([x.T_diffuse for x in res])
        semi = np.asarray(df.dipole_reflectance(slab(INF, alpha, n=n), [0.0, 50.0]))
        assert np.all(np.diff(r, axis=0) > 0.0)
        assert np.all(np.diff(t, axis=0) < 0.0)
        assert np.all(r <= semi * (1 + 1e-14))
        assert np.all((r >= 0.0) & (t >= 0.0))
        t_in = 1.0 - np.asarray(reflectance(np.cos(np.radians([0.0, 50.0])), 1.0, n))
        if n == nb:  # equal boundaries: R + T <= alpha' per transmitted power
            assert np.all(r + t <= alpha * t_in * (1 + 1e-14))


@pytest.mark.parametrize("n,nb", [(1.0, 1.0), (1.4, 1.4), (1.33, 1.6)])
def test_slab_conserves_energy_without_absorption(n, nb):
    theta = np.array([0.0, 30.0, 75.0])
    t_in = 1.0 - np.asarray(reflectance(np.cos(np.radians(theta)), 1.0, n))
    for tau in (2.0, 7.0, 100.0):
        res = df.dipole_slab(slab(tau, 1.0, n=n, n_below=nb), theta)
        np.testing.assert_allclose(res.R_diffuse + res.T_diffuse, t_in, rtol=1e-13)
        # continuity into the nearly conservative range (closed-form fallback and series)
        near = df.dipole_slab(slab(tau, 1.0 - 1e-12, n=n, n_below=nb), theta)
        np.testing.assert_allclose(near.R_diffuse, res.R_diffuse, atol=1e-4)
        near = df.dipole_slab(slab(tau, 1.0 - 1e-6, n=n, n_below=nb), theta)
        np.testing.assert_allclose(near.R_diffuse, res.R_diffuse, atol=1e-2)


def test_symmetric_slab_at_threshold_reflects_as_much_as_it_transmits():
    # tau' = 2, equal boundaries, normal incidence: the source is in the middle
    res = df.dipole_slab(slab(2.0, 0.95, n=1.3))
    assert res.R_diffuse == pytest.approx(res.T_diffuse, rel=1e-12)


def test_equal_layers_merge():
    one = df.dipole_slab(slab(7.0, 0.98, g=0.3, n=1.4), [0.0, 45.0])
    two = Stack(
        [
            Layer(optical_depth=3.0, albedo=0.98, g=0.3, n=1.4),
            Layer(optical_depth=4.0, albedo=0.98, g=0.3, n=1.4),
        ]
    )
    both = df.dipole_slab(two, [0.0, 45.0])
    np.testing.assert_allclose(both.R_diffuse, one.R_diffuse, rtol=1e-14)
    np.testing.assert_allclose(both.T_diffuse, one.T_diffuse, rtol=1e-14)
    semi = Stack(
        [
            Layer(optical_depth=3.0, albedo=0.98, g=0.3, n=1.4),
            Layer(optical_depth=INF, albedo=0.98, g=0.3, n=1.4),
        ]
    )
    assert df.dipole_reflectance(semi) == df.dipole_reflectance(slab(INF, 0.98, g=0.3, n=1.4))


def test_transport_depth_uses_reduced_extinction():
    # tau' = tau (1 - a g): same tau', same alpha' -> same totals, whatever (a, g)
    a, g = 0.99, 0.8
    ap = df.reduced_albedo(a, g)
    x = df.dipole_slab(slab(5.0 / (1 - a * g), a, g=g, n=1.3))
    y = df.dipole_slab(slab(5.0, ap, g=0.0, n=1.3))
    assert x.R_diffuse == pytest.approx(y.R_diffuse, rel=1e-12)
    assert x.T_diffuse == pytest.approx(y.T_diffuse, rel=1e-12)


# ---------------------------------------------------------------------------------------
# BRDF
# ---------------------------------------------------------------------------------------


def hemispherical_integral(stack, theta_i, n, n_above=1.0, **kw) -> float:
    """2 pi int f_r(theta_i, theta_o) cos sin dtheta_o by adaptive quadrature."""
    pts = [math.asin(n / n_above)] if n_above > n else None
    val, _ = quad(
        lambda th: (
            2.0
            * math.pi
            * df.dipole_brdf(stack, theta_i, math.degrees(th), 0.0, **kw)
            * math.cos(th)
            * math.sin(th)
        ),
        0.0,
        0.5 * math.pi,
        points=pts,
        epsabs=1e-13,
        epsrel=1e-12,
        limit=200,
    )
    return val


@pytest.mark.parametrize(
    "tau,n,n_above",
    [(INF, 1.0, 1.0), (INF, 1.5, 1.0), (INF, 1.33, 1.0), (INF, 1.0, 1.4), (6.0, 1.4, 1.0)],
)
@pytest.mark.parametrize("source_depth", ["refracted", "normal"])
def test_brdf_hemispherical_integral_is_model_reflectance(tau, n, n_above, source_depth):
    st = slab(tau, 0.97, g=0.2, n=n, n_above=n_above)
    for theta_i in (0.0, 40.0, 75.0):
        total = df.dipole_slab(st, theta_i, source_depth=source_depth).R_diffuse
        if math.isinf(tau):
            assert total == df.dipole_reflectance(st, theta_i, source_depth=source_depth)
        got = hemispherical_integral(st, theta_i, n, n_above, source_depth=source_depth)
        assert got == pytest.approx(total, rel=1e-10)


def test_brdf_form_normalization_and_symmetries():
    n = 1.5
    st = slab(INF, 0.95, n=n)
    ti, to = np.meshgrid([0.0, 20.0, 50.0, 80.0], [0.0, 35.0, 70.0, 89.0], indexing="ij")
    f = np.asarray(df.dipole_brdf(st, ti, to))
    # Jensen's (1/pi) F_t R_d F_t divided by C = 1 - F_dr,ext = eta^2 (1 - F_dr)
    c = n**2 * (1.0 - df.diffuse_fresnel_reflectance(n))
    t_o = 1.0 - np.asarray(reflectance(np.cos(np.radians(to)), 1.0, n))
    expected = np.asarray(df.dipole_reflectance(st, ti)) * t_o / (math.pi * c)
    np.testing.assert_allclose(f, expected, rtol=1e-13)
    # no azimuth dependence
    np.testing.assert_allclose(df.dipole_brdf(st, ti, to, 123.0), f, rtol=0)
    # reciprocal with the classic source depth, not with the refracted one (documented)
    fn = np.asarray(df.dipole_brdf(st, ti, to, source_depth="normal"))
    fn_t = np.asarray(df.dipole_brdf(st, to, ti, source_depth="normal"))
    np.testing.assert_allclose(fn, fn_t, rtol=1e-13)
    assert not np.allclose(f, np.asarray(df.dipole_brdf(st, to, ti)), rtol=1e-3)
    # matched index: a Lambertian lobe of albedo R_d
    st1 = slab(INF, 0.95)
    np.testing.assert_allclose(
        df.dipole_brdf(st1, 0.0, [0.0, 45.0, 89.0], source_depth="normal"),
        df.dipole_reflectance(st1) / math.pi,
        rtol=1e-13,
    )


def test_brdf_broadcast_shape():
    st = slab(INF, 0.9, n=1.3)
    out = df.dipole_brdf(st, np.array([[0.0], [30.0]]), np.array([0.0, 10.0, 20.0]), 0.0)
    assert np.shape(out) == (2, 3)
    assert isinstance(df.dipole_brdf(st, 0.0, 0.0), float)


@pytest.mark.parametrize("n,n_below", [(1.4, 1.0), (1.4, 1.33), (1.4, 1.6), (1.0, 1.5)])
def test_btdf_hemispherical_integral_is_slab_transmittance(n, n_below):
    """int f_t cos dw over the lower hemisphere is T_diffuse of dipole_slab (the 1/(pi C_b)
    normalization, C_b from the bottom interface n -> n_below), by adaptive quadrature split
    at the critical angle of the medium below."""
    st = slab(6.0, 0.97, g=0.2, n=n, n_below=n_below)
    pts = [math.asin(n / n_below)] if n_below > n else None
    for theta_i in (0.0, 40.0, 75.0):
        got, _ = quad(
            lambda th, t=theta_i: 2.0 * math.pi * df.dipole_btdf(st, t, math.degrees(th))
            * math.cos(th) * math.sin(th),
            0.0, 0.5 * math.pi, points=pts, epsabs=1e-13, epsrel=1e-12, limit=200,
        )  # fmt: skip
        assert got == pytest.approx(df.dipole_slab(st, theta_i).T_diffuse, rel=1e-10)


def test_btdf_uses_the_bottom_interface():
    """The transmitted lobe is ``(1 - F_b)(1 + 3 mu_in / (2 A_b))`` of the interface
    n -> n_below, not the top's: under an index-matched bottom (``A_b = 1``, no Fresnel
    loss, ``mu_in = cos theta_o``) it is the Eddington law ``T_d (1 + 1.5 mu) / (2 pi)``
    (``2 int (1 + 1.5 mu) mu dmu = 2``) whatever the top's index."""
    st = slab(6.0, 0.97, n=1.4, n_above=1.0, n_below=1.4)
    to = np.array([0.0, 45.0, 80.0, 89.0])
    mu = np.cos(np.radians(to))
    t_d = df.dipole_slab(st, 30.0).T_diffuse
    np.testing.assert_allclose(
        df.dipole_btdf(st, 30.0, to), t_d * (1.0 + 1.5 * mu) / (2.0 * math.pi), rtol=1e-13
    )
    # a refractive bottom, 1.4 -> 1: the normalization written over the inside cosine
    # (n_out^2 mu_o dmu_o = n^2 mu_in dmu_in), where the light crosses for mu_in > mu_c
    st2 = slab(6.0, 0.97, n=1.4, n_above=1.4, n_below=1.0)
    f_dr = df.diffuse_fresnel_reflectance(1.4)
    k = 3.0 / (2.0 * (1.0 + f_dr) / (1.0 - f_dr))
    mu_c = math.sqrt(1.0 - 1.0 / 1.4**2)
    inner = quad(lambda m: (1.0 - reflectance(m, 1.4, 1.0)) * (1.0 + k * m) * m, mu_c, 1.0,
                 epsabs=0.0, epsrel=1e-13, limit=200)[0]  # fmt: skip
    c_b = 1.4**2 * 2.0 * inner
    mu_in = np.sqrt(1.0 - (np.sin(np.radians(to)) / 1.4) ** 2)
    t_b = 1.0 - np.asarray(reflectance(mu, 1.0, 1.4))
    expected = df.dipole_slab(st2, 30.0).T_diffuse * t_b * (1.0 + k * mu_in) / (math.pi * c_b)
    np.testing.assert_allclose(df.dipole_btdf(st2, 30.0, to), expected, rtol=1e-12)
    # a semi-infinite medium transmits nothing
    assert df.dipole_btdf(slab(INF, 0.97, n=1.4), 0.0, 30.0) == 0.0


@pytest.mark.parametrize("n", [1.0, 1.4])
def test_btdf_table_of_a_thick_slab_against_monte_carlo(n):
    """Below a thick bright slab the light is diffuse: the BTDF's lobe with the flux term
    of the diffusion radiance matches Monte Carlo to a few percent RMS over the table
    (noise subtracted, :func:`sss.stability._table_error`), where the isotropic lobe
    (``1 - F_b`` alone, Lambertian at n = 1) is 18 % off at n = 1."""
    from sss import simulate
    from sss.analytic import bin_average, omega_perp
    from sss.stability import _table_error

    st = slab(10.0, 0.999, n=n)
    # one azimuth bin: at normal incidence the BTDF does not depend on it
    res = simulate(st, [0.0], 400_000, 11, theta_o_bins=9, phi_bins=1)
    omega = omega_perp(res.theta_o_edges, res.phi_edges)
    model = bin_average(
        lambda ti, to, ph: df.dipole_btdf(st, ti, to, ph), [0.0], res.theta_o_edges,
        res.phi_edges,
    )[0]  # fmt: skip
    err, sigma, noise = _table_error(model, res.btdf[0], res.btdf_stderr[0], omega)
    assert noise < 0.015
    assert err + 3.0 * sigma < 0.05, (err, sigma, noise)
    if n == 1.0:  # the isotropic lobe, scaled to the same T_diffuse: far outside that
        lambert = np.full_like(model, np.sum(model * omega) / math.pi)
        assert _table_error(lambert, res.btdf[0], res.btdf_stderr[0], omega)[0] > 0.15


# ---------------------------------------------------------------------------------------
# Range and refusals
# ---------------------------------------------------------------------------------------


def two_layer():
    return Stack(
        [Layer(optical_depth=5.0, albedo=0.99, n=1.4), Layer(optical_depth=INF, albedo=0.9, n=1.4)]
    )


REFUSED = [
    (two_layer(), "multi-layer diffusion is not implemented; use Monte Carlo"),
    (
        Stack(
            [
                Layer(optical_depth=5.0, albedo=0.99, g=0.0),
                Layer(optical_depth=5, albedo=0.99, g=0.5),
            ]
        ),
        "multi-layer diffusion is not implemented",
    ),
    (
        Stack([Layer(optical_depth=5.0, albedo=0.99, n=1.3), Layer(optical_depth=5, albedo=0.99)]),
        "differ in n",
    ),
    (slab(1.0, 0.99), r"transport optical depth .* allowed range \[2, inf\]"),
    (slab(1.9, 0.99), "transport optical depth"),
    (slab(3.0, 0.99, g=0.9), "transport optical depth"),  # tau' = 3 (1 - 0.891) = 0.33
    (slab(0.5, 0.99), "too thin"),
    (slab(INF, 0.4), r"reduced albedo .* allowed range \[0.5, 1\]"),
    (slab(INF, 0.0), "reduced albedo"),
    (slab(INF, 0.9, g=0.9), "reduced albedo"),  # alpha' = 0.474
    (slab(10.0, 0.49), "reduced albedo"),
]


@pytest.mark.parametrize("stack,message", REFUSED)
def test_refusals(stack, message):
    for call in (
        lambda: df.dipole_slab(stack),
        lambda: df.dipole_brdf(stack, 0.0, 0.0),
    ):
        with pytest.raises(df.ModelRangeError, match=message):
            call()
    with pytest.raises(df.ModelRangeError):
        df.dipole_reflectance(stack)
    ok, why = df.validity(stack)
    assert ok is False
    assert why  # the same reason the functions give
    with pytest.raises(df.ModelRangeError) as err:
        df.dipole_slab(stack)
    assert str(err.value) == why


def test_model_range_error_is_value_error():
    assert issubclass(df.ModelRangeError, ValueError)
    with pytest.raises(ValueError):
        df.dipole_slab(two_layer())


def test_thresholds_are_inclusive():
    assert df.validity(slab(INF, 0.5))[0]
    assert df.validity(slab(2.0, 0.99))[0]
    df.dipole_slab(slab(2.0, 0.5))


@pytest.mark.parametrize("theta", [math.nan, math.inf, -math.inf, -1.0, 90.5, [0.0, math.nan]])
def test_non_finite_or_out_of_range_angles_refused(theta):
    st = slab(INF, 0.99, n=1.3)
    with pytest.raises(df.ModelRangeError, match="theta_i"):
        df.dipole_reflectance(st, theta)
    with pytest.raises(df.ModelRangeError, match="theta_i"):
        df.dipole_slab(slab(5.0, 0.99), theta)
    with pytest.raises(df.ModelRangeError, match="theta_o"):
        df.dipole_brdf(st, 0.0, theta)
    with pytest.raises(df.ModelRangeError, match="phi"):
        df.dipole_brdf(st, 0.0, 0.0, math.nan)


def test_other_refusals():
    with pytest.raises(df.ModelRangeError, match="use dipole_slab"):
        df.dipole_reflectance(slab(10.0, 0.99))
    with pytest.raises(df.ModelRangeError, match="Stack"):
        df.dipole_slab([Layer(optical_depth=5.0, albedo=0.9)])
    assert df.validity("not a stack")[0] is False
    with pytest.raises(ValueError, match="source_depth"):
        df.dipole_slab(slab(5.0, 0.99), source_depth="middle")
    with pytest.raises(ValueError, match="method"):
        df.dipole_slab(slab(5.0, 0.99), method="sum")
    with pytest.raises(df.ModelRangeError):
        df.reduced_albedo(1.2, 0.0)


def test_validity_accepts_and_explains():
    ok, why = df.validity(slab(INF, 0.99, g=0.5, n=1.4))
    assert ok
    assert "semi-infinite" in why and "alpha'" in why
    ok, why = df.validity(slab(10.0, 0.95))
    assert ok and "slab" in why


def test_outputs_always_finite_and_physical():
    theta = np.linspace(0.0, 90.0, 19)
    for alpha in (0.5, 0.8, 0.99, 1.0 - 1e-13, 1.0):
        for n, n_above, n_below in (
            (1.0, 1.0, 1.0),
            (1.5, 1.0, 1.0),
            (3.0, 1.0, 2.0),
            (1.0, 2.5, 1.0),
            (10.0, 1.0, 1.0),
        ):
            for tau in (2.0, 2.0001, 30.0, 1e6, INF):
                st = slab(tau, alpha, n=n, n_above=n_above, n_below=n_below)
                res = df.dipole_slab(st, theta)
                for x in (res.R_diffuse, res.T_diffuse):
                    x = np.asarray(x)
                    assert np.all(np.isfinite(x))
                    assert np.all((x >= 0.0) & (x <= 1.0))
                assert np.all(np.asarray(res.R_diffuse) + np.asarray(res.T_diffuse) <= 1.0 + 1e-12)
                f = np.asarray(df.dipole_brdf(st, theta[:, None], theta[None, :]))
                assert np.all(np.isfinite(f)) and np.all(f >= 0.0)
