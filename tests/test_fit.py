"""Tests of sss.fit: parameter recovery, a Monte Carlo table, JSON, plot, checks, seeds."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from scipy.stats import chi2 as chi2_dist

from sss.analytic import bin_average
from sss.engine import simulate
from sss.fit import JSON_FORMAT, FitResult, _BinAverager, fit_model, plot_fit
from sss.models import MODELS
from sss.result import Result
from sss.stack import Layer, Stack

CT_TRUE = {"m": 0.3, "n_ior": 1.5, "s": 0.4, "albedo": 0.6}


def make_result(theta_i, n_theta_o, n_phi, brdf=None, stderr=None) -> Result:
    """A Result with the given table (zeros elsewhere) on uniform bins."""
    theta_i = np.asarray(theta_i, dtype=np.float64)
    t, o, p = theta_i.size, n_theta_o, n_phi
    zeros = np.zeros((t, o, p))
    stack = Stack([Layer(optical_depth=math.inf, albedo=0.9)])
    return Result(
        stack=stack,
        theta_i=theta_i,
        theta_o_edges=np.linspace(0.0, 90.0, o + 1),
        phi_edges=np.linspace(0.0, 180.0, p + 1),
        brdf=zeros.copy() if brdf is None else np.asarray(brdf, dtype=np.float64),
        brdf_stderr=zeros.copy() if stderr is None else np.asarray(stderr, dtype=np.float64),
        brdf_order=np.zeros((1, t, o, p)),
        brdf_single_direct=zeros.copy(),
        brdf_single_direct_stderr=zeros.copy(),
        btdf=zeros.copy(),
        btdf_stderr=zeros.copy(),
        btdf_order=np.zeros((1, t, o, p)),
        btdf_single_direct=zeros.copy(),
        btdf_single_direct_stderr=zeros.copy(),
        R_specular=np.zeros(t),
        R_direct=np.zeros(t),
        R_direct_stderr=np.zeros(t),
        R_diffuse=np.zeros(t),
        R_diffuse_stderr=np.zeros(t),
        T_direct=np.zeros(t),
        T_direct_stderr=np.zeros(t),
        T_diffuse=np.zeros(t),
        T_diffuse_stderr=np.zeros(t),
        absorbed=np.zeros((t, 1)),
        absorbed_stderr=np.zeros((t, 1)),
        ledger={"closure": np.zeros(t)},
        photons=0,
        interactions=np.zeros(t, dtype=np.int64),
        seed=0,
        wall_time=0.0,
        rng="none",
        chunk_size=1,
        max_interactions=1,
        method="synthetic",
    )


def synthetic(model, params, theta_i, n_theta_o, n_phi, rel, floor, seed) -> Result:
    """Fine-quadrature bin averages of a model plus Gaussian noise of a known stderr."""
    template = make_result(theta_i, n_theta_o, n_phi)
    func = MODELS[model].func
    exact = bin_average(
        lambda ti, to, ph: func(ti, to, ph, **params),
        template.theta_i,
        template.theta_o_edges,
        template.phi_edges,
        n_quad=16,
    )
    stderr = rel * exact + floor
    noisy = exact + stderr * np.random.default_rng(seed).standard_normal(exact.shape)
    return dataclasses.replace(template, brdf=noisy, brdf_stderr=stderr)


def assert_consistent_chi2(fit: FitResult) -> None:
    """Two-sided chi-square test at 1e-3: chi2/dof is consistent with 1."""
    assert chi2_dist.sf(fit.chi2, fit.dof) > 1e-3, (fit.chi2, fit.dof)
    assert chi2_dist.cdf(fit.chi2, fit.dof) > 1e-3, (fit.chi2, fit.dof)


@pytest.fixture(scope="module")
def ct_table() -> Result:
    return synthetic("cook-torrance", CT_TRUE, [0.0, 30.0, 60.0], 12, 12, 0.02, 2e-3, seed=11)


@pytest.fixture(scope="module")
def ct_fit(ct_table) -> FitResult:
    with pytest.warns(UserWarning, match="autocorrelation times"):
        # The noise is known exactly: no variance floor, so chi2/dof must be consistent with 1.
        return fit_model(
            ct_table, "cook-torrance", n_walkers=16, n_steps=400, seed=3, min_stderr_fraction=0.0
        )


@pytest.fixture(scope="module")
def mc_table() -> Result:
    """Semi-infinite, index-matched, isotropic, albedo 0.9: all orders, close to diffuse."""
    stack = Stack([Layer(optical_depth=math.inf, albedo=0.9, g=0.0, n=1.0)])
    return simulate(stack, [0.0, 45.0], 20_000, seed=5, theta_o_bins=9, phi_bins=6)


# --------------------------------------------------------------------------------------
# (1) recovery of known parameters
# --------------------------------------------------------------------------------------


def test_fast_bin_average_matches_analytic_bin_average():
    table = make_result([0.0, 35.0, 70.0], 7, 5)
    cases = {
        "lambert": {"albedo": 0.3},
        "phong": {"k_d": 0.4, "k_s": 0.2, "n": 12.0},
        "blinn-phong": {"k_d": 0.4, "k_s": 0.2, "n": 30.0},
        "cook-torrance": CT_TRUE,
    }
    for n_quad in (1, 4):
        av = _BinAverager(table.theta_i, table.theta_o_edges, table.phi_edges, n_quad)
        for name, params in cases.items():
            func = MODELS[name].func
            ref = bin_average(
                lambda ti, to, ph, f=func, p=params: f(ti, to, ph, **p),
                table.theta_i,
                table.theta_o_edges,
                table.phi_edges,
                n_quad,
            )
            np.testing.assert_allclose(av(func, params), ref, rtol=1e-12, atol=0.0)


def test_recovers_cook_torrance(ct_fit):
    fit = ct_fit
    assert fit.method == "least-squares+emcee"
    for name, true in CT_TRUE.items():
        lo, mid, hi = fit.percentiles[name]
        sigma = 0.5 * (hi - lo)
        assert sigma > 0.0
        assert abs(mid - true) < 3.0 * sigma, (name, fit.percentiles[name], true)
        assert abs(fit.params[name] - true) < 3.0 * sigma, (name, fit.params[name], true)
        assert fit.stderr[name] == pytest.approx(sigma)
    assert_consistent_chi2(fit)
    assert fit.dof == fit.n_data - 4 == 3 * 12 * 12 - 4
    assert 0.1 < fit.acceptance_fraction < 0.9
    assert set(fit.autocorr_time) == set(CT_TRUE)
    tau = max(fit.autocorr_time.values())
    assert (400 < 50 * tau) == any("autocorrelation times" in w for w in fit.warnings)
    assert fit.samples.shape[1] == 4 and fit.samples.shape[0] > 100
    assert 0 <= fit.burn_in <= 200 and fit.thin >= 1


def test_recovers_lambert_without_mcmc():
    table = synthetic("lambert", {"albedo": 0.6}, [0.0, 50.0], 9, 6, 0.03, 1e-3, seed=2)
    fit = fit_model(table, "lambert", mcmc=False, min_stderr_fraction=0.0)
    assert fit.method == "least-squares"
    assert fit.acceptance_fraction is None and fit.autocorr_time is None
    sigma = fit.stderr["albedo"]
    assert abs(fit.params["albedo"] - 0.6) < 3.0 * sigma
    lo, mid, hi = fit.percentiles["albedo"]
    assert (lo, mid, hi) == pytest.approx((mid - sigma, fit.params["albedo"], mid + sigma))
    assert_consistent_chi2(fit)
    # The floor: sigma^2 = stderr^2 + (f * value)^2 (residuals shrink as it grows).
    loose = fit_model(table, "lambert", mcmc=False, min_stderr_fraction=0.5)
    assert loose.chi2 < fit.chi2 and loose.min_stderr_fraction == 0.5


# --------------------------------------------------------------------------------------
# (2) a Monte Carlo table
# --------------------------------------------------------------------------------------


def test_monte_carlo_table_with_lambert(mc_table):
    fit = fit_model(mc_table, "lambert", mcmc=False)
    albedo = fit.params["albedo"]
    assert math.isfinite(albedo) and 0.0 < albedo < 1.0
    assert fit.residual_table.shape == mc_table.brdf.shape
    assert fit.model_table.shape == mc_table.brdf.shape
    has_data = np.isfinite(mc_table.brdf_stderr) & (mc_table.brdf_stderr > 0.0)
    np.testing.assert_array_equal(np.isfinite(fit.residual_table), has_data)
    np.testing.assert_allclose(fit.model_table, albedo / np.pi, rtol=1e-12)
    assert fit.chi2 == pytest.approx(np.nansum(fit.residual_table**2))
    assert fit.source == {
        "file": None,
        "case": None,
        "theta_i": [0.0, 45.0],
        "theta_i_index": [0, 1],
    }

    # One incident angle and a few bins without a standard error: NaN there.
    err = mc_table.brdf_stderr.copy()
    err[1, 0, :] = 0.0
    holes = dataclasses.replace(mc_table, brdf_stderr=err)
    one = fit_model(holes, "lambert", mcmc=False, theta_i_index=1)
    assert one.source["theta_i"] == [45.0] and one.source["theta_i_index"] == [1]
    assert np.all(np.isnan(one.residual_table[0]))
    assert np.all(np.isnan(one.residual_table[1, 0]))
    assert np.all(np.isfinite(one.residual_table[1, 1:]))
    assert np.all(np.isfinite(one.model_table))
    assert one.n_data == 8 * 6


def test_fit_from_results_file(mc_table, tmp_path):
    from sss.io import ResultWriter, load

    path = tmp_path / "mc.h5"
    with ResultWriter(path, "seed = 5\n[[layers]]\noptical_depth = inf\n", 1) as writer:
        writer.commit(0, mc_table)
    direct = fit_model(mc_table, "lambert", mcmc=False)
    for table in (path, str(path), load(path)):
        fit = fit_model(table, "lambert", mcmc=False, case=0)
        assert fit.params == direct.params
        assert fit.source["file"] == str(path) and fit.source["case"] == 0
    with pytest.raises(ValueError, match="case"):
        fit_model(path, "lambert", mcmc=False, case=1)


# --------------------------------------------------------------------------------------
# (3) JSON, (4) plot
# --------------------------------------------------------------------------------------


def test_json_round_trip(ct_fit, tmp_path):
    doc = json.loads(ct_fit.to_json())
    for key in (
        "format",
        "format_version",
        "model",
        "model_function",
        "model_description",
        "model_kwargs",
        "parameter_order",
        "parameters",
        "fit",
        "conventions",
        "source",
    ):
        assert key in doc, key
    assert doc["format"] == JSON_FORMAT and doc["model"] == "cook-torrance"
    assert doc["parameter_order"] == ["m", "n_ior", "s", "albedo"]
    for name in CT_TRUE:
        entry = doc["parameters"][name]
        assert entry["value"] == ct_fit.params[name]
        assert entry["stderr"] == ct_fit.stderr[name]
        assert [entry["percentiles"][k] for k in ("16", "50", "84")] == list(
            ct_fit.percentiles[name]
        )
        assert entry["units"] == "1" and len(entry["bounds"]) == 2
        assert entry["meaning"]
    assert "Roughness" in doc["parameters"]["m"]["meaning"]
    fit = doc["fit"]
    assert fit["chi2"] == ct_fit.chi2 and fit["dof"] == ct_fit.dof
    assert fit["chi2_per_dof"] == pytest.approx(ct_fit.chi2 / ct_fit.dof)
    assert fit["min_stderr_fraction"] == 0.0 and "stderr" in fit["variance"]
    assert fit["mcmc"]["n_walkers"] == 16 and fit["mcmc"]["n_steps"] == 400
    assert fit["warnings"] == ct_fit.warnings
    conv = doc["conventions"]
    assert conv["angles"] == "degrees" and conv["brdf_units"] == "1/sr"
    assert "light" in conv["phi"] and "mirror" in conv["phi"]
    assert doc["source"]["theta_i"] == [0.0, 30.0, 60.0]

    out = ct_fit.save_json(tmp_path / "sub" / "fit.json")
    assert json.loads(out.read_text(encoding="utf-8")) == doc


def test_json_units_of_classic_phong():
    table = synthetic(
        "phong", {"k_d": 0.5, "k_s": 0.05, "n": 20.0}, [20.0, 50.0], 9, 6, 0.03, 1e-3, seed=4
    )
    doc = json.loads(fit_model(table, "phong", mcmc=False, n_restarts=1).to_json())
    assert doc["parameters"]["k_s"]["units"] == "1/sr"
    assert doc["parameters"]["n"]["units"] == "1"
    assert doc["fit"]["mcmc"] is None and doc["fit"]["method"] == "least-squares"


def test_plot_written(ct_fit, ct_table, tmp_path):
    out = plot_fit(ct_fit, ct_table, tmp_path / "plots" / "fit.png")
    assert out.is_file() and out.stat().st_size > 10_000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="shape"):
        plot_fit(ct_fit, make_result([0.0], 4, 3), tmp_path / "bad.png")


# --------------------------------------------------------------------------------------
# (5) validation
# --------------------------------------------------------------------------------------


def test_validation_errors(mc_table):
    with pytest.raises(ValueError, match="lambert") as info:
        fit_model(mc_table, "oren-nayar")
    for name in MODELS:
        assert name in str(info.value)
    empty = make_result([0.0, 30.0], 4, 3, brdf=np.ones((2, 4, 3)))
    with pytest.raises(ValueError, match="no usable bins"):
        fit_model(empty, "lambert")
    nan = dataclasses.replace(mc_table, brdf=np.full(mc_table.brdf.shape, np.nan))
    with pytest.raises(ValueError, match="no usable bins"):
        fit_model(nan, "lambert")
    bad = [
        ({"n_walkers": 7}, r"^n_walkers = 7 outside allowed range >= 8$"),
        ({"n_walkers": 2.5}, r"^n_walkers must be an integer in allowed range >= 8, got 2\.5$"),
        ({"n_steps": 0}, r"^n_steps = 0 outside allowed range >= 1$"),
        ({"seed": -1}, "seed"),
        ({"n_quad": 0}, "n_quad"),
        ({"n_restarts": -1}, "n_restarts"),
        ({"min_stderr_fraction": -0.1}, r"min_stderr_fraction .* \[0, inf\)"),
        ({"min_stderr_fraction": float("nan")}, "min_stderr_fraction"),
        ({"theta_i_index": 5}, r"theta_i_index = 5 outside allowed range \[-\d+, \d+\]"),
        ({"theta_i_index": []}, "theta_i_index"),
        ({"mcmc": "yes"}, "mcmc"),
        ({"model_kwargs": {"m": 0.1}}, "model_kwargs"),
        ({"model_kwargs": {"bogus": 1}}, "model_kwargs"),
        # a chain no machine holds: refused before emcee allocates it (was numpy's
        # "Maximum allowed dimension exceeded", naming neither argument)
        ({"n_steps": 10**30}, r"n_walkers x n_steps = 32 x 10{30}: .* \(allowed: n_walk"),
        ({"n_walkers": 1e300}, r"n_walkers x n_steps = 1\d{300} x 2000: the chain"),
    ]
    for kwargs, match in bad:
        with pytest.raises(ValueError, match=match):
            fit_model(mc_table, "cook-torrance", **kwargs)
    with pytest.raises(ValueError, match="table must be"):
        fit_model(42, "lambert")
    tiny = make_result([0.0], 1, 1, brdf=np.ones((1, 1, 1)), stderr=np.ones((1, 1, 1)))
    with pytest.raises(ValueError, match="at least 2"):
        fit_model(tiny, "lambert")


def test_tiny_and_huge_standard_errors_keep_their_weight(mc_table, tmp_path):
    # brdf_stderr^2 used to underflow to 0 (sigma = 0: an infinite weight, chi2 = inf and a
    # wrong optimum) or (floor f)^2 to overflow (sigma = inf: the bin silently dropped)
    err = mc_table.brdf_stderr.copy()
    ok = np.flatnonzero((err > 0).ravel())
    err.flat[ok[0]] = 1e-170
    tiny = dataclasses.replace(mc_table, brdf_stderr=err)
    with pytest.raises(ValueError, match=r"sigma = 1e-170 1/sr .*allowed: sigma >= 1\.49e-154"):
        fit_model(tiny, "lambert", mcmc=False, min_stderr_fraction=0.0)
    brdf = mc_table.brdf.copy()
    brdf.flat[ok[0]] = 1e300  # sigma = floor * f = 1e298: residual 1 / floor = 100 sigma
    huge = dataclasses.replace(mc_table, brdf=brdf)
    fit = fit_model(huge, "lambert", mcmc=False, min_stderr_fraction=0.01)
    assert fit.residual_table.flat[ok[0]] == pytest.approx(100.0, rel=1e-9)
    assert fit.chi2 == pytest.approx(np.nansum(fit.residual_table**2), rel=1e-12)
    with pytest.raises(ValueError, match="min_stderr_fraction"):
        fit_model(mc_table, "lambert", mcmc=False, min_stderr_fraction=True)
    (tmp_path / "not.h5").write_text("not HDF5")
    for path in (tmp_path / "missing.h5", tmp_path / "not.h5"):
        with pytest.raises(ValueError, match=r"cannot read as an sss HDF5 results file"):
            fit_model(path, "lambert", mcmc=False)


# --------------------------------------------------------------------------------------
# (6) reproducibility
# --------------------------------------------------------------------------------------


@pytest.mark.filterwarnings("ignore:fit_model.*autocorrelation times:UserWarning")
def test_same_seed_same_chain(mc_table):
    def summary(seed):
        fit = fit_model(mc_table, "lambert", n_walkers=8, n_steps=300, seed=seed)
        return fit.percentiles, fit.acceptance_fraction, fit.autocorr_time, fit.samples

    a, b, c = summary(7), summary(7), summary(8)
    assert a[:3] == b[:3]
    np.testing.assert_array_equal(a[3], b[3])
    assert a[0] != c[0]
