"""Tests of sss.infer: recovery of known layer parameters, non-identifiability, I/O, errors.

Every scene's data are an independent Monte Carlo table (``simulate`` with its own seed, at
parameters off the surrogate's grid nodes), never drawn from the surrogate. Surrogates are
built with ``make_surrogate`` (the sweep config run through ``sss.cli``) on small tables
(6 x 4 bins) with more photons than the data (see ``sss.infer.SURROGATE_NOISE_RATIO``).
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from types import SimpleNamespace

import emcee
import h5py
import numpy as np
import pytest

from sss import infer as inf
from sss.config import ConfigError, parse_config
from sss.engine import simulate
from sss.io import load
from sss.stack import Layer, Stack

# short chains warn that they are shorter than 50 autocorrelation times
pytestmark = pytest.mark.filterwarnings("ignore:infer. the chain:UserWarning")

O_BINS, P_BINS = 6, 4

ALBEDO_PRIOR = """\
[simulation]
theta_i = [0.0, 45.0]
theta_o_bins = 6
phi_bins = 4
photons = 100000

[[layer]]
optical_depth = "inf"
g = 0.5
n = 1.4

[infer]
model = "surrogate"
surrogate = "sur.h5"
unknowns = { "layer.0.albedo" = { prior = "uniform", low = 0.5, high = 0.99 } }
"""

SLAB_PRIOR = """\
[simulation]
theta_i = [0.0, 45.0]
theta_o_bins = 6
phi_bins = 4
photons = 800000

[[layer]]
optical_depth = 1.0
n = 1.0

[infer]
model = "surrogate"
surrogate = "sur.h5"

[infer.unknowns]
"layer.0.albedo" = { prior = "uniform", low = 0.5, high = 0.95 }
"layer.0.g" = { prior = "uniform", low = 0.0, high = 0.8 }
"""

THIN_PRIOR = """\
[simulation]
theta_i = [0.0]
theta_o_bins = 6
phi_bins = 4
tolerance = 0.03

[[layer]]
albedo = 0.1
g = 0.0
n = 1.0

[infer]
unknowns = { "layer.0.optical_depth" = { prior = "loguniform", low = 0.01, high = 0.1 } }
"""

THICK_PRIOR = """\
[simulation]
theta_i = [0.0]
theta_o_bins = 6
phi_bins = 4
photons = 60000

[[layer]]
optical_depth = 1000.0
albedo = 1.0
n = 1.4

[infer]
model = "surrogate"
surrogate = "sur.h5"
unknowns = { "layer.0.g" = { prior = "uniform", low = 0.0, high = 0.9 } }
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def covers(result: inf.InferenceResult, name: str, truth: float, level: float = 0.95) -> bool:
    lo, hi = result.interval(name, level)
    return lo <= truth <= hi


# ---------------------------------------------------------------------------------------------
# scenes (module scope: each surrogate is built once)


@pytest.fixture(scope="module")
def albedo(tmp_path_factory):
    """Semi-infinite medium, g = 0.5, n = 1.4: albedo unknown; truth 0.9 between nodes."""
    d = tmp_path_factory.mktemp("albedo")
    prior = write(d / "prior.toml", ALBEDO_PRIOR)
    sur = inf.make_surrogate(prior, d / "sur.h5", 5)
    stack = Stack([Layer(optical_depth=math.inf, albedo=0.9, g=0.5, n=1.4)])
    data = simulate(stack, [0.0, 45.0], 5000, 12345, O_BINS, P_BINS)
    result = inf.infer(data, prior, n_walkers=16, n_steps=800, seed=1, out=d / "chain.h5")
    return SimpleNamespace(dir=d, prior=prior, sur=sur, data=data, truth=0.9, result=result)


@pytest.fixture(scope="module")
def slab(tmp_path_factory):
    """Slab tau = 1, n = 1 in air: albedo and g unknown; truth (0.8, 0.35) off the nodes."""
    d = tmp_path_factory.mktemp("slab")
    prior = write(d / "prior.toml", SLAB_PRIOR)
    inf.make_surrogate(prior, d / "sur.h5", {"layer.0.albedo": 5, "layer.0.g": 5})
    stack = Stack([Layer(optical_depth=1.0, albedo=0.8, g=0.35, n=1.0)])
    data = simulate(stack, [0.0, 45.0], 40000, 12345, O_BINS, P_BINS)
    result = inf.infer(data, prior, n_walkers=32, n_steps=1000, seed=2)
    return SimpleNamespace(dir=d, prior=prior, result=result)


# ---------------------------------------------------------------------------------------------
# surrogate construction and interpolation


def test_build_surrogate_config_spans_the_prior(tmp_path):
    prior = write(tmp_path / "prior.toml", SLAB_PRIOR)
    text = inf.build_surrogate_config(prior, {"layer.0.albedo": 5, "layer.0.g": 3})
    plan = parse_config(text, source=tmp_path / "sweep.toml")
    assert plan.sweep_mode == "grid"
    assert plan.sweep_axes == (("layer.0.albedo",), ("layer.0.g",))
    assert plan.sweep_shape == (5, 3)
    albedos = sorted({c.params["layer.0.albedo"] for c in plan.cases})
    gs = sorted({c.params["layer.0.g"] for c in plan.cases})
    assert albedos[0] == 0.5 and albedos[-1] == 0.95
    np.testing.assert_allclose(np.diff(-np.log1p(-np.array(albedos))), math.log(10) / 4)
    np.testing.assert_allclose(gs, [0.0, 0.4, 0.8])
    assert plan.simulation.theta_o_bins == O_BINS and plan.simulation.phi_bins == P_BINS
    # a loguniform unknown gets a geometric grid; too few points are refused
    u = inf.Unknown("layer.0.optical_depth", "loguniform", 0.1, 100.0)
    np.testing.assert_allclose(inf.grid_nodes(u, 4), [0.1, 1.0, 10.0, 100.0])
    with pytest.raises(ValueError, match=">= 3"):
        inf.grid_nodes(u, 2)


def _synthetic_surrogate(func, nodes):
    unknown = inf.Unknown("layer.0.albedo", "uniform", float(nodes[0]), float(nodes[-1]))
    u = -np.log1p(-nodes)
    table = np.stack([func(u), 2.0 * func(u)], axis=-1).reshape(nodes.size, 1, 1, 2)
    return inf.Surrogate(
        Path("synthetic.h5"), [unknown], [nodes], table, np.zeros_like(table),
        np.array([0.0]), np.array([0.0, 90.0]), np.array([0.0, 90.0, 180.0]),
    )  # fmt: skip


def test_surrogate_interpolation_and_its_error_term():
    """Exact for quadratics in the axis coordinate; the error term bounds a cubic's error."""
    nodes = 1.0 - 0.5 * 0.02 ** np.linspace(0.0, 1.0, 6)
    x = np.linspace(nodes[0], nodes[-1], 37)[:, None]
    u = -np.log1p(-x[:, 0])

    def quad(v):
        return 0.3 - 0.2 * v + 0.05 * v**2

    sur = _synthetic_surrogate(quad, nodes)
    mean, var, err = sur.predictor(np.arange(2))(x)
    np.testing.assert_allclose(mean[:, 0], quad(u), rtol=0, atol=1e-12)
    np.testing.assert_allclose(mean[:, 1], 2 * quad(u), rtol=0, atol=1e-12)
    assert np.all(var == 0) and np.allclose(err, 0.0, atol=1e-12)

    def cubic(v):
        return 0.1 + 0.02 * v**3

    sur = _synthetic_surrogate(cubic, nodes)
    mean, _, err = sur.predictor(np.arange(1))(x)
    assert np.all(np.abs(mean[:, 0] - cubic(u)) <= err[:, 0, 0] + 1e-12)
    # zero at the nodes, positive inside the cells
    at_nodes = sur.predictor(np.arange(1))(nodes[:, None])
    np.testing.assert_allclose(at_nodes[0][:, 0], cubic(-np.log1p(-nodes)), atol=1e-12)
    assert np.allclose(at_nodes[2], 0.0)
    with pytest.raises(inf.InferError, match="outside the surrogate grid"):
        sur.predictor(np.arange(1))(np.array([[0.3]]))


# ---------------------------------------------------------------------------------------------
# recovery of known parameters (three scenes)


def test_albedo_of_a_semi_infinite_medium(albedo):
    res = albedo.result
    assert res.model == "surrogate"
    assert res.names == ("layer.0.albedo",)
    assert covers(res, "layer.0.albedo", albedo.truth), res.summary()
    lo, hi = res.interval("layer.0.albedo")
    assert hi - lo < 0.05  # informative: all angles constrain the albedo well
    assert res.p16["layer.0.albedo"] < res.median["layer.0.albedo"] < res.p84["layer.0.albedo"]
    assert 0.1 < res.acceptance_fraction < 0.9
    assert res.autocorr_time["layer.0.albedo"] > 0
    assert res.n_data == 2 * O_BINS * P_BINS
    assert "layer.0.albedo" in res.summary()


def test_albedo_and_g_of_a_slab_jointly(slab):
    res = slab.result
    assert res.samples.shape[1] == 2
    assert covers(res, "layer.0.albedo", 0.8), res.summary()
    assert covers(res, "layer.0.g", 0.35), res.summary()


def test_optical_depth_of_a_thin_slab_with_the_analytic_model(tmp_path):
    prior = write(tmp_path / "prior.toml", THIN_PRIOR)
    stack = Stack([Layer(optical_depth=0.04, albedo=0.1, g=0.0, n=1.0)])
    data = simulate(stack, [0.0], 1_000_000, 777, O_BINS, P_BINS)
    res = inf.infer(data, prior, n_walkers=16, n_steps=600, seed=3)  # model = "auto"
    assert res.model == "analytic", res.model_reason
    assert "single scattering" in res.model_reason
    assert covers(res, "layer.0.optical_depth", 0.04), res.summary()
    lo, hi = res.interval("layer.0.optical_depth")
    assert hi / lo < 1.5


def test_near_normal_data_of_a_thick_layer_leave_g_open(tmp_path):
    """Non-identifiability: albedo 1, tau = 1000, two near-normal theta_o bins only."""
    prior = write(tmp_path / "prior.toml", THICK_PRIOR)
    inf.make_surrogate(prior, tmp_path / "sur.h5", 4)
    stack = Stack([Layer(optical_depth=1000.0, albedo=1.0, g=0.3, n=1.4)])
    data = simulate(stack, [0.0], 5000, 12345, O_BINS, P_BINS)
    mask = np.zeros((1, O_BINS, P_BINS), dtype=bool)
    mask[:, :2] = True
    csv_path = inf.write_csv(data, tmp_path / "near_normal.csv", mask=mask)
    res = inf.infer(csv_path, prior, n_walkers=16, n_steps=1000, seed=1)
    assert res.n_data == 2 * P_BINS
    width = res.p84["layer.0.g"] - res.p16["layer.0.g"]
    assert width > 0.9 / 3, res.summary()
    assert covers(res, "layer.0.g", 0.3)


# ---------------------------------------------------------------------------------------------
# data input


def test_csv_round_trip(albedo, tmp_path):
    prior = inf.load_prior(albedo.prior)
    path = inf.write_csv(albedo.data, tmp_path / "data.csv")
    from_csv = inf.load_data(path, prior)
    from_table = inf.load_data(albedo.data, prior)
    for key in ("ti", "o", "p", "f", "sigma"):
        np.testing.assert_array_equal(getattr(from_csv, key), getattr(from_table, key))
    np.testing.assert_array_equal(from_csv.theta_i, from_table.theta_i)
    # other column order, comments and rounded bin centres read the same
    lines = path.read_text().splitlines()
    rows = [ln.split(",") for ln in lines[1:]]
    shuffled = ["# measured BRDF", "sigma,phi,f_r,theta_o,theta_i"] + [
        f"{r[4]},{float(r[2]):.3f},{r[3]},{float(r[1]):.3f},{r[0]}" for r in rows
    ]
    other = inf.load_data(write(tmp_path / "shuffled.csv", "\n".join(shuffled)), prior)
    np.testing.assert_array_equal(other.f, from_table.f)
    # a byte-order mark (as spreadsheets write it) before the header reads the same
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    np.testing.assert_array_equal(inf.load_data(bom, prior).f, from_table.f)
    # same posterior from the CSV and from the Result
    kw = {"n_walkers": 8, "n_steps": 150, "seed": 5}
    a = inf.infer(path, albedo.prior, **kw)
    b = inf.infer(albedo.data, albedo.prior, **kw)
    np.testing.assert_array_equal(a.samples, b.samples)
    assert a.median == b.median


def test_hdf5_table_as_data(albedo):
    prior = inf.load_prior(albedo.prior)
    obs = inf.load_data(albedo.sur, prior, data_case=2)
    case = load(albedo.sur).case(2)
    np.testing.assert_array_equal(obs.f, case.brdf[obs.ti, obs.o, obs.p])
    assert str(albedo.sur) in obs.source and "case 2" in obs.source


def test_chain_is_written_to_hdf5(albedo):
    res = albedo.result
    backend = emcee.backends.HDFBackend(str(albedo.dir / "chain.h5"), read_only=True)
    chain = backend.get_chain()
    assert chain.shape == (800, 16, 1)
    assert np.all((chain >= 0.5) & (chain <= 0.99))
    assert backend.get_log_prob().shape == (800, 16)
    with h5py.File(albedo.dir / "chain.h5", "r") as f:
        assert f["mcmc"].attrs["parameter_names"] == '["layer.0.albedo"]'
        np.testing.assert_array_equal(f["infer/samples"][()], res.samples)
        assert "median" in f["infer"].attrs["summary_json"]


def test_same_seed_same_chain(albedo):
    kw = {"n_walkers": 8, "n_steps": 120}
    a = inf.infer(albedo.data, albedo.prior, seed=11, **kw)
    b = inf.infer(albedo.data, albedo.prior, seed=11, **kw)
    c = inf.infer(albedo.data, albedo.prior, seed=12, **kw)
    np.testing.assert_array_equal(a.samples, b.samples)
    assert not np.array_equal(a.samples, c.samples)


def test_short_chain_warns(albedo):
    with pytest.warns(UserWarning, match="autocorrelation times"):
        res = inf.infer(albedo.data, albedo.prior, n_walkers=8, n_steps=60, seed=0)
    assert any("autocorrelation" in w for w in res.warnings)


def test_noisy_surrogate_warns(albedo, tmp_path):
    stack = Stack([Layer(optical_depth=math.inf, albedo=0.9, g=0.5, n=1.4)])
    precise = simulate(stack, [0.0, 45.0], 40000, 4242, O_BINS, P_BINS)
    with pytest.warns(UserWarning, match="surrogate's Monte Carlo variance"):
        inf.infer(precise, albedo.prior, n_walkers=8, n_steps=100, seed=0)


# ---------------------------------------------------------------------------------------------
# bad input


def _problems(exc: ConfigError) -> str:
    return "\n".join(exc.problems)


def test_bad_prior_tables_are_reported(tmp_path):
    scene = ALBEDO_PRIOR.split("[infer]")[0]
    cases = {
        "unknowns = {}": r"infer\.unknowns: must be a non-empty table",
        'unknowns = { "layer.0.albedo" = { prior = "normal", low = 0.5, high = 0.9 } }': (
            r'infer\.unknowns\."layer\.0\.albedo"\.prior: unknown prior .normal. '
            r'\(allowed: "uniform", "loguniform"\)'
        ),
        'unknowns = { "layer.0.albedo" = { prior = "uniform", low = 0.9, high = 0.5 } }': (
            r"low = 0\.9 is not below high = 0\.5"
        ),
        'unknowns = { "layer.0.albedo" = { prior = "uniform", low = 0.5, high = 1.5 } }': (
            r'infer\.unknowns\."layer\.0\.albedo"\.high: 1\.5 is out of range'
        ),
        'unknowns = { "layer.3.albedo" = { prior = "uniform", low = 0.5, high = 0.9 } }': (
            r"layer index 3 out of range"
        ),
        'unknowns = { "layer.0.g" = { prior = "loguniform", low = 0.0, high = 0.9 } }': (
            r"<= 0 for a loguniform prior"
        ),
        'unknown = { "layer.0.albedo" = { prior = "uniform", low = 0.5, high = 0.9 } }': (
            r"infer\.unknown: unknown key, did you mean 'unknowns'\?"
        ),
        'unknowns = { "layer.0.albedo" = { prior = "uniform", low = 0.9, '
        "high = 0.9000000000000001 } }": r"the box \[0\.9, 0\.9000000000000001\] is too narrow",
        'model = "analytical"\nunknowns = { "layer.0.albedo" = { prior = "uniform", '
        "low = 0.5, high = 0.9 } }": r"infer\.model: unknown value .analytical., did you mean",
    }
    for k, (body, pattern) in enumerate(cases.items()):
        path = write(tmp_path / f"bad{k}.toml", scene + "[infer]\n" + body + "\n")
        with pytest.raises(ConfigError) as info:
            inf.load_prior(path)
        text = _problems(info.value)
        assert re.search(pattern, text), (body, text)
        assert all(p.startswith(f"{path}: ") for p in info.value.problems)
    no_infer = write(tmp_path / "none.toml", scene)
    with pytest.raises(ConfigError, match=r"infer: missing \[infer\] table"):
        inf.load_prior(no_infer)
    swept = write(tmp_path / "swept.toml", ALBEDO_PRIOR + '\n[sweep]\n"layer.0.g" = [0.1, 0.2]\n')
    with pytest.raises(ConfigError, match=r"sweep: a prior config describes one scene"):
        inf.load_prior(swept)
    with pytest.raises(ConfigError, match="cannot read"):
        inf.load_prior(tmp_path / "missing.toml")


def test_bad_data_and_surrogates_are_refused(albedo, tmp_path):
    with pytest.raises(inf.InferError, match="data file not found"):
        inf.infer(tmp_path / "missing.h5", albedo.prior)
    # prior wider than the grid
    wide = write(
        albedo.dir / "wide.toml",
        ALBEDO_PRIOR.replace("low = 0.5, high = 0.99", "low = 0.4, high = 0.99"),
    )
    with pytest.raises(inf.InferError, match=r"\[0\.4, 0\.99\] is not inside the surrogate grid"):
        inf.infer(albedo.data, wide, n_steps=10)
    # the surrogate sweeps other parameters than the unknowns
    other = write(
        albedo.dir / "other.toml",
        ALBEDO_PRIOR.replace('optical_depth = "inf"', 'optical_depth = "inf"\nalbedo = 0.9')
        .replace('"layer.0.albedo" = { prior = "uniform", low = 0.5, high = 0.99 }',
                 '"layer.0.g" = { prior = "uniform", low = 0.1, high = 0.9 }')
        .replace("g = 0.5\n", ""),
    )  # fmt: skip
    with pytest.raises(inf.InferError, match="grid sweep over exactly the unknowns"):
        inf.infer(albedo.data, other, n_steps=10)
    # another scene (index) than the surrogate's
    scene = write(albedo.dir / "scene.toml", ALBEDO_PRIOR.replace("n = 1.4", "n = 1.5"))
    with pytest.raises(inf.InferError, match=r"another scene.*layer\.0\.n = 1\.4 vs 1\.5"):
        inf.infer(albedo.data, scene, n_steps=10)
    # a CSV row off the bin centres, and other binning
    bad_csv = write(
        tmp_path / "bad.csv",
        "theta_i,theta_o,phi,f_r,sigma\n0,7.5,22.5,0.05,0.005\n0,12,22.5,0.05,0.005\n",
    )
    with pytest.raises(inf.InferError, match=r"line 3: theta_o = 12 deg does not fall on a bin"):
        inf.infer(bad_csv, albedo.prior)
    missing_col = write(tmp_path / "nosigma.csv", "theta_i,theta_o,phi,f_r\n0,7.5,22.5,0.05\n")
    with pytest.raises(inf.InferError, match="header lacks column"):
        inf.infer(missing_col, albedo.prior)
    coarse = simulate(Stack([Layer(optical_depth=math.inf, albedo=0.9, g=0.5, n=1.4)]),
                      [0.0], 500, 1, 3, 4)  # fmt: skip
    with pytest.raises(inf.InferError, match="3 theta_o bins"):
        inf.infer(coarse, albedo.prior)
    # the analytic model is refused where single scattering does not suffice
    with pytest.raises(inf.InferError, match='"analytic" refused'):
        inf.infer(albedo.data, albedo.prior, model="analytic")
    # no surrogate, analytic refused
    no_sur = write(albedo.dir / "nosur.toml", ALBEDO_PRIOR.replace('surrogate = "sur.h5"\n', ""))
    with pytest.raises(inf.InferError, match="no surrogate table"):
        inf.infer(albedo.data, no_sur, model="auto")


def test_bad_arguments_and_out_of_float_range_data_are_refused(albedo, tmp_path):
    bad = [
        ({"n_walkers": 8.5}, r"^n_walkers must be an integer in allowed range >= 1, got 8\.5$"),
        ({"n_walkers": math.inf}, "n_walkers must be an integer in allowed range >= 1, got inf"),
        ({"n_steps": True}, "n_steps must be an integer in allowed range >= 2, got True"),
        ({"seed": 1.5}, r"seed must be an integer in allowed range >= 0, got 1\.5"),
        ({"data_case": -1}, r"^data_case = -1 outside allowed range >= 0$"),
        ({"surrogate": 5}, "surrogate must be the path"),
        ({"n_steps": 10**30}, r"n_walkers x n_steps = 32 x 10{30}: .* \(allowed: n_walk"),
    ]
    for kwargs, match in bad:
        with pytest.raises(ValueError, match=match):
            inf.infer(albedo.data, albedo.prior, **kwargs)
    with pytest.raises(inf.InferError, match="data must be an sss.result.Result"):
        inf.infer(None, albedo.prior)
    with pytest.raises(ValueError, match="prior_config must be"):
        inf.infer(albedo.data, 3)
    short = dataclasses.replace(albedo.data, brdf=albedo.data.brdf[:, :3])
    with pytest.raises(inf.InferError, match=r"brdf \(2, 3, 4\) and brdf_stderr \(2, 6, 4\)"):
        inf.infer(short, albedo.prior)
    # a standard error whose square underflows to 0
    tiny = write(tmp_path / "tiny.csv", "theta_i,theta_o,phi,f_r,sigma\n0,7.5,22.5,0.05,1e-300\n")
    with pytest.raises(inf.InferError, match=r"line 2: sigma = 1e-300 \(allowed: sigma in \["):
        inf.infer(tiny, albedo.prior, n_steps=10)
    err = albedo.data.brdf_stderr.copy()
    err[0, 0, 0] = 1e-300
    with pytest.raises(inf.InferError, match="standard error of 1e-300 1/sr"):
        inf.infer(dataclasses.replace(albedo.data, brdf_stderr=err), albedo.prior, n_steps=10)
    # a likelihood that is zero in the whole box gave the prior back as the posterior
    far = write(tmp_path / "far.csv", "theta_i,theta_o,phi,f_r,sigma\n0,7.5,22.5,1e200,1\n")
    with pytest.raises(inf.InferError, match="the likelihood is zero"):
        inf.infer(far, albedo.prior, n_walkers=4, n_steps=10)


# ---------------------------------------------------------------------------------------------
# command line and plots


def test_main_prints_the_summary_and_writes_plots(albedo, tmp_path, capsys):
    csv_path = inf.write_csv(albedo.data, tmp_path / "data.csv")
    plots = tmp_path / "plots"
    argv = ["infer", str(csv_path), "--prior", str(albedo.prior), "--steps", "150",
            "--walkers", "8", "--seed", "3", "--out", str(tmp_path / "c.h5"),
            "--plots", str(plots)]  # fmt: skip
    assert inf.main(argv) == 0
    out = capsys.readouterr().out
    assert "layer.0.albedo" in out and "median" in out and "acceptance" in out
    assert (plots / "corner.png").stat().st_size > 1000
    assert (plots / "predictive.png").stat().st_size > 1000
    assert (tmp_path / "c.h5").is_file()


def test_main_bad_input_exits_2(albedo, tmp_path, capsys):
    csv_path = inf.write_csv(albedo.data, tmp_path / "data.csv")
    assert inf.main([str(tmp_path / "nothing.csv"), "--prior", str(albedo.prior)]) == 2
    assert "data file not found" in capsys.readouterr().err
    assert inf.main([str(csv_path), "--prior", str(tmp_path / "nothing.toml")]) == 2
    assert "prior config not found" in capsys.readouterr().err
    bad = write(tmp_path / "bad.toml", ALBEDO_PRIOR.replace('prior = "uniform"', 'prior = "flat"'))
    assert inf.main([str(csv_path), "--prior", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f'error: {bad}: infer.unknowns."layer.0.albedo".prior: unknown prior' in err
    wide = write(
        albedo.dir / "wide_cli.toml",
        ALBEDO_PRIOR.replace("low = 0.5, high = 0.99", "low = 0.5, high = 0.995"),
    )
    assert inf.main([str(csv_path), "--prior", str(wide)]) == 2
    assert "not inside the surrogate grid" in capsys.readouterr().err
    assert inf.main([str(csv_path), "--prior", str(albedo.prior), "--steps", "0"]) == 2
    assert "--steps" in capsys.readouterr().err
    huge = ["--steps", str(10**20)]
    assert inf.main([str(csv_path), "--prior", str(albedo.prior), *huge]) == 2
    assert "error: n_walkers x n_steps = 32 x 10" in capsys.readouterr().err


def test_main_unwritable_out_or_plots_exit_2_before_sampling(albedo, tmp_path, capsys):
    """A --plots that is a file, or an --out that is a directory, is refused up front
    (it was a traceback, or an exit 1, after the sampling)."""
    csv_path = inf.write_csv(albedo.data, tmp_path / "data.csv")
    a_file = write(tmp_path / "a_file", "x")
    base = [str(csv_path), "--prior", str(albedo.prior), "--steps", "20", "--walkers", "4"]
    assert inf.main([*base, "--plots", str(a_file)]) == 2
    err = capsys.readouterr().err
    assert f"error: --plots = {a_file}: cannot create its directory" in err
    assert inf.main([*base, "--out", str(tmp_path)]) == 2
    assert f"error: --out = {tmp_path}: is a directory" in capsys.readouterr().err


def test_plots_are_written(albedo, slab, tmp_path):
    for name, res, truth in (
        ("albedo", albedo.result, {"layer.0.albedo": 0.9}),
        ("slab", slab.result, {"layer.0.albedo": 0.8, "layer.0.g": 0.35}),
    ):
        c = inf.corner_plot(res, tmp_path / f"{name}_corner.png", truths=truth)
        p = inf.predictive_plot(res, tmp_path / f"{name}_predictive.png", n_draws=30)
        assert c.stat().st_size > 1000 and p.stat().st_size > 1000


def test_shipped_prior_example_loads():
    from pathlib import Path

    from sss.infer import load_prior

    path = Path(__file__).resolve().parents[1] / "configs" / "infer" / "albedo_prior.toml"
    prior = load_prior(path)
    assert [u.path for u in prior.unknowns] == ["layer.0.albedo"]
    assert prior.model == "surrogate"
    # the same file with a byte-order mark loads alike; the help's example is that file
    import tempfile

    from sss.infer import build_parser

    with tempfile.TemporaryDirectory() as tmp:
        bom = Path(tmp) / "bom.toml"
        bom.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
        assert load_prior(bom).unknowns == prior.unknowns
    assert "configs/infer/albedo_prior.toml" in build_parser().format_help()
