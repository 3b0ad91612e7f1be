"""Where methods fail: every method gives a finite, energy-conserving answer or refuses.

Scenes at the edges of every parameter (g -> +-1, albedo -> 0 and 1, optical depth -> 0 and
very large, grazing incidence and exit, n from 1 to 3.5, total internal reflection
dominating, a thin layer between thick ones, walks of many thousands of interactions) are
run through each method. A method must either return finite tables whose energy budget
closes, or refuse with a ValueError that says why; it must never return NaN/inf.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from mc_helpers import run

from sss import Layer, Stack, analytic
from sss.auto import solve
from sss.diffusion import ModelRangeError, dipole_reflectance, dipole_slab, validity
from sss.engine import NEE_MAX_ABS_G

INF = math.inf
BINS = {"theta_o_bins": 6, "phi_bins": 4}

SCENES = {
    "g=+0.9999": (Stack([Layer(optical_depth=2.0, albedo=0.9, g=0.9999, n=1.4)]), 30.0),
    "g=-0.9999": (Stack([Layer(optical_depth=2.0, albedo=0.9, g=-0.9999, n=1.4)]), 30.0),
    "albedo=0": (Stack([Layer(optical_depth=1.0, albedo=0.0, g=0.5, n=1.4)]), 30.0),
    "albedo=1": (Stack([Layer(optical_depth=5.0, albedo=1.0, g=0.5, n=1.4)]), 30.0),
    "tau=1e-9": (Stack([Layer(optical_depth=1e-9, albedo=0.9, g=0.5, n=1.4)]), 30.0),
    "tau=1e5": (Stack([Layer(optical_depth=1e5, albedo=0.5, g=0.0, n=1.4)]), 30.0),
    "theta_i=89.9": (Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=1.4)]), 89.9),
    "n=1": (Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=1.0)]), 30.0),
    "n=3.5": (Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=3.5)]), 60.0),
    # dense slab in air: most scattered light is trapped by total internal reflection
    "TIR-dominated": (Stack([Layer(optical_depth=0.2, albedo=0.99, g=0.0, n=3.0)]), 0.0),
    # a low-index film under a denser ambient medium: TIR at the first interface
    "TIR-at-entry": (
        Stack(
            [
                Layer(optical_depth=1.0, albedo=0.9, n=1.0),
                Layer(optical_depth=INF, albedo=0.9, n=1.5),
            ],
            n_above=1.5,
        ),  # fmt: skip
        60.0,
    ),
    "thin-between-thick": (
        Stack(
            [
                Layer(optical_depth=20.0, albedo=0.95, g=0.8, n=1.4),
                Layer(optical_depth=1e-4, albedo=0.5, g=0.0, n=2.0),
                Layer(optical_depth=INF, albedo=0.95, g=0.8, n=1.4),
            ]
        ),
        30.0,
    ),
    "long-walks": (Stack([Layer(optical_depth=INF, albedo=0.99999, g=0.9, n=1.4)]), 0.0),
}


def _finite(*arrays):
    for a in arrays:
        assert np.all(np.isfinite(a)), a


@pytest.mark.parametrize("name", list(SCENES))
@pytest.mark.parametrize("estimator", ["binned", "next-event"])
def test_monte_carlo_is_finite_and_conserves_energy(name, estimator):
    stack, theta = SCENES[name]
    if estimator == "next-event" and max(abs(lay.g) for lay in stack.layers) > NEE_MAX_ABS_G:
        with pytest.raises(ValueError, match="outside allowed range .* for estimator"):
            run(stack, [theta], 10, seed=17, estimator=estimator, **BINS)
        return  # refused: its variance is out of reach there
    photons = 400 if name == "long-walks" else 3_000
    res = run(stack, [theta], photons, seed=17, estimator=estimator,
              max_interactions=20_000, **BINS)  # fmt: skip
    total = res.total() + res.ledger["truncated"] + res.ledger["roulette_loss"]
    total -= res.ledger["roulette_gain"]
    np.testing.assert_allclose(total, 1.0, atol=1e-12)
    assert np.all(res.brdf >= 0) and np.all(res.btdf >= 0)
    if estimator == "next-event":
        _finite(res.brdf_nee, res.brdf_nee_stderr, res.btdf_nee)
        assert np.all(res.brdf_nee >= 0)
    if name == "long-walks":
        assert res.interactions[0] / res.photons > 1000  # thousands of events per walk


@pytest.mark.parametrize("n", [1.0, 1.4])
def test_grazing_exit_is_finite(n):
    """0.1 deg polar bins: the last one is centred at theta_o = 89.95 deg, where the
    binned estimator sees almost no photons but the next-event one gives a value."""
    stack = Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=n)])
    res = run(stack, [89.9], 2_000, seed=2, theta_o_bins=900, phi_bins=1,
              estimator="next-event")  # fmt: skip
    _finite(res.brdf, res.brdf_stderr, res.brdf_nee, res.brdf_nee_stderr)
    assert res.brdf_nee[0, -1, 0] > 0


@pytest.mark.parametrize("name", list(SCENES))
def test_single_scattering_is_finite_and_bounded(name):
    stack, theta = SCENES[name]
    te = np.linspace(0, 90, 7)
    pe = np.linspace(0, 180, 5)
    brdf = analytic.single_scatter_brdf_table(stack, [theta], te, pe)
    btdf = analytic.single_scatter_btdf_table(stack, [theta], te, pe)
    _finite(brdf, btdf)
    omega = analytic.omega_perp(te, pe)
    r_spec, r_dir, t_dir = analytic.unscattered(stack, [theta])
    # once-scattered light cannot exceed what enters and is scattered at all
    total = (brdf[0] * omega).sum() + (btdf[0] * omega).sum()
    assert 0.0 <= total <= 1.0 - r_spec[0] + 1e-12
    assert 0.0 <= r_dir[0] and 0.0 <= t_dir[0] and r_spec[0] + r_dir[0] + t_dir[0] <= 1 + 1e-12


@pytest.mark.parametrize("name", list(SCENES))
def test_diffusion_answers_or_refuses_clearly(name):
    stack, theta = SCENES[name]
    ok, why = validity(stack)
    if not ok:
        with pytest.raises(ModelRangeError, match="allowed range|not implemented"):
            (dipole_reflectance if stack.semi_infinite else dipole_slab)(stack, theta)
        assert why
        return
    if stack.semi_infinite:
        r = dipole_reflectance(stack, theta)
        _finite(r)
        assert 0.0 <= r <= 1.0
    else:
        tot = dipole_slab(stack, theta)
        _finite(tot.R_diffuse, tot.T_diffuse)
        assert 0.0 <= tot.R_diffuse + tot.T_diffuse <= 1.0


@pytest.mark.parametrize("name", ["albedo=0", "tau=1e-9", "theta_i=89.9", "TIR-at-entry"])
def test_auto_is_finite_and_closes(name):
    stack, theta = SCENES[name]
    res = solve(stack, [theta], 0.2, max_photons=50_000, seed=1, **BINS)
    _finite(res.brdf, res.btdf, res.R_diffuse, res.T_diffuse, res.absorbed)
    np.testing.assert_allclose(res.total() + res.ledger["truncated"]
                               + res.ledger["roulette_loss"] - res.ledger["roulette_gain"],
                               1.0, atol=1e-12)  # fmt: skip
    assert res.info["reason"]
