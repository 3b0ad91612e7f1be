"""The Monte Carlo engine against exact answers, with tolerances from its own errors."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import textwrap

import numpy as np
import pytest
from mc_helpers import assert_table_matches, expected_count_mask, run
from scipy import stats as st

from sss import Layer, Stack, analytic
from sss.engine import simulate
from sss.stats import assert_z_consistent, max_abs_z_bound, z_scores

INF = math.inf

# ---------------------------------------------------------------------------------------
# 1. Direct single scattering against the exact N-layer formula (bin averages)
# ---------------------------------------------------------------------------------------

SINGLE_CASES = {
    "n1_g0": (Stack([Layer(optical_depth=1.0, albedo=0.8, g=0.0, n=1.0)]), [30.0]),
    "n1.5_g0.75_tau2": (
        Stack([Layer(optical_depth=2.0, albedo=0.9, g=0.75, n=1.5)]),
        [0.0, 45.0],
    ),
    "two_layers_1.3_over_1.5": (
        Stack(
            [
                Layer(optical_depth=0.5, albedo=0.7, g=0.3, n=1.3),
                Layer(optical_depth=1.0, albedo=0.9, g=0.6, n=1.5),
            ],
            n_below=1.2,
        ),
        [60.0],
    ),
    "g_minus_0.5": (Stack([Layer(optical_depth=0.7, albedo=0.95, g=-0.5, n=1.33)]), [20.0]),
    "semi_infinite": (Stack([Layer(optical_depth=INF, albedo=0.6, g=0.5, n=1.4)]), [10.0]),
}


@pytest.mark.parametrize("name", list(SINGLE_CASES))
def test_direct_single_scatter_matches_analytic(name):
    """Every bin with counts: those expected to collect >= 30 exits one by one (max |z|,
    chi-square; 30 is the validity condition of the normal approximation), the sparse
    rest pooled into one z-tested bin (see ``mc_helpers.assert_table_matches``)."""
    stack, theta_i = SINGLE_CASES[name]
    res = run(stack, theta_i, 400_000, seed=11, theta_o_bins=9, phi_bins=6)
    exact_r = analytic.single_scatter_brdf_table(stack, theta_i, res.theta_o_edges, res.phi_edges)
    check = assert_table_matches(
        res.brdf_single_direct, res.brdf_single_direct_stderr, exact_r, res, f"{name} BRDF"
    )
    assert check.bins.n_bins >= 30
    # z-scores behave like N(0, 1) (PHYSICS.md section 2)
    mask = expected_count_mask(exact_r, res)
    z = z_scores(res.brdf_single_direct, res.brdf_single_direct_stderr, exact_r, mask=mask)
    assert st.kstest(z, "norm").pvalue > 1e-3
    if not stack.semi_infinite:
        exact_t = analytic.single_scatter_btdf_table(
            stack, theta_i, res.theta_o_edges, res.phi_edges
        )
        assert_table_matches(
            res.btdf_single_direct, res.btdf_single_direct_stderr, exact_t, res, f"{name} BTDF"
        )
    else:
        assert np.all(res.btdf == 0.0) and np.all(res.T_diffuse == 0.0)


def test_unscattered_terms_match_adding():
    """R_direct / T_direct (unscattered paths with internal reflections) vs exact adding."""
    stack = Stack(
        [
            Layer(optical_depth=0.3, albedo=0.5, g=0.0, n=1.5),
            Layer(optical_depth=0.2, albedo=0.5, n=2.0),
        ]
    )
    theta_i = [0.0, 50.0]
    res = run(stack, theta_i, 300_000, seed=5, theta_o_bins=3, phi_bins=2)
    r_spec, r_dir, t_dir = analytic.unscattered(stack, theta_i)
    np.testing.assert_allclose(res.R_specular, r_spec, rtol=1e-14)
    assert_z_consistent(res.T_direct, res.T_direct_stderr, t_dir, label="T_direct")
    assert_z_consistent(res.R_direct, res.R_direct_stderr, r_dir, label="R_direct")
    # An unscattered packet leaves with its entry weight w_in = 1 - R_specular or not at
    # all: a binomial sample, whose per-photon variance (with Bessel's factor) is
    # w_in^2 p (1 - p) N / (N - 1), p = R_direct / w_in.
    w_in = 1.0 - r_spec
    p = res.R_direct / w_in
    n = res.photons
    np.testing.assert_allclose(
        res.R_direct_stderr, w_in * np.sqrt(p * (1 - p) / (n - 1)), rtol=1e-9
    )


# ---------------------------------------------------------------------------------------
# 2. Multiple scattering: Chandrasekhar's exact semi-infinite solution
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("albedo", [0.5, 0.9])
def test_semi_infinite_isotropic_matches_chandrasekhar(albedo):
    stack = Stack([Layer(optical_depth=INF, albedo=albedo, g=0.0, n=1.0)])
    theta_i = [0.0, 60.0]
    res = run(stack, theta_i, 300_000, seed=21, theta_o_bins=9, phi_bins=6)
    exact = analytic.chandrasekhar_brdf_table(theta_i, res.theta_o_edges, res.phi_edges, albedo)
    assert_table_matches(res.brdf, res.brdf_stderr, exact, res, f"a={albedo} BRDF")
    r_exact = analytic.chandrasekhar_reflectance(theta_i, albedo)
    assert_z_consistent(res.R_diffuse, res.R_diffuse_stderr, r_exact, label="R_diffuse")
    # order 1 with n = 1 is the Lommel-Seeliger law; every order-1 path is direct here
    np.testing.assert_array_equal(res.brdf_order[0], res.brdf_single_direct)
    np.testing.assert_allclose(res.brdf_order.sum(axis=0), res.brdf, rtol=1e-12, atol=1e-300)


# ---------------------------------------------------------------------------------------
# 3. The published rows of PHYSICS.md section 6
# ---------------------------------------------------------------------------------------


def test_van_de_hulst_slab():
    """n = 1, mu_a = 10, mu_s = 90 /cm, g = 0.75, d = 0.02 cm (van de Hulst 1980)."""
    stack = Stack([Layer(thickness=0.02, mu_a=10.0, mu_s=90.0, g=0.75, n=1.0)])
    res = run(stack, [0.0], 2_500_000, seed=3, theta_o_bins=3, phi_bins=1)
    rd, rd_se = res.R_diffuse[0], res.R_diffuse_stderr[0]
    assert rd_se <= 3e-4
    assert abs(rd - 0.09739) < 3 * rd_se
    # T_total = T_direct + T_diffuse; the two are exclusive per photon, so the
    # per-photon covariance is -mean_direct * mean_diffuse.
    n = res.photons
    t1, t2 = res.T_direct[0], res.T_diffuse[0]
    var = n * (res.T_direct_stderr[0] ** 2 + res.T_diffuse_stderr[0] ** 2) - 2 * t1 * t2
    tt_se = math.sqrt(var / n)
    assert tt_se <= 3e-4
    assert abs(t1 + t2 - 0.66096) < 3 * tt_se
    assert abs(t1 - 0.13534) < 3 * res.T_direct_stderr[0]


def test_giovanelli_semi_infinite():
    """Semi-infinite n = 1.5, mu_a = 10, mu_s = 90, g = 0: R_diffuse = 0.2199."""
    stack = Stack([Layer(thickness=INF, mu_a=10.0, mu_s=90.0, g=0.0, n=1.5)])
    res = run(stack, [0.0], 1_000_000, seed=4, theta_o_bins=3, phi_bins=1)
    assert res.R_specular[0] == pytest.approx(0.04, abs=1e-15)
    se = res.R_diffuse_stderr[0]
    assert se <= 3e-4
    assert abs(res.R_diffuse[0] - 0.2199) < 3 * se


@pytest.mark.parametrize(
    "g,theta_i,side",
    [(0.999, [0.0, 40.0], "btdf"), (0.9999, [25.0], "btdf"), (-0.995, [30.0], "brdf")],
)
def test_single_scatter_peak_narrower_than_a_bin(g, theta_i, side):
    """A phase-function peak far narrower than a bin (forward for g > 0, seen in the BTDF
    around the unscattered beam; backward for g < 0, in the BRDF around the
    retro-direction): the Monte Carlo single-scatter tally against the analytic bin
    averages, every bin with counts (the peak bins hold most of the weight). A plain
    16-point rule per bin was off by up to 7 % at g = 0.999 there, which this detects."""
    stack = Stack([Layer(optical_depth=1.0, albedo=0.9, g=g, n=1.3)], n_below=1.1)
    res = run(stack, theta_i, 1_000_000, seed=12, theta_o_bins=9, phi_bins=6)
    table = getattr(analytic, f"single_scatter_{side}_table")
    exact = table(stack, theta_i, res.theta_o_edges, res.phi_edges)
    mc = getattr(res, f"{side}_single_direct")
    check = assert_table_matches(mc, getattr(res, f"{side}_single_direct_stderr"), exact, res,
                                 f"g={g} {side}")  # fmt: skip
    assert check.bins.n_bins >= 2  # the peak's bins at least


# ---------------------------------------------------------------------------------------
# 4. Adding-doubling (iadpython) at normal incidence
# ---------------------------------------------------------------------------------------

IAD_CASES = [
    (0.9, 0.5, 0.9, 1.5),
    (0.95, 2.0, 0.5, 1.4),
    (0.6, 10.0, 0.0, 1.33),
    (0.99, 1.0, 0.75, 1.5),
]
IAD_PHOTONS = 2_000_000
# iadpython's only accuracy knob is ``quad_pts``: it sets the angular quadrature, the
# delta-M truncation order of the phase function (``g ** quad_pts``) and, through the
# smallest quadrature cosine, the starting thickness of the doubling. Its Radau rule
# (``iadpython.quadrature.radau``, built from numpy poly1d Legendre coefficients) loses
# accuracy above about 24 points (PHYSICS.md section 6); with n != 1 at normal incidence a
# Sample uses Gauss on [0, nu_c] and Radau on [nu_c, 1] with quad_pts / 2 points each, so
# quad_pts = 48 is the most it can take (the test checks the rule itself at that size).
IAD_QUAD_PTS = (16, 24, 32, 40, 48)
# The reference counts as converged when its change over the last two steps of the
# sequence is at most IAD_CONVERGED of the Monte Carlo standard error, for R and for T
# separately; that change is then taken as the reference's error. Justification: the
# convergence in quad_pts is algebraic, error ~ q^-p with p ~ 2-3 (the Fresnel reflectance
# has a square-root branch point at the critical angle, an endpoint of the split
# quadrature), so |X_q - X_(q-16)| >= ((q / (q - 16))^p - 1) e_q >= 1.25 e_q for q <= 48,
# p >= 2: an overestimate of the error e_q of X_q. (Checked when the test was written
# against quad_pts = 128 computed with exact Radau weights: for all eight accepted values
# the estimate is 2.5 to 9 times the true error, which is at most 9e-6.) The error enters
# the tolerance below; bounding it by a fifth of the standard error keeps the power of the
# test that of the Monte Carlo alone: it moves a z-score by at most 0.2 and widens the
# tolerance by at most 2%. (g = 0.9, tau = 0.5 needs quad_pts = 48: its delta-M truncation
# g^quad_pts vanishes slowly, and R and T oscillate in quad_pts up to about 32.)
IAD_CONVERGED = 0.2
# family-wise false-alarm probability 1e-3 over the 2 x len(IAD_CASES) checks (Sidak)
IAD_Z_BOUND = max_abs_z_bound(2 * len(IAD_CASES), 1e-3)
# each check must be able to fail: its tolerance is at most this fraction of the value,
# so that e.g. T = 0 (or a 20 % error) is rejected
IAD_MAX_REL_TOL = 0.2


def _adding_doubling_totals(iad, a, tau, g, n, quad_pts):
    """Diffuse R and T at normal incidence: iadpython's totals less the unscattered parts
    (``unscattered_rt``: specular reflection plus the unscattered, internally reflected
    beam, i.e. the engine's R_specular + R_direct and T_direct)."""
    s = iad.Sample(a=a, b=tau, g=g, n=n, quad_pts=quad_pts)
    ur1, ut1, _, _ = s.rt()
    r_un, t_un = s.unscattered_rt()
    return float(ur1 - r_un), float(ut1 - t_un)


def _converged_adding_doubling(iad, a, tau, g, n, se):
    """Raise quad_pts along IAD_QUAD_PTS until the change over the last two steps is at
    most IAD_CONVERGED * se for both quantities; return (values, errors, quad_pts)."""
    se = np.asarray(se)
    hist = []
    # with n = 1 the Radau rule has all quad_pts points: then stay at PHYSICS.md's 24
    for q in IAD_QUAD_PTS if n != 1.0 else [q for q in IAD_QUAD_PTS if q <= 24]:
        hist.append(np.array(_adding_doubling_totals(iad, a, tau, g, n, q)))
        if len(hist) < 3:
            continue
        err = np.maximum(np.abs(hist[-1] - hist[-2]), np.abs(hist[-1] - hist[-3]))
        if np.all(err <= IAD_CONVERGED * se):
            return hist[-1], err, q
    raise AssertionError(
        f"adding-doubling not converged to {IAD_CONVERGED} x stderr {se} by quad_pts = "
        f"{IAD_QUAD_PTS[-1]}: last changes {err}, values {np.array(hist).tolist()}"
    )


def test_iadpython_radau_rule_is_accurate_at_the_largest_quad_pts():
    """Upstream's Radau weights degrade above ~24 points; at quad_pts / 2 = 24 the rule must
    still integrate x^k, k <= 2 * 24 - 2, over [0, 1] to 1e-6 (it does to ~1e-8)."""
    quadrature = pytest.importorskip("iadpython.quadrature")
    m = IAD_QUAD_PTS[-1] // 2
    x, w = quadrature.radau(m, a=0.0, b=1.0)
    k = np.arange(2 * m - 1)
    moments = (w[None, :] * x[None, :] ** k[:, None]).sum(axis=1)
    assert np.max(np.abs(moments - 1.0 / (k + 1))) < 1e-6


@pytest.mark.parametrize("a,tau,g,n", IAD_CASES)
def test_against_adding_doubling(a, tau, g, n):
    iad = pytest.importorskip("iadpython")
    stack = Stack([Layer(optical_depth=tau, albedo=a, g=g, n=n)])
    res = run(stack, [0.0], IAD_PHOTONS, seed=8, theta_o_bins=3, phi_bins=1)
    mc = np.array([res.R_diffuse[0], res.T_diffuse[0]])
    se = np.array([res.R_diffuse_stderr[0], res.T_diffuse_stderr[0]])
    ref, ref_err, q = _converged_adding_doubling(iad, a, tau, g, n, se)
    for name, m, s, r, e in zip(("R_diffuse", "T_diffuse"), mc, se, ref, ref_err, strict=True):
        tol = IAD_Z_BOUND * math.hypot(s, e)
        info = f"{name}: mc = {m:.6g} +- {s:.2g}, adding-doubling({q}) = {r:.6g} +- {e:.2g}"
        assert tol <= IAD_MAX_REL_TOL * r, f"vacuous check, tolerance {tol:.2g}; {info}"
        assert abs(m - r) < tol, f"|z| = {abs(m - r) / math.hypot(s, e):.2f}; {info}"


# ---------------------------------------------------------------------------------------
# 5. Energy
# ---------------------------------------------------------------------------------------


def test_white_furnace():
    stack = Stack(
        [
            Layer(optical_depth=0.7, albedo=1.0, g=0.8, n=1.5),
            Layer(optical_depth=0.0, albedo=0.0, n=1.2),
            Layer(optical_depth=1.3, albedo=1.0, g=-0.3, n=1.4),
        ]
    )
    res = run(stack, [0.0, 70.0], 50_000, seed=9)
    out = res.R_specular + res.R_direct + res.R_diffuse + res.T_direct + res.T_diffuse
    np.testing.assert_allclose(out, 1.0, atol=1e-12)
    assert np.all(res.absorbed == 0.0)
    assert np.all(res.ledger["truncated"] == 0.0)


def test_ledger_counts_roulette_and_truncation():
    stack = Stack([Layer(optical_depth=INF, albedo=0.999, g=0.9, n=1.4)])
    res = run(stack, [0.0], 5_000, seed=2, max_interactions=200)
    assert res.ledger["truncated"][0] > 0.0
    assert res.ledger["roulette_gain"][0] >= 0.0
    assert res.interactions[0] <= 200 * 5_000


def test_russian_roulette_is_unbiased():
    """Roulette keeps the expected weight: a packet of weight ``w < T`` survives with
    probability ``1 / M`` as ``M w`` (gain ``(M - 1) w``) and is lost otherwise (loss
    ``w``), so ``E[gain] = E[loss]`` and an event's ``gain - loss`` has variance
    ``(M - 1) w^2 <= (M - 1) T^2``. With albedo ``a >= 1/M`` every packet enters roulette
    at ``w >= a T`` (only after an absorption), so the events number at most one loss per
    photon plus ``gain / ((M - 1) a T)`` survivals, which bounds the standard error."""
    from sss.kernel import ROULETTE_M as M
    from sss.kernel import ROULETTE_THRESHOLD as T

    a, photons = 0.5, 100_000  # w < T after 14 events: nearly every photon meets roulette
    stack = Stack([Layer(optical_depth=INF, albedo=a, g=0.9, n=1.0)])
    res = run(stack, [0.0], photons, seed=21, theta_o_bins=2, phi_bins=1)
    gain = res.ledger["roulette_gain"][0] * photons  # the ledger is per photon
    loss = res.ledger["roulette_loss"][0] * photons
    assert loss > 0.5 * photons * a * T  # roulette ended at least half of the photons
    events = photons + gain / ((M - 1) * a * T)
    assert abs(gain - loss) < 4.0 * T * math.sqrt((M - 1) * events)


# ---------------------------------------------------------------------------------------
# 6. Determinism
# ---------------------------------------------------------------------------------------

_ARRAYS = (
    "brdf",
    "brdf_stderr",
    "brdf_order",
    "brdf_single_direct",
    "btdf",
    "btdf_stderr",
    "btdf_order",
    "R_diffuse",
    "R_direct",
    "T_direct",
    "T_diffuse",
    "absorbed",
    "interactions",
)


def test_bit_identical_for_any_thread_count():
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs at least 2 numba threads")
    stack = Stack([Layer(optical_depth=1.5, albedo=0.9, g=0.7, n=1.4)])
    one = simulate(stack, [0.0, 40.0], 70_000, seed=123, threads=1)
    two = simulate(stack, [0.0, 40.0], 70_000, seed=123, threads=2)
    other = simulate(stack, [0.0, 40.0], 70_000, seed=124, threads=2)
    for name in _ARRAYS:
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name), err_msg=name)
    assert not np.array_equal(one.brdf, other.brdf)
    kw = {"theta_o_bins": 5, "phi_bins": 4, "estimator": "next-event"}
    one = simulate(stack, [30.0], 9_000, seed=5, threads=1, **kw)
    two = simulate(stack, [30.0], 9_000, seed=5, threads=2, **kw)
    for name in ("brdf_nee", "brdf_nee_stderr", "btdf_nee", "brdf_nee_order", "brdf"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name), err_msg=name)


@pytest.mark.parametrize("tilt_deg", [0.0, 1e-6, 1e-3, 0.1, 0.25, 0.3, 30.0, 179.9])
def test_scattering_keeps_the_sampled_angle_to_the_old_direction(tilt_deg):
    """Every scattering turns the direction by exactly the sampled polar angle:
    ``new . old = cos theta`` and ``|new| = 1``, also for directions a hair off the normal
    (within 0.26 deg the rotation takes its frame from ``ux, uy``; treating that cone as
    the axis turned by the wrong angle and biased near-normal BTDF bins at g >= 0.999)."""
    t, a = math.radians(tilt_deg), 0.7
    old = np.array([math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), math.cos(t)])
    # rounding: a few ulp, and outside the cone sw = sqrt(1 - uz^2), whose relative error
    # (eps / 2 of 1 - uz^2, amplified by 1 / (1 - uz^2)) enters the tangential parts
    eps = np.finfo(float).eps
    in_cone = abs(old[2]) > 0.99999
    tol = 8 * eps + (0.0 if in_cone else 2 * eps / (1.0 - old[2] ** 2))
    worst = 0.0
    for k in range(200):
        for g in (0.999, 0.5, -0.9):
            *new, ct = _turn(3, k, *old, g)
            new = np.array(new)
            worst = max(worst, abs(new @ old - ct), abs(np.linalg.norm(new) - 1.0))
    assert worst < tol, (worst, tol)


def _turn(seed, stream, ux, uy, uz, g):
    """The kernel's scattering of one direction from stream (seed, stream), and the
    cosine it sampled (the same first draw through the same sampler)."""
    global _TURN
    if _TURN is None:
        from numba import njit

        from sss.kernel import scatter
        from sss.phase import _hg_sample
        from sss.rng import stream_tuple, uniform

        @njit
        def turn(seed, stream, ux, uy, uz, g):
            state = stream_tuple(seed, stream)
            nux, nuy, nuz, _ = scatter(state, ux, uy, uz, g)
            xi, _ = uniform(state)
            return nux, nuy, nuz, _hg_sample(xi, g)

        _TURN = turn
    return _TURN(seed, stream, ux, uy, uz, g)


_TURN = None


def test_jit_parity_with_numba_disabled():
    """The same small case with NUMBA_DISABLE_JIT=1 gives the compiled numbers."""
    code = textwrap.dedent(
        """
        import warnings, sys, numpy as np
        warnings.simplefilter("ignore")
        from sss import Layer, Stack
        from sss.engine import simulate
        s = Stack([Layer(optical_depth=0.8, albedo=0.9, g=0.6, n=1.5),
                   Layer(optical_depth=1.2, albedo=0.7, g=-0.2, n=1.3)])
        r = simulate(s, [0.0, 35.0], 300, seed=77, theta_o_bins=4, phi_bins=3, max_order=3,
                     estimator="next-event")
        np.savez(sys.argv[1], brdf=r.brdf, btdf=r.btdf, order=r.brdf_order,
                 absorbed=r.absorbed, R=r.R_diffuse, T=r.T_diffuse,
                 n=r.interactions, nee=r.brdf_nee, nee_t=r.btdf_nee,
                 nee_order=r.btdf_nee_order)
        """
    )
    out = {}
    for flag in ("0", "1"):
        path = os.path.join(tempfile.gettempdir(), f"sss_parity_{os.getpid()}_{flag}.npz")
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag)
        subprocess.run([sys.executable, "-c", code, path], check=True, env=env, timeout=600)
        with np.load(path) as f:
            out[flag] = {k: f[k] for k in f.files}
        os.remove(path)
    for key in out["0"]:
        np.testing.assert_allclose(out["1"][key], out["0"][key], rtol=1e-12, atol=0, err_msg=key)


# ---------------------------------------------------------------------------------------
# 7. Edge scenes: finite, closed ledger
# ---------------------------------------------------------------------------------------

EDGE_SCENES = {
    "theta_0": (Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=1.4), 0.0, {}),
    "theta_89.9": (Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=1.4), 89.9, {}),
    "g_+0.999": (Layer(optical_depth=2.0, albedo=0.9, g=0.999, n=1.4), 30.0, {}),
    "g_-0.999": (Layer(optical_depth=2.0, albedo=0.9, g=-0.999, n=1.4), 30.0, {}),
    "albedo_0": (Layer(optical_depth=1.0, albedo=0.0, g=0.5, n=1.4), 30.0, {}),
    "albedo_1": (Layer(optical_depth=3.0, albedo=1.0, g=0.5, n=1.4), 30.0, {}),
    "tau_1e-6": (Layer(optical_depth=1e-6, albedo=0.9, g=0.5, n=1.4), 30.0, {}),
    "tau_1e4": (Layer(optical_depth=1e4, albedo=0.9, g=0.0, n=1.4), 30.0, {}),
    "n_1": (Layer(optical_depth=1.0, albedo=0.9, g=0.0, n=1.0), 30.0, {}),
    "n_3.5": (Layer(optical_depth=1.0, albedo=0.9, g=0.0, n=3.5), 30.0, {}),
    "semi_inf_albedo_1": (
        Layer(optical_depth=INF, albedo=1.0, g=0.0, n=1.4),
        30.0,
        {"max_interactions": 5_000},
    ),
}


@pytest.mark.parametrize("name", list(EDGE_SCENES))
def test_edge_scenes_are_finite_and_conserve_energy(name):
    layer, theta, kw = EDGE_SCENES[name]
    res = run(Stack([layer]), [theta], 20_000, seed=6, **kw)
    assert np.all(res.brdf >= 0.0) and np.all(res.btdf >= 0.0)
    total = res.total() + res.ledger["truncated"] + res.ledger["roulette_loss"]
    total -= res.ledger["roulette_gain"]
    np.testing.assert_allclose(total, 1.0, atol=1e-12)


# ---------------------------------------------------------------------------------------
# 8. Invalid arguments
# ---------------------------------------------------------------------------------------

GOOD = Stack([Layer(optical_depth=1.0, albedo=0.5)])


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"theta_i": [90.0]}, r"theta_i = 90.0 outside allowed range \[0, 90\)"),
        ({"theta_i": [-1.0]}, r"theta_i = -1.0 outside allowed range"),
        ({"theta_i": [float("nan")]}, r"theta_i = nan outside allowed range"),
        ({"theta_i": []}, r"theta_i must hold at least one angle"),
        ({"theta_i": "zero"}, r"theta_i must be a number"),
        ({"theta_i": ["10"]}, r"theta_i must be a number or a flat list of numbers \(degrees in"),
        ({"theta_i": [True]}, r"theta_i must be a number or a flat list of numbers"),
        ({"theta_i": [[0.0, 10.0]]}, r"theta_i must be a number or a flat list of numbers"),
        ({"theta_i": [[0.0], [1.0, 2.0]]}, r"theta_i must be a number or a flat list"),
        ({"photons": 0}, r"photons = 0 outside allowed range \[1, 17592186044416\]"),
        ({"photons": 2**44 + 1}, r"photons = 17592186044417 outside allowed range \[1, "),
        ({"photons": 1.5}, r"photons must be an integer in allowed range \[1, 17592186044416\]"),
        ({"photons": True}, r"photons must be an integer in allowed range"),
        ({"seed": "7"}, r"seed must be an integer in allowed range \[0, 9223372036854775807\]"),
        ({"seed": -1}, r"seed = -1 outside allowed range \[0, "),
        ({"theta_o_bins": 0}, r"theta_o_bins = 0 outside allowed range \[1, 1000\]"),
        ({"phi_bins": 5000}, r"phi_bins = 5000 outside allowed range \[1, 1000\]"),
        ({"max_order": 0}, r"max_order = 0 outside allowed range"),
        ({"threads": 0}, r"threads = 0 outside allowed range"),
        ({"threads": 10_000}, r"threads = 10000 outside allowed range"),
        ({"max_interactions": 0}, r"max_interactions = 0 outside allowed range"),
        ({"max_interactions": 2**63}, r"max_interactions = 9223372036854775808 outside allowed"),
        ({"max_interactions": 10**30}, r"max_interactions = 10{30} outside allowed range \[1, "),
        ({"stack": "slab"}, r"stack must be an sss.Stack"),
        ({"theta_i": [0.0, 10**400]}, r"theta_i outside allowed range \[0, 90\) degrees: it "),
        ({"theta_i": 10**400}, r"theta_i outside allowed range \[0, 90\) degrees: it holds"),
        ({"estimator": np.array(["binned"])}, r"estimator = array\(\['binned'\].*: allowed"),
        ({"estimator": np.array([0.5, 0.2])}, r"estimator = array\(\[0.5, 0.2\]\): allowed "),
    ],
)
def test_invalid_arguments(kwargs, match):
    args = {"stack": GOOD, "theta_i": [0.0], "photons": 10, "seed": 1}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        simulate(**args)


def test_progress_must_be_callable_before_the_run():
    """A progress that cannot be called is refused by name before anything runs (it was
    a bare "'str' object is not callable" from the first batch)."""
    from sss.engine import simulate_to_precision

    with pytest.raises(TypeError, match=r"progress must be None or a callable .*got 'bar'"):
        simulate(GOOD, [0.0], 10, 1, progress="bar")
    with pytest.raises(TypeError, match=r"progress must be None or a callable .*got 3"):
        simulate_to_precision(GOOD, [0.0], 0.5, 10, 1, progress=3)


def test_tolerance_of_any_real_type_in_range_is_accepted():
    """A tolerance in (0, 1) as a numpy float32 or a Fraction was refused with
    "tolerance = 0.5 outside allowed range (0, 1)" (only int and float were taken)."""
    from fractions import Fraction

    from sss.engine import simulate_to_precision

    bins = {"theta_o_bins": 2, "phi_bins": 2, "max_order": 1}
    for tol in (np.float32(0.5), Fraction(1, 2), np.float64(0.5)):
        res = simulate_to_precision(GOOD, [0.0], tol, 10, 1, **bins)
        assert res.info["tolerance"] == 0.5
    for bad in ("0.5", True, None):
        with pytest.raises(ValueError, match=r"tolerance must be a number in allowed range"):
            simulate_to_precision(GOOD, [0.0], bad, 10, 1, **bins)
    for bad in (0, 1, float("nan"), 10**400, np.float32(1.5)):
        with pytest.raises(ValueError, match=r"tolerance = .* outside allowed range \(0, 1\)"):
            simulate_to_precision(GOOD, [0.0], bad, 10, 1, **bins)


def test_masked_incident_angles_are_refused():
    """np.asarray drops a masked array's mask: the hidden angle (here 40 deg) was run."""
    from sss.engine import plan_run

    hidden = np.ma.masked_array([0.0, 40.0], mask=[False, True])
    with pytest.raises(ValueError, match=r"theta_i must not hold masked angles"):
        plan_run(GOOD, hidden, 10, 1)
    plan = plan_run(GOOD, np.ma.masked_array([0.0, 40.0]), 10, 1)  # nothing masked
    np.testing.assert_array_equal(plan.theta_i, [0.0, 40.0])


def test_integral_floats_are_integers():
    """simulate refused photons=1e5 (a float) while the configs, sss.fit, sss.infer and
    sss.analytic take an integral float for an integer: now the engine takes it too, with
    the numbers of the int; a fractional, infinite or NaN value is still refused."""
    want = simulate(GOOD, [0.0], 3000, 7, theta_o_bins=4, phi_bins=3, max_order=2)
    got = simulate(GOOD, [0.0], 3e3, np.float64(7.0), theta_o_bins=4.0, phi_bins=np.float32(3),
                   max_order=2.0, threads=1.0)  # fmt: skip
    assert got.photons == 3000 and type(got.photons) is int and got.seed == 7
    assert np.array_equal(got.brdf, want.brdf) and np.array_equal(got.btdf, want.btdf)
    for bad in (3000.5, math.inf, math.nan):
        with pytest.raises(ValueError, match=r"photons must be an integer in allowed range"):
            simulate(GOOD, [0.0], bad, 7)


def test_tables_that_cannot_fit_in_memory_are_refused_before_the_run(monkeypatch):
    """simulate and simulate_to_precision checked no memory need (only the command line
    did): a table layout too large for the machine's memory took it all in the tally
    slots (or failed) mid-run. Now the need of sss.engine.memory_floor is checked first."""
    from sss import memory
    from sss.engine import simulate_to_precision

    monkeypatch.setattr(memory, "available_bytes", lambda: 2**20)  # 1 MiB
    ran = []
    kw = {"theta_o_bins": 6, "phi_bins": 90, "max_order": 3, "progress": ran.append}
    match = r"theta_o_bins, phi_bins, max_order: tables of 6 x 90 bins and 3 orders need at "
    with pytest.raises(ValueError, match=match + r"least .* this machine has 0.000977 GiB"):
        simulate(GOOD, [0.0], 10, 1, **kw)
    with pytest.raises(ValueError, match=match):
        simulate_to_precision(GOOD, [0.0], 0.5, 10, 1, **kw)
    assert ran == []
    res = simulate(GOOD, [0.0], 10, 1, theta_o_bins=2, phi_bins=2, max_order=1)  # fits
    assert res.photons == 10


# ---------------------------------------------------------------------------------------
# 9. The next-event estimator: unbiased against exact point values and the binned tables
# ---------------------------------------------------------------------------------------


def _centres(res):
    return res.theta_o_centers[:, None], res.phi_centers[None, :]


def _max_z_ok(mc, se, exact, label):
    """Next-event z-scores of one table are correlated (every event feeds every bin), so
    only the Bonferroni-type bound on max |z| is used (valid under any dependence)."""
    from sss.stats import max_abs_z_bound

    sel = se > 0
    z = (mc[sel] - exact[sel]) / se[sel]
    assert z.size > 0
    bound = max_abs_z_bound(z.size, 1e-3)
    assert np.max(np.abs(z)) < bound, (label, float(np.max(np.abs(z))), bound)


@pytest.mark.parametrize("name", ["n1.5_g0.75_tau2", "two_layers_1.3_over_1.5", "semi_infinite"])
def test_next_event_single_scatter_matches_point_values(name):
    stack, theta_i = SINGLE_CASES[name]
    res = run(stack, theta_i, 20_000, seed=31, theta_o_bins=6, phi_bins=4,
              estimator="next-event")  # fmt: skip
    to, ph = _centres(res)
    for k, th in enumerate(theta_i):
        exact = analytic.single_scatter_brdf(stack, th, to, ph)
        _max_z_ok(res.brdf_nee_single_direct[k], res.brdf_nee_single_direct_stderr[k], exact,
                  f"{name} BRDF")  # fmt: skip
        if not stack.semi_infinite:
            exact_t = analytic.single_scatter_btdf(stack, th, to, ph)
            _max_z_ok(res.btdf_nee_single_direct[k], res.btdf_nee_single_direct_stderr[k],
                      exact_t, f"{name} BTDF")  # fmt: skip


def test_next_event_all_orders_matches_chandrasekhar_points():
    albedo = 0.9
    stack = Stack([Layer(optical_depth=INF, albedo=albedo, g=0.0, n=1.0)])
    res = run(stack, [0.0, 60.0], 4_000, seed=32, theta_o_bins=6, phi_bins=3,
              estimator="next-event")  # fmt: skip
    to, ph = _centres(res)
    for k, th in enumerate(res.theta_i):
        exact = analytic.chandrasekhar_brdf(th, to, albedo) * np.ones_like(ph)
        _max_z_ok(res.brdf_nee[k], res.brdf_nee_stderr[k], exact, f"theta_i={th}")
    np.testing.assert_allclose(res.brdf_nee_order.sum(axis=0), res.brdf_nee, rtol=1e-12)


def test_next_event_agrees_with_binned_estimator_under_fresnel_boundaries():
    """Slab n = 1.4 in air (internal reflections everywhere): next-event values against the
    binned tables of the same run, both averaged over azimuth (the binned mean of the
    azimuth bins is the exact azimuthal average; the next-event mean over 12 centres is
    the midpoint rule, exact to second order). Polar bins of 10 deg: the difference
    between a bin average and its centre value is second order in the bin width and far
    below the noise, except in the grazing bin (80-90 deg), where the Fresnel factor bends
    sharply; it is left out."""
    stack = Stack([Layer(optical_depth=1.5, albedo=0.95, g=0.6, n=1.4)])
    res = run(stack, [20.0], 60_000, seed=33, theta_o_bins=9, phi_bins=12,
              estimator="next-event")  # fmt: skip
    for nee, nee_se, binned, binned_se in (
        (res.brdf_nee, res.brdf_nee_stderr, res.brdf, res.brdf_stderr),
        (res.btdf_nee, res.btdf_nee_stderr, res.btdf, res.btdf_stderr),
    ):
        p = nee.shape[2]
        # next-event bins are correlated: the mean of their errors bounds the error of
        # the mean; binned bins are independent
        se = np.hypot(nee_se.mean(axis=2), np.sqrt((binned_se**2).sum(axis=2)) / p)
        z = (nee.mean(axis=2) - binned.mean(axis=2))[:, :-1] / se[:, :-1]
        assert np.max(np.abs(z)) < 3.5, np.round(z, 2)
    # and per bin the next-event error is far smaller than the binned one
    assert np.median(res.brdf_nee_stderr / res.brdf_stderr) < 0.5


# Three layers of different indices under n_above = 1.1 and over n_below = 1.8: below the
# stack, directions past asin(1.35 / 1.8) = 48.6 deg do not exist in the last layer (TIR).
REFRACTING_STACK = Stack(
    [
        Layer(optical_depth=0.4, albedo=0.8, g=0.5, n=1.2),
        Layer(optical_depth=0.3, albedo=0.9, g=-0.3, n=1.6),
        Layer(optical_depth=0.7, albedo=0.9, g=0.7, n=1.35),
    ],
    n_above=1.1,
    n_below=1.8,
)


def test_escape_tables_match_the_adding_method_of_unscattered():
    """Exact identity: seen from layer ``k``, the sub-stack above reflects ``R_up`` and
    transmits ``T_up``, the one below ``R_dn``, ``T_dn``; they are the unscattered totals
    (:func:`sss.analytic.unscattered`, an independent adding method) of those sub-stacks
    lit from layer ``k`` at its internal angle. Directions that do not exist in a layer
    (past a critical angle) have ``m = factor = 0``."""
    from sss.escape import escape_tables

    def totals(layers, n_from, n_to, theta):
        if not layers:  # a bare interface: a layer of zero depth of the far index
            layers = [Layer(optical_depth=0.0, albedo=0.5, n=n_to)]
        rs, rd, td = analytic.unscattered(Stack(layers, n_above=n_from, n_below=n_to), theta)
        return rs[0] + rd[0], td[0]

    for stack in (REFRACTING_STACK, SINGLE_CASES["semi_infinite"][0]):
        _, _, _, n = stack.arrays()
        lays = list(stack.layers)
        theta_o = np.linspace(0.0, 89.9, 60)
        for side, n_ext in (("top", n[0]), ("bottom", n[-1])):
            esc = escape_tables(stack, theta_o, side)
            assert np.all(np.isfinite(esc.pack()))
            for k, lay in enumerate(lays):
                sin_k = n_ext * np.sin(np.radians(theta_o)) / lay.n
                exists = sin_k < 1.0
                assert np.all(esc.m[k][~exists] == 0) and np.all(esc.factor[k][~exists] == 0)
                for j in np.flatnonzero(exists):
                    th_k = math.degrees(math.asin(sin_k[j]))
                    r_up, t_up = totals(lays[:k][::-1], lay.n, n[0], th_k)
                    if stack.semi_infinite and k == len(lays) - 1:
                        r_dn = t_dn = 0.0
                    else:
                        r_dn, t_dn = totals(lays[k + 1 :], lay.n, n[-1], th_k)
                    got = esc.R_up[k, j], esc.T_up[k, j], esc.R_dn[k, j], esc.T_dn[k, j]
                    np.testing.assert_allclose(got, (r_up, t_up, r_dn, t_dn), rtol=0,
                                               atol=1e-12, err_msg=f"{side} layer {k}")  # fmt: skip
                    assert esc.factor[k, j] == pytest.approx(
                        (n_ext / lay.n) ** 2 / math.cos(math.radians(th_k)), rel=1e-12
                    )


def test_next_event_agrees_with_binned_estimator_in_refracting_multilayer():
    """All orders, three layers of different indices (refraction Jacobians
    ``(n_ext / n_k)^2 / m_k``, Fresnel at every interface, TIR below): next-event values at
    1-degree polar bins, averaged with the projected solid angles over 10-degree bands and
    all azimuths, against the binned weight of the same run in those bands. The averaged
    midpoint rule differs from the band average far below the noise (a critical angle
    inside a band bends one 1-degree bin of ten). The next-event standard error of a
    band is bounded by the weighted mean of its bins' errors (they are correlated); the
    binned bins are independent. Below the stack, past the critical angle of the last
    layer, both estimators are exactly zero."""
    fine = 10
    res = run(REFRACTING_STACK, [35.0], 40_000, seed=34, theta_o_bins=9 * fine, phi_bins=6,
              estimator="next-event")  # fmt: skip
    omega = analytic.omega_perp(res.theta_o_edges, res.phi_edges).reshape(9, fine, -1)
    band = omega.sum(axis=(1, 2))

    def bands(x, squared=False):
        x = x[0].reshape(9, fine, -1)
        if squared:
            return np.sqrt(((x * omega) ** 2).sum(axis=(1, 2))) / band
        return (x * omega).sum(axis=(1, 2)) / band

    z_all = []
    for nee, nee_se, binned, binned_se in (
        (res.brdf_nee, res.brdf_nee_stderr, res.brdf, res.brdf_stderr),
        (res.btdf_nee, res.btdf_nee_stderr, res.btdf, res.btdf_stderr),
    ):
        se = np.hypot(bands(nee_se), bands(binned_se, squared=True))
        diff = bands(nee) - bands(binned)
        z_all.append(diff[se > 0] / se[se > 0])
    z = np.concatenate(z_all)
    assert z.size >= 9 + 5
    assert np.max(np.abs(z)) < max_abs_z_bound(z.size, 1e-3), np.round(z, 2)
    cut = math.degrees(math.asin(1.35 / 1.8))
    past = res.theta_o_edges[:-1] >= cut
    assert np.all(res.btdf_nee[0][past] == 0) and np.all(res.btdf[0][past] == 0)
    assert np.all(res.btdf_nee[0][~past] > 0)


def test_next_event_order_one_is_the_direct_single_scatter_of_a_matched_stack():
    """Exact identity: with every index matched nothing reflects, so the first order
    entry of the next-event tallies holds exactly the direct single-scatter part (an
    order entry off by one would put order 2 there, or leave it empty)."""
    stack = Stack([Layer(optical_depth=0.7, albedo=0.9, g=0.4, n=1.0),
                   Layer(optical_depth=1.0, albedo=0.8, g=-0.2, n=1.0)])  # fmt: skip
    res = run(stack, [25.0], 5_000, seed=35, theta_o_bins=5, phi_bins=3, max_order=3,
              estimator="next-event")  # fmt: skip
    for order, single in ((res.brdf_nee_order, res.brdf_nee_single_direct),
                          (res.btdf_nee_order, res.btdf_nee_single_direct)):  # fmt: skip
        assert np.all(single > 0) and np.all(order[1] > 0)
        np.testing.assert_allclose(order[0], single, rtol=1e-12, atol=0)


def test_next_event_between_two_total_reflections_in_a_clear_layer_is_zero_not_nan():
    """A layer too thin to attenuate (``A = 1`` to the last bit) between two interfaces
    that both reflect a direction totally lets nothing out in it: the contribution is 0.
    The bounce factor ``1 / (1 - R_up R_dn A^2)`` is then 1/0 = inf, and inf times the
    transmittance 0 gave NaN in every bin of the table."""
    from sss import escape
    from sss.nee import nee_event

    n_theta, n_phi, k = 3, 4, 2
    esc = np.zeros((1, len(escape.FIELDS), n_theta))
    esc[0, 0] = 0.5  # m: the internal cosine of each table direction
    esc[0, 1] = math.sqrt(0.75)  # s
    esc[0, 2] = 1.0  # A: no attenuation across the layer
    esc[0, 5] = esc[0, 6] = 1.0  # R_up = R_dn = 1 (total reflection); T_up = T_dn = 0
    esc[0, 9] = 1.0  # factor
    phi = (np.arange(n_phi) + 0.5) * (np.pi / n_phi)
    for bottom in (False, True):
        buf = np.zeros((n_theta, n_phi))
        order = np.zeros((k, n_theta, n_phi))
        single = np.zeros((2, n_theta, n_phi))
        nee_event(esc, bottom, np.cos(phi), np.sin(phi), 0, 0.0, 1e-300, 0.6, 0.0, 0.8, 0.3,
                  1.0, True, buf, order, 0, single)  # fmt: skip
        for a in (buf, order, single):
            assert np.all(a == 0.0), a


def test_next_event_refuses_phase_functions_it_cannot_estimate():
    """|g| above NEE_MAX_ABS_G with the next-event estimator is refused (naming the layer
    and the range), by the engine and, without numba, by the config reader; the binned
    estimator takes any g, and |g| at the limit is accepted."""
    from sss import config, engine

    assert engine.NEE_MAX_ABS_G == config.NEE_MAX_ABS_G
    lim = engine.NEE_MAX_ABS_G
    top = Layer(optical_depth=1.0, albedo=0.9, g=0.5)
    for g in (0.995, -0.999):
        stack = Stack([top, Layer(optical_depth=1.0, albedo=0.9, g=g)])
        msg = rf"^layer 1: g = {g} outside allowed range \[-{lim}, {lim}\] for estimator"
        with pytest.raises(ValueError, match=msg):
            engine.plan_run(stack, [0.0], 10, 1, estimator="next-event")
        engine.plan_run(stack, [0.0], 10, 1)  # binned: fine
    for g in (lim, -lim):
        engine.plan_run(Stack([Layer(optical_depth=1.0, albedo=0.9, g=g)]), [0.0], 10, 1,
                        estimator="next-event")  # fmt: skip
    text = textwrap.dedent(
        """
        [simulation]
        estimator = "next-event"
        [[layer]]
        optical_depth = 1.0
        albedo = 0.9
        g = 0.999
        """
    )
    with pytest.raises(config.ConfigError) as info:
        config.parse_config(text, source="nee.toml")
    assert info.value.problems == [
        'nee.toml: simulation.estimator: "next-event" with layer 0: g = 0.999: its variance '
        f'grows like 1 / (1 - |g|)^2 (allowed: |g| <= {lim} in every layer for "next-event"; '
        '"binned" for any g)'
    ]


def test_photon_limit_keeps_every_chunk_its_own_stream():
    """At most 2**32 chunks an angle: chunk c of angle t draws from stream t * 2**32 + c,
    so the last chunk allowed is still below the first stream of the next angle; the
    config reader states the same limit without importing numba."""
    from sss import config, engine, kernel

    assert engine.MAX_PHOTONS == config.MAX_PHOTONS == 2**32 * kernel.CHUNK_SIZE
    plan = engine.plan_run(GOOD, [0.0, 10.0], engine.MAX_PHOTONS, 1)
    assert plan.n_chunks == 2**32  # streams 0 .. 2**32 - 1, then 2**32 .. for angle 1
    with pytest.raises(ValueError, match=r"max_photons = 0 outside allowed range"):
        engine.simulate_to_precision(GOOD, [0.0], 0.1, 0, 1)


def test_grazing_incidence_on_matched_top_keeps_the_weight():
    """theta_i = 89.9999999 on an index-matched slab: cos_i^2 < 1e-16, and the refracted
    cosine 1 - (1 - cos_i^2) was 0, so the top interface reflected everything in the kernel
    (F = 1) while R_specular said 0: the result was all zeros with closure 1."""
    slab = Stack([Layer(optical_depth=1e-300, albedo=1.0, g=0.0, n=1.0)])
    res = simulate(slab, [89.9999999, 89.99999], 200, seed=3, theta_o_bins=2, phi_bins=2)
    np.testing.assert_array_equal(res.R_specular, 0.0)
    np.testing.assert_array_equal(res.T_direct, 1.0)  # unscattered through the thin slab
    np.testing.assert_allclose(res.ledger["closure"], 0.0, atol=1e-15)


def test_internal_reflections_count_toward_the_event_cap():
    """A clear slab (n = 1.5 in air) near grazing incidence: inside, the packet meets its
    faces near the critical angle and is reflected about 1/(1 - F) times, which no cap
    bounded (only scatterings counted), so the run time grew like 1/cos(theta_i) without
    limit. Reflections now count toward ``max_interactions``: the packets stopped there
    are in ``ledger["truncated"]`` and the ledger closes; at the last angle below 90 deg
    the run ends (with the default cap)."""
    clear = Stack([Layer(optical_depth=0.0, albedo=1.0, g=0.0, n=1.5)])
    bins = {"theta_o_bins": 2, "phi_bins": 2}
    res = simulate(clear, [89.99], 200, 3, max_interactions=10, **bins)
    assert res.ledger["truncated"][0] > 0.0
    np.testing.assert_allclose(res.ledger["closure"], 0.0, atol=1e-12)
    assert np.all(res.interactions == 0)  # reflections are not scatterings
    res = simulate(clear, [89.99], 200, 3, **bins)  # the default cap: far from reached
    assert res.ledger["truncated"][0] == 0.0
    last = float(np.nextafter(90.0, 0.0))
    res = simulate(clear, [last], 20, 3, **bins)
    assert np.all(np.isfinite(res.brdf)) and np.all(np.isfinite(res.btdf))
    np.testing.assert_allclose(res.ledger["closure"], 0.0, atol=1e-12)


def test_one_photon_does_not_meet_a_tolerance():
    """With ``max_photons = 1`` a photon that left diffusely gave R_diffuse > 0 with a
    standard error of 0 (no variance from one sample), i.e. a relative error of 0, and
    ``simulate_to_precision`` (hence ``method = "auto"``) reported the 1 % tolerance met."""
    from sss.engine import simulate_to_precision

    slab = Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.0, n=1.0)])
    reflected = 0
    for seed in range(40):
        res = simulate_to_precision(slab, [0.0], 0.01, max_photons=1, seed=seed)
        assert res.photons == 1
        reflected += int(res.R_diffuse[0] > 0.0)
        assert res.info["converged"] is False, seed
        assert res.info["relative_error"] == math.inf, seed
    assert reflected > 0  # the case that was reported converged did occur
