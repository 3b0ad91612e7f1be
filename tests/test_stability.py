"""Tests of sss.stability: the error map of the cheap models and its conservative use.

A tiny map (one g, one n, 2 albedos x 2 optical depths, few photons) is computed once per
module; the packaged map (``sss/data/stability_map.json``) is checked for coverage and for
two physically derived facts: single scattering is within 1% for a thin dark layer, and
diffusion refuses a layer of optical depth 0.1.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.special import expn

from sss import stability as sm
from sss.analytic import chandrasekhar_reflectance
from sss.stack import Layer, Stack

INF = math.inf
TINY_ALBEDOS = (0.3, 0.9)
TINY_TAUS = (0.3, 3.0)


def layer(tau: float, a: float, g: float = 0.0, n: float = 1.0, **kw) -> Stack:
    return Stack([Layer(optical_depth=tau, albedo=a, g=g, n=n)], **kw)


@pytest.fixture(scope="module")
def tiny() -> sm.StabilityMap:
    calls = []
    out = sm.compute_map(
        TINY_ALBEDOS,
        TINY_TAUS,
        [0.0],
        [1.0],
        theta_i=(0.0,),
        mc_tolerance=0.01,
        max_photons=40_000,
        seed=3,
        progress=lambda done, total, info: calls.append((done, total, info)),
        table_tolerance=None,
    )
    assert [c[:2] for c in calls] == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert {"g", "n", "albedo", "tau", "photons", "converged"} <= set(calls[0][2])
    return out


@pytest.fixture(scope="module")
def packaged() -> sm.StabilityMap:
    return sm.packaged_map()


# ---------------------------------------------------------------------------------------
# 1. Structure of a computed map
# ---------------------------------------------------------------------------------------


def test_tiny_map_structure(tiny):
    shape = (1, 1, 2, 2, 1)
    assert tiny.shape == shape
    assert np.array_equal(tiny.axes["albedo"], TINY_ALBEDOS)
    assert np.array_equal(tiny.axes["tau"], TINY_TAUS)
    for key in ("R_reference", "R_reference_stderr", "R_diffuse", "R_diffuse_stderr",
                "table_noise", "photons", "converged", "single_direct_z"):  # fmt: skip
        assert tiny.mc[key].shape == shape, key
    assert np.all(tiny.mc["photons"] <= 40_000)
    assert np.all(tiny.mc["R_reference"] > 0)
    # the exact direct single scattering agrees with its Monte Carlo tally (z-scores)
    assert np.all(np.abs(tiny.mc["single_direct_z"]) < 4.5)
    # the control-variate reference and the plain Monte Carlo estimate the same R
    diff = tiny.mc["R_reference"] - tiny.mc["R_diffuse"]
    assert np.all(np.abs(diff) < 5 * tiny.mc["R_diffuse_stderr"])
    # ... and the reference is the less noisy of the two
    assert np.all(tiny.mc["R_reference_stderr"] <= tiny.mc["R_diffuse_stderr"] * (1 + 1e-9))
    for method in sm.METHODS:
        entry = tiny.methods[method]
        for q in sm.QUANTITIES:
            for key in ("error", "sigma", "bound"):
                assert entry[q][key].shape == shape
            ok = ~entry["refused"]
            b, e, s = entry[q]["bound"][ok], entry[q]["error"][ok], entry[q]["sigma"][ok]
            assert np.allclose(b, np.abs(e) + sm.UNCERTAIN_SIGMAS * s)
            assert np.all(np.isnan(entry[q]["bound"][entry["refused"]]))
        reasons = entry["reason"]
        assert all(
            bool(r) == bool(f) for r, f in zip(reasons.flat, entry["refused"].flat, strict=True)
        )
    assert not tiny.methods["single"]["refused"].any()
    # diffusion: tau' = 3 at albedo 0.9 is inside its range, the rest is not
    refused = tiny.methods["diffusion"]["refused"][0, 0, :, :, 0]
    assert refused.tolist() == [[True, True], [True, False]]
    assert "reduced albedo" in tiny.methods["diffusion"]["reason"][0, 0, 0, 1, 0]
    assert "too thin" in tiny.methods["diffusion"]["reason"][0, 0, 1, 0, 0]


def test_tiny_map_charts_the_transmission(tiny):
    """The transmission reference is built like R's: exact direct single-scatter T plus
    Monte Carlo of the rest; it agrees with the plain tally and is the less noisy."""
    from sss.diffusion import dipole_slab

    shape = (1, 1, 2, 2, 1)
    for key in ("T_reference", "T_reference_stderr", "T_reference_rel_stderr", "T_diffuse",
                "T_diffuse_stderr", "T_single_exact", "T_table_noise", "T_converged"):  # fmt: skip
        assert tiny.mc[key].shape == shape, key
    assert np.all(tiny.mc["T_reference"] > tiny.mc["T_single_exact"])
    diff = tiny.mc["T_reference"] - tiny.mc["T_diffuse"]
    assert np.all(np.abs(diff) < 5 * tiny.mc["T_diffuse_stderr"])
    assert np.all(tiny.mc["T_reference_stderr"] <= tiny.mc["T_diffuse_stderr"] * (1 + 1e-9))
    single = tiny.methods["single"]["T"]
    assert np.array_equal(single["value"], tiny.mc["T_single_exact"])
    # single scattering misses the multiply scattered light: its T error is negative
    assert np.all(single["error"] < 0)
    # the one cell diffusion takes (a = 0.9, tau = 3): the slab model's T_diffuse
    t_model = float(np.atleast_1d(dipole_slab(layer(3.0, 0.9), [0.0]).T_diffuse)[0])
    assert tiny.methods["diffusion"]["T"]["value"][0, 0, 1, 1, 0] == t_model
    ref = tiny.mc["T_reference"][0, 0, 1, 1, 0]
    assert tiny.methods["diffusion"]["T"]["error"][0, 0, 1, 1, 0] == pytest.approx(
        (t_model - ref) / ref, rel=1e-12
    )


def test_a_semi_infinite_cell_transmits_nothing_and_errs_in_nothing():
    semi = sm.compute_map([0.9], [INF], [0.0], [1.0], theta_i=(0.0,), mc_tolerance=0.05,
                          max_photons=20_000, table_tolerance=None)  # fmt: skip
    assert semi.mc["T_reference"].item() == 0.0 and semi.mc["T_diffuse"].item() == 0.0
    for method in sm.METHODS:
        for q in ("T", "T_table"):
            assert semi.methods[method][q]["bound"].item() == 0.0, (method, q)
            assert semi.bound(method, q).item() == 0.0


def test_a_version_1_map_reads_with_its_transmission_uncharted(tiny):
    data = tiny.to_dict()
    data["version"] = 1
    for entry in data["methods"].values():
        del entry["T"], entry["T_table"]
    old = sm.StabilityMap.from_dict(data)
    for method in sm.METHODS:
        assert np.array_equal(old.bound(method, "R"), tiny.bound(method, "R"))
        for q in ("T", "T_table"):
            assert np.all(np.isinf(old.bound(method, q)))
    data["version"] = 3
    with pytest.raises(ValueError, match="version"):
        sm.StabilityMap.from_dict(data)


def test_json_round_trip(tiny, tmp_path):
    path = tiny.save(tmp_path / "map.json")

    def no_constants(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    raw = json.loads(path.read_text(), parse_constant=no_constants)
    assert raw["format"] == "sss.stability_map" and raw["axis_order"] == list(sm.AXES)
    back = sm.StabilityMap.load(path)
    for a in sm.AXES:
        assert np.array_equal(back.axes[a], tiny.axes[a])
    for key, arr in tiny.mc.items():
        assert np.array_equal(back.mc[key], arr, equal_nan=arr.dtype.kind == "f"), key
    for method, entry in tiny.methods.items():
        for q in sm.QUANTITIES:
            for key, arr in entry[q].items():
                assert np.array_equal(back.methods[method][q][key], arr, equal_nan=True)
        assert np.array_equal(back.methods[method]["refused"], entry["refused"])
        assert back.methods[method]["reason"].tolist() == entry["reason"].tolist()
    assert back.settings == tiny.settings
    assert back.to_dict() == tiny.to_dict()


def test_load_rejects_other_documents(tmp_path):
    path = tmp_path / "x.json"
    path.write_text(json.dumps({"format": "something else", "version": 1}))
    with pytest.raises(ValueError, match="not a sss.stability_map"):
        sm.StabilityMap.load(path)


# ---------------------------------------------------------------------------------------
# 2. Physics of the map
# ---------------------------------------------------------------------------------------


def test_single_scattering_error_grows_with_albedo(tiny):
    """Single scattering misses the multiply scattered share M / R of the light.

    A path of order k carries the weight a^k, so M / R_single grows with albedo: at fixed
    tau the error of the single-scattering model must grow from albedo 0.3 to 0.9, and it
    is negative (the model misses light)."""
    err = tiny.methods["single"]["R"]["error"][0, 0, :, :, 0]
    sig = tiny.methods["single"]["R"]["sigma"][0, 0, :, :, 0]
    assert np.all(err < 3 * sig)
    for it in range(len(TINY_TAUS)):
        gap = abs(err[1, it]) - abs(err[0, it])
        assert gap > 3 * math.hypot(sig[0, it], sig[1, it]), (it, err[:, it])
    # and with depth at fixed albedo (more room for a second interaction)
    assert np.all(np.abs(err[:, 1]) > np.abs(err[:, 0]))
    tab = tiny.methods["single"]["table"]["error"][0, 0, :, :, 0]
    assert np.all(tab[1] > tab[0])


# ---------------------------------------------------------------------------------------
# 3. error_estimate: conservative, inf outside
# ---------------------------------------------------------------------------------------


def test_error_estimate_is_the_maximum_over_the_cell_corners(tiny):
    bound = tiny.bound("single", "R")[0, 0, :, :, 0]
    for quantity in sm.QUANTITIES:
        b = tiny.bound("single", quantity)[0, 0, :, :, 0]
        est = sm.error_estimate(tiny, layer(1.0, 0.6), "single", quantity)
        assert np.all(est >= b)
        assert est == pytest.approx(b.max(), rel=0, abs=0)
    # on a grid point only that point counts; on a grid line only the two neighbours
    assert sm.error_estimate(tiny, layer(0.3, 0.3), "single") == bound[0, 0]
    assert sm.error_estimate(tiny, layer(1.0, 0.3), "single") == max(bound[0, 0], bound[0, 1])
    # two equal layers are one of the summed depth; scaling every index changes nothing
    two = Stack([Layer(optical_depth=1.0, albedo=0.9), Layer(optical_depth=2.0, albedo=0.9)])
    assert sm.error_estimate(tiny, two, "single") == bound[1, 1]
    scaled = layer(3.0, 0.9, n=1.5, n_above=1.5, n_below=1.5)
    assert sm.error_estimate(tiny, scaled, "single") == bound[1, 1]


@pytest.mark.parametrize(
    "stack",
    [
        layer(1.0, 0.95),  # albedo above the grid
        layer(1.0, 0.2),  # below
        layer(0.1, 0.5),  # optical depth below the grid
        layer(INF, 0.5),  # semi-infinite: not in the tiny grid
        layer(1.0, 0.5, g=0.5),  # g off the one-point axis
        layer(1.0, 0.5, n=1.4),  # n off the one-point axis
        layer(1.0, 0.5, n_below=1.5),  # different media above and below
        Stack([Layer(optical_depth=0.5, albedo=0.5), Layer(optical_depth=0.5, albedo=0.6)]),
    ],
)
def test_error_estimate_is_inf_outside_the_map(tiny, stack):
    assert sm.error_estimate(tiny, stack, "single") == INF
    assert sm.error_estimate(tiny, stack, "single", "table") == INF


def test_error_estimate_is_inf_with_a_refused_corner(tiny):
    assert math.isfinite(sm.error_estimate(tiny, layer(3.0, 0.9), "diffusion"))
    assert sm.error_estimate(tiny, layer(1.0, 0.6), "diffusion") == INF
    assert sm.error_estimate(tiny, layer(3.0, 0.8), "diffusion", "table") == INF
    assert sm.error_estimate(tiny, layer(3.0, 0.9), "single", theta_i=10.0) == INF


def test_the_semi_infinite_column_bounds_no_finite_slabs_transmission(packaged):
    """Between the deepest finite grid depth and ``inf`` the semi-infinite corner (T = 0,
    no error) bounded nothing: ``T`` and ``T_table`` were read off the finite corner
    alone, though the relative error in ``T_diffuse`` grows with depth
    (test_auto_sends_a_slab_deeper_than_the_chart_to_monte_carlo). They are now outside
    the chart there; ``R`` and the BRDF table keep their bracket, and the semi-infinite
    layer and the deepest finite grid point keep their values."""
    deepest = float(packaged.axes["tau"][np.isfinite(packaged.axes["tau"])][-1])
    for method in sm.METHODS:
        for q in ("T", "T_table"):
            assert sm.error_estimate(packaged, layer(3 * deepest, 0.999), method, q) == INF
            assert math.isfinite(sm.error_estimate(packaged, layer(deepest, 0.999), method, q))
            assert sm.error_estimate(packaged, layer(INF, 0.999), method, q) == 0.0
        for q in ("R", "table"):
            est = sm.error_estimate(packaged, layer(3 * deepest, 0.999), method, q)
            assert est == max(
                sm.error_estimate(packaged, layer(deepest, 0.999), method, q),
                sm.error_estimate(packaged, layer(INF, 0.999), method, q),
            )


def test_error_estimate_checks_its_arguments(tiny):
    with pytest.raises(ValueError, match="method"):
        sm.error_estimate(tiny, layer(1.0, 0.5), "kubelka-munk")
    with pytest.raises(ValueError, match="quantity"):
        sm.error_estimate(tiny, layer(1.0, 0.5), "single", "BTDF")
    with pytest.raises(ValueError, match="Stack"):
        sm.error_estimate(tiny, "not a stack", "single")


def test_compute_map_checks_its_arguments():
    with pytest.raises(ValueError, match="albedos"):
        sm.compute_map([1.0], [1.0], [0.0], [1.0])
    with pytest.raises(ValueError, match="optical_depths"):
        sm.compute_map([0.5], [0.0], [0.0], [1.0])
    with pytest.raises(ValueError, match="mc_tolerance"):
        sm.compute_map([0.5], [1.0], [0.0], [1.0], mc_tolerance=0.0)
    with pytest.raises(ValueError, match="theta_i"):
        sm.compute_map([0.5], [1.0], [0.0], [1.0], theta_i=(90.0,))


def test_plot_map_writes_a_png(tiny, tmp_path):
    out = sm.plot_map(tiny, tmp_path / "map.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="quantity"):
        sm.plot_map(tiny, tmp_path / "x.png", quantities=("BTDF",))


def test_cli_refuses_to_install_a_quick_map():
    with pytest.raises(SystemExit):
        sm.main(["--quick", "--install"])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--threads", "0"], r"--threads = 0 outside allowed range \[1, "),
        (["--seed", "-1"], r"--seed = -1 outside allowed range \[0, "),
        (["--out", "{tmp}"], r"--out = .*: is a directory"),
        # the JSON was written to map.png, then overwritten by the figure: the map lost
        (["--out", "{tmp}/map.png"], r"--out = .*map\.png: must be a file name ending in \.json"),
        (["--out", "{tmp}/fig/m.json"], r"--out = .*m\.json: its figure .*m\.png: is a dir"),
    ],
)
def test_cli_checks_its_arguments_before_computing(tmp_path, monkeypatch, capsys, args, message):
    """``run_sim.py study stability`` exits 2 naming the argument, before any cell is
    computed: --threads 0 and --seed -1 ended in a ValueError traceback, and an --out
    that cannot be written failed only after the map's minutes of computing."""
    import re

    def computing(**kwargs):
        raise AssertionError("compute_map ran")

    monkeypatch.setattr(sm, "compute_map", computing)
    (tmp_path / "fig" / "m.png").mkdir(parents=True)
    with pytest.raises(SystemExit) as exc:
        sm.main([a.format(tmp=tmp_path) for a in args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert re.search(message, err), err


# ---------------------------------------------------------------------------------------
# 4. The packaged map
# ---------------------------------------------------------------------------------------


def test_packaged_map_covers_the_default_grid(packaged):
    expected = {
        "g": sm.DEFAULT_GS,
        "n": sm.DEFAULT_NS,
        "albedo": sm.DEFAULT_ALBEDOS,
        "tau": sm.DEFAULT_OPTICAL_DEPTHS,
        "theta_i": sm.DEFAULT_THETA_I,
    }
    for axis, values in expected.items():
        assert np.array_equal(packaged.axes[axis], np.asarray(values, dtype=float)), axis
    assert packaged.shape == tuple(len(expected[a]) for a in sm.AXES)
    assert set(packaged.methods) == set(sm.METHODS)
    assert np.all(np.isfinite(packaged.bound("single", "R")))
    assert np.all(np.isfinite(packaged.mc["R_reference"]))
    assert np.all(np.abs(packaged.mc["single_direct_z"]) < 5.0)
    assert packaged.settings["mc_tolerance"] <= 0.002  # well below the 1% class edge


def test_packaged_map_single_scattering_within_1pct_for_a_thin_dark_layer(packaged):
    """Bound on the multiple-scattering share of a thin isotropic layer in air (n = 1).

    With no internal reflections, the error of direct single scattering is M / R, M the
    light scattered at least twice. A photon scattered once at depth z interacts again
    before leaving with probability 1 - [E2(z) + E2(tau - z)] / 2 <= 1 - E2(tau / 2)
    (largest at mid-depth), and leaves upward at once with probability E2(z) / 2 >=
    E2(tau) / 2. Each scattering keeps the fraction a of the weight, so
    M / R_single <= a (1 - E2(tau/2)) / (E2(tau) / 2), of order a tau log(1/tau).
    """
    a, tau = 0.1, 0.01
    share_bound = a * (1.0 - expn(2, tau / 2)) / (0.5 * expn(2, tau))
    assert share_bound < 0.01  # about 0.006
    stack = layer(tau, a)
    est = sm.error_estimate(packaged, stack, "single", "R")
    assert est < 0.01
    node = (0, 0, 0, 0, 0)  # g = 0, n = 1, albedo 0.1, tau 0.01
    err = packaged.methods["single"]["R"]["error"][node]
    sig = packaged.methods["single"]["R"]["sigma"][node]
    assert -err <= share_bound + 3 * sig
    assert err <= 3 * sig  # the model misses light, it never adds any


def test_packaged_reference_matches_chandrasekhar(packaged):
    """Semi-infinite, n = 1, g = 0: the exact total reflectance 1 - H(1) sqrt(1 - a)
    (PHYSICS.md section 6) checks the control-variate reference at every albedo."""
    ig, i_n, it = 0, 0, len(sm.DEFAULT_OPTICAL_DEPTHS) - 1
    assert packaged.axes["tau"][it] == INF
    for ia, a in enumerate(packaged.axes["albedo"]):
        exact = float(chandrasekhar_reflectance(0.0, a))
        ref = packaged.mc["R_reference"][ig, i_n, ia, it, 0]
        se = packaged.mc["R_reference_stderr"][ig, i_n, ia, it, 0]
        assert abs(ref - exact) < 4.5 * se + 1e-5 * exact, (a, ref, exact, se)


@pytest.mark.parametrize("albedo", sm.DEFAULT_ALBEDOS)
def test_packaged_map_refuses_diffusion_for_a_thin_layer(packaged, albedo):
    stack = layer(0.1, albedo)
    assert sm.error_estimate(packaged, stack, "diffusion", "R") == INF
    assert sm.error_estimate(packaged, stack, "diffusion", "table") == INF


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("max_photons", 1, "max_photons = 1 outside allowed range >= 2"),
        ("max_photons", 2.5, "max_photons must be an integer in allowed range >= 2, got 2.5"),
        ("max_photons", True, "max_photons must be an integer in allowed range >= 2, got True"),
        ("max_cell_interactions", 0, "max_cell_interactions = 0 outside allowed range >= 1"),
        (
            "max_cell_interactions",
            "9",
            "max_cell_interactions must be an integer in allowed range >= 1, got '9'",
        ),
    ],
)
def test_compute_map_refuses_bad_counts_before_any_run(key, value, message):
    """The integer options of compute_map: the package's one wording for integer
    arguments (sss.checks), checked before any cell runs."""
    with pytest.raises(ValueError, match="^" + message.replace(".", r"\.") + "$"):
        sm.compute_map(albedos=[0.5], optical_depths=[1.0], gs=[0.0], ns=[1.0], **{key: value})
