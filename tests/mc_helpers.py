"""Shared helpers for the Monte Carlo tests: a checked ``simulate``, bin masks and the
bin-by-bin comparison of a table with its exact bin averages."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from sss.analytic import omega_perp
from sss.engine import simulate
from sss.stats import ZCheck, assert_z_consistent, max_abs_z_bound

LEDGER_TOL = 1e-12


def run(stack, theta_i, photons, seed, **kwargs):
    """``simulate`` plus the checks every run must pass: finite arrays, closed ledger."""
    res = simulate(stack, theta_i, photons, seed, **kwargs)
    for name in (
        "brdf",
        "brdf_stderr",
        "brdf_order",
        "btdf",
        "btdf_stderr",
        "R_diffuse",
        "T_diffuse",
        "R_direct",
        "T_direct",
        "absorbed",
    ):
        arr = getattr(res, name)
        assert np.all(np.isfinite(arr)), f"{name} has NaN/inf"
    closure = np.abs(res.ledger["closure"])
    assert np.all(closure < LEDGER_TOL), f"ledger does not close: {res.ledger['closure']}"
    return res


def expected_count_mask(exact, res, min_count=30.0):
    """Bins whose exact expected exit weight is at least ``min_count`` photon weights.

    Packets carry weight <= 1, so the expected number of exits in a bin is at least
    ``exact * Omega_perp * N``; the mask depends on the exact answer only, never on the
    Monte Carlo values, so it does not bias the z-scores.
    """
    omega = omega_perp(res.theta_o_edges, res.phi_edges)
    return exact * omega[None] * res.photons >= min_count


class TableCheck(NamedTuple):
    """Summary of :func:`assert_table_matches`: the per-bin check and the pooled bin."""

    bins: ZCheck
    n_pooled: int
    pooled_expected: float
    pooled_z: float


def assert_table_matches(mc, stderr, exact, res, label, alpha=1e-3, min_count=30.0):
    """Every bin with counts (or with any expected) of a tally table against its exact
    bin averages: the well-populated bins one by one, the sparse ones pooled.

    ``mc``, ``stderr``, ``exact`` have the table's shape ``[n_theta_i, n_theta_o, n_phi]``
    (1/sr), ``res`` is the run (for N and the bins' projected solid angles).

    1. Bins expected to collect at least ``min_count`` photon weights (hence at least as
       many exits, packets weigh <= 1; :func:`expected_count_mask`) are tested one by one
       with :func:`sss.stats.assert_z_consistent` (max |z| and chi-square at ``alpha``).
       The threshold is the validity condition of that Gaussian test: with 30 expected
       exits a count's two-sided tail beyond the bounds used (|z| ~ 3.3 - 4.5) is within a
       factor ~3 of the normal one (Poisson skewness 1/sqrt(30) ~ 0.18). Such a bin with
       no exit at all (which ``assert_z_consistent`` would leave out, its standard error
       being 0) fails here: its probability is at most exp(-30).
    2. All other bins that have counts or a nonzero expectation are pooled into one bin,
       topped up with the least-populated bins of step 1 (taken out of step 1) until it
       expects ``min_count`` weights too, so that its z-test is valid as well. The pooled
       value is ``sum_b f_b Omega_b`` against ``sum_b exact_b Omega_b`` with variance
       ``sum_b (se_b Omega_b)^2``: incidence angles are independent runs, and within one
       a photon leaves through one bin at most, so the exact variance has in addition
       the covariance term ``-(M^2 - sum_b m_b^2) / (N - 1)`` (M, m_b mean weights per
       photon) -- negative and smaller by a factor ~M than the variance, i.e. dropping
       it is conservative by a negligible amount. Two-sided test at ``alpha``; a pool
       without counts (zero standard error) fails.

    The selection depends on the exact values only (and on where counts are, which does
    not bias a bin's value), never on the Monte Carlo values of the tested bins.
    """
    mc = np.asarray(mc, dtype=np.float64)
    se = np.asarray(stderr, dtype=np.float64)
    ex = np.asarray(exact, dtype=np.float64)
    omega = omega_perp(res.theta_o_edges, res.phi_edges)[None]
    n = res.photons
    expected = ex * omega * n
    well = expected >= min_count
    rest = ~well & ((ex > 0.0) | (mc != 0.0))
    if np.any(rest) and expected[rest].sum() < min_count:
        order = np.argsort(np.where(well, expected, np.inf), axis=None, kind="stable")
        for k in order:
            if expected[rest].sum() >= min_count or not well.flat[k]:
                break
            well.flat[k] = False
            rest.flat[k] = True
    empty = well & (se == 0.0)
    if np.any(empty):
        k = tuple(int(i) for i in np.argwhere(empty)[0])
        raise AssertionError(
            f"{label}: {int(empty.sum())} bin(s) expected to collect >= {min_count} photon "
            f"weights have no exit at all (P <= exp(-{min_count})), e.g. bin {k}: "
            f"mc = {mc[k]!r}, exact = {ex[k]!r}, expected weight {expected[k]:.1f}"
        )
    bins = assert_z_consistent(mc, se, ex, alpha=alpha, label=label, mask=well)
    if not np.any(rest):
        return TableCheck(bins, 0, 0.0, 0.0)
    m_pool = float(np.sum((mc * omega)[rest]))
    e_pool = float(np.sum((ex * omega)[rest]))
    s_pool = float(np.sqrt(np.sum((se * omega)[rest] ** 2)))
    if e_pool * n < min_count:
        raise AssertionError(
            f"{label}: whole table expects {e_pool * n:.1f} < {min_count} weights in the "
            "pooled bin; run more photons"
        )
    z = (m_pool - e_pool) / s_pool if s_pool > 0.0 else np.inf
    bound = max_abs_z_bound(1, alpha)
    assert abs(z) < bound, (
        f"{label}: pooled sparse bins ({int(rest.sum())} bins, expected weight "
        f"{e_pool * n:.1f}): mc = {m_pool * n:.1f} +- {s_pool * n:.1f} weights, "
        f"z = {z:+.2f}, bound {bound:.2f}"
    )
    return TableCheck(bins, int(rest.sum()), e_pool * n, float(z))
