"""Henyey-Greenstein phase function (PHYSICS.md section 4): normalization, mean cosine,
sampling (range, moments, chi-square goodness of fit against exact bin probabilities),
and the cancellation-free sampling formula against the textbook one.

Exact CDF used for the bin probabilities. With ``A(mu) = sqrt(1 + g^2 - 2 g mu)`` and
``d/dmu A^-1 = g A^-3``,

    P(cos T <= mu) = 2 pi int_{-1}^{mu} p(m) dm = (1 - g^2)/(2 g) [1/A(mu) - 1/(1 + g)].

Writing ``1/A - 1/(1+g) = (1 + g - A)/(A (1 + g))`` and
``1 + g - A = ((1+g)^2 - A^2)/(1 + g + A) = 2 g (1 + mu)/(1 + g + A)`` removes both the
division by g and the cancellation:

    P(cos T <= mu) = (1 - g)(1 + mu) / (A (1 + g + A)),   A^2 = (1 - g)^2 + 2 g (1 - mu),

which is (1 + mu)/2 at g = 0 and 1 at mu = 1. Its inverse is the textbook sampling formula.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from sss.phase import hg_density, hg_sample, hg_sample_array
from sss.stats import (
    assert_z_consistent,
    chi2_gof,
    max_abs_z_bound,
    z_scores,
)

ALPHA = 1e-3
N_SAMPLES = 200_000


def hg_cdf(mu, g):
    """Exact ``P(cos T <= mu)`` of the HG distribution (cancellation-free, see module doc)."""
    mu = np.asarray(mu, dtype=np.float64)
    a = np.sqrt((1.0 - g) ** 2 + 2.0 * g * (1.0 - mu))
    return (1.0 - g) * (1.0 + mu) / (a * (1.0 + g + a))


def textbook_sample(xi, g, dtype=np.float64):
    """``cos T = (1 + g^2 - ((1 - g^2)/(1 - g + 2 g xi))^2) / (2 g)``, in ``dtype``.

    ``1 - g^2`` is evaluated as ``(1 - g)(1 + g)`` (exact factors for |g| >= 1/2), so that in
    long double it serves as a reference up to |g| = 1 - 1e-6.
    """
    xi = np.asarray(xi, dtype=dtype)
    g = dtype(g)
    one = dtype(1)
    return (one + g * g - ((one - g) * (one + g) / (one - g + 2 * g * xi)) ** 2) / (2 * g)


def _samples(g, seed):
    rng = np.random.default_rng(seed)
    return hg_sample_array(rng.random(N_SAMPLES), g)


# --- density ------------------------------------------------------------------------------


def _quad(f, g):
    # break points where the density changes on the scale 1 - |g| near its peak
    if g > 0:
        pts = [1.0 - 10.0 * (1.0 - g), 1.0 - (1.0 - g)]
    elif g < 0:
        pts = [-1.0 + (1.0 + g), -1.0 + 10.0 * (1.0 + g)]
    else:
        pts = None
    val, _ = integrate.quad(f, -1.0, 1.0, epsabs=1e-14, epsrel=1e-12, limit=200, points=pts)
    return val


@pytest.mark.parametrize("g", [-0.9, 0.0, 0.5, 0.99])
def test_density_normalized_with_mean_g(g):
    # integral over the sphere: 2 pi int_{-1}^{1} p(mu) dmu
    norm = _quad(lambda m: 2.0 * math.pi * hg_density(m, g), g)
    mean = _quad(lambda m: 2.0 * math.pi * m * hg_density(m, g), g)
    second = _quad(lambda m: 2.0 * math.pi * m * m * hg_density(m, g), g)
    assert norm == pytest.approx(1.0, rel=1e-11)
    assert mean == pytest.approx(g, rel=1e-11, abs=1e-14)
    assert second == pytest.approx((1.0 + 2.0 * g * g) / 3.0, rel=1e-11)  # <P_2> = g^2


def test_density_isotropic_and_array():
    mu = np.linspace(-1.0, 1.0, 11)
    np.testing.assert_allclose(hg_density(mu, 0.0), 1.0 / (4.0 * math.pi), rtol=1e-15)
    for k in range(mu.size):
        assert hg_density(mu[k], 0.7) == pytest.approx(hg_density(mu, 0.7)[k], rel=1e-15)
    # forward peak value (1 + g) / (4 pi (1 - g)^2)
    assert hg_density(1.0, 0.99) == pytest.approx(1.99 / (4 * math.pi * 1e-4), rel=1e-12)


@pytest.mark.parametrize("g", [0.5, 0.999, 0.9999, 1.0 - 1e-8, -0.9999, -(1.0 - 1e-8)])
def test_density_to_rounding_near_the_peak(g):
    """Against the density in 40-digit arithmetic (the cosines and g are exact binary
    numbers, so the reference is that of the same inputs), near the peak, on the side and
    opposite: relative error within a few ulps. The textbook form 1 + g^2 - 2 g cos
    lost 1e-16 / (1 - |g|)^2 of the value at the peak (1e-8 at |g| = 0.9999)."""
    import mpmath as mp

    sign = 1.0 if g > 0 else -1.0
    cos = sign * np.array([1.0, 1.0 - 1e-12, 1.0 - 1e-8, 0.999, 0.5, 0.0, -1.0])
    got = np.array([hg_density(c, g) for c in cos])
    with mp.workdps(40):
        gg = mp.mpf(g)
        want = np.array(
            [
                float((1 - gg**2) / (4 * mp.pi * (1 + gg**2 - 2 * gg * mp.mpf(c)) ** 1.5))
                for c in cos
            ]
        )
    np.testing.assert_allclose(got, want, rtol=8e-16, atol=0)


@pytest.mark.parametrize("g", [1.0 - 2.0**-53, -(1.0 - 2.0**-53)])
def test_density_finite_within_an_ulp_of_the_limits(g):
    """|g| one ulp below 1, the largest the config allows: finite everywhere, with the
    peak value (1 + |g|) / (4 pi (1 - |g|)^2) (it was inf)."""
    peak = math.copysign(1.0, g)
    vals = hg_density(np.array([peak, 0.0, -peak]), g)
    assert np.all(np.isfinite(vals))
    a = abs(g)
    assert vals[0] == pytest.approx((1.0 + a) / (4.0 * math.pi * (1.0 - a) ** 2), rel=1e-15)


@pytest.mark.parametrize("g", [-0.9, -1e-3, 0.0, 1e-7, 0.5, 0.99])
def test_cdf_is_the_integral_of_the_density(g):
    mu = np.array([-1.0, -0.5, 0.0, 0.3, 0.9, 0.999, 1.0])
    for m in mu:
        num, _ = integrate.quad(
            lambda x: 2.0 * math.pi * hg_density(x, g), -1.0, m, epsabs=1e-15, epsrel=1e-12
        )
        assert hg_cdf(m, g) == pytest.approx(num, rel=1e-10, abs=1e-15)
    if g != 0.0:  # the textbook form agrees, to its cancellation error ~ eps / |g|
        a = np.sqrt(1.0 + g * g - 2.0 * g * mu)
        naive = (1.0 - g * g) / (2.0 * g) * (1.0 / a - 1.0 / (1.0 + g))
        np.testing.assert_allclose(hg_cdf(mu, g), naive, rtol=0, atol=1e-13 / abs(g))


# --- sampling: range and moments ---------------------------------------------------------

G_SAMPLE = [-0.9, 0.0, 1e-7, 1e-9, 0.5, 0.99, 0.9999]


@pytest.mark.parametrize("g", G_SAMPLE)
def test_sample_range_including_extreme_xi(g):
    xi = np.concatenate(
        [
            [0.0, 5e-324, 1e-300, 1e-16, 0.5, 1.0 - 2.0**-53, 1.0],
            np.random.default_rng(3).random(10**5),
        ]
    )
    c = hg_sample_array(xi, g)
    assert np.all(np.abs(c) <= 1.0)
    assert c[0] == -1.0 and c[6] == 1.0  # xi = 0 -> backward, xi = 1 -> forward, exactly
    assert np.all(np.diff(c[np.argsort(xi)]) >= 0.0)  # monotone inverse CDF
    for k in range(7):
        assert hg_sample(xi[k], g) == c[k]


@pytest.mark.parametrize("g", G_SAMPLE)
def test_sample_mean_and_second_moment(g):
    """Mean g and <cos^2 T> = (1 + 2 g^2)/3, to within a standard-error bound.

    The standard errors are exact, from the HG Legendre moments <P_l> = g^l:
    <x^2> = (1 + 2 g^2)/3 and <x^4> = (7 + 20 g^2 + 8 g^4)/35 (sample variances are
    unreliable for g -> 1, where rare backward events dominate the fourth moment).
    """
    c = _samples(g, seed=20240501)
    m2 = (1.0 + 2.0 * g * g) / 3.0
    m4 = (7.0 + 20.0 * g * g + 8.0 * g**4) / 35.0
    se_mean = math.sqrt((m2 - g * g) / c.size)
    se_second = math.sqrt((m4 - m2 * m2) / c.size)
    z = np.array([(c.mean() - g) / se_mean, (np.mean(c * c) - m2) / se_second])
    assert np.all(np.abs(z) < max_abs_z_bound(2, ALPHA)), z


@pytest.mark.parametrize("g", G_SAMPLE)
def test_stratified_mean_is_g(g):
    """Deterministic: the midpoint rule over xi integrates the inverse CDF, E[cos T] = g.

    Its quadrature error here is below 1e-8 |g| (3e-9 for g = 0.9999, where the inverse CDF is
    steep near xi = 0); for g = 1e-9 the mean is resolved to 1e-6 relative.
    """
    m = 10**6
    xi = (np.arange(m) + 0.5) / m
    c = hg_sample_array(xi, g)
    assert abs(c.mean() - g) <= 1e-15 + 1e-8 * abs(g)
    assert abs(np.mean(c * c) - (1.0 + 2.0 * g * g) / 3.0) <= 1e-8


# --- sampling: chi-square goodness of fit ------------------------------------------------


def _equal_probability_edges(g, n_bins):
    """Bin edges in cos T with equal exact probability, from the textbook inverse CDF.

    Evaluated in long double (80-bit extended on x86: 64-bit mantissa) for |g| >= 0.1, where
    the formula is accurate; equal-width bins for |g| < 0.1 (nearly isotropic). The exact bin
    probabilities are computed from :func:`hg_cdf` at the float64 edges, so the test does not
    depend on how accurate these edges are, only on their being a partition.
    """
    if abs(g) < 0.1:
        return np.linspace(-1.0, 1.0, n_bins + 1)
    xi = np.arange(1, n_bins, dtype=np.longdouble) / np.longdouble(n_bins)
    inner = textbook_sample(xi, g, dtype=np.longdouble).astype(np.float64)
    return np.concatenate([[-1.0], inner, [1.0]])


@pytest.mark.parametrize("g", [-0.9, 0.0, 1e-7, 0.5, 0.99])
@pytest.mark.parametrize("binning", ["equal_probability", "equal_width"])
def test_sample_chi2_goodness_of_fit(g, binning):
    c = _samples(g, seed=7 + int(1e4 * abs(g)))
    if binning == "equal_probability":
        edges = _equal_probability_edges(g, 100)
    else:  # exercises the sparse tails (merged by chi2_gof)
        edges = np.linspace(-1.0, 1.0, 201)
    assert np.all(np.diff(edges) > 0.0)
    observed, _ = np.histogram(c, bins=edges)
    prob = np.diff(hg_cdf(edges, g))
    assert prob.sum() == pytest.approx(1.0, abs=1e-14)
    res = chi2_gof(observed, c.size * prob / prob.sum())
    assert res.pvalue > ALPHA, res


def test_chi2_fine_bins_near_forward_peak():
    """g = 0.99: log-spaced bins in 1 - cos T from 1e-7 to 2 resolve the forward peak."""
    g = 0.99
    c = _samples(g, seed=99)
    one_minus = np.concatenate([[0.0], np.geomspace(1e-7, 2.0, 80)])
    edges = np.sort(1.0 - one_minus)
    edges[0] = -1.0
    observed, _ = np.histogram(c, bins=edges)
    prob = np.diff(hg_cdf(edges, g))
    res = chi2_gof(observed, c.size * prob / prob.sum())
    assert res.dof > 40
    assert res.pvalue > ALPHA, res


# --- the sampling formula: textbook, PHYSICS.md polynomial, and the kernel's form -------


def physics_md_sample(xi, g):
    """PHYSICS.md's cancellation-free polynomial form (float64)."""
    s = 2.0 * np.asarray(xi, dtype=np.float64) - 1.0
    num = s + g * (3.0 + s * s) / 2.0 + g * g * s + g**3 * (s * s - 1.0) / 2.0
    return num / (1.0 + g * s) ** 2


XI_GRID = np.concatenate(
    [
        np.linspace(0.0, 1.0, 10001),
        np.geomspace(1e-300, 1e-3, 200),
        1.0 - np.geomspace(2.0**-53, 1e-3, 200),
    ]
)


@pytest.mark.parametrize("g", [-0.9, -0.5, -0.1, 0.1, 0.3, 0.5, 0.75, 0.9])
def test_stable_formula_equals_textbook_for_moderate_g(g):
    xi = XI_GRID
    got = hg_sample_array(xi, g)
    np.testing.assert_allclose(got, textbook_sample(xi, g), rtol=0, atol=1e-12)
    np.testing.assert_allclose(got, physics_md_sample(xi, g), rtol=0, atol=1e-12)
    # and against the textbook form in extended precision, to a few ulp
    ref = textbook_sample(xi, g, dtype=np.longdouble).astype(np.float64)
    np.testing.assert_allclose(got, ref, rtol=0, atol=8 * np.finfo(float).eps)


@pytest.mark.parametrize("g", [-0.9999, -0.99, 0.99, 0.9999, 1.0 - 1e-6])
def test_sampling_accurate_near_g_one(g):
    """|g| -> 1: a few ulp everywhere, where PHYSICS.md's polynomial (numerator -(1 - g)^2
    at xi = 0, a sum of O(1) terms) loses ~ eps / (1 - |g|)^2. The textbook formula has no
    cancellation here, so in long double it is the reference."""
    xi = XI_GRID
    got = hg_sample_array(xi, g)
    ref = textbook_sample(xi, g, dtype=np.longdouble).astype(np.float64)
    np.testing.assert_allclose(got, ref, rtol=0, atol=16 * np.finfo(float).eps)
    poly_err = np.max(np.abs(physics_md_sample(xi, g) - ref))
    assert poly_err > 1e-13  # why the kernel does not evaluate the polynomial literally
    assert hg_sample(0.0, g) == -1.0 and hg_sample(1.0, g) == 1.0


def test_textbook_formula_loses_digits_at_small_g():
    g = 1e-9
    xi = np.linspace(0.0, 1.0, 10001)
    s = 2.0 * xi - 1.0
    stable = hg_sample_array(xi, g)
    # g -> 0: cos T = s + g (3 - 3 s^2)/2 + O(g^2) (expansion of the PHYSICS.md form)
    first_order = s + g * 1.5 * (1.0 - s * s)
    np.testing.assert_allclose(stable, first_order, rtol=0, atol=1e-15)
    np.testing.assert_allclose(physics_md_sample(xi, g), first_order, rtol=0, atol=1e-15)
    assert np.max(np.abs(stable - s)) <= 1.5 * g + 1e-16
    # the textbook formula divides an O(1) rounding error by 2 g: errors ~ 1e-16 / g
    with np.errstate(all="ignore"):
        naive = textbook_sample(xi, g)
    err = np.abs(naive - first_order)
    assert np.max(err) > 1e-8  # larger than g itself: not even the O(g) term is resolved
    assert np.max(err) < 1e-6
    # at g = 0 it is 0/0 while the stable form is exactly uniform
    with np.errstate(all="ignore"):
        assert np.all(np.isnan(textbook_sample(xi[1:-1], 0.0)))
    np.testing.assert_array_equal(hg_sample_array(xi, 0.0), s)


# --- self-checks of the shared statistics helpers (sss/stats.py) -----------------------


def test_stats_max_abs_z_bound():
    assert max_abs_z_bound(1, 1e-3) == pytest.approx(3.2905267, rel=1e-6)
    # Sidak: P(max |z| > b) = alpha exactly for independent normals
    from scipy.stats import norm

    for n in (1, 10, 1000, 10**6):
        b = max_abs_z_bound(n, 0.01)
        assert -np.expm1(n * np.log1p(-2.0 * norm.sf(b))) == pytest.approx(0.01, rel=1e-9)
    assert max_abs_z_bound(1000) > max_abs_z_bound(10)
    with pytest.raises(ValueError, match=r"n_bins = 0 outside allowed range >= 1"):
        max_abs_z_bound(0)
    # a fractional bin count was truncated without a word (2.7 bins gave the bound of 2)
    for bad in (2.7, True, "3", np.nan):
        with pytest.raises(ValueError, match=r"n_bins must be an integer in allowed range >= 1"):
            max_abs_z_bound(bad)
    assert max_abs_z_bound(np.int64(7)) == max_abs_z_bound(7.0) == max_abs_z_bound(7)


def test_stats_z_consistent_accepts_unbiased_and_rejects_wrong():
    rng = np.random.default_rng(11)
    exact = rng.random((40, 25))
    se = np.full(exact.shape, 0.01)
    se[0, 0] = 0.0  # left out
    mc = exact + se * rng.standard_normal(exact.shape)
    res = assert_z_consistent(mc, se, exact, label="unbiased")
    assert res.n_bins == exact.size - 1
    assert z_scores(mc, se, exact).shape == (exact.size - 1,)
    assert z_scores(mc, se, exact, mask=exact > 0.5).size < exact.size - 1
    with pytest.raises(AssertionError, match=r"biased: chi2 = .* worst bin"):
        assert_z_consistent(mc + 0.6 * se, se, exact, label="biased")  # small bias, many bins
    with pytest.raises(AssertionError, match=r"chi2 = .* outside"):
        assert_z_consistent(mc, 3.0 * se, exact)  # standard errors too large
    bad = mc.copy()
    bad[7, 3] = exact[7, 3] + 10 * se[7, 3]
    with pytest.raises(AssertionError, match=r"max\|z\| = 10.0.* worst bin \(7, 3\)"):
        assert_z_consistent(bad, se, exact)
    bad[7, 3] = np.nan
    with pytest.raises(
        AssertionError, match=r"NaN z-score in 1 bin.* worst bin \(7, 3\): mc = nan"
    ):
        assert_z_consistent(bad, se, exact)


def test_stats_chi2_gof_merges_sparse_bins():
    expected = np.array([0.5, 0.5, 1.0, 3.0, 20.0, 20.0, 1.0, 2.0])
    observed = np.array([1, 0, 2, 3, 18, 21, 2, 1])
    res = chi2_gof(observed, expected)
    # groups: [0.5+0.5+1+3], [20], [20 + 1 + 2] (tail merged into the last group)
    stat = (6 - 5.0) ** 2 / 5.0 + (18 - 20.0) ** 2 / 20.0 + (24 - 23.0) ** 2 / 23.0
    assert res.dof == 2
    assert res.statistic == pytest.approx(stat, rel=1e-14)
    with pytest.raises(ValueError, match="totals differ"):
        chi2_gof(observed, 2 * expected)


def test_sample_array_validates_xi_and_g():
    """Outside [0, 1] (or NaN) a xi was clamped to a pole, and g = 3, NaN or inf gave
    cos T = -1 for every xi, silently; a str or None became a number or NaN."""
    for bad in (1.5, -0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"xi = .* outside allowed range \[0, 1\]"):
            hg_sample_array(np.array([0.5, bad]), 0.3)
    for bad in ("0.5", None, ["a"], np.array([True])):
        with pytest.raises(ValueError, match=r"xi must be an array of numbers in allowed range"):
            hg_sample_array(bad, 0.3)
    for bad in (1.0, -1.0, 3, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"g = .* outside allowed range \(-1, 1\)"):
            hg_sample_array(np.array([0.5]), bad)
    for bad in ("0.5", None, [0.5], True, 0.5j):
        with pytest.raises(ValueError, match=r"g must be a number in allowed range \(-1, 1\)"):
            hg_sample_array(np.array([0.5]), bad)
    xi = np.array([[0.0, 0.25], [0.75, 1.0]])
    np.testing.assert_array_equal(hg_sample_array(xi, np.float32(0.5)), hg_sample_array(xi, 0.5))
    assert hg_sample_array([], 0.5).shape == (0,)


NOT_NUMBERS = ["0.5", None, [0.5], True, 0.5j, np.array([0.5])]


def test_density_checks_its_arguments():
    """g = 3 gave a negative density, cos_t = 2 NaN, NaN passed through, and a str or a
    list for g (or a str for cos_t) raised a numba TypingError."""
    for bad in (1.0, -1.0, 3, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"g = .* outside allowed range \(-1, 1\)"):
            hg_density(0.5, bad)
        with pytest.raises(ValueError, match=r"g = .* outside allowed range \(-1, 1\)"):
            hg_density(np.array([0.5]), bad)
    for bad in (1.5, -1.0 - 1e-15, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"cos_t = .* outside allowed range \[-1, 1\]"):
            hg_density(bad, 0.3)
        with pytest.raises(ValueError, match=r"cos_t = .* outside allowed range \[-1, 1\]"):
            hg_density(np.array([[0.5, bad]]), 0.3)
    for bad in NOT_NUMBERS:
        with pytest.raises(ValueError, match=r"g must be a number in allowed range \(-1, 1\)"):
            hg_density(0.5, bad)
    for bad in ("0.5", None, True, 0.5j):
        with pytest.raises(ValueError, match=r"cos_t must be a number in allowed range \[-1, 1\]"):
            hg_density(bad, 0.3)
    for bad in (["a"], np.array([True]), [0.5, 1j], [[0.5], [0.5, 0.5]]):
        with pytest.raises(ValueError, match=r"cos_t must be an array of numbers in allowed"):
            hg_density(bad, 0.3)


def test_density_accepts_numbers_and_arrays():
    """Floats, ints and numpy scalars give a float, arrays (and lists) an array of their
    shape, the same numbers as the compiled function the walk and sss.analytic call."""
    from sss.phase import _hg_density

    c = np.array([[-1.0, -0.3, 0.0], [0.2, 0.9, 1.0]])
    for g in (0.0, 0.7, -0.95, np.float32(0.5), 0):
        out = hg_density(c, g)
        assert out.shape == c.shape
        np.testing.assert_array_equal(out, _hg_density(c, float(g)))
        np.testing.assert_array_equal(hg_density(c.tolist(), g), out)
        np.testing.assert_array_equal(hg_density(c.T, g), out.T)  # not C-contiguous
        for k in range(c.size):
            x = hg_density(float(c.flat[k]), g)
            assert isinstance(x, float) and x == out.flat[k] == _hg_density(c.flat[k], float(g))
    assert hg_density(1, 0) == hg_density(np.float32(1.0), 0.0) == 1.0 / (4.0 * math.pi)
    assert hg_density([], 0.3).shape == (0,)


def test_sample_checks_its_arguments():
    """xi = 2 or g = 1 were clamped to a pole (cos T = 1), silently, and a str or an array
    raised a numba TypingError."""
    for bad in (1.5, -0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"xi = .* outside allowed range \[0, 1\]"):
            hg_sample(bad, 0.3)
    for bad in (1.0, -1.0, 3, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"g = .* outside allowed range \(-1, 1\)"):
            hg_sample(0.5, bad)
    for bad in NOT_NUMBERS:
        with pytest.raises(ValueError, match=r"xi must be a number in allowed range \[0, 1\]"):
            hg_sample(bad, 0.3)
        with pytest.raises(ValueError, match=r"g must be a number in allowed range \(-1, 1\)"):
            hg_sample(0.5, bad)
    from sss.phase import _hg_sample  # the compiled function the walk calls

    for xi in (0.0, 0.25, 0.5, 1.0, 1, np.float32(0.75)):
        for g in (0.0, 0.9, -0.5, np.float32(0.5)):
            assert hg_sample(xi, g) == _hg_sample(float(xi), float(g))
    assert hg_sample(0, 0) == -1.0 and hg_sample(1, 0) == 1.0
    assert hg_sample_array(0.25, 0.0).shape == ()  # the shape of xi (it was (1,))


def test_stats_chi2_gof_refuses_a_minimum_expected_count_that_is_not_positive():
    """min_expected = 0 closed groups that expect 0 counts: a NaN statistic and p-value
    (so `pvalue < 1e-3` never failed), and inf with counts in such a bin."""
    expected = np.array([0.0, 5.0, 5.0])
    for bad in (0, 0.0, -1.0, float("nan"), float("inf"), "5", True):
        with pytest.raises(ValueError, match=r"min_expected = .* outside allowed range"):
            chi2_gof(np.array([0, 5, 5]), expected, min_expected=bad)
    res = chi2_gof(np.array([0, 5, 5]), expected, min_expected=1e-9)
    assert np.isfinite(res.statistic) and res.dof == 1
