"""Fresnel reflectance (PHYSICS.md section 3): stable cosine form against the seed formula,
its limits, polarization, reciprocity, conductors, the njit/array wrappers, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sss.fresnel import (
    conductor_reflectance,
    critical_angle,
    fresnel_crossing,
    fresnel_fraction,
    fresnel_reflectance,
    fresnel_sp,
    reflectance,
    reflectance_sp,
    refracted_cos,
    refracted_cosine,
    seed_fresnel,
    transmittance,
)

N_VALUES = (1.33, 1.5, 2.4, 3.5)
# relative indices mu = n2 / n1: into the denser medium and back out of it
MU_VALUES = [pytest.param(n, id=f"mu={n}") for n in N_VALUES] + [
    pytest.param(1.0 / n, id=f"mu=1/{n}") for n in N_VALUES
]


def _angles_below_critical(mu, num=2001):
    """Incidence angles (radians) away from the seed formula's singular points.

    From 1e-3 rad (the seed formula is 0/0 at 0) up to grazing incidence for mu > 1, or up
    to 0.999 of the critical angle for mu < 1 (there both forms become ill-conditioned:
    cos t -> 0 under a square root / an arcsine of ~1).
    """
    top = 0.5 * np.pi * (1.0 - 1e-9) if mu > 1.0 else 0.999 * np.arcsin(mu)
    return np.linspace(1e-3, top, num)


# --- seed formula vs the stable cosine form -----------------------------------------------


@pytest.mark.parametrize("mu", MU_VALUES)
def test_stable_form_matches_seed_formula(mu):
    theta = _angles_below_critical(mu)
    stable = reflectance(np.cos(theta), 1.0, mu)
    seed = seed_fresnel(theta, mu)
    np.testing.assert_allclose(stable, seed, rtol=1e-12, atol=0.0)


@pytest.mark.parametrize("mu", MU_VALUES)
def test_only_the_relative_index_matters(mu):
    c = np.cos(_angles_below_critical(mu, num=101))
    for n1 in (0.5, 1.33, 2.0):
        np.testing.assert_allclose(reflectance(c, n1, n1 * mu), reflectance(c, 1.0, mu), 1e-13)


@pytest.mark.parametrize("mu", MU_VALUES)
def test_normal_incidence_limit(mu):
    limit = ((mu - 1.0) / (mu + 1.0)) ** 2
    assert reflectance(1.0, 1.0, mu) == pytest.approx(limit, rel=1e-15)
    rs, rp = reflectance_sp(1.0, 1.0, mu)
    assert rs == pytest.approx(limit, rel=1e-15)
    assert rp == pytest.approx(limit, rel=1e-15)
    # the seed formula is 0/0 at normal incidence, and only tends to the limit
    with np.errstate(all="ignore"):
        assert math.isnan(seed_fresnel(0.0, mu))
    assert seed_fresnel(1e-4, mu) == pytest.approx(limit, rel=1e-6)
    assert not math.isnan(reflectance(1.0, 1.0, mu))


def test_normal_incidence_known_value():
    assert reflectance(1.0, 1.0, 1.5) == pytest.approx(0.04, rel=1e-14)
    assert reflectance(1.0, 1.5, 1.0) == pytest.approx(0.04, rel=1e-14)


def test_matched_index_gives_zero():
    c = np.linspace(0.0, 1.0, 101)
    for n in (1.0, 1.33, 3.5):
        assert np.all(reflectance(c, n, n) == 0.0)
        assert np.all(transmittance(c, n, n) == 1.0)
    # the seed formula gives (nearly) 0 for mu = 1 too, except at normal incidence (0/0)
    theta = np.linspace(1e-3, 0.5 * np.pi, 101)
    assert np.all(seed_fresnel(theta, 1.0) < 1e-20)
    with np.errstate(all="ignore"):
        assert math.isnan(seed_fresnel(0.0, 1.0))


def test_matched_index_keeps_the_cosine_near_grazing():
    """n1 == n2 is no interface: the cosine passes unchanged and nothing is reflected, also
    where 1 - (1 - c^2) rounds to 0 (c below about 1e-8; the kernel's launch lost its
    whole weight there, and reflectance_sp said 1 where reflectance said 0)."""
    c = np.array([0.0, 5e-324, 1e-12, math.cos(math.radians(89.9999999)), 1e-7, 0.5, 1.0])
    for n in (1.0, 1.4):
        np.testing.assert_array_equal(refracted_cosine(c, n, n), c)
        r_s, r_p = reflectance_sp(c, n, n)
        np.testing.assert_array_equal(r_s, 0.0)
        np.testing.assert_array_equal(r_p, 0.0)
        for x in c:
            assert refracted_cos(x, n, n) == x
            assert fresnel_sp(x, n, n) == (0.0, 0.0)
            assert fresnel_crossing(x, n, n) == (0.0, x)


@pytest.mark.parametrize("mu", MU_VALUES)
def test_grazing_incidence_gives_one(mu):
    assert reflectance(0.0, 1.0, mu) == 1.0
    assert reflectance_sp(0.0, 1.0, mu) == (1.0, 1.0)
    assert transmittance(0.0, 1.0, mu) == 0.0
    # continuous approach to the grazing limit (mu > 1; mu < 1 is TIR there)
    if mu > 1.0:
        c = np.array([1e-4, 1e-6, 1e-8])
        r = reflectance(c, 1.0, mu)
        assert np.all(np.diff(r) > 0.0)
        assert 1.0 - r[-1] < 1e-7


@pytest.mark.parametrize("n", N_VALUES)
def test_total_internal_reflection(n):
    theta_c = critical_angle(n, 1.0)
    assert theta_c == pytest.approx(math.degrees(math.asin(1.0 / n)), rel=1e-15)
    assert critical_angle(1.0, n) == 90.0  # no TIR into the denser medium
    assert critical_angle(2.0 * n, 2.0) == pytest.approx(theta_c, rel=1e-14)
    past = np.radians(np.linspace(theta_c * (1 + 1e-9), 90.0, 500))
    c = np.cos(past)
    assert np.all(reflectance(c, n, 1.0) == 1.0)
    rs, rp = reflectance_sp(c, n, 1.0)
    assert np.all(rs == 1.0) and np.all(rp == 1.0)
    assert np.all(transmittance(c, n, 1.0) == 0.0)
    assert np.all(refracted_cosine(c, n, 1.0) == -1.0)
    # continuity at the critical angle from below
    below = np.cos(np.radians(theta_c * (1.0 - 1e-10)))
    assert 1.0 - reflectance(below, n, 1.0) < 1e-3
    assert reflectance(np.cos(np.radians(theta_c * 0.9)), n, 1.0) < 1.0


@pytest.mark.parametrize("mu", MU_VALUES)
def test_reflectance_plus_transmittance_is_one(mu):
    """The wrappers' bookkeeping only: ``transmittance`` is defined as ``1 - reflectance``,
    so this cannot catch a wrong reflectance; the independent energy balance is
    :func:`test_energy_balance_with_independent_transmission_amplitudes`."""
    c = np.linspace(0.0, 1.0, 1001)
    r, t = reflectance(c, 1.0, mu), transmittance(c, 1.0, mu)
    assert np.all((r >= 0.0) & (r <= 1.0))
    np.testing.assert_allclose(r + t, 1.0, rtol=0.0, atol=1e-15)


def _transmittance_sp_from_amplitudes(theta_i, n1, n2):
    """s and p power transmittances from the Fresnel *transmission* amplitudes.

    Born & Wolf, Principles of Optics (7th ed., 1999), section 1.5.2 (Fresnel formulae,
    non-magnetic media): ``t_s = 2 n1 cos_i / (n1 cos_i + n2 cos_t)``,
    ``t_p = 2 n1 cos_i / (n2 cos_i + n1 cos_t)``; section 1.5.3: the transmissivity
    ``T = (n2 cos_t) / (n1 cos_i) |t|^2``, the ratio of the normal components of the
    transmitted and incident Poynting vectors. The refraction angle comes from Snell's
    law through an arcsine, not from ``sss.fresnel``. Nothing here uses the reflection
    amplitudes, so ``R + T = 1`` against :func:`reflectance_sp` is energy conservation,
    not a definition.
    """
    cos_i = np.cos(theta_i)
    cos_t = np.cos(np.arcsin(n1 * np.sin(theta_i) / n2))
    t_s = 2.0 * n1 * cos_i / (n1 * cos_i + n2 * cos_t)
    t_p = 2.0 * n1 * cos_i / (n2 * cos_i + n1 * cos_t)
    factor = (n2 * cos_t) / (n1 * cos_i)
    return factor * t_s**2, factor * t_p**2


@pytest.mark.parametrize("n1", [1.0, 1.33, 2.0])
@pytest.mark.parametrize("mu", MU_VALUES)
def test_energy_balance_with_independent_transmission_amplitudes(mu, n1):
    """R_s + T_s = 1, R_p + T_p = 1 and (R_s + R_p)/2 = 1 - (T_s + T_p)/2 to 1e-12, with
    T from the transmission amplitudes (Born & Wolf), for n2 > n1 up to 1e-9 rad short of
    grazing and for n2 < n1 up to 0.999 of the critical angle (beyond it cos_t is
    ill-conditioned; total internal reflection is tested above)."""
    n2 = n1 * mu
    theta = np.concatenate([[0.0], _angles_below_critical(mu, num=2001)])
    t_s, t_p = _transmittance_sp_from_amplitudes(theta, n1, n2)
    assert np.all((t_s >= 0.0) & (t_p >= 0.0))
    r_s, r_p = reflectance_sp(np.cos(theta), n1, n2)
    np.testing.assert_allclose(r_s + t_s, 1.0, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(r_p + t_p, 1.0, rtol=0.0, atol=1e-12)
    t_unpol = 0.5 * (t_s + t_p)
    np.testing.assert_allclose(transmittance(np.cos(theta), n1, n2), t_unpol, rtol=0, atol=1e-12)
    np.testing.assert_allclose(reflectance(np.cos(theta), n1, n2), 1.0 - t_unpol, 0, 1e-12)
    # the njit scalar the kernel calls agrees too (a sample of the grid)
    for k in range(0, theta.size, 97):
        assert fresnel_reflectance(math.cos(theta[k]), n1, n2) == pytest.approx(
            1.0 - t_unpol[k], rel=0.0, abs=1e-12
        )


@pytest.mark.parametrize("mu", MU_VALUES)
def test_unpolarized_is_mean_of_s_and_p(mu):
    c = np.linspace(0.0, 1.0, 1001)
    rs, rp = reflectance_sp(c, 1.0, mu)
    assert np.all(rs >= rp - 1e-15)  # R_s >= R_p for dielectrics
    np.testing.assert_allclose(0.5 * (rs + rp), reflectance(c, 1.0, mu), rtol=1e-15, atol=0)


@pytest.mark.parametrize("mu", MU_VALUES)
def test_brewster_angle(mu):
    theta_b = math.atan(mu)
    rs, rp = reflectance_sp(math.cos(theta_b), 1.0, mu)
    assert rp < 1e-28
    assert rs > 1e-3
    # it is the minimum of R_p
    near = np.cos(theta_b + np.array([-1e-3, 1e-3]))
    assert np.all(reflectance_sp(near, 1.0, mu)[1] > rp)
    # at Brewster incidence the reflected and refracted rays are perpendicular
    theta_t = math.acos(refracted_cosine(math.cos(theta_b), 1.0, mu))
    assert theta_b + theta_t == pytest.approx(0.5 * math.pi, rel=1e-13)


@pytest.mark.parametrize("mu", MU_VALUES)
def test_snell_refracted_cosine(mu):
    theta = _angles_below_critical(mu, num=501)
    ct = refracted_cosine(np.cos(theta), 1.0, mu)
    np.testing.assert_allclose(mu * np.sqrt(1.0 - ct**2), np.sin(theta), rtol=1e-9)
    assert refracted_cosine(1.0, 1.0, mu) == 1.0


@pytest.mark.parametrize("mu", MU_VALUES)
def test_reciprocity(mu):
    """F from n1 at theta equals F from n2 at the refracted angle (and so does T)."""
    # up to 0.99 of grazing (mu > 1) or of the critical angle (mu < 1): beyond, one side or
    # the other is near its critical angle, where cos t is ill-conditioned
    top = 0.99 * (0.5 * np.pi if mu > 1.0 else np.arcsin(mu))
    c1 = np.cos(np.linspace(0.0, top, 501))
    c2 = refracted_cosine(c1, 1.0, mu)
    assert np.all(c2 >= 0.0)
    np.testing.assert_allclose(reflectance(c2, mu, 1.0), reflectance(c1, 1.0, mu), rtol=1e-12)
    rs1, rp1 = reflectance_sp(c1, 1.0, mu)
    rs2, rp2 = reflectance_sp(c2, mu, 1.0)
    np.testing.assert_allclose(rs2, rs1, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(rp2, rp1, rtol=1e-9, atol=1e-20)  # R_p vanishes at Brewster


# --- conductors ------------------------------------------------------------------------------


@pytest.mark.parametrize("mu", MU_VALUES)
def test_conductor_with_zero_k_is_dielectric(mu):
    c = np.linspace(0.0, 1.0, 1001)  # includes TIR for mu < 1: |r|^2 = 1 there as well
    np.testing.assert_allclose(
        conductor_reflectance(c, 1.0, complex(mu, 0.0)), reflectance(c, 1.0, mu), rtol=1e-12
    )


def _pbrt_conductor(cos_i, n1, n, k):
    """Unpolarized conductor reflectance in the real a^2 + b^2 form (PBRT's FrConductor).

    Written without complex arithmetic, so it checks the branch of the complex square
    root used by :func:`conductor_reflectance`.
    """
    eta, etak = n / n1, k / n1
    c2 = cos_i * cos_i
    s2 = 1.0 - c2
    t0 = eta * eta - etak * etak - s2
    a2b2 = np.sqrt(t0 * t0 + 4.0 * eta * eta * etak * etak)
    a = np.sqrt(0.5 * (a2b2 + t0))
    t1 = a2b2 + c2
    t2 = 2.0 * cos_i * a
    rs = (t1 - t2) / (t1 + t2)
    t3 = c2 * a2b2 + s2 * s2
    t4 = t2 * s2
    rp = rs * (t3 - t4) / (t3 + t4)
    return 0.5 * (rs + rp)


# approximate optical constants near 600 nm (values only need to be representative)
METALS = [(0.2, 3.0), (1.2, 7.0), (2.9, 3.1), (0.05, 4.0)]


@pytest.mark.parametrize(("n", "k"), METALS)
def test_conductor_normal_incidence(n, k):
    exact = abs((n - 1.0 + 1j * k) / (n + 1.0 + 1j * k)) ** 2
    assert exact == pytest.approx(((n - 1) ** 2 + k**2) / ((n + 1) ** 2 + k**2), rel=1e-15)
    assert conductor_reflectance(1.0, 1.0, complex(n, k)) == pytest.approx(exact, rel=1e-14)


@pytest.mark.parametrize(("n", "k"), METALS)
@pytest.mark.parametrize("n1", [1.0, 1.33])
def test_conductor_oblique_matches_real_form(n, k, n1):
    c = np.linspace(0.0, 1.0, 201)
    got = conductor_reflectance(c, n1, complex(n, k))
    np.testing.assert_allclose(got, _pbrt_conductor(c, n1, n, k), rtol=1e-12)
    assert np.all((got > 0.0) & (got <= 1.0 + 1e-15))
    assert got[0] == pytest.approx(1.0, abs=1e-15)  # grazing


def test_conductor_known_value():
    """Aluminium-like n = 1.2 + 7i at normal incidence: R = (0.04 + 49)/(4.84 + 49)."""
    assert conductor_reflectance(1.0, 1.0, 1.2 + 7.0j) == pytest.approx(49.04 / 53.84, 1e-14)


# --- njit scalars and array wrappers -----------------------------------------------------


def test_njit_scalars_agree_with_array_wrappers():
    rng = np.random.default_rng(1)
    c = rng.random(500)
    c[:3] = (0.0, 1.0, 0.5)
    n1 = rng.choice([1.0, 1.33, 1.5, 2.4, 3.5], size=500)
    n2 = rng.choice([1.0, 1.33, 1.5, 2.4, 3.5], size=500)
    r = reflectance(c, n1, n2)
    rs, rp = reflectance_sp(c, n1, n2)
    ct = refracted_cosine(c, n1, n2)
    for k in range(c.size):
        assert fresnel_reflectance(c[k], n1[k], n2[k]) == r[k]
        assert fresnel_sp(c[k], n1[k], n2[k]) == (rs[k], rp[k])
        assert refracted_cos(c[k], n1[k], n2[k]) == ct[k]
        assert reflectance(float(c[k]), float(n1[k]), float(n2[k])) == r[k]


def test_kernel_fraction_form_matches_crossing():
    """The division-free form the kernel tests against (F = num / den) is the same
    reflectance and refracted cosine, TIR and the grazing limit included."""
    rng = np.random.default_rng(2)
    c = np.concatenate([rng.random(2000), [0.0, 1.0, 1e-300]])
    for n1, n2 in ((1.0, 1.5), (1.5, 1.0), (1.33, 1.5), (3.5, 1.0), (1.0, 3.5), (1.5, 1.33)):
        for ck in c:
            r, ct = fresnel_crossing(ck, n1, n2)
            num, den, ct2 = fresnel_fraction(ck, n1 / n2)
            assert den > 0.0
            if ct < 0.0:
                assert (num, den, ct2) == (1.0, 1.0, -1.0)
                continue
            assert ct2 == pytest.approx(ct, rel=1e-15, abs=1e-15)
            assert num / den == pytest.approx(r, rel=1e-13, abs=1e-15)


def test_wrapper_shapes_and_types():
    assert isinstance(reflectance(0.5, 1.0, 1.5), float)
    assert isinstance(transmittance(0.5, 1.0, 1.5), float)
    assert isinstance(refracted_cosine(0.5, 1.0, 1.5), float)
    assert all(isinstance(x, float) for x in reflectance_sp(0.5, 1.0, 1.5))
    assert isinstance(conductor_reflectance(0.5, 1.0, 1.5 + 1j), float)
    c = np.linspace(0.0, 1.0, 7)[:, None]
    n2 = np.array([1.0, 1.5, 3.5])[None, :]
    assert reflectance(c, 1.0, n2).shape == (7, 3)
    assert reflectance_sp(c, 1.0, n2)[1].shape == (7, 3)
    assert conductor_reflectance(c, 1.0, n2 + 1j).shape == (7, 3)
    np.testing.assert_array_equal(reflectance(c, 1.0, n2)[:, 1], reflectance(c[:, 0], 1.0, 1.5))


# --- validation --------------------------------------------------------------------------

BAD_COS = [-1e-12, -0.5, 1.0 + 1e-12, 2.0, math.nan]
BAD_N = [0.0, -1.5, math.inf, math.nan]
# not numbers: each raised a numba TypingError in the scalar functions, or was read as a
# number (a str, a bool) or compared with one (TypeError) in the others
NOT_NUMBERS = ["0.5", None, [0.5], True, 0.5j, np.array([0.5])]
SCALAR_FUNCS = [refracted_cos, fresnel_crossing, fresnel_sp, fresnel_reflectance]


@pytest.mark.parametrize("func", [reflectance, reflectance_sp, transmittance, refracted_cosine])
@pytest.mark.parametrize("cos_i", BAD_COS)
def test_invalid_cos_raises(func, cos_i):
    with pytest.raises(ValueError, match=r"cos_i = .* outside allowed range \[0, 1\]"):
        func(cos_i, 1.0, 1.5)
    with pytest.raises(ValueError, match=r"cos_i = .* outside allowed range \[0, 1\]"):
        func(np.array([0.5, cos_i]), 1.0, 1.5)


@pytest.mark.parametrize("func", [reflectance, reflectance_sp, transmittance, refracted_cosine])
@pytest.mark.parametrize("n", BAD_N)
def test_invalid_index_raises(func, n):
    with pytest.raises(ValueError, match=r"n1 = .* outside allowed range \(0, inf\)"):
        func(0.5, n, 1.5)
    with pytest.raises(ValueError, match=r"n2 = .* outside allowed range \(0, inf\)"):
        func(0.5, 1.0, np.array([1.5, n]))


@pytest.mark.parametrize("func", [reflectance, reflectance_sp, transmittance, refracted_cosine])
def test_array_functions_refuse_what_is_not_numbers(func):
    """A str ("0.5") or a bool was read as a number, silently."""
    for bad in ("0.5", None, ["a"], np.array([True]), [0.5, 1j]):
        with pytest.raises(ValueError, match=r"cos_i must be an array of numbers in allowed"):
            func(bad, 1.0, 1.5)
        with pytest.raises(ValueError, match=r"n2 must be an array of numbers in allowed"):
            func(0.5, 1.0, bad)


@pytest.mark.parametrize("func", SCALAR_FUNCS)
def test_scalar_functions_check_their_arguments(func):
    """cos_i = 2 or n1 = -1 gave numbers (a reflectance of 280), NaN gave NaN, and a str
    or a list a numba TypingError; valid numbers of any real type still work."""
    for bad in BAD_COS:
        with pytest.raises(ValueError, match=r"cos_i = .* outside allowed range \[0, 1\]"):
            func(bad, 1.0, 1.5)
    for bad in BAD_N:
        with pytest.raises(ValueError, match=r"n1 = .* outside allowed range \(0, inf\)"):
            func(0.5, bad, 1.5)
        with pytest.raises(ValueError, match=r"n2 = .* outside allowed range \(0, inf\)"):
            func(0.5, 1.5, bad)
    for bad in NOT_NUMBERS:
        with pytest.raises(ValueError, match=r"cos_i must be a number in allowed range \[0, 1\]"):
            func(bad, 1.0, 1.5)
        with pytest.raises(ValueError, match=r"n1 must be a number in allowed range \(0, inf\)"):
            func(0.5, bad, 1.5)
    assert func(np.float32(0.5), 1, np.float64(1.5)) == func(0.5, 1.0, 1.5)


def test_fraction_checks_its_arguments():
    for bad in BAD_COS:
        with pytest.raises(ValueError, match=r"cos_i = .* outside allowed range \[0, 1\]"):
            fresnel_fraction(bad, 1.5)
    for bad in BAD_N:
        with pytest.raises(ValueError, match=r"eta = .* outside allowed range \(0, inf\)"):
            fresnel_fraction(0.5, bad)
    for bad in NOT_NUMBERS:
        with pytest.raises(ValueError, match=r"eta must be a number in allowed range"):
            fresnel_fraction(0.5, bad)


def test_scalar_functions_run_their_compiled_twins():
    """The public scalar functions are checks in front of the compiled functions the walk
    and sss.analytic call: the same numbers."""
    from sss import fresnel

    rng = np.random.default_rng(3)
    for c, n1, n2 in rng.uniform((0.0, 0.5, 0.5), (1.0, 3.0, 3.0), size=(50, 3)):
        for name in ("refracted_cos", "fresnel_crossing", "fresnel_sp", "fresnel_reflectance"):
            assert getattr(fresnel, name)(c, n1, n2) == getattr(fresnel, "_" + name)(c, n1, n2)
        assert fresnel_fraction(c, n1 / n2) == fresnel._fresnel_fraction(c, n1 / n2)


@pytest.mark.parametrize("n", BAD_N)
def test_critical_angle_invalid_index_raises(n):
    with pytest.raises(ValueError, match=r"n1 = .* outside allowed range \(0, inf\)"):
        critical_angle(n, 1.0)
    with pytest.raises(ValueError, match=r"n2 = .* outside allowed range \(0, inf\)"):
        critical_angle(1.5, n)


def test_critical_angle_refuses_what_is_not_a_number():
    """A str or a list raised a bare TypeError of a comparison, an array a TypeError or an
    ambiguous truth value, True was index 1 and 10**400 an OverflowError."""
    for bad in NOT_NUMBERS + [np.array([1.5, 2.0])]:
        with pytest.raises(ValueError, match=r"n1 must be a number in allowed range \(0, inf\)"):
            critical_angle(bad, 1.0)
        with pytest.raises(ValueError, match=r"n2 must be a number in allowed range \(0, inf\)"):
            critical_angle(1.5, bad)
    with pytest.raises(ValueError, match=r"n1 = about 1e\+400 outside allowed range"):
        critical_angle(10**400, 1.0)
    assert critical_angle(np.float32(1.5), 1) == critical_angle(1.5, 1.0)


@pytest.mark.parametrize("cos_i", BAD_COS)
def test_conductor_invalid_cos_raises(cos_i):
    with pytest.raises(ValueError, match=r"cos_i = .* outside allowed range \[0, 1\]"):
        conductor_reflectance(cos_i, 1.0, 0.2 + 3j)


@pytest.mark.parametrize("n1", BAD_N)
def test_conductor_invalid_n1_raises(n1):
    with pytest.raises(ValueError, match=r"n1 = .* outside allowed range \(0, inf\)"):
        conductor_reflectance(0.5, n1, 0.2 + 3j)


@pytest.mark.parametrize("n2", [0.0 + 3j, -0.2 + 3j, 0.2 - 3j, complex(math.inf, 1), math.nan])
def test_conductor_invalid_n2_raises(n2):
    with pytest.raises(ValueError, match=r"n2 = n \+ i k must have n in \(0, inf\)"):
        conductor_reflectance(0.5, 1.0, n2)


def test_conductor_refuses_what_is_not_numbers():
    """cos_i = "0.5" and n2 = "1+1j" were read as numbers and True as n1 = 1; n1 = "a" or
    [1.0] raised a bare TypeError of a comparison."""
    for bad in ("0.5", None, ["a"], True):
        with pytest.raises(ValueError, match=r"cos_i must be an array of numbers in allowed"):
            conductor_reflectance(bad, 1.0, 0.2 + 3j)
    for bad in NOT_NUMBERS:
        with pytest.raises(ValueError, match=r"n1 must be a number in allowed range \(0, inf\)"):
            conductor_reflectance(0.5, bad, 0.2 + 3j)
    for bad in ("1+1j", None, True, ["a"]):
        with pytest.raises(ValueError, match=r"n2 = n \+ i k must be a number or an array"):
            conductor_reflectance(0.5, 1.0, bad)


def test_seed_formula_checks_its_arguments():
    """A negative mu or an angle past pi/2 gave numbers, a str mu a numpy TypeError."""
    with pytest.raises(ValueError, match=r"theta_i = 2.0 outside allowed range \[0, pi/2\]"):
        seed_fresnel(np.array([0.5, 2.0]), 1.5)
    for bad in (0.0, -1.5, math.inf, math.nan):
        with pytest.raises(ValueError, match=r"mu = .* outside allowed range \(0, inf\)"):
            seed_fresnel(0.5, bad)
    with pytest.raises(ValueError, match=r"mu must be an array of numbers in allowed range"):
        seed_fresnel(0.5, "1.5")


# --- the float range ----------------------------------------------------------------------

HUGE_RATIOS = [1e155, 1e160, 1e200, 1e300, 1.7e308]


@pytest.mark.parametrize("ratio", HUGE_RATIOS)
def test_normal_incidence_beyond_squared_ratio_overflow(ratio):
    """Past a ratio of about 1e154 its square overflows, and at normal incidence
    ``inf * (1 - cos_i^2) = inf * 0`` was NaN: every function gave NaN there. The limit is
    straight transmission and ``F = ((n1 - n2)/(n1 + n2))^2`` (1 to double precision)."""
    for n1, n2 in ((ratio, 1.0), (1.0, ratio), (1.0, 1.0 / ratio), (1e-300 * ratio, 1e-300)):
        limit = ((n1 - n2) / (n1 + n2)) ** 2
        assert refracted_cos(1.0, n1, n2) == 1.0
        assert refracted_cosine(np.array([1.0]), n1, n2)[0] == 1.0
        assert fresnel_reflectance(1.0, n1, n2) == limit
        assert reflectance(1.0, n1, n2) == limit
        assert fresnel_sp(1.0, n1, n2) == (limit, limit)
        assert reflectance_sp(1.0, n1, n2) == (limit, limit)
        assert fresnel_crossing(1.0, n1, n2) == (limit, 1.0)
        assert transmittance(1.0, n1, n2) == 1.0 - limit
        # off normal incidence: total internal reflection one way, transmission the other
        assert reflectance(0.5, n1, n2) == 1.0 and np.isfinite(refracted_cos(0.5, n1, n2))


@pytest.mark.parametrize("eta", [1e78, 1e100, 1e155, 1e300])
def test_fraction_beyond_fourth_power_overflow(eta):
    """The fraction's squares B^2 D^2 ~ eta^4 overflow past eta ~ 1e77: inf / inf at
    normal incidence (NaN past 1e154); it falls back to the amplitude form there."""
    num, den, ct = fresnel_fraction(1.0, eta)
    r, ct2 = fresnel_crossing(1.0, eta, 1.0)
    assert (num / den, ct) == (r, ct2) == (((eta - 1.0) / (eta + 1.0)) ** 2, 1.0)
    assert 0.0 < den < math.inf
    assert fresnel_fraction(1.0, 1.0 / eta)[0] / fresnel_fraction(1.0, 1.0 / eta)[1] == r


def test_fraction_where_its_squares_underflow():
    """Matched indices at grazing incidence: the squares underflow to den = 0, which the
    fraction took for the grazing limit F = 1 of an interface; there is none (F = 0, as
    fresnel_crossing says). Tiny ratios and cosines keep the same F as the amplitudes."""
    for c, eta in ((0.0, 1.0), (1e-200, 1.0), (1e-100, 1.0), (1e-170, 1e-300), (0.0, 1e-200)):
        num, den, ct = fresnel_fraction(c, eta)
        r, ct2 = fresnel_crossing(c, eta, 1.0)
        assert den > 0.0 and num / den == r and ct == ct2


def test_huge_indices_keep_their_ratio():
    """Indices near the float maximum made n1 c_1 + n2 c_2 overflow: F = 0 for 1e308 and
    1.7e308 (it is 0.067); only the ratio matters."""
    for c in (1.0, 0.5, 1e-3):
        for n1, n2 in ((1e308, 1.7e308), (1.7e308, 1e308)):
            expect = fresnel_sp(c, 0.25 * n1, 0.25 * n2)  # exact scaling, in range
            assert fresnel_sp(c, n1, n2) == expect
            assert reflectance(c, n1, n2) == reflectance(c, 0.25 * n1, 0.25 * n2)
            np.testing.assert_allclose(expect, fresnel_sp(c, 1.0, n2 / n1), rtol=1e-13)
        assert fresnel_sp(c, 1.7e308, 5e-324) == (1.0, 1.0)  # n2 / n1 underflows to 0


def test_conductor_beyond_the_float_range():
    """(n1 / n2)^2 overflowed for ratios past 1e154 (NaN at every angle), n2 / n1 past the
    float range too; the limits are a perfect mirror. Matched real indices are no
    interface (0; it gave NaN at grazing incidence and ~1 near it)."""
    c = np.array([0.0, 1e-9, 0.3, 0.5, 1.0 - 1e-16, 1.0])
    with np.errstate(over="raise", divide="raise", invalid="raise"):  # none leaks out
        for n1, n2 in ((1.0, 1e-200 + 0j), (1.0, 1e-200 + 1e-200j), (1e300, 1e-300 + 0j)):
            np.testing.assert_array_equal(conductor_reflectance(c, n1, n2), 1.0)
        for n1, n2 in ((1e-300, 1e300 + 1j), (1e-10, 1e300 + 1e300j), (1.0, 1e300 + 0j)):
            np.testing.assert_allclose(conductor_reflectance(c, n1, n2), 1.0, rtol=1e-15)
        for n in (1.0, 1.5):
            np.testing.assert_array_equal(conductor_reflectance(c, n, complex(n, 0.0)), 0.0)
        np.testing.assert_allclose(
            conductor_reflectance(c, 1e300, 1.5e300 + 2e300j),
            conductor_reflectance(c, 1.0, 1.5 + 2j),
            rtol=1e-15,
        )
