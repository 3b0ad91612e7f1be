"""Statistical checks of Monte Carlo results against exact answers.

Shared by the test suite and by ``python -m sss.validate`` (one helper, one place).

Two kinds of check are provided.

* Counts of samples per bin against exact bin probabilities: :func:`chi2_gof`
  (Pearson chi-square goodness of fit with merging of sparse bins).
* Monte Carlo estimates with per-bin standard errors against an exact answer:
  :func:`z_scores`, :func:`max_abs_z_bound` and :func:`assert_z_consistent`, which
  requires both that no single bin is an outlier (Sidak-corrected bound on max |z|)
  and that the z-scores have unit variance on the whole (``chi2 = sum z^2`` consistent
  with its degrees of freedom), so that standard errors that are too large are caught
  as well as biases.

All thresholds are family-wise false-alarm probabilities ``alpha``: a correct simulator
fails a given test with probability about ``alpha`` (for a fixed seed: never or always);
:func:`assert_z_consistent` combines three such tests (max |z| and the two tails of the
chi-square), so at most ``3 alpha``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import stats as _st

from .checks import check_int

__all__ = [
    "Chi2Result",
    "ZCheck",
    "chi2_gof",
    "z_scores",
    "max_abs_z_bound",
    "assert_z_consistent",
]


class Chi2Result(NamedTuple):
    """Result of :func:`chi2_gof`.

    Attributes
    ----------
    statistic : float
        Pearson statistic ``sum (O - E)^2 / E`` over the merged groups (dimensionless).
    dof : int
        Degrees of freedom, ``n_groups - 1 - ddof``.
    pvalue : float
        ``P(chi2_dof >= statistic)``.
    """

    statistic: float
    dof: int
    pvalue: float


class ZCheck(NamedTuple):
    """Summary returned by :func:`assert_z_consistent` when the check passes.

    Attributes
    ----------
    n_bins : int
        Bins tested (nonzero standard error, inside the mask).
    max_abs_z : float
        Largest ``|z|`` over them.
    bound : float
        Its bound, :func:`max_abs_z_bound` of ``n_bins`` at ``alpha``.
    chi2 : float
        ``sum z^2`` over the tested bins.
    chi2_low, chi2_high : float
        Acceptance interval of ``chi2``: the ``alpha`` and ``1 - alpha`` quantiles of
        the chi-square distribution with ``n_bins`` degrees of freedom.
    """

    n_bins: int
    max_abs_z: float
    bound: float
    chi2: float
    chi2_low: float
    chi2_high: float


def chi2_gof(observed_counts, expected_counts, min_expected=5.0, ddof=0) -> Chi2Result:
    """Pearson chi-square goodness of fit of binned counts, merging sparse bins.

    Adjacent bins (in flattened order) are merged from left to right until every merged
    group has an expected count of at least ``min_expected``; a short remainder at the
    end is merged into the last group. The statistic ``sum (O - E)^2 / E`` over the
    groups is then referred to a chi-square distribution with
    ``n_groups - 1 - ddof`` degrees of freedom (the ``-1`` because the expected counts
    are normalized to the observed total, i.e. a multinomial).

    Parameters
    ----------
    observed_counts : array_like
        Observed number of samples per bin (non-negative).
    expected_counts : array_like
        Expected number per bin under the null hypothesis, same shape; must sum to the
        observed total (to a relative 1e-8), e.g. ``n_samples * bin_probabilities``.
    min_expected : float, optional
        Smallest expected count of a merged group, > 0 (default 5, the usual rule of
        thumb for the chi-square approximation).
    ddof : int, optional
        Number of parameters fitted to the data (default 0).

    Returns
    -------
    Chi2Result
        ``(statistic, dof, pvalue)`` with ``pvalue = P(chi2_dof >= statistic)`` from
        :data:`scipy.stats.chi2`.

    Raises
    ------
    ValueError
        Shapes differ, negative or non-finite entries, totals that differ, fewer than
        two groups left after merging, or ``min_expected`` not a positive finite number.
    """
    if not (isinstance(min_expected, (int, float, np.integer, np.floating))
            and not isinstance(min_expected, (bool, np.bool_))
            and 0.0 < min_expected < np.inf):  # fmt: skip
        # 0 made groups of expected count 0, and a NaN statistic and p-value
        raise ValueError(
            f"min_expected = {min_expected!r} outside allowed range (0, inf): a group "
            "must expect a positive count"
        )
    obs = np.asarray(observed_counts, dtype=np.float64).ravel()
    exp = np.asarray(expected_counts, dtype=np.float64).ravel()
    if obs.shape != exp.shape:
        raise ValueError(f"observed ({obs.shape}) and expected ({exp.shape}) shapes differ")
    if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(exp))):
        raise ValueError("observed and expected counts must be finite")
    if np.any(obs < 0) or np.any(exp < 0):
        raise ValueError("observed and expected counts must be >= 0")
    n_obs, n_exp = obs.sum(), exp.sum()
    if not np.isclose(n_obs, n_exp, rtol=1e-8, atol=0.0):
        raise ValueError(f"totals differ: observed {n_obs}, expected {n_exp}")
    go, ge = [], []
    acc_o = acc_e = 0.0
    for o, e in zip(obs, exp, strict=True):
        acc_o += o
        acc_e += e
        if acc_e >= min_expected:
            go.append(acc_o)
            ge.append(acc_e)
            acc_o = acc_e = 0.0
    if acc_e > 0.0 or acc_o > 0.0:
        if ge:
            go[-1] += acc_o
            ge[-1] += acc_e
        else:
            go.append(acc_o)
            ge.append(acc_e)
    go_a, ge_a = np.array(go), np.array(ge)
    dof = go_a.size - 1 - int(ddof)
    if dof < 1:
        raise ValueError(
            f"only {go_a.size} group(s) with expected >= {min_expected}: "
            f"no degrees of freedom left (ddof={ddof})"
        )
    stat = float(np.sum((go_a - ge_a) ** 2 / ge_a))
    return Chi2Result(stat, dof, float(_st.chi2.sf(stat, dof)))


def _selection(mc, stderr, exact, mask):
    mc = np.asarray(mc, dtype=np.float64)
    se = np.asarray(stderr, dtype=np.float64)
    ex = np.asarray(exact, dtype=np.float64)
    mc, se, ex = np.broadcast_arrays(mc, se, ex)
    if np.any(se < 0) or np.any(np.isnan(se)):
        raise ValueError("stderr must be >= 0 (and not NaN)")
    sel = se > 0.0
    if mask is not None:
        sel = sel & np.broadcast_to(np.asarray(mask, dtype=bool), sel.shape)
    return mc, se, ex, sel


def z_scores(mc, stderr, exact, mask=None) -> np.ndarray:
    """z-scores ``(mc - exact) / stderr`` over the bins with nonzero standard error.

    Parameters
    ----------
    mc : array_like
        Monte Carlo estimates per bin.
    stderr : array_like
        Their standard errors (>= 0), broadcastable to ``mc``. Bins with ``stderr == 0``
        (e.g. bins no sample reached) are left out.
    exact : array_like
        Exact expectation per bin (bin averages, see PHYSICS.md section 2), broadcastable.
    mask : array_like of bool, optional
        Further selection, True where a bin is to be tested.

    Returns
    -------
    numpy.ndarray
        1-d array of the z-scores of the selected bins, in C (row-major) order. NaN
        estimates give NaN z-scores (and fail :func:`assert_z_consistent`).

    Raises
    ------
    ValueError
        Negative or NaN standard errors, or shapes that do not broadcast.
    """
    mc, se, ex, sel = _selection(mc, stderr, exact, mask)
    return (mc[sel] - ex[sel]) / se[sel]


def max_abs_z_bound(n_bins: int, alpha: float = 1e-3) -> float:
    """Bound ``z*`` that the largest of ``n_bins`` independent ``|z|`` exceeds with prob. alpha.

    With ``z_k ~ N(0, 1)`` independent, ``P(max_k |z_k| > z*) = 1 - (1 - p)^n`` where
    ``p = P(|z| > z*) = 2 (1 - Phi(z*))``. Setting it to ``alpha`` (Sidak) gives
    ``p = 1 - (1 - alpha)^(1/n)`` and ``z* = Phi^{-1}(1 - p/2)``; ``p`` is computed as
    ``-expm1(log1p(-alpha) / n)`` so that it stays accurate for many bins.

    Parameters
    ----------
    n_bins : int
        Number of independent z-scores (>= 1).
    alpha : float, optional
        Family-wise false-alarm probability in (0, 1), default 1e-3.

    Returns
    -------
    float
        The two-sided Gaussian quantile ``z*`` (about 3.29 for one bin at alpha = 1e-3,
        4.89 for 1000 bins).
    """
    n_bins = check_int("n_bins", n_bins, 1)
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    p = -np.expm1(np.log1p(-alpha) / n_bins)
    return float(_st.norm.isf(0.5 * p))


def assert_z_consistent(mc, stderr, exact, alpha=1e-3, label="", mask=None) -> ZCheck:
    """Assert that Monte Carlo estimates agree with an exact answer within their errors.

    Two conditions on the z-scores of :func:`z_scores` (bins with zero standard error
    are left out):

    1. ``max |z| < max_abs_z_bound(n, alpha)`` -- no single bin is an outlier (false
       alarm ``alpha``);
    2. ``chi2.ppf(alpha, n) < sum z^2 < chi2.ppf(1 - alpha, n)`` -- the spread of the
       z-scores is that of N(0, 1): this fails both for a bias spread over many bins and
       for standard errors that are too large (``sum z^2`` too small) or too small
       (false alarm ``alpha`` in each tail, ``2 alpha`` in all).

    A correct simulator therefore fails the whole check with probability at most
    ``3 alpha``.

    The z-scores are assumed independent and close to Gaussian; with standard errors
    estimated from few batches they are Student-t distributed and the chi-square test is
    slightly liberal, so use at least ~20 batches.

    Parameters
    ----------
    mc, stderr, exact : array_like
        Estimates, their standard errors and exact values per bin (broadcastable).
    alpha : float, optional
        False-alarm probability of the max test and of each tail of the chi-square test
        (default 1e-3).
    label : str, optional
        Prefix of the failure message (e.g. the case being tested).
    mask : array_like of bool, optional
        Restrict the check to the bins where it is True.

    Returns
    -------
    ZCheck
        ``(n_bins, max_abs_z, bound, chi2, chi2_low, chi2_high)`` when the check passes.

    Raises
    ------
    AssertionError
        With the worst bin (index in the original shape), its estimate, standard error,
        exact value and z, and the chi-square statistic with its acceptance interval.
    """
    mc_a, se_a, ex_a, sel = _selection(mc, stderr, exact, mask)
    prefix = f"{label}: " if label else ""
    n = int(np.count_nonzero(sel))
    if n == 0:
        raise AssertionError(f"{prefix}no bin with nonzero stderr to test")
    z = np.full(mc_a.shape, np.nan)
    z[sel] = (mc_a[sel] - ex_a[sel]) / se_a[sel]
    az = np.where(sel, np.abs(z), -np.inf)
    az = np.where(sel & np.isnan(z), np.inf, az)  # a NaN estimate is the worst bin
    worst = np.unravel_index(int(np.argmax(az)), mc_a.shape)
    max_abs_z = float(az[worst])
    bound = max_abs_z_bound(n, alpha)
    chi2 = float(np.sum(z[sel] ** 2))
    lo = float(_st.chi2.ppf(alpha, n))
    hi = float(_st.chi2.isf(alpha, n))
    ok_max = max_abs_z < bound
    ok_chi2 = lo < chi2 < hi
    if not (ok_max and ok_chi2):
        why = []
        n_nan = int(np.count_nonzero(np.isnan(z[sel])))
        if n_nan:
            why.append(f"NaN z-score in {n_nan} bin(s)")
        elif not ok_max:
            why.append(f"max|z| = {max_abs_z:.3f} >= bound {bound:.3f}")
        if not ok_chi2 and not n_nan:
            why.append(f"chi2 = {chi2:.2f} outside ({lo:.2f}, {hi:.2f})")
        where = tuple(int(i) for i in worst) if mc_a.ndim else ()
        raise AssertionError(
            f"{prefix}{' and '.join(why)} over {n} bins (alpha={alpha}); "
            f"chi2/dof = {chi2 / n:.3f}, mean z = {np.mean(z[sel]):+.3f}; "
            f"worst bin {where}: mc = {float(mc_a[worst])!r}, "
            f"stderr = {float(se_a[worst])!r}, exact = {float(ex_a[worst])!r}, "
            f"z = {float(z[worst]):+.3f}; "
            f"{mc_a.size - n} bin(s) left out (zero stderr or masked)"
        )
    return ZCheck(n, max_abs_z, bound, chi2, lo, hi)
