"""Tests of sss.analytic against independent, slow references and exact identities.

No Monte Carlo here: the references are written out again in plain Python (seed Fresnel
formula, explicit Snell, depth integrals by scipy.integrate.quad, Chandrasekhar's exact
integral representation of H, and a linear system for the unscattered fluxes).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from ref_formulas import ref_fresnel
from scipy.integrate import quad

from sss import analytic as an
from sss.fresnel import reflectance, refracted_cosine
from sss.phase import hg_density
from sss.stack import Layer, Stack

# ---------------------------------------------------------------------------------------
# Independent references (pure Python, scalar)
# ---------------------------------------------------------------------------------------


def ref_hg(cos_t: float, g: float) -> float:
    return (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * cos_t) ** 1.5)


def ref_layers(stack: Stack):
    return [(lay.optical_depth, lay.albedo, lay.g, lay.n) for lay in stack.layers]


def ref_brdf(stack: Stack, ti: float, to: float, phi: float) -> float:
    """Direct single scattering, depth integral by quad, Fresnel from the *other* side."""
    n0 = stack.n_above
    inv_i = n0 * math.sin(math.radians(ti))  # Snell invariants n sin(theta)
    inv_o = n0 * math.sin(math.radians(to))
    total, att, t_in, t_out = 0.0, 1.0, 1.0, 1.0
    n_prev = n0
    for tau, a, g, n in ref_layers(stack):
        if inv_i > n or inv_o > n:
            break  # TIR: this layer and all below unreachable
        s_i, s_o = inv_i / n, inv_o / n
        m_i, m_o = math.sqrt(1 - s_i**2), math.sqrt(1 - s_o**2)
        # Fresnel evaluated with the cosine in the lower medium both ways (symmetry of F).
        t_in *= 1 - ref_fresnel(m_i, n, n_prev)
        t_out *= 1 - ref_fresnel(m_o, n, n_prev)
        cos_t = -(m_i * m_o + s_i * s_o * math.cos(math.radians(phi)))
        depth, _ = quad(
            lambda t, m_i=m_i, m_o=m_o: math.exp(-t / m_i - t / m_o) / (m_i * m_o),
            0.0,
            tau,
            epsabs=0.0,
            epsrel=1e-13,
        )
        total += a * t_in * t_out * att * ref_hg(cos_t, g) * depth * (n0 / n) ** 2
        if math.isinf(tau):
            break
        att *= math.exp(-tau / m_i - tau / m_o)
        n_prev = n
    return total


def ref_btdf(stack: Stack, ti: float, to: float, phi: float) -> float:
    """Direct single-scattering transmission, depth integral by quad."""
    layers = ref_layers(stack)
    ns = [stack.n_above] + [lay[3] for lay in layers] + [stack.n_below]
    inv_i = ns[0] * math.sin(math.radians(ti))
    inv_o = ns[-1] * math.sin(math.radians(to))
    total = 0.0
    for k, (tau_k, a, g, n) in enumerate(layers):
        above, below = layers[: k + 1], layers[k:]
        if any(inv_i > lay[3] for lay in above) or any(inv_o > lay[3] for lay in below):
            continue
        factor = a * (ns[-1] / n) ** 2
        for i, lay in enumerate(above):  # way in, interfaces 0..k
            c_below = math.sqrt(1 - (inv_i / lay[3]) ** 2)
            factor *= 1 - ref_fresnel(c_below, lay[3], ns[i])
            if i < k:
                factor *= math.exp(-lay[0] / c_below)
        for i in range(k + 1, len(ns) - 1):  # way out, interfaces k+1..L
            c_above = math.sqrt(1 - (inv_o / ns[i]) ** 2)
            factor *= 1 - ref_fresnel(c_above, ns[i], ns[i + 1])
            if i - 1 > k:
                factor *= math.exp(-layers[i - 1][0] / c_above)
        m_i = math.sqrt(1 - (inv_i / n) ** 2)
        m_o = math.sqrt(1 - (inv_o / n) ** 2)
        s_i, s_o = inv_i / n, inv_o / n
        cos_t = m_i * m_o - s_i * s_o * math.cos(math.radians(phi))
        depth, _ = quad(
            lambda t, m_i=m_i, m_o=m_o, tau=tau_k: (
                math.exp(-t / m_i - (tau - t) / m_o) / (m_i * m_o)
            ),
            0.0,
            tau_k,
            epsabs=0.0,
            epsrel=1e-13,
        )
        total += factor * ref_hg(cos_t, g) * depth
    return total


def ref_unscattered(stack: Stack, ti: float) -> tuple[float, float, float]:
    """Solve the linear flux balance of the unscattered beam in every layer.

    Unknowns: D_k, downward flux just below interface k (top of layer k), and U_k, upward
    flux just below interface k. With A_k the layer transmission, r_i, t_i interface i:
    D_k = t_k * (k == 0 ? 1 : A_{k-1} D_{k-1}) + r_k U_k
    U_k = A_k (r_{k+1} A_k D_k + t_{k+1} U_{k+1}),   U_L := 0 (nothing comes from below).
    """
    layers = ref_layers(stack)
    ns = [stack.n_above] + [lay[3] for lay in layers] + [stack.n_below]
    inv = ns[0] * math.sin(math.radians(ti))
    nl = len(layers)
    cos = []
    for nj in ns:
        cos.append(math.sqrt(1 - (inv / nj) ** 2) if inv <= nj else None)
    r = []
    for i in range(nl + 1):
        if cos[i] is None or cos[i + 1] is None:
            r.append(1.0)
        else:
            r.append(ref_fresnel(cos[i + 1], ns[i + 1], ns[i]))
    t = [1 - x for x in r]
    A = []
    for k in range(nl):
        c = cos[k + 1]
        A.append(0.0 if c is None or math.isinf(layers[k][0]) else math.exp(-layers[k][0] / c))
    size = 2 * nl
    M = np.eye(size)
    rhs = np.zeros(size)
    for k in range(nl):
        d, u = 2 * k, 2 * k + 1
        if k == 0:
            rhs[d] = t[0]
        else:
            M[d, 2 * (k - 1)] -= t[k] * A[k - 1]
        M[d, u] -= r[k]
        M[u, d] -= A[k] * r[k + 1] * A[k]
        if k + 1 < nl:
            M[u, 2 * (k + 1) + 1] -= A[k] * t[k + 1]
    sol = np.linalg.solve(M, rhs)
    R_direct = t[0] * sol[1]
    T_direct = t[nl] * A[nl - 1] * sol[2 * (nl - 1)]
    return r[0], R_direct, T_direct


# ---------------------------------------------------------------------------------------
# Stacks used below
# ---------------------------------------------------------------------------------------


def one_layer(tau=0.7, a=0.9, g=0.5, n=1.4, n_above=1.0, n_below=1.0) -> Stack:
    return Stack([Layer(optical_depth=tau, albedo=a, g=g, n=n)], n_above=n_above, n_below=n_below)


def three_layers(n_above=1.0, n_below=1.0, last_tau=1.3) -> Stack:
    return Stack(
        [
            Layer(optical_depth=0.4, albedo=0.8, g=0.6, n=1.5),
            Layer(optical_depth=0.9, albedo=0.95, g=-0.3, n=1.2),
            Layer(optical_depth=last_tau, albedo=0.5, g=0.1, n=1.35),
        ],
        n_above=n_above,
        n_below=n_below,
    )


RNG = np.random.default_rng(20240611)
ANGLES = RNG.uniform([0.5, 0.5, 0.0], [89.5, 89.5, 360.0], size=(12, 3))


# ---------------------------------------------------------------------------------------
# Single-scatter BRDF
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1.0, 1.4, 0.8])
@pytest.mark.parametrize("tau", [0.05, 2.0, math.inf])
def test_one_layer_is_the_physics_section5_formula(n, tau):
    stack = one_layer(tau=tau, a=0.85, g=0.4, n=n)
    for ti, to, phi in ANGLES:
        s_i, s_o = math.sin(math.radians(ti)) / n, math.sin(math.radians(to)) / n
        if s_i > 1 or s_o > 1:
            assert an.single_scatter_brdf(stack, ti, to, phi) == 0.0
            continue
        m_i, m_o = math.sqrt(1 - s_i**2), math.sqrt(1 - s_o**2)
        T12 = 1 - ref_fresnel(math.cos(math.radians(ti)), 1.0, n)
        T21 = 1 - ref_fresnel(m_o, n, 1.0)
        cos_t = -(m_i * m_o + s_i * s_o * math.cos(math.radians(phi)))
        expected = (
            0.85
            * T12
            * T21
            * ref_hg(cos_t, 0.4)
            * (1 - math.exp(-tau * (1 / m_i + 1 / m_o)))
            / (n**2 * (m_i + m_o))
        )
        got = an.single_scatter_brdf(stack, ti, to, phi)
        assert got == pytest.approx(expected, rel=1e-11, abs=0)


def test_matched_semi_infinite_isotropic_is_lommel_seeliger():
    stack = one_layer(tau=math.inf, a=0.6, g=0.0, n=1.0)
    ti, to, phi = ANGLES.T
    np.testing.assert_allclose(
        an.single_scatter_brdf(stack, ti, to, phi),
        an.lommel_seeliger_brdf(ti, to, 0.6),
        rtol=1e-13,
    )


@pytest.mark.parametrize(
    "stack",
    [
        three_layers(),
        three_layers(n_above=1.3, n_below=1.6),  # layer 1 (n = 1.2) has a critical angle
        three_layers(last_tau=math.inf),
        Stack(
            [
                Layer(optical_depth=0.3, albedo=0.7, g=0.8, n=1.1),
                Layer(optical_depth=2.0, albedo=0.9, g=0.2, n=1.7),
            ],
            n_above=1.45,
        ),
    ],
)
def test_multilayer_brdf_matches_depth_quadrature(stack):
    for ti, to, phi in ANGLES[:6]:
        expected = ref_brdf(stack, ti, to, phi)
        assert an.single_scatter_brdf(stack, ti, to, phi) == pytest.approx(
            expected, rel=1e-10, abs=1e-300
        )


def test_brdf_tir_layer_and_below_switch_off():
    # n_above = 1.5 over n = 1.2: layer 0 has critical angle arcsin(0.8) = 53.13 deg.
    stack = Stack(
        [Layer(optical_depth=0.5, albedo=0.9, n=1.2), Layer(optical_depth=1.0, albedo=0.9, n=1.6)],
        n_above=1.5,
    )
    crit = math.degrees(math.asin(1.2 / 1.5))
    assert an.single_scatter_brdf(stack, 30.0, crit + 0.01, 40.0) == 0.0
    assert an.single_scatter_brdf(stack, crit + 0.01, 30.0, 40.0) == 0.0
    assert an.single_scatter_brdf(stack, 30.0, crit - 0.5, 40.0) > 0.0


@pytest.mark.parametrize(
    "stack", [one_layer(), three_layers(), three_layers(n_above=1.3), three_layers(last_tau=np.inf)]
)
def test_brdf_reciprocity(stack):
    ti, to, phi = ANGLES.T
    f = an.single_scatter_brdf(stack, ti, to, phi)
    f_swap = an.single_scatter_brdf(stack, to, ti, phi)
    assert np.all(f > 0)
    np.testing.assert_allclose(f, f_swap, rtol=1e-12)


def test_brdf_even_and_periodic_in_phi():
    stack = three_layers()
    ti, to, phi = ANGLES.T
    f = an.single_scatter_brdf(stack, ti, to, phi)
    np.testing.assert_allclose(an.single_scatter_brdf(stack, ti, to, -phi), f, rtol=1e-13)
    np.testing.assert_allclose(an.single_scatter_brdf(stack, ti, to, 360 - phi), f, rtol=1e-12)


def test_backscatter_direction_has_cos_t_minus_one():
    # Retro-reflection (theta_o = theta_i, phi = 0) is exact backscatter: with g < 0 the
    # BRDF there is the largest over phi.
    stack = one_layer(g=-0.7)
    phis = np.linspace(0, 180, 181)
    f = an.single_scatter_brdf(stack, 35.0, 35.0, phis)
    assert np.argmax(f) == 0


def test_brdf_broadcasting_and_scalar():
    stack = three_layers()
    out = an.single_scatter_brdf(
        stack, np.array([10.0, 20.0])[:, None, None], [30.0, 40.0, 50.0], 0
    )
    assert out.shape == (2, 1, 3)
    assert isinstance(an.single_scatter_brdf(stack, 10.0, 20.0, 30.0), float)


def test_identical_layers_equal_one_layer_of_summed_depth():
    lay = dict(albedo=0.8, g=0.3, n=1.33)
    split = Stack([Layer(optical_depth=0.3, **lay), Layer(optical_depth=0.45, **lay)], n_below=1.5)
    whole = Stack([Layer(optical_depth=0.75, **lay)], n_below=1.5)
    split3 = Stack(
        [Layer(optical_depth=x, **lay) for x in (0.1, 0.2, 0.45)], n_below=1.5, n_above=1.1
    )
    whole3 = Stack([Layer(optical_depth=0.75, **lay)], n_below=1.5, n_above=1.1)
    ti, to, phi = ANGLES.T
    for f in (an.single_scatter_brdf, an.single_scatter_btdf):
        np.testing.assert_allclose(f(split, ti, to, phi), f(whole, ti, to, phi), rtol=1e-12)
        np.testing.assert_allclose(f(split3, ti, to, phi), f(whole3, ti, to, phi), rtol=1e-12)
    semi_split = Stack([Layer(optical_depth=0.3, **lay), Layer(optical_depth=np.inf, **lay)])
    semi = Stack([Layer(optical_depth=np.inf, **lay)])
    np.testing.assert_allclose(
        an.single_scatter_brdf(semi_split, ti, to, phi),
        an.single_scatter_brdf(semi, ti, to, phi),
        rtol=1e-12,
    )


def test_clear_or_black_layers_contribute_nothing_but_attenuation():
    scat = dict(albedo=0.8, g=0.3, n=1.33)
    base = Stack([Layer(optical_depth=1.1, **scat)], n_below=1.2)
    ti, to, phi = ANGLES.T
    # A tau = 0 layer of the same index changes nothing.
    with_clear = Stack(
        [Layer(optical_depth=0.0, albedo=0.0, n=1.33), Layer(optical_depth=1.1, **scat)],
        n_below=1.2,
    )
    for f in (an.single_scatter_brdf, an.single_scatter_btdf):
        np.testing.assert_allclose(f(with_clear, ti, to, phi), f(base, ti, to, phi), rtol=1e-13)
    # An albedo-0 layer of depth 0.5 on top only attenuates: exp(-0.5 (1/m_i + 1/m_o)).
    with_black = Stack(
        [Layer(optical_depth=0.5, albedo=0.0, n=1.33), Layer(optical_depth=1.1, **scat)],
        n_below=1.2,
    )
    m_i = np.sqrt(1 - (np.sin(np.radians(ti)) / 1.33) ** 2)
    m_o = np.sqrt(1 - (np.sin(np.radians(to)) / 1.33) ** 2)
    np.testing.assert_allclose(
        an.single_scatter_brdf(with_black, ti, to, phi),
        np.exp(-0.5 * (1 / m_i + 1 / m_o)) * an.single_scatter_brdf(base, ti, to, phi),
        rtol=1e-12,
    )
    # Below the stack the black layer is crossed only on the way in.
    np.testing.assert_allclose(
        an.single_scatter_btdf(with_black, ti, to, phi),
        np.exp(-0.5 / m_i) * an.single_scatter_btdf(base, ti, to, phi),
        rtol=1e-12,
    )
    zero = Stack([Layer(optical_depth=0.0, albedo=0.9, n=1.5)])
    assert np.all(an.single_scatter_brdf(zero, ti, to, phi) == 0.0)
    assert np.all(an.single_scatter_btdf(zero, ti, to, phi) == 0.0)


# ---------------------------------------------------------------------------------------
# Single-scatter BTDF
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "stack",
    [
        one_layer(n_below=1.0),
        three_layers(),
        three_layers(n_above=1.3, n_below=1.6),
        three_layers(n_above=1.0, n_below=1.25),  # exit critical angle of the n = 1.2 layer
    ],
)
def test_btdf_matches_depth_quadrature(stack):
    for ti, to, phi in ANGLES[:6]:
        expected = ref_btdf(stack, ti, to, phi)
        got = an.single_scatter_btdf(stack, ti, to, phi)
        assert got == pytest.approx(expected, rel=1e-10, abs=1e-300)


def test_btdf_equal_cosines_limit_is_continuous():
    tau, n = 1.7, 1.4
    stack = one_layer(tau=tau, a=1.0, g=0.0, n=n)  # n_above = n_below: m_i = m_o at equal angles
    ti = 37.0
    m = math.sqrt(1 - (math.sin(math.radians(ti)) / n) ** 2)
    T = (1 - ref_fresnel(math.cos(math.radians(ti)), 1.0, n)) ** 2
    limit = T / (4 * math.pi) * tau * math.exp(-tau / m) / m**2 / n**2
    assert an.single_scatter_btdf(stack, ti, ti, 0.0) == pytest.approx(limit, rel=1e-13)
    for d in (1e-12, 1e-9, 1e-6, 1e-4):
        near = an.single_scatter_btdf(stack, ti, ti + d, 0.0)
        assert near == pytest.approx(limit, rel=20 * d + 1e-13)
    vals = an.single_scatter_btdf(stack, ti, ti + np.linspace(-1e-3, 1e-3, 201), 0.0)
    assert np.all(np.abs(np.diff(vals, 2)) < 1e-9 * limit)  # smooth: no jump at the middle


def test_btdf_forward_direction_and_semi_infinite_zero():
    stack = one_layer(g=0.9, n_below=1.0)
    phis = np.linspace(0, 180, 181)
    f = an.single_scatter_btdf(stack, 40.0, 40.0, phis)
    assert np.argmax(f) == 180  # forward beam leaves at phi = 180
    semi = one_layer(tau=math.inf)
    out = an.single_scatter_btdf(semi, ANGLES[:, 0], ANGLES[:, 1], ANGLES[:, 2])
    assert out.shape == (12,) and np.all(out == 0.0)


def test_btdf_of_a_huge_finite_optical_depth_is_zero_not_nan():
    """A finite layer of huge optical depth transmits nothing: 0, not NaN. The depth factor
    exp(-tau/m_o) tau / (m_i m_o) (...) was 0 * inf at tau = 1e300 near the horizon
    (m = 6e-17 at 90 deg) and at tau = 1.7e308 anywhere off the normal. The BRDF is that
    of the semi-infinite layer."""
    layer = dict(albedo=0.9, g=0.3, n=1.4)
    semi = Stack([Layer(optical_depth=math.inf, **layer)])
    ti, to, phi = ANGLES.T
    for tau in (1e300, 1.7e308):
        stack = Stack([Layer(optical_depth=tau, **layer)])
        for theta_o in (to, np.full(to.shape, 90.0)):
            np.testing.assert_array_equal(an.single_scatter_btdf(stack, ti, theta_o, phi), 0.0)
            np.testing.assert_array_equal(
                an.single_scatter_brdf(stack, ti, theta_o, phi),
                an.single_scatter_brdf(semi, ti, theta_o, phi),
            )
        two = Stack([Layer(optical_depth=0.5, **layer), Layer(optical_depth=tau, **layer)])
        te, pe = np.linspace(0, 90, 7), np.linspace(0, 180, 4)
        for case in (stack, two):
            btdf = an.single_scatter_btdf_table(case, [0.0, 45.0, 89.0], te, pe, n_quad=8)
            np.testing.assert_array_equal(btdf, 0.0)
            brdf = an.single_scatter_brdf_table(case, [0.0, 45.0, 89.0], te, pe, n_quad=8)
            assert np.all(np.isfinite(brdf)) and np.all(brdf > 0.0)


def test_btdf_reciprocity_with_reversed_stack():
    # f_t(i -> o) / n_o^2 = f_t(o -> i) / n_i^2, the light entering the reversed stack.
    stack = three_layers(n_above=1.1, n_below=1.45)
    rev = Stack(list(stack.layers[::-1]), n_above=1.45, n_below=1.1)
    ti, to, phi = ANGLES.T
    fwd = an.single_scatter_btdf(stack, ti, to, phi) / 1.45**2
    back = an.single_scatter_btdf(rev, to, ti, phi) / 1.1**2
    assert np.count_nonzero(fwd) > 6
    np.testing.assert_allclose(fwd, back, rtol=1e-12, atol=0)


# ---------------------------------------------------------------------------------------
# Bins
# ---------------------------------------------------------------------------------------


def test_omega_perp_closed_form_and_hemisphere():
    te = np.linspace(0, 90, 19)
    pe = np.linspace(0, 180, 13)
    om = an.omega_perp(te, pe)
    assert om.shape == (18, 12)
    assert om.sum() == pytest.approx(math.pi, rel=1e-14)
    t0, t1 = math.radians(te[3]), math.radians(te[4])
    assert om[3, 5] == pytest.approx(
        0.5 * (math.sin(t1) ** 2 - math.sin(t0) ** 2) * 2 * math.radians(15), rel=1e-14
    )
    # Uneven edges still tile the hemisphere.
    assert an.omega_perp([0, 7, 33, 90], [0, 1, 100, 180]).sum() == pytest.approx(math.pi)


def test_bin_average_of_known_integrals():
    te = np.array([0.0, 10.0, 35.0, 60.0, 90.0])
    pe = np.array([0.0, 30.0, 100.0, 180.0])
    ti = [0.0, 45.0]
    const = an.bin_average(lambda a, b, c: 2.5, ti, te, pe)
    assert const.shape == (2, 4, 3)
    np.testing.assert_allclose(const, 2.5, rtol=1e-13)
    # <cos theta> over cos dw: (2/3)(c0^3 - c1^3) / (c0^2 - c1^2).
    c = np.cos(np.radians(te))
    expect_cos = (2 / 3) * (c[:-1] ** 3 - c[1:] ** 3) / (c[:-1] ** 2 - c[1:] ** 2)
    got = an.bin_average(lambda a, b, p: np.cos(np.radians(b)) + 0 * p, ti, te, pe)
    np.testing.assert_allclose(got, np.broadcast_to(expect_cos[None, :, None], got.shape), 1e-13)
    # <cos phi> over a phi bin: (sin p1 - sin p0) / (p1 - p0).
    p = np.radians(pe)
    expect_phi = (np.sin(p[1:]) - np.sin(p[:-1])) / (p[1:] - p[:-1])
    got = an.bin_average(lambda a, b, q: np.cos(np.radians(q)) + 0 * b, ti, te, pe)
    np.testing.assert_allclose(got, np.broadcast_to(expect_phi[None, None, :], got.shape), 1e-13)
    # theta_i dependence is passed through.
    got = an.bin_average(lambda a, b, q: np.cos(np.radians(a)) + 0 * b * q, ti, te, pe)
    np.testing.assert_allclose(got[1], math.cos(math.radians(45.0)), rtol=1e-13)


def test_bin_average_breakpoints_make_steps_and_sqrt_kinks_exact():
    te = np.array([0.0, 50.0, 90.0])
    pe = np.array([0.0, 180.0])
    step = 41.3

    def f(a, b, c):
        return np.where(b < step, 1.0, 0.0) + 0 * c

    s = np.sin(np.radians([0.0, step, 50.0])) ** 2
    exact = (s[1] - s[0]) / (s[2] - s[0])
    got = an.bin_average(f, [0.0], te, pe, breakpoints=[step])
    assert got[0, 0, 0] == pytest.approx(exact, rel=1e-13)
    assert got[0, 1, 0] == 0.0
    rough = an.bin_average(f, [0.0], te, pe)
    assert abs(rough[0, 0, 0] - exact) > 1e-4  # the split is what makes it exact

    # sqrt(theta_c - theta) below a breakpoint: int_0^{tc} sqrt(tc - t) cos t sin t dt.
    tc = math.radians(step)

    def g(a, b, c):
        t = np.radians(b)
        return np.sqrt(np.clip(tc - t, 0.0, None)) + 0 * c

    num, _ = quad(lambda t: math.sqrt(tc - t) * math.cos(t) * math.sin(t), 0, tc, epsrel=1e-14)
    exact = num / (0.5 * s[2])
    got = an.bin_average(g, [0.0], te, pe, n_quad=16, breakpoints=[step])
    assert got[0, 0, 0] == pytest.approx(exact, rel=1e-11)


def test_bin_average_validation():
    f = lambda a, b, c: 1.0  # noqa: E731
    with pytest.raises(ValueError, match="theta_o_edges"):
        an.bin_average(f, [0.0], [0.0, 95.0], [0.0, 180.0])
    with pytest.raises(ValueError, match="phi_edges"):
        an.bin_average(f, [0.0], [0.0, 90.0], [0.0, 190.0])
    with pytest.raises(ValueError, match="increasing"):
        an.bin_average(f, [0.0], [0.0, 50.0, 40.0], [0.0, 180.0])
    with pytest.raises(ValueError, match="theta_i"):
        an.bin_average(f, [-1.0], [0.0, 90.0], [0.0, 180.0])


def test_single_scatter_hemispherical_albedo():
    # n = 1, semi-infinite, g = 0: int f cos dw = (a/2)(1 - m ln(1 + 1/m)).
    a = 0.7
    stack = one_layer(tau=math.inf, a=a, g=0.0, n=1.0)
    te = np.linspace(0, 90, 10)
    pe = np.array([0.0, 60.0, 180.0])
    ti = np.array([0.0, 30.0, 60.0, 85.0])
    table = an.single_scatter_brdf_table(stack, ti, te, pe)
    total = np.sum(table * an.omega_perp(te, pe), axis=(1, 2))
    m = np.cos(np.radians(ti))
    np.testing.assert_allclose(total, 0.5 * a * (1 - m * np.log1p(1 / m)), rtol=1e-12)


def test_tables_converge_with_critical_angles():
    stack = Stack(
        [
            Layer(optical_depth=0.5, albedo=0.9, g=0.3, n=1.2),
            Layer(optical_depth=1.0, albedo=0.7, g=-0.2, n=1.4),
        ],
        n_above=1.5,
        n_below=1.6,
    )
    te = np.linspace(0, 90, 7)
    pe = np.linspace(0, 180, 5)
    ti = [10.0, 45.0]
    for table in (an.single_scatter_brdf_table, an.single_scatter_btdf_table):
        coarse = table(stack, ti, te, pe)  # default n_quad = 16
        fine = table(stack, ti, te, pe, n_quad=32)
        assert coarse.shape == (2, 6, 4)
        assert np.max(np.abs(coarse - fine)) < 1e-8 * np.max(fine)
        assert np.max(fine) > 0


def test_table_bin_average_tends_to_point_value():
    stack = three_layers()
    te = np.array([30.0, 30.01])
    pe = np.array([70.0, 70.01])
    table = an.single_scatter_brdf_table(stack, [20.0], te, pe, n_quad=4)
    point = an.single_scatter_brdf(stack, 20.0, 30.005, 70.005)
    assert table[0, 0, 0] == pytest.approx(point, rel=1e-6)


# ---------------------------------------------------------------------------------------
# The numba kernels against the previous numpy implementation
# ---------------------------------------------------------------------------------------
#
# A literal copy of the vectorized numpy implementation that the scalar numba kernels of
# sss.analytic replaced (point functions and bin_average, uncached), kept as a slow
# reference: the kernels must reproduce it to rounding.


def old_directions(theta_deg, n_ext, n):
    theta = np.radians(theta_deg)
    cos_ext = np.clip(np.cos(theta), 0.0, 1.0)
    sin_ext = np.sin(theta)
    cos = np.empty((n.size,) + theta.shape)
    for j, nj in enumerate(n):
        cos[j] = cos_ext if nj == n_ext else refracted_cosine(cos_ext, n_ext, nj)
    exists = cos >= 0.0
    cos = np.where(exists, cos, 0.0)
    n_col = n.reshape((-1,) + (1,) * theta.ndim)
    sin = np.where(exists, np.minimum(n_ext * sin_ext / n_col, 1.0), 0.0)
    return cos, sin, exists


def old_fresnel_t(cos_from, n_from, n_to):
    return 1.0 - np.asarray(reflectance(cos_from, n_from, n_to), dtype=np.float64)


def old_optical_path(tau, m):
    with np.errstate(divide="ignore", invalid="ignore"):
        x = tau / m
    return np.where(tau == 0.0, 0.0, x)


def old_reflection_depth(tau, m_i, m_o):
    bracket = -np.expm1(-(old_optical_path(tau, m_i) + old_optical_path(tau, m_o)))
    msum = m_i + m_o
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = bracket / msum
    return np.where(bracket == 0.0, 0.0, np.where(msum > 0.0, depth, np.inf))


def old_transmission_depth(tau, m_i, m_o):
    hi = np.maximum(m_i, m_o)
    lo = np.minimum(m_i, m_o)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        x = tau * (hi - lo) / (hi * lo)
        ratio = np.where(x > 0.0, -np.expm1(-x) / x, 1.0)
        general = np.exp(-old_optical_path(tau, hi)) * (tau / (hi * lo)) * ratio
        edge = np.where(hi > 0.0, np.exp(-old_optical_path(tau, hi)) / hi, 0.0)
    out = np.where(lo > 0.0, general, edge)
    return np.where(tau == 0.0, 0.0, out)


def old_brdf(stack, theta_i, theta_o, phi):
    ti, to, ph = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (theta_i, theta_o, phi)))
    tau, alb, g, n = stack.arrays()
    c_i, s_i, ex_i = old_directions(ti, n[0], n)
    c_o, s_o, ex_o = old_directions(to, n[0], n)
    ex_i = np.logical_and.accumulate(ex_i, axis=0)
    ex_o = np.logical_and.accumulate(ex_o, axis=0)
    cos_phi = np.cos(np.radians(ph))
    total = np.zeros(ti.shape)
    t_in = np.ones(ti.shape)
    t_out = np.ones(ti.shape)
    path_above = np.zeros(ti.shape)
    for k in range(tau.size):
        j = k + 1
        t_in = t_in * np.where(ex_i[k], old_fresnel_t(c_i[k], n[k], n[j]), 0.0)
        t_out = t_out * np.where(ex_o[j], old_fresnel_t(c_o[j], n[j], n[k]), 0.0)
        ok = ex_i[j] & ex_o[j]
        weight = alb[k] * t_in * t_out * np.exp(-path_above)
        if alb[k] > 0.0 and np.any(ok & (weight > 0.0)):
            cos_t = np.clip(-(c_i[j] * c_o[j] + s_i[j] * s_o[j] * cos_phi), -1.0, 1.0)
            depth = old_reflection_depth(tau[k], c_i[j], c_o[j])
            with np.errstate(invalid="ignore"):
                value = weight * hg_density(cos_t, g[k]) * depth * (n[0] / n[j]) ** 2
            total += np.where(ok & (weight > 0.0), value, 0.0)
        path_above = (
            path_above + old_optical_path(tau[k], c_i[j]) + old_optical_path(tau[k], c_o[j])
        )
    return total


def old_btdf(stack, theta_i, theta_o, phi):
    ti, to, ph = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (theta_i, theta_o, phi)))
    if stack.semi_infinite:
        return np.zeros(ti.shape)
    tau, alb, g, n = stack.arrays()
    n_layers = tau.size
    c_i, s_i, ex_i = old_directions(ti, n[0], n)
    c_o, s_o, ex_o = old_directions(to, n[-1], n)
    ex_i = np.logical_and.accumulate(ex_i, axis=0)
    ex_o = np.logical_and.accumulate(ex_o[::-1], axis=0)[::-1]
    cos_phi = np.cos(np.radians(ph))
    t_out = [np.ones(ti.shape) for _ in range(n_layers)]
    path_below = [np.zeros(ti.shape) for _ in range(n_layers)]
    t_acc = np.ones(ti.shape)
    p_acc = np.zeros(ti.shape)
    for k in range(n_layers - 1, -1, -1):
        i = k + 1
        t_acc = t_acc * np.where(ex_o[i], old_fresnel_t(c_o[i], n[i], n[i + 1]), 0.0)
        t_out[k] = t_acc
        path_below[k] = p_acc
        p_acc = p_acc + old_optical_path(tau[k], c_o[i])
    total = np.zeros(ti.shape)
    t_in = np.ones(ti.shape)
    path_above = np.zeros(ti.shape)
    for k in range(n_layers):
        j = k + 1
        t_in = t_in * np.where(ex_i[k], old_fresnel_t(c_i[k], n[k], n[j]), 0.0)
        ok = ex_i[j] & ex_o[j]
        weight = alb[k] * t_in * t_out[k] * np.exp(-(path_above + path_below[k]))
        if alb[k] > 0.0 and np.any(ok & (weight > 0.0)):
            cos_t = np.clip(c_i[j] * c_o[j] - s_i[j] * s_o[j] * cos_phi, -1.0, 1.0)
            depth = old_transmission_depth(tau[k], c_i[j], c_o[j])
            value = weight * hg_density(cos_t, g[k]) * depth * (n[-1] / n[j]) ** 2
            total += np.where(ok & (weight > 0.0), value, 0.0)
        path_above = path_above + old_optical_path(tau[k], c_i[j])
    return total


def old_gauss_bins(edges, n_quad, breakpoints):
    x, w = np.polynomial.legendre.leggauss(n_quad)
    u = 0.5 * (x + 1.0)
    wu = 0.5 * w
    nodes, weights, owner = [], [], []
    bps = np.unique(np.asarray(breakpoints, dtype=np.float64))
    for b, (e0, e1) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        cuts = np.concatenate(([e0], bps[(bps > e0) & (bps < e1)], [e1]))
        for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
            width = hi - lo
            at_lo, at_hi = bool(np.any(bps == lo)), bool(np.any(bps == hi))
            if at_lo and at_hi:
                v = 2.0 * u - 1.0
                theta = lo + width * (3.0 * v - v**3 + 2.0) / 4.0
                jac = width * 1.5 * (1.0 - v * v)
            elif at_hi:
                theta = hi - width * (1.0 - u) ** 2
                jac = 2.0 * width * (1.0 - u)
            elif at_lo:
                theta = lo + width * u * u
                jac = 2.0 * width * u
            else:
                theta = lo + width * u
                jac = np.full(n_quad, width)
            nodes.append(theta)
            weights.append(np.radians(jac * wu))
            owner.append(np.full(n_quad, b))
    return np.concatenate(nodes), np.concatenate(weights), np.concatenate(owner)


def old_bin_average(func, theta_i, te, pe, n_quad, breakpoints):
    """The previous bin_average: uncached nodes, matrix form of the tensor rule."""
    te = np.asarray(te, dtype=float)
    pe = np.asarray(pe, dtype=float)
    th, th_w, th_bin = old_gauss_bins(te, n_quad, breakpoints)
    ph, ph_w, ph_bin = old_gauss_bins(pe, n_quad, ())
    rad = np.radians(th)
    th_w = th_w * np.cos(rad) * np.sin(rad)
    w_theta = np.zeros((te.size - 1, th.size))
    w_theta[th_bin, np.arange(th.size)] = th_w
    w_phi = np.zeros((pe.size - 1, ph.size))
    w_phi[ph_bin, np.arange(ph.size)] = ph_w
    norm = 0.5 * an.omega_perp(te, pe)
    out = np.empty((len(theta_i), te.size - 1, pe.size - 1))
    for row, theta in enumerate(theta_i):
        values = np.broadcast_to(func(theta, th[:, None], ph[None, :]), (th.size, ph.size))
        out[row] = (w_theta @ values @ w_phi.T) / norm
    return out


def old_critical_angles(stack, n_ext):
    return [math.degrees(math.asin(lay.n / n_ext)) for lay in stack.layers if lay.n < n_ext]


KERNEL_STACKS = [
    one_layer(),
    one_layer(tau=math.inf),
    one_layer(n=0.8),  # critical angle on both sides
    one_layer(tau=1e-7, n=1.4, n_below=1.6),
    Stack(
        [
            Layer(optical_depth=0.5, albedo=0.9, g=0.3, n=1.3),
            Layer(optical_depth=1.0, albedo=0.8, g=-0.2, n=1.5),
        ]
    ),
    three_layers(n_above=1.3, n_below=1.6),
    three_layers(n_below=1.25),
    three_layers(last_tau=math.inf),
    Stack(
        [
            Layer(optical_depth=0.5, albedo=0.0, n=1.33),
            Layer(optical_depth=1.1, albedo=0.8, n=1.33),
        ],
        n_below=1.2,
    ),
    Stack([Layer(optical_depth=0.0, albedo=0.9, n=1.5)]),
]


def kernel_angles(stack):
    """Random angles plus 0, 90 and every critical angle with its float neighbours."""
    special = [0.0, 1e-9, 89.9999, 90.0]
    for n_ext in (stack.n_above, stack.n_below):
        for c in old_critical_angles(stack, n_ext):
            special += [c, np.nextafter(c, 0.0), np.nextafter(c, 90.0)]
    sp = np.array(special)
    grid = np.array(np.meshgrid(sp, sp, [0.0, 77.0, 180.0, -200.0])).reshape(3, -1)
    rng = np.random.default_rng(7)
    rand = rng.uniform([0.0, 0.0, -360.0], [90.0, 90.0, 360.0], size=(200, 3)).T
    return np.concatenate([grid, rand], axis=1)


@pytest.mark.parametrize("stack", KERNEL_STACKS)
def test_point_kernels_equal_previous_numpy_implementation(stack):
    ti, to, phi = kernel_angles(stack)
    for new, old in ((an.single_scatter_brdf, old_brdf), (an.single_scatter_btdf, old_btdf)):
        got = new(stack, ti, to, phi)
        expected = old(stack, ti, to, phi)
        assert got.shape == expected.shape
        np.testing.assert_array_equal(got == 0.0, expected == 0.0)
        np.testing.assert_array_equal(np.isinf(got), np.isinf(expected))
        fin = np.isfinite(expected)
        np.testing.assert_allclose(got[fin], expected[fin], rtol=1e-13, atol=0)
    # The 2-D broadcast shape and the scalar path go through the same loop.
    grid = an.single_scatter_btdf(stack, ti[:5, None], to[None, :4], 33.0)
    assert grid.shape == (5, 4)
    np.testing.assert_allclose(
        grid, old_btdf(stack, ti[:5, None], to[None, :4], 33.0), rtol=1e-13, atol=0
    )


@pytest.mark.parametrize("stack", KERNEL_STACKS)
def test_tables_equal_previous_numpy_implementation(monkeypatch, stack):
    # the previous implementation had no peak pieces, which these coarse bins (85 degrees
    # in phi) give the moderately peaked layers of a few stacks at grazing incidence
    monkeypatch.setattr(an, "PEAK_WIDTH", 0.0)
    te = np.array([0.0, 12.0, 40.0, 53.0, 67.38013505195957, 80.0, 90.0])  # 2nd last: a crit.
    pe = np.array([0.0, 5.0, 90.0, 140.0, 180.0])
    ti = [0.0, 30.0, 75.0, 90.0]
    for table, point, n_ext, reflect in (
        (an.single_scatter_brdf_table, old_brdf, stack.n_above, True),
        (an.single_scatter_btdf_table, old_btdf, stack.n_below, False),
    ):
        got = table(stack, ti, te, pe, n_quad=8)
        # the same rule: these coarse bins also get the exit and thin pieces of a few stacks
        tau, _, _, n = stack.arrays()
        exit_pieces = an._exit_breakpoints(reflect, n, te) + an._thin_breakpoints(
            reflect, n, tau, te
        )
        expected = old_bin_average(
            lambda a, b, c, p=point: p(stack, a, b, c),
            ti,
            te,
            pe,
            8,
            old_critical_angles(stack, n_ext) + list(exit_pieces),
        )
        assert got.shape == (4, 6, 4)
        scale = max(np.max(np.abs(expected)), 1e-300)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-14 * scale)
        np.testing.assert_array_equal(got == 0.0, expected == 0.0)


def test_default_table_equals_previous_numpy_implementation():
    stack = three_layers(n_above=1.3, n_below=1.6)
    te = np.linspace(0, 90, 19)
    pe = np.linspace(0, 180, 19)
    ti = [0.0, 60.0]
    tau, _, _, n = stack.arrays()
    for table, point, old_point, n_ext, reflect in (
        (an.single_scatter_brdf_table, an.single_scatter_brdf, old_brdf, 1.3, True),
        (an.single_scatter_btdf_table, an.single_scatter_btdf, old_btdf, 1.6, False),
    ):
        got = table(stack, ti, te, pe)
        # the critical angles, and the thin pieces of the layers with one (tau <= 1.3)
        crit = old_critical_angles(stack, n_ext) + list(
            an._exit_breakpoints(reflect, n, te) + an._thin_breakpoints(reflect, n, tau, te)
        )
        expected = old_bin_average(
            lambda a, b, c, f=old_point: f(stack, a, b, c), ti, te, pe, 16, crit
        )
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-14 * np.max(expected))
        # ... and the public bin_average of the public point function.
        public = an.bin_average(
            lambda a, b, c, f=point: f(stack, a, b, c), ti, te, pe, breakpoints=crit
        )
        np.testing.assert_allclose(got, public, rtol=0, atol=1e-14 * np.max(expected))


@pytest.mark.parametrize(
    "edges, breakpoints",
    [
        (np.linspace(0, 90, 19), ()),
        (np.array([0.0, 10.0, 41.8, 50.0, 90.0]), [41.8, 45.0, 41.8, 45.0, 95.0]),  # at an edge
        (np.array([0.0, 30.0, 31.0, 90.0]), [30.5, 30.7, 60.0]),  # two inside one bin
        (np.array([20.0, 90.0]), [20.0, 90.0]),  # breakpoints at both ends
        (np.array([0.0, 180.0]), []),
    ],
)
def test_gauss_bins_equal_previous_loop(edges, breakpoints):
    for n_quad in (1, 5, 16):
        got = an._gauss_bins(edges, n_quad, breakpoints)
        expected = old_gauss_bins(edges, n_quad, breakpoints)
        for g_arr, e_arr in zip(got, expected, strict=True):
            assert g_arr.shape == e_arr.shape
            np.testing.assert_allclose(g_arr, e_arr, rtol=1e-15, atol=0)
        assert got[2].dtype == np.intp


def test_table_rule_is_cached_and_read_only():
    te = np.linspace(0, 90, 7)
    pe = np.linspace(0, 180, 5)
    _, rule = an._check_table([0.0], te, pe, 8, [41.8])
    _, again = an._check_table([10.0], list(te), tuple(pe), 8.0, (41.8,))
    assert again is rule
    assert all(not arr.flags.writeable for arr in rule)
    np.testing.assert_allclose(rule.w_phi_bin, np.radians(np.diff(pe)), rtol=1e-14)
    # A different breakpoint or n_quad is a different rule.
    assert an._check_table([0.0], te, pe, 8, [42.0])[1] is not rule
    assert an._check_table([0.0], te, pe, 9, [41.8])[1] is not rule
    # The caller's edges are copied into the key, so changing them later is harmless.
    stack = one_layer()
    edges = np.linspace(0, 90, 7)
    first = an.single_scatter_brdf_table(stack, [20.0], edges, pe, n_quad=4)
    edges[1] = 1.0
    moved = an.single_scatter_brdf_table(stack, [20.0], edges, pe, n_quad=4)
    assert not np.allclose(first[0, :2], moved[0, :2])
    edges[1] = 15.0
    np.testing.assert_array_equal(
        an.single_scatter_brdf_table(stack, [20.0], edges, pe, n_quad=4), first
    )


@pytest.mark.parametrize("table", [an.single_scatter_brdf_table, an.single_scatter_btdf_table])
def test_table_validation_names_argument(table):
    stack = one_layer()
    te = [0.0, 45.0, 90.0]
    pe = [0.0, 180.0]
    with pytest.raises(ValueError, match=r"theta_i .*\[0, 90\]"):
        table(stack, [91.0], te, pe)
    with pytest.raises(ValueError, match="theta_i"):
        table(stack, [[10.0]], te, pe)
    with pytest.raises(ValueError, match=r"theta_o_edges .*\[0, 90\]"):
        table(stack, [10.0], [0.0, 95.0], pe)
    with pytest.raises(ValueError, match=r"phi_edges .*\[0, 180\]"):
        table(stack, [10.0], te, [0.0, 200.0])
    with pytest.raises(ValueError, match="phi_edges must be strictly increasing"):
        table(stack, [10.0], te, [0.0, 90.0, 90.0])
    for bad in (0, -3):
        with pytest.raises(ValueError, match=rf"^n_quad = {bad} outside allowed range >= 1$"):
            table(stack, [10.0], te, pe, n_quad=bad)
    # not an integer, or not finite: named, not int()'s TypeError/OverflowError
    for bad in (2.5, float("nan"), float("inf"), -float("inf"), None, [4], np.array([4, 5]), "4"):
        with pytest.raises(
            ValueError, match=r"^n_quad must be an integer in allowed range >= 1, got"
        ):
            table(stack, [10.0], te, pe, n_quad=bad)
    np.testing.assert_array_equal(
        table(stack, [10.0], te, pe, n_quad=np.int64(4)), table(stack, [10.0], te, pe, n_quad=4)
    )


def test_stack_and_node_count_validation_names_argument():
    """A stack that is not an sss.Stack, and a node count that is NaN, inf or not a number,
    get a ValueError naming the argument (not an AttributeError or OverflowError)."""
    te, pe = [0.0, 45.0, 90.0], [0.0, 180.0]
    for func, args in (
        (an.single_scatter_brdf, (10.0, 20.0, 0.0)),
        (an.single_scatter_btdf, (10.0, 20.0, 0.0)),
        (an.single_scatter_brdf_table, ([10.0], te, pe)),
        (an.single_scatter_btdf_table, ([10.0], te, pe)),
        (an.unscattered, ([10.0],)),
    ):
        with pytest.raises(ValueError, match=r"^stack must be an sss.Stack, got list"):
            func([one_layer()], *args)
    with pytest.raises(ValueError, match=r"^stacks\[1\] must be an sss.Stack, got str"):
        an.single_scatter_tables([one_layer(), "slab"], [10.0], te, pe)
    with pytest.raises(ValueError, match=r"^stacks must be a sequence \(list\) of sss.Stack"):
        an.single_scatter_tables(one_layer(), [10.0], te, pe)
    for bad in (float("nan"), float("inf"), None, 2.5):
        with pytest.raises(
            ValueError, match=r"^n_nodes must be an integer in allowed range >= 2, got"
        ):
            an.chandrasekhar_h(0.5, 0.9, n_nodes=bad)
    with pytest.raises(ValueError, match=r"^n_nodes = 1 outside allowed range >= 2$"):
        an.chandrasekhar_h(0.5, 0.9, n_nodes=1)


# ---------------------------------------------------------------------------------------
# Chandrasekhar
# ---------------------------------------------------------------------------------------


def h_exact(mu: float, a: float) -> float:
    """Chandrasekhar's closed form: ln H = -(mu/pi) int_0^{pi/2} ln(1 - a t cot t) / (cos^2 t
    + mu^2 sin^2 t) dt."""

    def integrand(t):
        return math.log(1 - a * t / math.tan(t)) / (math.cos(t) ** 2 + mu**2 * math.sin(t) ** 2)

    val, _ = quad(integrand, 0.0, math.pi / 2, epsabs=0.0, epsrel=1e-12, limit=200)
    return math.exp(-mu / math.pi * val)


@pytest.mark.parametrize("a", [0.2, 0.9, 0.999])
def test_h_matches_exact_integral_representation(a):
    mus = np.array([1e-5, 1e-3, 0.02, 0.3, 0.77, 1.0])
    h = an.chandrasekhar_h(mus, a)
    expected = np.array([h_exact(m, a) for m in mus])
    np.testing.assert_allclose(h, expected, rtol=1e-11, atol=0)


def h_mpmath(mu: float, a: float):
    """Chandrasekhar's integral representation (as h_exact) in 25-digit arithmetic, with
    phi = pi/2 - t on [pi/4, pi/2] split at phi = mu 10^k (the peak of width mu at
    phi = 0) and 1 - t cot t by its Taylor series for small t (so a = 1 keeps its digits)."""
    import mpmath as mp

    with mp.workdps(25):
        mu, a = mp.mpf(mu), mp.mpf(a)
        if mu == 0:
            return mp.mpf(1)

        def log_term(t):  # ln(1 - a t cot t) = ln((1 - a) + a (1 - t cot t))
            if t < mp.mpf("0.01"):  # 1 - t cot t = t^2/3 + t^4/45 + 2 t^6/945 + ...
                x = t * t
                series = x * (1 / mp.mpf(3) + x * (1 / mp.mpf(45) + x * (2 / mp.mpf(945)
                              + x * (1 / mp.mpf(4725) + x * 2 / mp.mpf(93555)))))  # fmt: skip
                return mp.log((1 - a) + a * series)
            return mp.log(1 - a * t * mp.cot(t))

        def over_t(t):
            return log_term(t) / (mp.cos(t) ** 2 + mu**2 * mp.sin(t) ** 2)

        def over_phi(p):
            return log_term(mp.pi / 2 - p) / (mp.sin(p) ** 2 + mu**2 * mp.cos(p) ** 2)

        cuts = [mp.mpf(0)] + [mu * 10**k for k in range(-1, 20) if mu * 10**k < mp.pi / 4]
        val = mp.quad(over_t, [0, mp.pi / 4]) + mp.quad(over_phi, cuts + [mp.pi / 4])
        return mp.exp(-mu / mp.pi * val)


@pytest.mark.parametrize("a", [0.2, 0.9, 1.0])
def test_h_to_rounding_down_to_mu_zero(a):
    """Against the 25-digit reference, H has its full precision for every mu in [0, 1]:
    the Nystrom evaluation of the integral term on H(mu') - 1 (H(0) = 1 integrated
    exactly). Evaluated on H itself it was 2e-10 off at mu = 1e-9 (just below the
    smallest of the 200 nodes, 1.3e-9), where the kernel 1 / (mu + mu') peaks between
    the nodes. 1e-14 leaves a few times the measured 2e-15 for rounding in the sum over
    the nodes and in 1 / (s + q)."""
    mus = [0.0, 1e-16, 1e-12, 1e-10, 1e-9, 1e-8, 1e-6, 1e-3, 0.3, 1.0]
    h = an.chandrasekhar_h(np.array(mus), a)
    expected = np.array([float(h_mpmath(m, a)) for m in mus])
    np.testing.assert_allclose(h, expected, rtol=1e-14, atol=0)


@pytest.mark.parametrize("a", [0.0, 0.3, 0.9, 0.999, 1.0])
def test_h_identities(a):
    assert an.chandrasekhar_h(0.0, a) == pytest.approx(1.0, abs=1e-13)
    x, w = np.polynomial.legendre.leggauss(64)
    t = 0.5 * (x + 1)
    moment = 0.5 * a * np.sum(w * t * an.chandrasekhar_h(t * t, a))  # mu = t^2
    assert moment == pytest.approx(1 - math.sqrt(1 - a), abs=1e-12)
    assert np.all(np.diff(an.chandrasekhar_h(np.linspace(0, 1, 50), a)) >= 0)


def test_h_conservative_reference_value():
    # Chandrasekhar (1960), Table XII: H(1) = 2.9078 for a = 1.
    assert an.chandrasekhar_h(1.0, 1.0) == pytest.approx(2.9078, abs=1e-4)
    assert an.chandrasekhar_reflectance([0.0, 60.0], 1.0) == pytest.approx([1.0, 1.0])


@pytest.mark.parametrize("a", [0.5, 0.95, 0.999])
def test_chandrasekhar_brdf_integrates_to_reflectance(a):
    te = np.linspace(0, 90, 19)
    pe = np.array([0.0, 180.0])
    ti = np.array([0.0, 40.0, 75.0])
    table = an.chandrasekhar_brdf_table(ti, te, pe, a)
    total = np.sum(table * an.omega_perp(te, pe), axis=(1, 2))
    np.testing.assert_allclose(total, an.chandrasekhar_reflectance(ti, a), rtol=1e-7)
    phis = an.chandrasekhar_brdf_table(ti, te, np.array([0, 45, 180]), a)
    np.testing.assert_allclose(phis[..., 0], phis[..., 1], rtol=1e-13)


def test_h_conservative_first_moment():
    """For conservative isotropic scattering the first moment of H is
    alpha_1 = int_0^1 H(mu) mu dmu = 2 / sqrt(3) (Chandrasekhar 1960, Radiative Transfer,
    chapter V, the moments of H for Psi = 1/2). Near a = 1, H tends to its conservative
    values continuously (as sqrt(1 - a)) and grows with a."""
    x, w = np.polynomial.legendre.leggauss(128)
    t = 0.5 * (x + 1.0)
    mu = t * t  # dmu = 2 t dt: the rule clusters at mu = 0, where H ~ 1 + c mu ln mu
    alpha_1 = np.sum(w * t * mu * an.chandrasekhar_h(mu, 1.0))
    assert alpha_1 == pytest.approx(2.0 / math.sqrt(3.0), rel=1e-13)
    grid = np.linspace(0.0, 1.0, 11)
    conservative = an.chandrasekhar_h(grid, 1.0)
    previous = an.chandrasekhar_h(grid, 0.99)
    for eps in (1e-4, 1e-8, 1e-12, 1e-15):
        h = an.chandrasekhar_h(grid, 1.0 - eps)
        assert np.all(np.isfinite(h)) and np.all(h >= previous) and np.all(h <= conservative)
        np.testing.assert_allclose(h, conservative, rtol=10.0 * math.sqrt(eps), atol=0)
        previous = h


@pytest.mark.parametrize("theta_i", [89.9, 89.99])
def test_chandrasekhar_table_resolves_the_horizon_at_grazing_incidence(monkeypatch, theta_i):
    """At grazing incidence the factor 1 / (m_i + m_o), weighted by m_o, turns over within
    a few m_i of the horizon: the table splits the bin there as the single-scatter tables
    do, and equals an adaptive quadrature of the point BRDF (in m_o, break points at
    m_i 3^k) to 1e-11; the plain 16-point rule was off by 1e-5 (89.9 deg) and 5e-4
    (89.99 deg)."""
    a = 0.9
    te, pe = np.linspace(0.0, 90.0, 19), np.array([0.0, 180.0])
    table = an.chandrasekhar_brdf_table([theta_i], te, pe, a)[0, :, 0]
    m_i = math.cos(math.radians(theta_i))
    h_i = float(an.chandrasekhar_h(m_i, a))
    for b in (16, 17):
        m_lo = 0.0 if b == 17 else math.cos(math.radians(te[b + 1]))
        m_hi = math.cos(math.radians(te[b]))
        kinks = sorted({m_i * 3.0**k for k in range(-2, 12) if m_lo < m_i * 3.0**k < m_hi})
        num, _ = quad(
            lambda m: m * h_i * float(an.chandrasekhar_h(m, a)) / (m_i + m),
            m_lo, m_hi, points=kinks or None, epsabs=0.0, epsrel=1e-13, limit=200,
        )  # fmt: skip
        exact = a / (4.0 * math.pi) * num / (0.5 * (m_hi**2 - m_lo**2))
        assert table[b] == pytest.approx(exact, rel=1e-11)
    monkeypatch.setattr(an, "_grazing_breakpoints", lambda *args: ())
    plain = an.chandrasekhar_brdf_table([theta_i], te, pe, a)[0, :, 0]
    assert abs(plain[17] / table[17] - 1.0) > 5e-6
    # away from grazing the rule, and so the numbers, are the plain ones
    np.testing.assert_array_equal(
        an.chandrasekhar_brdf_table([0.0, 60.0, 89.0], te, pe, a),
        an.bin_average(
            lambda t, o, p: np.asarray(an.chandrasekhar_brdf(t, o, a)) + 0.0 * p,
            [0.0, 60.0, 89.0], te, pe,
        ),
    )  # fmt: skip


@pytest.mark.parametrize("a", [1e-12, 1e-9])
def test_chandrasekhar_reflectance_keeps_its_relative_accuracy_at_small_albedo(a):
    """H = 1 + O(a), so R = (a/2) int_0^1 mu / (m + mu) dmu + O(a^2)
    = (a/2) (1 - m ln(1 + 1/m)) to a relative O(a); at m = 0, R = 1 - H(0) sqrt(1 - a)
    = a / (1 + sqrt(1 - a)) exactly. The form 1 - H sqrt(1 - a) kept only 1e-16 / R of
    it (1e-4 at a = 1e-12)."""
    theta = np.array([0.0, 30.0, 60.0, 85.0])
    m = np.cos(np.radians(theta))
    first_order = 0.5 * a * (1.0 - m * np.log1p(1.0 / m))
    np.testing.assert_allclose(an.chandrasekhar_reflectance(theta, a), first_order, rtol=1e-8)
    assert an.chandrasekhar_reflectance(90.0, a) == pytest.approx(
        a / (1.0 + math.sqrt(1.0 - a)), rel=1e-13
    )


def test_lommel_seeliger_is_small_albedo_limit():
    ti, to = ANGLES[:, 0], ANGLES[:, 1]
    a = 1e-7
    ratio = an.chandrasekhar_brdf(ti, to, a) / an.lommel_seeliger_brdf(ti, to, a)
    np.testing.assert_allclose(ratio, 1.0, atol=1e-6)
    np.testing.assert_allclose(
        an.lommel_seeliger_brdf(ti, to, 1.0),
        1 / (4 * np.pi * (np.cos(np.radians(ti)) + np.cos(np.radians(to)))),
        rtol=1e-14,
    )
    # H = 1 + O(a): the first correction is positive.
    assert np.all(an.chandrasekhar_brdf(ti, to, 0.3) > an.lommel_seeliger_brdf(ti, to, 0.3))


def test_chandrasekhar_validation():
    with pytest.raises(ValueError, match="albedo"):
        an.chandrasekhar_brdf(10.0, 10.0, 1.2)
    with pytest.raises(ValueError, match="albedo"):
        an.lommel_seeliger_brdf(10.0, 10.0, -0.1)
    with pytest.raises(ValueError, match="theta_o"):
        an.chandrasekhar_brdf(10.0, 91.0, 0.5)
    with pytest.raises(ValueError, match="mu"):
        an.chandrasekhar_h(1.5, 0.5)


# ---------------------------------------------------------------------------------------
# Unscattered light
# ---------------------------------------------------------------------------------------


def test_unscattered_matched_layer():
    stack = one_layer(tau=0.8, n=1.0)
    ti = np.array([0.0, 30.0, 70.0])
    rs, rd, td = an.unscattered(stack, ti)
    assert rs.shape == rd.shape == td.shape == (3,)
    np.testing.assert_array_equal(rs, 0.0)
    np.testing.assert_array_equal(rd, 0.0)
    np.testing.assert_allclose(td, np.exp(-0.8 / np.cos(np.radians(ti))), rtol=1e-14)


@pytest.mark.parametrize("n", [1.5, 2.4])
def test_unscattered_slab_in_air_closed_form(n):
    tau = 0.6
    stack = one_layer(tau=tau, n=n)
    ti = np.array([0.0, 20.0, 50.0, 80.0])
    rs, rd, td = an.unscattered(stack, ti)
    for k, theta in enumerate(ti):
        r = ref_fresnel(math.cos(math.radians(theta)), 1.0, n)
        m = math.sqrt(1 - (math.sin(math.radians(theta)) / n) ** 2)
        A2 = math.exp(-2 * tau / m)
        assert rs[k] == pytest.approx(r, rel=1e-12)
        assert rs[k] + rd[k] == pytest.approx(r + (1 - r) ** 2 * r * A2 / (1 - r**2 * A2), 1e-12)
        assert td[k] == pytest.approx((1 - r) ** 2 * math.sqrt(A2) / (1 - r**2 * A2), rel=1e-12)


@pytest.mark.parametrize(
    "stack",
    [
        three_layers(),
        three_layers(n_above=1.3, n_below=1.6),  # TIR into the n = 1.2 layer past 67.4 deg
        Stack(
            [
                Layer(optical_depth=0.2, albedo=0.3, n=2.0),
                Layer(optical_depth=0.0, albedo=0.0, n=1.0),
                Layer(optical_depth=0.5, albedo=0.9, n=1.6),
            ],
            n_above=1.2,
            n_below=1.4,
        ),
        three_layers(last_tau=math.inf),
    ],
)
def test_unscattered_matches_flux_linear_system(stack):
    ti = np.array([0.0, 25.0, 50.0, 70.0, 89.0])
    rs, rd, td = an.unscattered(stack, ti)
    for k, theta in enumerate(ti):
        ers, erd, etd = ref_unscattered(stack, theta)
        assert rs[k] == pytest.approx(ers, rel=1e-12, abs=1e-15)
        assert rd[k] == pytest.approx(erd, rel=1e-11, abs=1e-15)
        assert td[k] == pytest.approx(etd, rel=1e-11, abs=1e-15)
    if stack.semi_infinite:
        np.testing.assert_array_equal(td, 0.0)


def test_unscattered_clear_stack_conserves_energy():
    clear = Stack(
        [
            Layer(optical_depth=0.0, albedo=0.0, n=1.5),
            Layer(optical_depth=0.0, albedo=0.0, n=1.1),
            Layer(optical_depth=0.0, albedo=0.0, n=2.2),
        ],
        n_above=1.3,
        n_below=1.7,
    )
    ti = np.linspace(0, 90, 31)
    rs, rd, td = an.unscattered(clear, ti)
    assert np.all(np.isfinite(rs + rd + td))
    np.testing.assert_allclose(rs + rd + td, 1.0, rtol=1e-13)
    crit = math.degrees(math.asin(1.1 / 1.3))
    beyond = ti > crit
    np.testing.assert_allclose(td[beyond], 0.0, atol=1e-15)
    assert np.all(td[~beyond] > 0)


def test_theta_validation_names_argument():
    stack = one_layer()
    with pytest.raises(ValueError, match=r"theta_i .*\[0, 90\]"):
        an.single_scatter_brdf(stack, 95.0, 10.0, 0.0)
    with pytest.raises(ValueError, match=r"theta_o .*\[0, 90\]"):
        an.single_scatter_btdf(stack, 10.0, -5.0, 0.0)
    with pytest.raises(ValueError, match="theta_i"):
        an.unscattered(stack, [np.nan])
    with pytest.raises(ValueError, match="phi"):
        an.single_scatter_brdf(stack, 10.0, 10.0, np.inf)


def test_non_numbers_get_a_value_error_naming_the_argument():
    """Strings, bools, complex numbers and None are no angles, cosines, breakpoints or
    albedos: a ValueError naming the argument (np.asarray(..., float) had taken "10" as 10
    and True as 1 degree, and raised a TypeError for a complex number)."""
    stack = one_layer()
    te, pe = [0.0, 45.0, 90.0], [0.0, 180.0]
    for bad in ("10", True, 10 + 1j, None, ["a"]):
        with pytest.raises(ValueError, match=r"^theta_i must be a real number"):
            an.single_scatter_brdf(stack, bad, 20.0, 0.0)
        with pytest.raises(ValueError, match=r"^phi must be a real number"):
            an.single_scatter_btdf(stack, 10.0, 20.0, bad)
        with pytest.raises(ValueError, match=r"^theta_o_edges must be a real number"):
            an.single_scatter_brdf_table(stack, [10.0], bad, pe)
        with pytest.raises(ValueError, match=r"^mu must be a real number"):
            an.chandrasekhar_h(bad, 0.5)
        with pytest.raises(ValueError, match=r"^albedo must be a number in allowed range \[0, 1\]"):
            an.chandrasekhar_reflectance(10.0, bad)
    with pytest.raises(ValueError, match=r"^mu must lie in the allowed range \[0, 1\], got .*1\.5"):
        an.chandrasekhar_h([0.5, 1.5], 0.5)
    for bad in ([float("nan")], [[10.0, 20.0]], ["x"]):
        with pytest.raises(ValueError, match=r"^breakpoints must be"):
            an.bin_average(lambda a, b, c: 1.0, [0.0], te, pe, breakpoints=bad)
    # numpy numbers and integer arrays stay accepted
    assert an.chandrasekhar_reflectance(np.int64(10), np.float32(0.5)) == pytest.approx(
        an.chandrasekhar_reflectance(10.0, 0.5), rel=1e-7
    )


def test_single_scatter_tables_of_many_stacks_equal_the_single_stack_tables():
    """The batched, parallel tables of a sweep are bit-identical to the per-stack ones,
    also when the cases need different quadrature rules (critical angles) and for a
    semi-infinite stack (zero BTDF)."""
    stacks = [
        Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=1.4)]),
        Stack([Layer(optical_depth=0.3, albedo=0.6, g=-0.4, n=1.2)], n_above=1.5, n_below=1.33),
        Stack([Layer(optical_depth=math.inf, albedo=0.95, g=0.8, n=1.3)]),
        Stack([Layer(optical_depth=2.0, albedo=0.99, g=0.0, n=1.0)]),
    ]
    t_edges = np.linspace(0.0, 90.0, 10)
    p_edges = np.linspace(0.0, 180.0, 7)
    theta_i = [0.0, 40.0, 75.0]
    brdf, btdf = an.single_scatter_tables(stacks, theta_i, t_edges, p_edges, n_quad=6)
    assert brdf.shape == btdf.shape == (4, 3, 9, 6)
    for c, stack in enumerate(stacks):
        want_r = an.single_scatter_brdf_table(stack, theta_i, t_edges, p_edges, n_quad=6)
        want_t = an.single_scatter_btdf_table(stack, theta_i, t_edges, p_edges, n_quad=6)
        assert np.array_equal(brdf[c], want_r)
        assert np.array_equal(btdf[c], want_t)
    assert not btdf[2].any()


def test_single_scatter_tables_integrate_each_kind_of_stack_once(monkeypatch):
    """The tables are linear in each layer's albedo. One-layer cases that differ only in
    albedo share one integration (unit albedo; the table is albedo x unit), a case of
    albedo 0 needs none, and finite and semi-infinite stacks may share a call. A stack of
    several layers is integrated as it is, once per distinct stack. Either way a case's
    numbers do not depend on the other cases of the call (they equal the single-stack
    tables bit for bit), and they are the point functions' bin averages to rounding."""

    def one(a, tau=1.5):
        return Stack([Layer(optical_depth=tau, albedo=a, g=0.3, n=1.3)])

    def two(a_top, a_bottom):
        return Stack(
            [
                Layer(optical_depth=0.4, albedo=a_top, g=0.3, n=1.3),
                Layer(optical_depth=1.5, albedo=a_bottom, g=-0.2, n=1.5),
            ]
        )  # n = 1 outside: no critical angles, so plain bin averages use the same rule

    t_edges = np.linspace(0.0, 90.0, 7)
    p_edges = np.linspace(0.0, 180.0, 5)
    theta_i = [0.0, 50.0]
    kernel = an._tables_many

    def tasks(stacks):
        calls = []

        def counting(task_case, *args):
            calls.append(task_case.size)
            return kernel(task_case, *args)

        monkeypatch.setattr(an, "_tables_many", counting)
        out = an.single_scatter_tables(stacks, theta_i, t_edges, p_edges, n_quad=6)
        monkeypatch.setattr(an, "_tables_many", kernel)
        return sum(calls), out

    ones = [one(0.7), one(0.9), one(0.0), one(0.95), one(0.3, math.inf), one(0.6, math.inf)]
    # 2 integrations (finite, semi-infinite) x 2 angles x BRDF, + the finite one's BTDF
    assert tasks(ones)[0] == 2 * 2 + 2
    twos = [two(0.0, 0.7), two(0.9, 0.7), two(0.9, 0.7), two(0.0, 0.0)]
    assert tasks(twos)[0] == 2 * 2 * 2  # the two distinct lit stacks, both sides
    for stacks in (ones, twos):
        _, (brdf, btdf) = tasks(stacks)
        for c, stack in enumerate(stacks):
            alone_r = an.single_scatter_brdf_table(stack, theta_i, t_edges, p_edges, n_quad=6)
            alone_t = an.single_scatter_btdf_table(stack, theta_i, t_edges, p_edges, n_quad=6)
            assert np.array_equal(brdf[c], alone_r) and np.array_equal(btdf[c], alone_t)
            for table, point in ((brdf, an.single_scatter_brdf), (btdf, an.single_scatter_btdf)):
                want = an.bin_average(
                    lambda ti, to, ph, s=stack, f=point: f(s, ti, to, ph),
                    theta_i, t_edges, p_edges, n_quad=6, breakpoints=[],
                )  # fmt: skip
                if stack.semi_infinite and point is an.single_scatter_btdf:
                    assert not table[c].any()
                else:
                    np.testing.assert_allclose(table[c], want, rtol=1e-13, atol=1e-16)
        assert brdf[0].any() and not brdf[2 if stacks is ones else 3].any()


def test_single_scatter_tables_invalid_arguments():
    one = Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=1.4)])
    two = Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=1.4)] * 2)
    edges = (np.linspace(0.0, 90.0, 4), np.linspace(0.0, 180.0, 4))
    with pytest.raises(ValueError, match="at least one"):
        an.single_scatter_tables([], [0.0], *edges)
    with pytest.raises(ValueError, match="same number of layers"):
        an.single_scatter_tables([one, two], [0.0], *edges)
    with pytest.raises(ValueError, match="theta_i"):
        an.single_scatter_tables([one], [95.0], *edges)
    with pytest.raises(ValueError, match="theta_o_edges"):
        an.single_scatter_tables([one], [0.0], [0.0, 100.0], edges[1])


@pytest.mark.parametrize(
    "g,n_below,theta_i,side",
    [
        (0.999, 1.0, [0.0, 3.0, 40.0], "btdf"),  # forward peak: the unscattered beam's bin
        (0.999, 1.5, [30.0, 75.0], "btdf"),  # refracted out of the stack
        (-0.999, 1.0, [0.0, 30.0], "brdf"),  # backward peak: the retro-direction
        (0.999, None, [89.9, 89.99], "brdf"),  # forward peak leaving at grazing (n = 1)
    ],
)
def test_tables_resolve_a_phase_function_peak_narrower_than_a_bin(
    monkeypatch, g, n_below, theta_i, side
):
    """At |g| >= PEAK_G the default 16-point tables (pieces graded toward the peak) equal
    a brute-force plain rule of 300 points a bin, whose spacing (~0.017 deg on 5-degree
    bins) resolves the peak's half-width (~0.04 deg at |g| = 0.999): both are quadratures
    of the same integrand, so they must agree far below any Monte Carlo precision (1e-8
    of the table's largest value). The plain 16-point rule, refinement off, misses by
    percents, so this check has teeth."""
    if n_below is None:  # semi-infinite, index-matched to the medium above
        stack = Stack([Layer(optical_depth=math.inf, albedo=0.9, g=g, n=1.0)])
    else:
        stack = Stack([Layer(optical_depth=1.0, albedo=0.9, g=g, n=1.4)], n_below=n_below)
    to, ph = np.linspace(0.0, 90.0, 19), np.linspace(0.0, 180.0, 13)
    table = getattr(an, f"single_scatter_{side}_table")
    refined = table(stack, theta_i, to, ph)
    monkeypatch.setattr(an, "PEAK_G", 2.0)  # no graded pieces
    monkeypatch.setattr(an, "PEAK_WIDTH", 0.0)
    brute = table(stack, theta_i, to, ph, n_quad=300)
    plain = table(stack, theta_i, to, ph)
    scale = brute.max(axis=(1, 2), keepdims=True)
    assert np.all(np.abs(refined - brute) <= 1e-8 * scale)
    assert np.any(np.abs(plain - brute) > 1e-3 * scale)


@pytest.mark.parametrize("tau,theta_i", [(1e-3, [89.99]), (1e-2, [89.9])])
def test_btdf_table_resolves_the_backward_peak_at_grazing_incidence(monkeypatch, tau, theta_i):
    """Light at grazing incidence on a thin layer of the index below, g = -0.999:
    backscattered a little downward it leaves the bottom at theta_o -> 90, phi = 0, in a
    peak of half-width ~(1 - |g|) that the plain rule misses (3 % at tau = 1e-3,
    89.99 deg; 2.5e-4 at 1e-2, 89.9 deg: asserted > 1e-5). The default table (pieces
    graded toward that corner) equals a brute-force plain rule of 300 points a bin to
    1e-8 of the table's largest value, as in the test above."""
    stack = Stack([Layer(optical_depth=tau, albedo=0.9, g=-0.999, n=1.0)])
    to, ph = np.linspace(0.0, 90.0, 19), np.linspace(0.0, 180.0, 19)
    refined = an.single_scatter_btdf_table(stack, theta_i, to, ph)
    monkeypatch.setattr(an, "PEAK_G", 2.0)  # no graded pieces
    monkeypatch.setattr(an, "PEAK_WIDTH", 0.0)
    brute = an.single_scatter_btdf_table(stack, theta_i, to, ph, n_quad=300)
    plain = an.single_scatter_btdf_table(stack, theta_i, to, ph)
    scale = brute.max()
    assert np.max(np.abs(refined - brute)) <= 1e-8 * scale
    assert np.max(np.abs(plain - brute)) > 1e-5 * scale


@pytest.mark.parametrize(
    "side,g,bins", [("btdf", 0.9, (1, 1)), ("brdf", -0.94, (1, 1)), ("btdf", 0.94, (3, 3)),
                    ("btdf", 0.8, (2, 1))],
)  # fmt: skip
def test_coarse_tables_resolve_a_peak_below_peak_g(monkeypatch, side, g, bins):
    """On coarse tables (config: theta_o_bins and phi_bins down to 1) a moderately peaked
    layer (|g| < PEAK_G) already has a peak far narrower than a bin: without pieces the
    16-point rule was off by 3e-4 (g = 0.9) and 5e-3 (|g| = 0.94) in a table of one bin,
    4e-7 at g = 0.94 on 30-by-60-degree bins, 5e-7 at g = 0.8 on 45-by-180-degree bins
    (asserted > 1e-7). Peaks narrower than PEAK_WIDTH of the widest bin get the graded
    pieces, and the table equals a brute-force plain rule of 400 points a bin to 1e-10
    of its largest value."""
    stack = Stack([Layer(optical_depth=1.0, albedo=0.9, g=g, n=1.4)])
    to, ph = np.linspace(0.0, 90.0, bins[0] + 1), np.linspace(0.0, 180.0, bins[1] + 1)
    table = getattr(an, f"single_scatter_{side}_table")
    theta_i = [0.0, 30.0, 60.0]
    refined = table(stack, theta_i, to, ph)
    monkeypatch.setattr(an, "PEAK_WIDTH", 0.0)
    plain = table(stack, theta_i, to, ph)
    brute = table(stack, theta_i, to, ph, n_quad=400)
    scale = brute.max(axis=(1, 2), keepdims=True)
    assert np.all(np.abs(refined - brute) <= 1e-10 * scale)
    assert np.any(np.abs(plain - brute) > 1e-7 * scale)


def test_peak_pieces_only_where_a_layer_is_that_anisotropic():
    """Below PEAK_G, and on the side that does not see a layer's peak, the rule is the
    plain one (the same nodes and numbers as before the peak pieces existed)."""
    to, ph = np.linspace(0.0, 90.0, 19), np.linspace(0.0, 180.0, 13)
    n = np.array([1.0, 1.4, 1.0])
    sin_i = math.sin(math.radians(30.0))

    def pieces(g, reflect):
        return an._peak_breakpoints(reflect, sin_i, np.array([g]), n, to, ph)

    assert pieces(an.PEAK_G - 1e-9, False) == ((), ())
    assert pieces(0.999, True) == ((), ())  # a forward peak is not seen in reflection
    assert pieces(-0.999, False) == ((), ())
    t_bps, p_bps = pieces(0.999, False)
    assert np.any(np.isclose(t_bps, 30.0, rtol=0, atol=1e-12)) and 180.0 in p_bps
    assert len(t_bps) > 3 and len(p_bps) > 3
    t_bps, p_bps = an._peak_breakpoints(False, 0.0, np.array([0.999]), n, to, ph)
    assert t_bps[0] == 0.0 and p_bps == ()  # normal incidence: a peak at the pole


@pytest.mark.parametrize(
    "g,theta_i,n",
    [(g, t, 1.0) for g in (0.0, 0.5, 0.9) for t in (89.9, 89.99)]
    + [(0.5, 89.99, 1.0 + 1e-9), (0.5, 89.99, 1.0 + 1e-6)],  # nearly matched
)
def test_tables_resolve_the_horizon_at_grazing_incidence_on_an_index_matched_layer(
    monkeypatch, g, theta_i, n
):
    """Light at grazing incidence on a layer of the index above scatters out through the
    top with the factor 1 / (m_i + m_o): weighted by m_o it rises from 0 to 1 within a
    few m_i of the horizon (m_i = 1.7e-4 at 89.99 deg). The default tables (pieces graded
    toward the horizon) equal an independent quadrature of the point BRDF over the bins
    at the horizon (adaptive in m_o = cos theta_o, with the kink as break points; 64
    Gauss points in phi, where the integrand is smooth) to 1e-10; the plain 16-point rule
    was off by 1e-5 (89.9 deg) and 5e-4 (89.99 deg). Also for a layer of nearly the index
    above (the light's cosine inside, not outside, sets where the pieces go)."""
    stack = Stack([Layer(optical_depth=1.0, albedo=0.9, g=g, n=n)])
    to, ph = np.linspace(0.0, 90.0, 19), np.linspace(0.0, 180.0, 19)
    table = an.single_scatter_brdf_table(stack, [theta_i], to, ph)[0]
    m_i = math.cos(math.radians(theta_i))
    c_k = math.sqrt(1.0 - (1.0 - m_i * m_i) / n**2)  # the light's cosine in the layer
    m_lo = math.cos(math.radians(to[-2]))
    x, w = np.polynomial.legendre.leggauss(64)
    scales = [c * 3.0**k for c in (m_i, c_k) for k in range(-1, 9)]
    kinks = sorted({m for m in scales if m < m_lo})
    for b in (0, 9, 17):
        p0, p1 = ph[b], ph[b + 1]
        phis = p0 + (p1 - p0) * 0.5 * (x + 1.0)

        def over_phi(m, phis=phis):
            theta_o = math.degrees(math.acos(m))
            f = an.single_scatter_brdf(stack, theta_i, theta_o, phis)
            return m * float(np.dot(w, f)) * 0.5

        integral, _ = quad(over_phi, 0.0, m_lo, points=kinks, epsabs=0.0, epsrel=1e-13,
                           limit=200)  # fmt: skip
        exact = integral / (0.5 * m_lo**2)
        assert table[-1, b] == pytest.approx(exact, rel=1e-10)
    monkeypatch.setattr(an, "_grazing_breakpoints", lambda *args: ())
    monkeypatch.setattr(an, "_exit_breakpoints", lambda *args: ())  # (n = 1 + 1e-6 has some)
    plain = an.single_scatter_brdf_table(stack, [theta_i], to, ph)[0]
    assert np.max(np.abs(plain[-1] / table[-1] - 1.0)) > 5e-6


def quad_bin_average(func, theta_i, t_edges, p_edges, points):
    """Bin average of ``func(theta_i, theta_o, phi)`` over ``[t0, t1] x [p0, p1]``, weighted
    by ``cos dw``: adaptive quadrature (scipy) in ``m = cos theta_o`` with the given break
    points (in ``m``), 64 Gauss points in ``phi`` (where the integrands here are smooth)."""
    (t0, t1), (p0, p1) = t_edges, p_edges
    m_lo, m_hi = math.cos(math.radians(t1)), math.cos(math.radians(t0))
    x, w = np.polynomial.legendre.leggauss(64)
    phis = p0 + (p1 - p0) * 0.5 * (x + 1.0)

    def over_phi(m):
        f = func(theta_i, math.degrees(math.acos(min(m, 1.0))), phis)
        return m * float(np.dot(w, f)) * 0.5

    inside = sorted({p for p in points if m_lo < p < m_hi}) or None
    integral, _ = quad(over_phi, m_lo, m_hi, points=inside, epsabs=0.0, epsrel=1e-13, limit=400)
    return integral / (0.5 * (m_hi**2 - m_lo**2))


def exit_scales(stack, n_ext):
    """Break points in ``m`` for :func:`quad_bin_average`: every critical angle, and the
    graded scales ``3^k |b|`` of each layer's branch points ``|b| = |1 - (n/n_ext)^2|^(1/2)``
    and their distances to the critical angles (written out again, not sss's)."""
    b2 = [1.0 - (lay.n / n_ext) ** 2 for lay in stack.layers]
    crit = [math.sqrt(x) for x in b2 if x > 0.0]
    scales = [math.sqrt(abs(x)) for x in b2 if x != 0.0]
    scales += [abs(c - math.sqrt(x)) for c in crit for x in b2 if 0.0 < x and c != math.sqrt(x)]
    out = set(crit)
    for c in [0.0] + crit:
        out.update(c + s * 3.0**k for s in scales for k in range(-2, 14))
    return sorted(out)


def _layer(n, g=0.5):
    return Layer(optical_depth=1.0, albedo=0.9, g=g, n=n)


N_MID = 1.3 / math.sin(math.radians(52.5))  # puts the critical angle of n = 1.3 mid-bin


def _table_against_quad(monkeypatch, side, stack, theta_i, bins, points, pieces) -> float:
    """Assert that the default table (5-degree bins) equals quad_bin_average (asked for
    1e-13) to 1e-12 in the given theta_o bins at phi bins 0 and 17, then return the worst
    relative error of the rule without the ``_{pieces}_breakpoints`` pieces."""
    to, ph = np.linspace(0.0, 90.0, 19), np.linspace(0.0, 180.0, 19)
    table = getattr(an, f"single_scatter_{side}_table")
    func = functools.partial(getattr(an, f"single_scatter_{side}"), stack)
    keys = [(t, b, p) for t in range(len(theta_i)) for b in bins for p in (0, 17)]
    exact = {
        (t, b, p): quad_bin_average(func, theta_i[t], to[b : b + 2], ph[p : p + 2], points)
        for t, b, p in keys
    }
    got = table(stack, theta_i, to, ph)
    for key in keys:
        assert got[key] == pytest.approx(exact[key], rel=1e-12, abs=0.0)
    monkeypatch.setattr(an, f"{pieces}_breakpoints", lambda *args: ())
    plain = table(stack, theta_i, to, ph)
    return max(abs(plain[key] / exact[key] - 1.0) for key in keys)


@pytest.mark.parametrize(
    "side,stack,theta_i,bins",
    [
        ("brdf", Stack([_layer(1.0 + 1e-6)]), [0.0, 45.0, 89.0], (16, 17)),  # under air
        ("brdf", Stack([_layer(1.0 + 1e-6, g=0.0)]), [60.0], (16, 17)),
        ("brdf", Stack([_layer(1.0 + 1e-4)]), [0.0, 89.0], (15, 16, 17)),
        ("btdf", Stack([_layer(1.0 + 1e-6)]), [0.0, 45.0], (16, 17)),  # over air
        ("brdf", Stack([_layer(1.3), _layer(1.0 + 1e-6)]), [30.0], (17,)),  # under 1.3
        ("btdf", Stack([_layer(1.0 + 1e-6), _layer(1.3)]), [30.0], (17,)),
        ("brdf", Stack([_layer(1.0 - 1e-6)]), [0.0], (16, 17)),  # slightly less dense
        # slightly denser than the layer below it, which has a critical angle (52.5 deg)
        ("brdf", Stack([_layer(1.3 + 1e-6), _layer(1.3)], n_above=N_MID), [0.0], (9, 10)),
        ("btdf", Stack([_layer(1.3), _layer(1.3 + 1e-6)], n_below=N_MID), [0.0], (9, 10)),
    ],
)
def test_tables_resolve_the_exit_through_a_nearly_matched_interface(
    monkeypatch, side, stack, theta_i, bins
):
    """A layer of index n_e (1 + eps) under (BRDF) or over (BTDF) the exit medium n_e has
    the inside cosine c^2 = 2 eps + m^2 at the outside cosine m: the exit transmittance
    (and the cosine itself) change over m ~ sqrt(2 eps) = 0.0014 at eps = 1e-6, far below
    the first Gauss node of a 5-degree bin at the horizon, at every theta_i; likewise next
    to a critical angle (a layer slightly denser than one with a critical angle, or
    slightly less dense than n_e). The default tables equal an independent adaptive
    quadrature of the point function over the bins (quad_bin_average, asked for 1e-13
    relative) to 1e-12: that leaves room for rounding in the sums of a few thousand
    terms and in quad's own estimate, and is far below the errors of the rule without
    the exit pieces (7.5e-6 at eps = 1e-6, 1.6e-10 at 1e-4, 3e-11 for 1 - 1e-6, 6e-8 next
    to the critical angle; asserted below, so this check has teeth)."""
    points = exit_scales(stack, stack.n_above if side == "brdf" else stack.n_below)
    worst = _table_against_quad(monkeypatch, side, stack, theta_i, bins, points, "_exit")
    assert worst > 1e-11


def test_no_exit_pieces_where_every_index_differs_from_the_exit_medium():
    """Ordinary stacks keep their rule (and so their numbers) bit for bit: no exit pieces
    for n = 1.3, 1.5 or 1.3 over 1.5 under or over air on 1- to 10-degree bins, nor for an
    index equal to the exit medium's (there c = m exactly)."""
    for edges in (np.linspace(0, 90, 91), np.linspace(0, 90, 19), np.linspace(0, 90, 10)):
        for n in ([1.3], [1.5], [1.3, 1.5], [1.0], [1.0, 1.5]):
            ns = np.array([1.0, *n, 1.0])
            assert an._exit_breakpoints(True, ns, edges) == ()
            assert an._exit_breakpoints(False, ns, edges) == ()
    # nearly matched: pieces at the horizon, graded as |b| 3^j (j >= -1) from |b| = 0.0014
    pieces = an._exit_breakpoints(True, np.array([1.0, 1.0 + 1e-6, 1.0]), np.linspace(0, 90, 19))
    m = np.cos(np.radians(pieces))[::-1]
    np.testing.assert_allclose(m[1:] / m[:-1], 3.0, rtol=1e-9)
    assert m[0] == pytest.approx(math.sqrt((1.0 + 1e-6) ** 2 - 1.0) / 3.0, rel=1e-9)


def thin_scales(stack, n_ext):
    """Break points in ``m`` for :func:`quad_bin_average` where the viewer's cosine in each
    layer of finite depth is ``tau_k 3^j``: ``m^2 = 1 - (n_k/n_ext)^2 (1 - c^2)`` (Snell,
    written out again, not sss's), from ``c = tau / 81`` up to ``c = 1``."""
    out = set()
    for lay in stack.layers:
        if not 0.0 < lay.optical_depth < math.inf:
            continue
        r2 = (lay.n / n_ext) ** 2
        for j in range(-4, 16):  # exp(-tau/c) < 1e-35 below c = tau/81
            c = lay.optical_depth * 3.0**j
            m2 = 1.0 - r2 * (1.0 - c * c)
            if 0.0 < m2 < 1.0:
                out.add(math.sqrt(m2))
    return sorted(out)


def _thin(n, tau, a=0.9, g=0.5):
    return Layer(optical_depth=tau, albedo=a, g=g, n=n)


@pytest.mark.parametrize(
    "side,stack,theta_i,bins",
    [
        ("brdf", Stack([_thin(1.0, 1e-3)]), [0.0, 60.0], (16, 17)),  # matched, in air
        ("btdf", Stack([_thin(1.0, 1e-2)]), [0.0, 89.9], (17,)),
        ("brdf", Stack([_thin(1.0, 0.1)]), [45.0], (17,)),  # tau above the bin width
        # only the attenuation exp(-tau/c) of a clear thin layer above (BRDF) or below
        ("brdf", Stack([_thin(1.0, 1e-3, a=0.0), _thin(1.5, 1.0)]), [30.0], (17,)),
        ("btdf", Stack([_thin(1.5, 1.0), _thin(1.0, 1e-3, a=0.0)]), [30.0], (17,)),
        # less dense than the exit medium: c -> 0 at the critical angle, 52.5 deg (mid-bin)
        ("brdf", Stack([_thin(1.3, 1e-2)], n_above=N_MID), [0.0], (9, 10)),
        ("btdf", Stack([_thin(1.3, 1e-2)], n_below=N_MID), [0.0], (10,)),
    ],
)
def test_tables_resolve_a_thin_layer_where_the_viewers_cosine_in_it_vanishes(
    monkeypatch, side, stack, theta_i, bins
):
    """The depth factors and the attenuation depend on a layer's optical depth through
    exp(-tau / c), c the viewer's cosine in the layer, which turns over at c ~ tau: at
    the horizon for a layer of the exit index (c = m), at the critical angle for a less
    dense one (c ~ sqrt(m - m_c)). For tau far below (or near) the width of a 5-degree
    bin that scale is missed by the 16 Gauss points of the bin. The default tables equal
    an independent adaptive quadrature of the point function (quad_bin_average with the
    scales c = tau 3^j as break points, asked for 1e-13 relative) to 1e-12, which leaves
    room for rounding in the sums of a few thousand terms and in quad's own estimate;
    without the thin pieces the rule was off by 2e-9 (tau = 0.1) to 7e-5 (tau = 1e-3),
    asserted below (> 1e-10) so that this check has teeth."""
    n_ext = stack.n_above if side == "brdf" else stack.n_below
    points = exit_scales(stack, n_ext) + thin_scales(stack, n_ext)
    worst = _table_against_quad(monkeypatch, side, stack, theta_i, bins, points, "_thin")
    assert worst > 1e-10


def test_thin_pieces_only_where_the_viewers_cosine_reaches_the_depth():
    """No thin pieces for layers denser than the exit medium (the cosine stays above
    sqrt(1 - (n_e/n)^2): 0.64 for 1.3 in air, however thin the layer), for semi-infinite
    or clear-of-depth (tau = 0) layers, nor where c = tau lies beyond 10 of the widest
    bins (a thick layer: the tables keep their numbers). A thin matched layer gets points
    at m = (tau / 27) 3^j up to twice the widest bin."""
    edges = np.linspace(0, 90, 19)
    span = math.radians(5.0)
    for tau in (1e-6, 1e-3, 0.1, 1.0):
        for n in ([1.3], [1.5], [1.3, 1.5]):
            ns = np.array([1.0, *n, 1.0])
            taus = np.full(len(n), tau)
            assert an._thin_breakpoints(True, ns, taus, edges) == ()
            assert an._thin_breakpoints(False, ns, taus, edges) == ()
    one = np.array([1.0, 1.0, 1.0])
    for tau in (0.0, math.inf, 1.01 * 10.0 * span):
        assert an._thin_breakpoints(True, one, np.array([tau]), edges) == ()
    assert an._thin_breakpoints(True, one, np.array([0.99 * 10.0 * span]), edges) != ()
    pieces = an._thin_breakpoints(True, one, np.array([1e-3]), edges)
    m = np.cos(np.radians(pieces))[::-1]
    np.testing.assert_allclose(m[1:] / m[:-1], 3.0, rtol=1e-9)
    assert m[0] == pytest.approx(1e-3 / 27.0, rel=1e-9)
    assert m[-1] < 2.0 * span <= 3.0 * m[-1]
    # a matched layer under a layer with a critical angle: no points where it is unreachable
    ns = np.array([1.5, 1.3, 1.5, 1.0])
    crit = math.sqrt(1.0 - (1.3 / 1.5) ** 2)
    pieces = an._thin_breakpoints(True, ns, np.array([1.0, 0.3]), edges)
    assert pieces and np.all(np.cos(np.radians(pieces)) > crit)


@pytest.mark.parametrize(
    "side,stack",
    [
        ("brdf", Stack([_thin(1.3, 2.0)], n_above=1.5)),
        ("btdf", Stack([_thin(1.3, 2.0)], n_below=1.5)),
        ("brdf", Stack([_thin(1.3, 2.0), _thin(1.4, 1.0)], n_above=1.5)),  # in a stack
        ("btdf", Stack([_thin(1.4, 1.0), _thin(1.3, 2.0)], n_below=1.5)),
    ],
)
def test_tables_resolve_a_critical_angle_just_past_a_bin_edge(monkeypatch, side, stack):
    """n = 1.3 against 1.5 has its critical angle at 60.07 deg, just past the edge of the
    55-60 deg bin: the branch point of the layer's cosine lies outside that bin at 1.4 % of
    its width (in cos theta_o), and no breakpoint of it. The default tables equal the
    adaptive quadrature of the point function (asked for 1e-13) to 1e-12 (room for
    rounding, as above) in that bin and the next; without the edge's pieces the rule was
    off by 3e-7 to 1e-6 (asserted > 1e-8). tau = 2 keeps the thin pieces out, so that
    removing the exit pieces removes exactly the edge's."""
    to = np.linspace(0.0, 90.0, 19)
    n_ext = stack.n_above if side == "brdf" else stack.n_below
    points = exit_scales(stack, n_ext) + thin_scales(stack, n_ext)
    assert an._thin_breakpoints(side == "brdf", stack.arrays()[3], stack.arrays()[0], to) == ()
    worst = _table_against_quad(monkeypatch, side, stack, [0.0, 45.0], (11, 12), points, "_exit")
    assert worst > 1e-8


def test_edge_pieces_only_where_a_critical_angle_is_near_an_edge():
    """A critical angle farther than a quarter of a bin's width past its edge leaves the
    rule as it was: 1.33 (62.46 deg) and 1.4 (68.96 deg) under or over 1.5 on 1-, 5- and
    10-degree bins get no exit pieces; 1.3 (60.07 deg) on 5-degree bins gets them inside
    the 55-60 deg bin only, graded from its edge by h 3^j, h = cos 60 - cos 60.07."""
    for edges in (np.linspace(0, 90, 91), np.linspace(0, 90, 19), np.linspace(0, 90, 10)):
        for n in ([1.33], [1.4], [1.33, 1.4], [1.4, 1.33]):
            ns = np.array([1.5, *n, 1.5])
            assert an._exit_breakpoints(True, ns, edges) == ()
            assert an._exit_breakpoints(False, ns, edges) == ()
    pieces = np.array(an._exit_breakpoints(True, np.array([1.5, 1.3, 1.0]), np.linspace(0, 90, 19)))
    assert pieces.size and np.all((55.0 < pieces) & (pieces < 60.0))
    h = 0.5 - math.sqrt(1.0 - (1.3 / 1.5) ** 2)
    offsets = np.sort(np.cos(np.radians(pieces)) - 0.5)
    np.testing.assert_allclose(offsets, h / 3.0 * 3.0 ** np.arange(offsets.size), rtol=1e-7)


def test_an_interrupt_anywhere_in_the_tables_is_a_keyboard_interrupt():
    """Ctrl-C during the tables (a sweep's run computes them between cases) must come out
    as KeyboardInterrupt, wherever it lands: numpy turns an exception raised in its Python
    helpers for structured arrays into "TypeError: Cannot compare structured arrays",
    so the tables must not go through them (``np.unique(axis=0)`` did, and an
    interrupted sweep reported a failed run instead of "interrupted"). The signal
    handler runs between Python calls; each call of a small sweep's tables is tried."""
    import sys

    lay = functools.partial(Layer, albedo=0.9, g=0.5, n=1.4)
    stacks = [Stack([lay(optical_depth=t)]) for t in (0.5, 1.0, 0.5)]
    args = (stacks, [0.0, 0.5], np.linspace(0, np.pi / 2, 5), np.linspace(0, 2 * np.pi, 3))
    ref = an.single_scatter_tables(*args)
    calls = [0]

    def interrupt_at(k):
        def trace(frame, event, arg):
            calls[0] += 1
            if calls[0] == k:
                raise KeyboardInterrupt
            return None

        return trace

    k, out = 0, None
    while out is None:
        k += 1
        calls[0] = 0
        sys.settrace(interrupt_at(k))
        try:
            out = an.single_scatter_tables(*args)
        except KeyboardInterrupt:
            pass
        finally:
            sys.settrace(None)
    # k is past the last call: the whole computation ran, to the same numbers
    assert k > 50
    assert np.array_equal(out[0], ref[0]) and np.array_equal(out[1], ref[1])
