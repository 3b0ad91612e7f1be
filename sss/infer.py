r"""Layer parameters from a measured BRDF: Bayesian inference with emcee.

Given a measured diffuse BRDF (an sss table, or a CSV file of bin values) and a *prior
config* -- the usual scene (``[simulation]``, ``[stack]``, ``[[layer]]``) plus an
``[infer]`` table naming the unknown layer parameters and their priors -- :func:`infer`
samples the posterior of the unknowns with :class:`emcee.EnsembleSampler` and reports the
median and the 16/84 percentiles of each.

The prior config
----------------
.. code-block:: toml

    [simulation]
    theta_i = [0.0, 45.0]
    theta_o_bins = 6
    phi_bins = 4

    [[layer]]
    optical_depth = "inf"
    g = 0.5
    n = 1.4                  # albedo is an unknown: given by [infer] (a value here is ignored)

    [infer]
    model = "auto"           # "surrogate" | "analytic" | "auto" (default)
    surrogate = "albedo.h5"  # sweep table; relative paths: relative to this file's folder
    unknowns = { "layer.0.albedo" = { prior = "uniform", low = 0.5, high = 0.99 } }

``unknowns`` maps parameter paths (the paths of ``[sweep]``: ``"layer.I.KEY"``,
``"stack.n_above"``, ``"stack.n_below"``) to ``{ prior = "uniform" | "loguniform", low,
high }``, ``high - low > MIN_PRIOR_WIDTH max(|low|, |high|)`` (walkers in a narrower box
cannot be told apart). ``loguniform`` is flat in ``log(x)`` and needs ``low > 0``. Paths
and values are checked like sweep entries (:func:`sss.config.parse_config`, with the scene
evaluated at every corner of the prior box); problems are reported as ``FILE: KEY: what is wrong
(allowed: ...)`` in a :class:`sss.config.ConfigError`. A prior config describes one scene:
it has no ``[sweep]``. ``simulation.tolerance`` is the accuracy the analytic model must meet
(see below); ``simulation.theta_i`` and the bins fix the table the data and the surrogate
must use.

Forward models
--------------
Both are evaluated for all walkers of an emcee step at once (``vectorize=True``).

**Surrogate** (``model = "surrogate"``). An sss results file of a *grid* sweep whose swept
paths are exactly the unknowns, over the same scene, incident angles and bins
(:func:`build_surrogate_config` writes the sweep config, :func:`make_surrogate` runs it).
The BRDF table ``f_b(x)`` and its Monte Carlo variance ``s_b^2(x)`` are interpolated
multilinearly over the grid in the coordinates ``u``: ``u = -log(1 - albedo)`` for an
albedo, ``u = log(x)`` for a ``loguniform`` unknown, ``u = x`` otherwise (the BRDF is closer
to linear in these). A point outside the grid is refused, and the prior box must lie inside
the grid (checked when the table is loaded).

*Interpolation error, derived from the table.* Linear interpolation between nodes
``u_0 < u_1`` (width ``h``) at ``u = u_0 + t h`` errs by the two-point Lagrange remainder

.. math:: f(u) - L(u) = -\tfrac12\, t (1 - t)\, h^2 f''(\xi), \qquad \xi \in (u_0, u_1),

up to ``h^2 |f''| / 8`` at the midpoint. The table estimates ``f''`` along each axis at every
interior node from the three-point second difference

.. math:: f''_j \approx 2\,\frac{(f_{j+1} - f_j)/h_+ - (f_j - f_{j-1})/h_-}{h_+ + h_-}

(on a uniform grid ``(f_{j-1} - 2 f_j + f_{j+1}) / h^2``: twice the gap between the node value
and the linear interpolation of its two neighbours, over ``h^2``); at the end nodes it is
extrapolated linearly from the two nearest interior estimates (exact where ``f''`` is
linear, i.e. for cubics), so an axis needs at least :data:`MIN_GRID_POINTS` nodes (with 3,
the one estimate serves the whole axis). This error is
*not* noise: one curvature of the response, of one sign over most of the table, moves every
bin of a cell the same way. As an independent per-bin variance it would shrink by
``sqrt(M)`` in the posterior, and as a correlated error of zero mean it pulls the posterior
toward the cell centres, where the allowance is largest. (Checked by Monte Carlo: albedo 0.9
of a semi-infinite medium between grid nodes 0.81 and 0.93, 48 bins, the interpolant is
3.2 % high in every bin; both variants gave 95 % intervals that missed the truth in most
data realizations.) So the estimate is used as a *correction* -- in effect a quadratic
interpolation -- and only what remains of the error is a variance:

- mean: ``m_b(x) = L_b(x) - sum_k 1/2 t_k (1 - t_k) h_k^2 f''_{k,b}(x)``, with ``f''_k``
  interpolated multilinearly like ``f``;
- the Monte Carlo noise of that correction: ``f''_j`` is a linear combination of node
  values (three; four at an end node), whose variances give its own, ``Var f''_{k,b}``; its share
  ``(1/2 t_k (1 - t_k) h_k^2)^2 Var f''_{k,b}`` is added to the per-bin variance (at most
  ``(1/8)^2 6 s^2 = 0.09 s^2`` at a cell centre of a uniform grid);
- the remainder of the corrected interpolant, which is exact for quadratics: for a cubic it
  is ``h^3 f''' t (1 - t)(1 - 2 t) / 6``, bounded by ``t (1 - t) h^2 (h |f'''|) / 6``, with
  ``h |f'''|`` estimated by the change ``|f''_{j+1} - f''_j|`` of the curvature estimate across
  the cell (``|f''|`` itself on a 3-point axis). It is
  coherent over the bins like the error it bounds, so it enters as a correlated term
  ``e_k e_k^T`` with ``e_{k,b}(x) = t_k (1 - t_k) h_k^2 (h |f'''|)_{k,b} / 6`` (amplitude
  ``~ N(0, 1)`` per axis).

Zero at the nodes, largest inside cells. (The same Monte Carlo check: 95 % intervals that
contain the truth at albedo 0.6, 0.7, 0.9 and 0.95 for 30 of 32 data realizations, the two
misses at 0.6, in the end cell.)

*Surrogate noise.* ``s_b^2(x) = sum_c w_c s_{b,c}^2`` (the squared standard errors
interpolated with the multilinear weights ``w_c`` of the corners ``c``). The variance of the
interpolated value itself would be ``sum_c w_c^2 s_c^2 <= sum_c w_c s_c^2``: the
interpolated variance is the conservative choice, and it does not dip between nodes (a
dip would make cell centres look more likely through the normalization of the
likelihood).

**Analytic** (``model = "analytic"``). The direct single-scatter table
:func:`sss.analytic.single_scatter_brdf_table` (exact bin averages), allowed only where
:func:`sss.auto.choose` says single scattering meets ``simulation.tolerance`` for the whole
prior box: it is asked at every corner of the box and at its centre, for the data's
incident angles (the error of the single-scatter model grows monotonically with albedo and
depth, so the corners bound it). Otherwise it is refused with the reason. The model error
is taken as ``e_b = epsilon m_b``, fully correlated over the bins, with ``epsilon`` the
largest error bound that :func:`sss.auto.choose` reported over those points.

``model = "auto"``: analytic where allowed, else the surrogate (an error if there is none,
saying why the analytic model was refused and how to build a surrogate).

Likelihood and priors
---------------------
The data ``d_b`` (the bins of the data with a finite value and a standard error
``sigma_b > 0``) are jointly Gaussian about the model ``m_b(x)`` with the covariance

.. math:: C(x) = \mathrm{diag}\big(\sigma_b^2 + s_b^2(x) + v_b(x)\big)
          + \sum_k e_k(x)\, e_k(x)^T

(``v_b``: the noise of the curvature correction; analytic: ``diag(sigma_b^2) + e e^T`` with
``e = epsilon m(x)``, as coherent over the table as the multiple-scattering share it
stands for); ``log L = -1/2 [r^T C^-1 r + log det C + M log 2 pi]`` with ``r = d - m``,
evaluated by the Woodbury identity (``C`` is diagonal plus rank ``d``). ``C`` depends on
``x``, so its normalization is kept. The sampler works in the coordinates where the prior is
flat -- ``x`` for ``uniform``, ``log x`` for ``loguniform`` -- so the log-prior is a constant
inside the box and ``-inf`` outside; the chain in the HDF5 file is in these coordinates
(attribute ``coordinates`` of its group), the reported samples in natural units.

Sampling
--------
The walkers start at a draw from the prior (``numpy.random.default_rng(seed)``), emcee's own
``RandomState`` is seeded from the same generator (``sampler.random_state``), so a run is
reproducible. A pre-run of :data:`PRE_RUN_FRACTION` of ``n_steps`` (at least
:data:`PRE_RUN_MIN_STEPS`) from that draw is not recorded; a walker it leaves far below the
best log posterior (by more than :data:`STUCK_LOG_PROB` per unknown, ``exp(-10)`` of the
density: a secondary mode, such as a surrogate cell far from the data) is restarted next to
a randomly chosen good walker (a note says so). A lone walker in a distant mode can never
leave it by ensemble moves, which are built from the positions of the other walkers; moving
it before the recorded chain does not bias that chain. Proposals mix differential-evolution
moves (``gamma = 1``: mode hopping) and snooker moves (:func:`_moves`), which cross valleys
between modes that the stretch move cannot; walkers that stay far below the best log
posterior in the recorded chain are reported. Burn-in ``2 tau`` (at most half the chain) and
thinning ``tau / 2`` come from the integrated autocorrelation time ``tau``
(``get_autocorr_time(tol=0)``); a chain shorter than ``50 tau`` gives a warning (in
:attr:`InferenceResult.warnings` and through :func:`warnings.warn`).

Data
----
An sss HDF5 table (case 0 or ``data_case``), a :class:`sss.result.Result`, or a CSV file with
a header and the columns ``theta_i, theta_o, phi, f_r, sigma`` (degrees, 1/sr; lines starting
with ``#`` are comments; other columns are ignored). Each CSV row is a bin of the prior
config's binning, given by its centre: a row is mapped to the nearest bin centre and refused
unless it lies within :data:`BIN_TOLERANCE` of a bin width of it (``theta_i`` within
:data:`THETA_I_TOLERANCE` deg of an angle of ``simulation.theta_i``). :func:`write_csv`
writes a table in this format. A standard error must lie in :data:`SIGMA_RANGE` (its square
a normal float); a likelihood that is zero over the whole prior box is refused.

Conventions: angles in degrees, ``phi = phi_o - phi_i`` folded onto [0, 180] (0: light side),
BRDF ``f_r = dL_o / (L_i cos theta_i dw_i)`` in 1/sr, bin averages (PHYSICS.md sections 1-2).

Command line: :func:`main` (``run_sim.py infer DATA --prior CONFIG ...``).
"""

from __future__ import annotations

import argparse
import copy
import csv
import difflib
import itertools
import json
import math
import os
import pathlib
import re
import sys
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import tomli_w
from numpy.typing import NDArray

from . import mcmc as _mcmc
from .checks import check_int
from .cli import _positive_int as _positive  # run_sim.py's argument types, shared
from .cli import _seed
from .config import ConfigError, RunPlan, parse_config
from .mcmc import chain_layout
from .result import Result
from .stack import Layer, Stack

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

if TYPE_CHECKING:  # pragma: no cover
    from .io import Results

__all__ = [
    "BIN_TOLERANCE",
    "CSV_COLUMNS",
    "InferError",
    "InferenceResult",
    "MODELS",
    "Observations",
    "PRIORS",
    "PriorConfig",
    "Surrogate",
    "Unknown",
    "build_surrogate_config",
    "check_analytic",
    "corner_plot",
    "grid_nodes",
    "infer",
    "load_data",
    "load_prior",
    "load_surrogate",
    "main",
    "make_surrogate",
    "predictive_plot",
    "write_csv",
]

#: Values of ``infer.model``.
MODELS: tuple[str, ...] = ("auto", "surrogate", "analytic")
#: Values of ``prior`` of an unknown.
PRIORS: tuple[str, ...] = ("uniform", "loguniform")
#: Keys of the ``[infer]`` table.
INFER_KEYS: tuple[str, ...] = ("unknowns", "surrogate", "model")
#: Keys of one unknown.
UNKNOWN_KEYS: tuple[str, ...] = ("prior", "low", "high")
#: Columns of a CSV data file.
CSV_COLUMNS: tuple[str, ...] = ("theta_i", "theta_o", "phi", "f_r", "sigma")
#: A CSV row must lie within this fraction of a bin width of a bin centre.
BIN_TOLERANCE = 0.01
#: A CSV row's theta_i must lie within this many degrees of an angle of the prior config.
THETA_I_TOLERANCE = 0.01
#: Fewest grid points per surrogate axis (three are needed to estimate the curvature).
MIN_GRID_POINTS = 3
#: A chain shorter than this many autocorrelation times gives a warning.
MIN_AUTOCORR_TIMES = _mcmc.MIN_AUTOCORR_TIMES  # see sss.mcmc
#: The pre-run (from the prior draw, not recorded) lasts this fraction of ``n_steps`` ...
PRE_RUN_FRACTION = 0.2
#: ... and at least this many steps.
PRE_RUN_MIN_STEPS = 100
#: A walker whose mean log posterior (after burn-in) is below the best by more than this
#: (times the number of unknowns) is reported as stuck.
STUCK_LOG_PROB = 10.0
#: Largest surrogate-to-data variance ratio (median over bins) accepted without a warning.
#: Tests on a degenerate 2-D scene (albedo, g of a slab) gave overconfident intervals with a
#: surrogate as noisy as the data (ratio 1) or at ratio 0.2, calibrated ones at ratio 0.05.
SURROGATE_NOISE_RATIO = 0.1
#: Percentiles reported per unknown.
PERCENTILES: tuple[float, ...] = (2.5, 16.0, 50.0, 84.0, 97.5)
#: Relative slack allowed when checking that the prior box lies inside the surrogate grid.
_GRID_RTOL = 1e-9
#: Allowed range of a datum's standard error, 1/sr: its square must be a normal float.
SIGMA_RANGE: tuple[float, float] = (math.sqrt(sys.float_info.min), math.sqrt(sys.float_info.max))
#: Narrowest prior box, relative to ``max(|low|, |high|)`` (walkers must be distinguishable).
MIN_PRIOR_WIDTH = 1e-9


class InferError(ValueError):
    """Bad input to an inference: data, surrogate table or their agreement with the prior.

    The message names the file and says what is wrong.
    """


# ----------------------------------------------------------------------------------------------
# Prior config


@dataclass(frozen=True)
class Unknown:
    """One unknown parameter and its prior.

    Attributes
    ----------
    path : str
        Parameter path, as in ``[sweep]`` (``"layer.0.albedo"``).
    prior : str
        ``"uniform"`` (flat in ``x``) or ``"loguniform"`` (flat in ``log x``).
    low, high : float
        The prior's support ``[low, high]``.
    """

    path: str
    prior: str
    low: float
    high: float

    @property
    def name(self) -> str:
        """The parameter name (last part of the path), e.g. ``"albedo"``."""
        return self.path.rsplit(".", 1)[-1]

    @property
    def interp_scale(self) -> str:
        """Coordinate of the surrogate axis: ``"log1m"`` (albedo), ``"log"`` or ``"linear"``."""
        if self.name == "albedo":
            return "log1m"
        return "log" if self.prior == "loguniform" else "linear"

    @property
    def sample_scale(self) -> str:
        """Coordinate the sampler works in: ``"log"`` (loguniform) or ``"linear"``."""
        return "log" if self.prior == "loguniform" else "linear"

    def to_sampler(self, x: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Natural value(s) -> sampler coordinate (where the prior is flat)."""
        x = np.asarray(x, dtype=np.float64)
        return np.log(x) if self.sample_scale == "log" else x

    def from_sampler(self, z: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Sampler coordinate -> natural value(s)."""
        z = np.asarray(z, dtype=np.float64)
        return np.exp(z) if self.sample_scale == "log" else z

    def to_interp(self, x: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Natural value(s) -> surrogate interpolation coordinate."""
        x = np.asarray(x, dtype=np.float64)
        scale = self.interp_scale
        if scale == "log1m":  # -log(1 - a): increasing with a
            with np.errstate(divide="ignore", invalid="ignore"):
                return -np.log1p(-x)
        if scale == "log":
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.log(x)
        return x

    @property
    def centre(self) -> float:
        """Centre of the box in the sampler coordinate, in natural units."""
        if self.sample_scale == "log":
            return math.sqrt(self.low * self.high)
        return 0.5 * (self.low + self.high)

    def describe(self) -> str:
        """``uniform [0.5, 0.99]``."""
        return f"{self.prior} [{self.low:g}, {self.high:g}]"


@dataclass
class PriorConfig:
    """A validated prior config.

    Attributes
    ----------
    source : pathlib.Path
        The file.
    unknowns : tuple of Unknown
        The unknowns, in file order (the order of every array of an inference).
    model : str
        One of :data:`MODELS`.
    surrogate : pathlib.Path or None
        The surrogate table from ``infer.surrogate`` (resolved against the file's folder).
    plan : sss.config.RunPlan
        The scene with every unknown at the centre of its prior box (one case).
    corners : list of dict
        Every corner of the prior box, ``{path: value}``, plus the centre (last).
    raw : dict
        The file's TOML content without ``[infer]``.
    """

    source: pathlib.Path
    unknowns: tuple[Unknown, ...]
    model: str
    surrogate: pathlib.Path | None
    plan: RunPlan
    corners: list[dict[str, float]]
    raw: dict[str, Any] = field(repr=False)

    @property
    def names(self) -> tuple[str, ...]:
        """The unknowns' paths."""
        return tuple(u.path for u in self.unknowns)

    @property
    def base_stack(self) -> Stack:
        """The scene at the centre of the prior box."""
        return self.plan.cases[0].stack

    @property
    def theta_i(self) -> NDArray[np.float64]:
        """Incident angles of the config, degrees."""
        return np.asarray(self.plan.simulation.theta_i, dtype=np.float64)

    @property
    def theta_o_edges(self) -> NDArray[np.float64]:
        """Polar bin edges of the config, degrees."""
        return np.linspace(0.0, 90.0, self.plan.simulation.theta_o_bins + 1)

    @property
    def phi_edges(self) -> NDArray[np.float64]:
        """Azimuth bin edges of the config, degrees (folded onto 0..180)."""
        return np.linspace(0.0, 180.0, self.plan.simulation.phi_bins + 1)

    def stack_at(self, values: Mapping[str, float]) -> Stack:
        """The scene with the unknowns set to ``values`` (natural units)."""
        return _stack_with(self.base_stack, values)


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, (int, float)):
        return f"number {value!r}"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "an array"
    return type(value).__name__


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _unknown_key(path: str) -> str:
    return f'infer.unknowns."{path}"'


def _rename_sweep_problem(text: str) -> str:
    """A problem of the helper sweep, told in terms of ``[infer] unknowns``."""
    text = re.sub(r'sweep\."([^"]+)"\[0\]', r'infer.unknowns."\1".low', text)
    text = re.sub(r'sweep\."([^"]+)"\[1\]', r'infer.unknowns."\1".high', text)
    text = re.sub(r'sweep\."([^"]+)"', r'infer.unknowns."\1"', text)
    text = re.sub(r": sweep cases? ", ": infer.unknowns: prior-box corner(s) ", text)
    return text.replace("sweep key", "unknown parameter path")


def load_prior(path: str | os.PathLike) -> PriorConfig:
    """Read and check a prior config (scene plus ``[infer]``).

    Parameters
    ----------
    path : str or os.PathLike
        The TOML file.

    Returns
    -------
    PriorConfig
        The validated config.

    Raises
    ------
    sss.config.ConfigError
        Listing every problem, ``FILE: KEY: what is wrong (allowed: ...)``.
    """
    source = pathlib.Path(path)
    where = str(source)
    try:
        text = source.read_bytes().decode("utf-8-sig")  # a byte-order mark is dropped
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError([f"{where}: file: cannot read ({exc})"]) from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(
            [f"{where}: TOML: syntax error: {exc} (allowed: TOML 1.0, https://toml.io)"]
        ) from None
    problems: list[str] = []

    def add(key: str, what: str, allowed: str | None = None) -> None:
        problems.append(f"{where}: {key}: {what}" + (f" (allowed: {allowed})" if allowed else ""))

    table = raw.pop("infer", None)
    have_table = isinstance(table, dict)
    if table is None:
        add("infer", "missing [infer] table", "[infer] with unknowns = { PATH = { ... } }")
    elif not have_table:
        add("infer", f"must be a table [infer], got {_describe(table)}")
    if not have_table:
        table = {}
    if "sweep" in raw:
        add(
            "sweep",
            "a prior config describes one scene; the unknowns go in [infer] unknowns "
            "(build_surrogate_config writes the sweep of the surrogate)",
            "no [sweep] table",
        )
        raw.pop("sweep")
    for key in table:
        if key not in INFER_KEYS:
            close = difflib.get_close_matches(key, INFER_KEYS, n=1, cutoff=0.6)
            hint = f", did you mean '{close[0]}'?" if close else ""
            add(f"infer.{key}", f"unknown key{hint}", ", ".join(INFER_KEYS))

    model = table.get("model", "auto")
    if not isinstance(model, str) or model not in MODELS:
        close = (
            difflib.get_close_matches(model, MODELS, n=1, cutoff=0.6)
            if isinstance(model, str)
            else []
        )
        hint = f", did you mean '{close[0]}'?" if close else ""
        add("infer.model", f"unknown value {model!r}{hint}", ", ".join(f'"{m}"' for m in MODELS))
        model = "auto"

    surrogate: pathlib.Path | None = None
    if "surrogate" in table:
        value = table["surrogate"]
        if not isinstance(value, str) or not value.strip():
            add("infer.surrogate", f"must be a file name, got {_describe(value)}",
                "path of an sss sweep table (.h5), relative to this file's folder")  # fmt: skip
        else:
            surrogate = pathlib.Path(value)
            if not surrogate.is_absolute():
                surrogate = source.parent / surrogate

    unknowns: list[Unknown] = []
    raw_unknowns = table.get("unknowns")
    allowed_u = '{ prior = "uniform" | "loguniform", low = NUMBER, high = NUMBER }'
    if raw_unknowns is None:
        if have_table:
            add("infer.unknowns", "missing", f'a table {{ "layer.0.albedo" = {allowed_u}, ... }}')
    elif not isinstance(raw_unknowns, dict) or not raw_unknowns:
        add("infer.unknowns", f"must be a non-empty table, got {_describe(raw_unknowns)}",
            f'{{ "layer.0.albedo" = {allowed_u}, ... }}')  # fmt: skip
    else:
        for p, spec in raw_unknowns.items():
            key = _unknown_key(p)
            if not isinstance(spec, dict):
                add(key, f"must be a table, got {_describe(spec)}", allowed_u)
                continue
            ok = True
            for k in spec:
                if k not in UNKNOWN_KEYS:
                    close = difflib.get_close_matches(k, UNKNOWN_KEYS, n=1, cutoff=0.6)
                    hint = f", did you mean '{close[0]}'?" if close else ""
                    add(f"{key}.{k}", f"unknown key{hint}", ", ".join(UNKNOWN_KEYS))
                    ok = False
            prior = spec.get("prior")
            if prior not in PRIORS:
                what = "missing" if prior is None else f"unknown prior {prior!r}"
                add(f"{key}.prior", what, ", ".join(f'"{q}"' for q in PRIORS))
                ok = False
            bounds: dict[str, float] = {}
            for k in ("low", "high"):
                v = spec.get(k)
                if v is None:
                    add(f"{key}.{k}", "missing", "a finite number")
                    ok = False
                elif not _is_number(v) or not math.isfinite(float(v)):
                    add(f"{key}.{k}", f"must be a finite number, got {_describe(v)}",
                        "a finite number")  # fmt: skip
                    ok = False
                else:
                    bounds[k] = float(v)
            if len(bounds) == 2 and not bounds["low"] < bounds["high"]:
                add(key, f"low = {bounds['low']:g} is not below high = {bounds['high']:g}",
                    "low < high")  # fmt: skip
                ok = False
            if ok and not bounds["high"] - bounds["low"] > MIN_PRIOR_WIDTH * max(
                abs(bounds["low"]), abs(bounds["high"])
            ):
                add(key, f"the box [{bounds['low']!r}, {bounds['high']!r}] is too narrow to "
                    "sample", f"high - low > {MIN_PRIOR_WIDTH:g} x max(|low|, |high|)")  # fmt: skip
                ok = False
            if ok and prior == "loguniform" and bounds["low"] <= 0.0:
                add(f"{key}.low", f"{bounds['low']:g} <= 0 for a loguniform prior", "low > 0")
                ok = False
            if ok:
                unknowns.append(Unknown(str(p), str(prior), bounds["low"], bounds["high"]))

    # The scene: checked by sss.config with a helper sweep over the box corners (which also
    # validates the paths and the ranges of low and high), then at the centre.
    corners: list[dict[str, float]] = []
    plan: RunPlan | None = None
    if unknowns and not problems:
        box = dict(raw)
        box["sweep"] = {"mode": "grid", **{u.path: [u.low, u.high] for u in unknowns}}
        try:
            corner_plan = parse_config(tomli_w.dumps(box), source=source)
        except ConfigError as exc:
            problems.extend(_rename_sweep_problem(p) for p in exc.problems)
        else:
            corners = [{k: float(v) for k, v in c.params.items()} for c in corner_plan.cases]
            centre = {u.path: u.centre for u in unknowns}
            corners.append(centre)
            mid = dict(raw)
            mid["sweep"] = {"mode": "grid", **{u.path: [u.centre] for u in unknowns}}
            try:
                plan = parse_config(tomli_w.dumps(mid), source=source)
            except ConfigError as exc:  # pragma: no cover - the corners passed
                problems.extend(_rename_sweep_problem(p) for p in exc.problems)
    if problems:
        raise ConfigError(problems)
    assert plan is not None
    return PriorConfig(
        source=source,
        unknowns=tuple(unknowns),
        model=model,
        surrogate=surrogate,
        plan=plan,
        corners=corners,
        raw=raw,
    )


def _stack_with(base: Stack, values: Mapping[str, float]) -> Stack:
    """``base`` with the parameters at the paths of ``values`` replaced."""
    layers: list[dict[str, Any]] = []
    for lay in base.layers:
        if lay.thickness is not None:
            d: dict[str, Any] = {"thickness": lay.thickness, "mu_a": lay.mu_a, "mu_s": lay.mu_s}
        else:
            d = {"optical_depth": lay.optical_depth, "albedo": lay.albedo}
        d.update(g=lay.g, n=lay.n, name=lay.name)
        layers.append(d)
    ambient = {"n_above": base.n_above, "n_below": base.n_below}
    for path, value in values.items():
        parts = path.split(".")
        if parts[0] == "layer":
            layers[int(parts[1])][parts[2]] = float(value)
        else:
            ambient[parts[1]] = float(value)
    return Stack([Layer(**d, index=i) for i, d in enumerate(layers)], **ambient)


# ----------------------------------------------------------------------------------------------
# Data


@dataclass
class Observations:
    """The data of an inference: BRDF bin values with standard errors.

    Attributes
    ----------
    theta_i : numpy.ndarray
        Incident angles present in the data, degrees, increasing, ``(T,)``.
    ti, o, p : numpy.ndarray
        Per datum: index into :attr:`theta_i`, theta_o bin and phi bin, ``(M,)``.
    f : numpy.ndarray
        Measured BRDF bin values, 1/sr, ``(M,)``.
    sigma : numpy.ndarray
        Their standard errors, 1/sr, ``(M,)``, all > 0.
    theta_o_edges, phi_edges : numpy.ndarray
        The bins (those of the prior config), degrees.
    source : str
        Where the data came from.
    notes : list of str
        What was left out (bins without a standard error, ...).
    """

    theta_i: NDArray[np.float64]
    ti: NDArray[np.intp]
    o: NDArray[np.intp]
    p: NDArray[np.intp]
    f: NDArray[np.float64]
    sigma: NDArray[np.float64]
    theta_o_edges: NDArray[np.float64]
    phi_edges: NDArray[np.float64]
    source: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def size(self) -> int:
        """Number of data."""
        return int(self.f.size)

    def table(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The data as ``(T, O, P)`` tables of values and standard errors (NaN: no datum)."""
        shape = (self.theta_i.size, self.theta_o_edges.size - 1, self.phi_edges.size - 1)
        f = np.full(shape, np.nan)
        s = np.full(shape, np.nan)
        f[self.ti, self.o, self.p] = self.f
        s[self.ti, self.o, self.p] = self.sigma
        return f, s


def _centres(edges: NDArray[np.float64]) -> NDArray[np.float64]:
    return 0.5 * (edges[1:] + edges[:-1])


def _match_angles(
    angles: NDArray[np.float64], allowed: NDArray[np.float64]
) -> NDArray[np.intp] | None:
    """Index in ``allowed`` of each angle (within THETA_I_TOLERANCE), None if one misses."""
    if allowed.size == 0:
        return None
    idx = np.argmin(np.abs(angles[:, None] - allowed[None, :]), axis=1)
    if np.any(np.abs(allowed[idx] - angles) > THETA_I_TOLERANCE):
        return None
    return idx


def _as_result(data: Any, data_case: int) -> tuple[Result, str]:
    """A Result from a Result, an sss.io.Results or an sss HDF5 path."""
    from .io import Results, load

    if isinstance(data, Result):
        return data, "Result"
    if isinstance(data, Results):
        results, where = data, str(data.path)
    elif not isinstance(data, (str, os.PathLike)):
        raise InferError(
            "data must be an sss.result.Result, an sss.io.Results or the path of an sss HDF5 "
            f"table or a .csv file, got {type(data).__name__}"
        )
    else:
        path = pathlib.Path(data)
        if not path.is_file():
            raise InferError(f"{path}: data file not found")
        try:
            results = load(path)
        except (OSError, KeyError, ValueError) as exc:
            raise InferError(
                f"{path}: cannot read as an sss HDF5 table ({exc}); CSV data files must end "
                f"in .csv with the columns {', '.join(CSV_COLUMNS)}"
            ) from None
        where = str(path)
    try:
        return results.case(data_case), f"{where} case {data_case}"
    except IndexError:
        raise InferError(
            f"{where}: data_case = {data_case} out of range (allowed: 0..{results.cases - 1})"
        ) from None
    except ValueError as exc:
        raise InferError(f"{where}: {exc}") from None


def load_data(data: Any, prior: PriorConfig, data_case: int = 0) -> Observations:
    """The data of an inference, checked against the prior config's binning.

    Parameters
    ----------
    data : str or os.PathLike or Result or sss.io.Results
        An sss HDF5 table, a :class:`~sss.result.Result`, or a ``.csv`` file (module
        docstring).
    prior : PriorConfig
        Fixes the incident angles and the bins.
    data_case : int
        Case of an HDF5 table.

    Returns
    -------
    Observations

    Raises
    ------
    InferError
        A missing or unreadable file, a CSV row off the bins, other binning, ...
    """
    edges_o, edges_p = prior.theta_o_edges, prior.phi_edges
    if isinstance(data, (str, os.PathLike)) and str(data).lower().endswith(".csv"):
        return _read_csv(pathlib.Path(data), prior)
    result, where = _as_result(data, data_case)
    res_o = np.asarray(result.theta_o_edges, dtype=np.float64)
    res_p = np.asarray(result.phi_edges, dtype=np.float64)
    if res_o.shape != edges_o.shape or not np.allclose(res_o, edges_o, atol=1e-9):
        raise InferError(
            f"{where}: {res_o.size - 1} theta_o bins, the prior config "
            f"{prior.source} has {edges_o.size - 1} (simulation.theta_o_bins): the data must "
            "use the binning of the prior config"
        )
    if res_p.shape != edges_p.shape or not np.allclose(res_p, edges_p, atol=1e-9):
        raise InferError(
            f"{where}: {res_p.size - 1} phi bins, the prior config {prior.source} has "
            f"{edges_p.size - 1} (simulation.phi_bins): the data must use the binning of "
            "the prior config"
        )
    theta_i = np.asarray(result.theta_i, dtype=np.float64)
    if _match_angles(theta_i, prior.theta_i) is None:
        raise InferError(
            f"{where}: theta_i = {theta_i.tolist()} deg is not a subset of the prior "
            f"config's simulation.theta_i = {prior.theta_i.tolist()}"
        )
    f = np.asarray(result.brdf, dtype=np.float64)
    s = np.asarray(result.brdf_stderr, dtype=np.float64)
    shape = (theta_i.size, edges_o.size - 1, edges_p.size - 1)
    if f.shape != shape or s.shape != shape:
        raise InferError(
            f"{where}: brdf {f.shape} and brdf_stderr {s.shape} must have the shape (T, O, P) = "
            f"{shape} of the table's theta_i and bins"
        )
    ok = np.isfinite(f) & np.isfinite(s) & (s > 0.0)
    notes = []
    if not ok.all():
        notes.append(
            f"{int((~ok).sum())} of {ok.size} bins left out (no finite value with a standard "
            "error > 0: no photons there)"
        )
    if not ok.any():
        raise InferError(f"{where}: no bin has a finite value with a standard error > 0")
    odd = ok & ~((s >= SIGMA_RANGE[0]) & (s <= SIGMA_RANGE[1]))
    if odd.any():
        raise InferError(
            f"{where}: {int(odd.sum())} bin(s) with a standard error of "
            f"{float(s[odd][0]):g} 1/sr (allowed: in [{SIGMA_RANGE[0]:.3g}, "
            f"{SIGMA_RANGE[1]:.3g}] 1/sr, or 0 / non-finite for a bin without data)"
        )
    order = np.argsort(theta_i)
    ti, o, p = np.nonzero(ok[order])
    return Observations(
        theta_i=theta_i[order],
        ti=ti,
        o=o,
        p=p,
        f=f[order][ti, o, p],
        sigma=s[order][ti, o, p],
        theta_o_edges=edges_o,
        phi_edges=edges_p,
        source=where,
        notes=notes,
    )


def _read_csv(path: pathlib.Path, prior: PriorConfig) -> Observations:
    if not path.is_file():
        raise InferError(f"{path}: data file not found")
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark (spreadsheets) is dropped
    except (OSError, UnicodeDecodeError) as exc:
        raise InferError(f"{path}: cannot read ({exc})") from None
    lines = [(k + 1, ln) for k, ln in enumerate(text.splitlines())]
    lines = [(k, ln) for k, ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InferError(f"{path}: empty (allowed: a header {','.join(CSV_COLUMNS)} and rows)")
    reader = csv.reader([ln for _, ln in lines])
    rows = list(reader)
    header = [h.strip().lower() for h in rows[0]]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise InferError(
            f"{path}: line {lines[0][0]}: header lacks column(s) {', '.join(missing)} "
            f"(allowed: a header with {', '.join(CSV_COLUMNS)}; degrees and 1/sr)"
        )
    col = {c: header.index(c) for c in CSV_COLUMNS}
    values = np.full((len(rows) - 1, len(CSV_COLUMNS)), np.nan)
    problems: list[str] = []
    for r, row in enumerate(rows[1:]):
        line = lines[r + 1][0]
        for j, c in enumerate(CSV_COLUMNS):
            try:
                values[r, j] = float(row[col[c]])
            except (IndexError, ValueError):
                got = row[col[c]] if col[c] < len(row) else "nothing"
                problems.append(f"line {line}: {c}: not a number ({got!r})")
    if values.shape[0] == 0:
        raise InferError(f"{path}: no data rows after the header")
    ti_v, to_v, ph_v, f_v, s_v = values.T
    lines_data = [ln for ln, _ in lines[1:]]
    edges_o, edges_p = prior.theta_o_edges, prior.phi_edges
    co, cp = _centres(edges_o), _centres(edges_p)
    wo, wp = np.diff(edges_o), np.diff(edges_p)
    o = np.argmin(np.abs(to_v[:, None] - co[None, :]), axis=1)
    p = np.argmin(np.abs(ph_v[:, None] - cp[None, :]), axis=1)
    t_all = np.argmin(np.abs(ti_v[:, None] - prior.theta_i[None, :]), axis=1)
    for r, line in enumerate(lines_data):
        if not np.all(np.isfinite(values[r])):
            if not any(p_.startswith(f"line {line}:") for p_ in problems):
                problems.append(f"line {line}: non-finite value")
            continue
        if abs(prior.theta_i[t_all[r]] - ti_v[r]) > THETA_I_TOLERANCE:
            problems.append(
                f"line {line}: theta_i = {ti_v[r]:g} deg is not an incident angle of the prior "
                f"config (allowed: {', '.join(f'{t:g}' for t in prior.theta_i)} within "
                f"{THETA_I_TOLERANCE:g} deg)"
            )
        if abs(co[o[r]] - to_v[r]) > BIN_TOLERANCE * wo[o[r]]:
            problems.append(
                f"line {line}: theta_o = {to_v[r]:g} deg does not fall on a bin centre of the "
                f"prior config ({co.size} bins over [0, 90]; allowed: "
                f"{', '.join(f'{c:g}' for c in co)} within {BIN_TOLERANCE:.0%} of a bin width)"
            )
        if abs(cp[p[r]] - ph_v[r]) > BIN_TOLERANCE * wp[p[r]]:
            problems.append(
                f"line {line}: phi = {ph_v[r]:g} deg does not fall on a bin centre of the "
                f"prior config ({cp.size} bins over [0, 180]; allowed: "
                f"{', '.join(f'{c:g}' for c in cp)} within {BIN_TOLERANCE:.0%} of a bin width)"
            )
        if not SIGMA_RANGE[0] <= s_v[r] <= SIGMA_RANGE[1]:
            problems.append(
                f"line {line}: sigma = {s_v[r]:g} (allowed: sigma in "
                f"[{SIGMA_RANGE[0]:.3g}, {SIGMA_RANGE[1]:.3g}], 1/sr)"
            )
    if not problems:
        seen: dict[tuple[int, int, int], int] = {}
        for r, line in enumerate(lines_data):
            key = (int(t_all[r]), int(o[r]), int(p[r]))
            if key in seen:
                problems.append(f"line {line}: the same bin as line {seen[key]}")
            seen.setdefault(key, line)
    if problems:
        shown = problems[:10]
        more = f"\n  ... and {len(problems) - 10} more" if len(problems) > 10 else ""
        raise InferError(f"{path}: bad data rows:\n  " + "\n  ".join(shown) + more)
    used = np.unique(t_all)
    ti = np.searchsorted(used, t_all)
    return Observations(
        theta_i=prior.theta_i[used],
        ti=ti.astype(np.intp),
        o=o.astype(np.intp),
        p=p.astype(np.intp),
        f=f_v.copy(),
        sigma=s_v.copy(),
        theta_o_edges=edges_o,
        phi_edges=edges_p,
        source=str(path),
    )


def write_csv(
    data: Result | Results | str | os.PathLike,
    path: str | os.PathLike,
    *,
    data_case: int = 0,
    mask: NDArray[np.bool_] | None = None,
) -> pathlib.Path:
    """Write a BRDF table as a CSV data file (columns :data:`CSV_COLUMNS`).

    One row per bin with a finite value and a standard error > 0, at the bin centres,
    numbers written exactly (``repr``), so reading the file back gives the same data.

    Parameters
    ----------
    data : Result or sss.io.Results or str or os.PathLike
        The table (a results file: case ``data_case``).
    path : str or os.PathLike
        The CSV file to write.
    data_case : int
        Case of a results file.
    mask : numpy.ndarray of bool, optional
        ``(T, O, P)``: write only the bins where it is True.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    result, _ = _as_result(data, data_case)
    f = np.asarray(result.brdf, dtype=np.float64)
    s = np.asarray(result.brdf_stderr, dtype=np.float64)
    keep = np.isfinite(f) & np.isfinite(s) & (s > 0.0)
    if mask is not None:
        keep &= np.asarray(mask, dtype=bool)
    co, cp = _centres(np.asarray(result.theta_o_edges)), _centres(np.asarray(result.phi_edges))
    out = pathlib.Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for t, o, p in zip(*np.nonzero(keep), strict=True):
            w.writerow(
                [repr(float(v)) for v in (result.theta_i[t], co[o], cp[p], f[t, o, p], s[t, o, p])]
            )
    return out


# ----------------------------------------------------------------------------------------------
# Forward models


def grid_nodes(unknown: Unknown, points: int) -> NDArray[np.float64]:
    """Surrogate grid nodes over the prior box, uniform in the interpolation coordinate.

    Parameters
    ----------
    unknown : Unknown
        The unknown.
    points : int
        Number of nodes (>= :data:`MIN_GRID_POINTS`).

    Returns
    -------
    numpy.ndarray
        Increasing nodes from ``low`` to ``high`` (exactly), natural units: ``1 - `` a
        geometric sequence in ``1 - albedo`` for an albedo, geometric for a loguniform
        prior, else evenly spaced.
    """
    n = int(points)
    if n < MIN_GRID_POINTS:
        raise ValueError(
            f"points_per_axis for {unknown.path} = {n} (allowed: >= {MIN_GRID_POINTS}, needed "
            "to estimate the interpolation error)"
        )
    lo, hi = unknown.low, unknown.high
    s = np.linspace(0.0, 1.0, n)
    scale = unknown.interp_scale
    if scale == "log1m":
        if hi >= 1.0:
            raise ValueError(
                f"{unknown.path}: high = {hi:g}: a surrogate grid over albedo needs high < 1 "
                "(its axis is log(1 - albedo))"
            )
        nodes = 1.0 - (1.0 - lo) * ((1.0 - hi) / (1.0 - lo)) ** s
    elif scale == "log":
        nodes = lo * (hi / lo) ** s
    else:
        nodes = lo + (hi - lo) * s
    nodes[0], nodes[-1] = lo, hi
    return nodes


class Surrogate:
    """Multilinear interpolation of an sss sweep table over the unknowns.

    Built by :func:`load_surrogate`. See the module docstring for the interpolation, its
    variance and its error term.

    Parameters
    ----------
    path : pathlib.Path
        The sweep table the values come from (kept for messages).
    unknowns : sequence of Unknown
        The axes, in the order of the prior config.
    nodes : sequence of numpy.ndarray
        Grid nodes per axis, natural units (those of the swept parameter), increasing;
        ``n_k`` nodes on axis ``k``, at least :data:`MIN_GRID_POINTS`.
    brdf : numpy.ndarray
        BRDF table at every grid node, 1/sr, ``(n_1, ..., n_d, T, O, P)``.
    variance : numpy.ndarray
        Its Monte Carlo variance (squared standard error), 1/sr^2, same shape.
    theta_i : numpy.ndarray
        Incident angles of the table, degrees, ``(T,)``.
    theta_o_edges, phi_edges : numpy.ndarray
        Polar and folded relative-azimuth bin edges, degrees, ``(O + 1,)`` and
        ``(P + 1,)``.

    Attributes
    ----------
    path : pathlib.Path
        The table.
    unknowns : tuple of Unknown
        The axes, in the order of the prior config.
    nodes : list of numpy.ndarray
        Grid nodes per axis, natural units, increasing.
    theta_i : numpy.ndarray
        Incident angles of the table, degrees.
    theta_o_edges, phi_edges : numpy.ndarray
        The bins, degrees.
    shape : tuple of int
        Nodes per axis, ``(n_1, ..., n_d)``.
    reason : str
        One line describing the model (table and grid), for reports.
    kind : str
        ``"surrogate"`` (class attribute).
    """

    kind = "surrogate"

    def __init__(
        self,
        path: pathlib.Path,
        unknowns: Sequence[Unknown],
        nodes: Sequence[NDArray[np.float64]],
        brdf: NDArray[np.float64],
        variance: NDArray[np.float64],
        theta_i: NDArray[np.float64],
        theta_o_edges: NDArray[np.float64],
        phi_edges: NDArray[np.float64],
    ) -> None:
        self.path = path
        self.unknowns = tuple(unknowns)
        self.nodes = [np.asarray(n, dtype=np.float64) for n in nodes]
        self.theta_i = theta_i
        self.theta_o_edges = theta_o_edges
        self.phi_edges = phi_edges
        self.shape = tuple(n.size for n in self.nodes)
        d = len(self.shape)
        self._u = [u.to_interp(n) for u, n in zip(self.unknowns, self.nodes, strict=True)]
        ncol = int(np.prod(brdf.shape[d:]))
        self._f = brdf.reshape(self.shape + (ncol,))
        self._v = variance.reshape(self.shape + (ncol,))
        # per axis: curvature C, its Monte Carlo variance VC and its uncertainty R at the nodes
        self._curv, self._curv_var, self._curv_unc = [], [], []
        for k in range(d):
            c, vc, r = self._curvature(k)
            self._curv.append(c)
            self._curv_var.append(vc)
            self._curv_unc.append(r)
        self._strides = np.array(
            [int(np.prod(self.shape[k + 1 :])) for k in range(d)], dtype=np.intp
        )
        self._corners = np.array(list(itertools.product((0, 1), repeat=d)), dtype=np.intp)
        self.reason = f"surrogate table {path} ({' x '.join(map(str, self.shape))} grid)"

    def _curvature(self, k: int) -> tuple[NDArray, NDArray, NDArray]:
        """Along axis k at every node: f'', the variance of that estimate, and h |f'''|.

        ``f''`` from the three-point formula at the interior nodes, linearly extrapolated
        from the two nearest interior estimates at the end nodes (copied with 3 points). Each
        estimate is a linear combination ``sum_i W_ji f_i`` of the node values, so its
        variance is ``sum_i W_ji^2 s_i^2``. The third-derivative term ``h |f'''|`` of a cell
        is the change ``|f''_{j+1} - f''_j|`` of the estimate across it; a node takes the larger
        value of its two cells. With 3 points there is a single estimate of ``f''`` and the
        term is ``|f''|`` itself (the correction is then as uncertain as it is big).
        """
        u = self._u[k]
        n = u.size
        f = np.moveaxis(self._f, k, 0)
        v = np.moveaxis(self._v, k, 0)
        # rows of W: f''_j = sum_i W[j, i] f_i along the axis
        weights = np.zeros((n, n))
        for j in range(1, n - 1):
            hm, hp = u[j] - u[j - 1], u[j + 1] - u[j]
            weights[j, j - 1] = 2.0 / (hm * (hp + hm))
            weights[j, j + 1] = 2.0 / (hp * (hp + hm))
            weights[j, j] = -weights[j, j - 1] - weights[j, j + 1]
        if n == MIN_GRID_POINTS:  # one estimate: the end nodes copy it
            weights[0], weights[-1] = weights[1], weights[1]
        else:  # linear extrapolation of the two nearest interior estimates
            r0 = (u[1] - u[0]) / (u[2] - u[1])
            weights[0] = (1.0 + r0) * weights[1] - r0 * weights[2]
            r1 = (u[-1] - u[-2]) / (u[-2] - u[-3])
            weights[-1] = (1.0 + r1) * weights[-2] - r1 * weights[-3]
        curv = np.tensordot(weights, f, axes=(1, 0))
        curv_var = np.tensordot(weights**2, v, axes=(1, 0))
        if n == MIN_GRID_POINTS:
            third = np.abs(curv)
        else:
            cells = np.abs(np.diff(curv, axis=0))  # cells 0 .. n - 2
            third = np.concatenate([cells[:1], np.maximum(cells[:-1], cells[1:]), cells[-1:]])

        def flat(x: NDArray) -> NDArray:
            return np.moveaxis(x, 0, k).reshape(-1, f.shape[-1])

        return flat(curv), flat(curv_var), flat(third)

    def columns(self, theta_i_index: NDArray[np.intp], o: NDArray[np.intp],
                p: NDArray[np.intp]) -> NDArray[np.intp]:  # fmt: skip
        """Flat table columns of bins ``(theta_i index, theta_o bin, phi bin)``."""
        n_o, n_p = self.theta_o_edges.size - 1, self.phi_edges.size - 1
        return (np.asarray(theta_i_index) * n_o + np.asarray(o)) * n_p + np.asarray(p)

    def predictor(self, cols: NDArray[np.intp]) -> Callable:
        """A function ``x (n, d) -> (mean, variance, error)`` for the table columns ``cols``.

        ``mean`` (the curvature-corrected interpolant) and ``variance`` (the interpolated
        Monte Carlo variance plus the noise of the correction) have the shape ``(n, M)``;
        ``error`` ``(n, d, M)`` holds the remainder vectors ``e_k`` of the axes, whose outer
        products make the correlated part of the covariance (module docstring). Raises
        :class:`InferError` for a point outside the grid.
        """
        cols = np.asarray(cols, dtype=np.intp)
        f = self._f.reshape(-1, self._f.shape[-1])[:, cols]
        v = self._v.reshape(-1, self._v.shape[-1])[:, cols]
        curv = [
            (c[:, cols], vc[:, cols], r[:, cols])
            for c, vc, r in zip(self._curv, self._curv_var, self._curv_unc, strict=True)
        ]
        return lambda x: self._predict(np.atleast_2d(x), f, v, curv)

    def _predict(self, x, f, v, curv):
        n, d = x.shape
        idx = np.empty((n, d), dtype=np.intp)
        t = np.empty((n, d))
        h = np.empty((n, d))
        for k, (unk, u_nodes) in enumerate(zip(self.unknowns, self._u, strict=True)):
            u = unk.to_interp(x[:, k])
            lo, hi = u_nodes[0], u_nodes[-1]
            tol = _GRID_RTOL * max(1.0, abs(hi - lo))
            if np.any(~np.isfinite(u)) or np.any(u < lo - tol) or np.any(u > hi + tol):
                bad = x[:, k][~((u >= lo - tol) & (u <= hi + tol))]
                raise InferError(
                    f"{self.path}: {unk.path} = {bad[0]:g} is outside the surrogate grid "
                    f"[{self.nodes[k][0]:g}, {self.nodes[k][-1]:g}]"
                )
            u = np.clip(u, lo, hi)
            j = np.clip(np.searchsorted(u_nodes, u, side="right") - 1, 0, u_nodes.size - 2)
            idx[:, k] = j
            h[:, k] = u_nodes[j + 1] - u_nodes[j]
            t[:, k] = (u - u_nodes[j]) / h[:, k]
        mean = np.zeros((n, f.shape[1]))
        var = np.zeros_like(mean)
        err = np.zeros((n, d, f.shape[1]))
        q = 0.5 * t * (1.0 - t) * h * h  # (n, d): the remainder factor of each axis
        for bits in self._corners:
            w = np.prod(np.where(bits[None, :] == 1, t, 1.0 - t), axis=1)  # (n,)
            node = (idx + bits[None, :]) @ self._strides
            mean += w[:, None] * f[node]
            var += w[:, None] * v[node]
            for k, (c, vc, r) in enumerate(curv):
                wq = w * q[:, k]
                mean -= wq[:, None] * c[node]
                var += (wq * q[:, k])[:, None] * vc[node]
                err[:, k] += (wq / 3.0)[:, None] * r[node]  # t (1 - t) h^2 (h |f'''|) / 6
        return mean, var, err


def load_surrogate(path: str | os.PathLike, prior: PriorConfig) -> Surrogate:
    """Read a surrogate table and check it against the prior config.

    Parameters
    ----------
    path : str or os.PathLike
        An sss results file of a grid sweep over exactly the unknowns.
    prior : PriorConfig
        The prior config.

    Returns
    -------
    Surrogate

    Raises
    ------
    InferError
        A missing or unfinished table, another scene or binning, other swept paths, an
        axis with fewer than :data:`MIN_GRID_POINTS` points, or a prior box outside the grid.
    """
    from .io import load

    path = pathlib.Path(path)
    hint = (
        "build one with sss.infer.make_surrogate, or run the config of "
        "sss.infer.build_surrogate_config with run_sim.py"
    )
    if not path.is_file():
        raise InferError(f"{path}: surrogate table not found ({hint})")
    try:
        res = load(path)
        plan = parse_config(str(res.attrs["config_toml"]), source=f"{path}[config_toml]")
    except (OSError, KeyError, ValueError) as exc:
        raise InferError(f"{path}: not a readable sss results file ({exc})") from None
    if not res.done.all():
        raise InferError(
            f"{path}: {int((~res.done).sum())} of {res.cases} cases unfinished (rerun the "
            "same run_sim.py command to complete the table)"
        )
    swept = [k for axis in plan.sweep_axes for k in axis]
    single_axes = all(len(a) == 1 for a in plan.sweep_axes)
    if plan.sweep_mode != "grid" or not single_axes or set(swept) != set(prior.names):
        raise InferError(
            f"{path}: the table sweeps {swept} ({plan.sweep_mode} mode), the prior "
            f"{prior.source} has the unknowns {list(prior.names)}: the surrogate must be a "
            f"grid sweep over exactly the unknowns ({hint})"
        )
    sim, psim = plan.simulation, prior.plan.simulation
    if (sim.theta_o_bins, sim.phi_bins) != (psim.theta_o_bins, psim.phi_bins):
        raise InferError(
            f"{path}: {sim.theta_o_bins} x {sim.phi_bins} (theta_o x phi) bins, the prior "
            f"{prior.source} {psim.theta_o_bins} x {psim.phi_bins}: build the surrogate with "
            "the prior's binning"
        )
    theta_i = np.asarray(res.variables["theta_i"], dtype=np.float64)
    if _match_angles(prior.theta_i, theta_i) is None:
        raise InferError(
            f"{path}: theta_i = {theta_i.tolist()} deg lacks some of the prior's "
            f"simulation.theta_i = {prior.theta_i.tolist()}"
        )
    # the scene: case 0's stack must be the prior's with the case's unknowns (the other
    # parameters are shared by all cases of a sweep)
    params0 = {k: float(v) for k, v in res.params(0).items()}
    mismatch = _stack_difference(res.stack(0), prior.stack_at(params0))
    if mismatch:
        raise InferError(
            f"{path}: another scene than the prior {prior.source}: {mismatch} (table vs prior)"
        )
    # grid
    values = [sorted({float(res.params(i)[u.path]) for i in range(res.cases)})
              for u in prior.unknowns]  # fmt: skip
    nodes = [np.asarray(v) for v in values]
    for u, n in zip(prior.unknowns, nodes, strict=True):
        if n.size < MIN_GRID_POINTS:
            raise InferError(
                f"{path}: {u.path} has {n.size} grid point(s) (allowed: >= {MIN_GRID_POINTS}, "
                "needed to estimate the interpolation error)"
            )
        if u.interp_scale == "log1m" and n[-1] >= 1.0:
            raise InferError(
                f"{path}: {u.path} grid reaches {n[-1]:g}: albedo axes need values < 1 "
                "(interpolated in log(1 - albedo))"
            )
        if u.interp_scale == "log" and n[0] <= 0.0:
            raise InferError(f"{path}: {u.path} grid reaches {n[0]:g} <= 0 on a log axis")
        tol = _GRID_RTOL * max(abs(n[0]), abs(n[-1]), 1e-300)
        if u.low < n[0] - tol or u.high > n[-1] + tol:
            raise InferError(
                f"{path}: prior of {u.path} [{u.low:g}, {u.high:g}] is not inside the "
                f"surrogate grid [{n[0]:g}, {n[-1]:g}] (allowed: a prior box inside the grid)"
            )
    shape = tuple(n.size for n in nodes)
    if int(np.prod(shape)) != res.cases:
        raise InferError(f"{path}: {res.cases} cases do not form a full {shape} grid")
    table_shape = res.variables["brdf"].shape[1:]
    brdf = np.full(shape + table_shape, np.nan)
    var = np.full_like(brdf, np.nan)
    for i in range(res.cases):
        params = res.params(i)
        at = tuple(
            int(np.searchsorted(n, float(params[u.path])))
            for u, n in zip(prior.unknowns, nodes, strict=True)
        )
        brdf[at] = res.variables["brdf"][i]
        var[at] = np.square(res.variables["brdf_stderr"][i])
    if not (np.all(np.isfinite(brdf)) and np.all(np.isfinite(var))):
        raise InferError(f"{path}: the table has non-finite BRDF values or standard errors")
    return Surrogate(path, prior.unknowns, nodes, brdf, var, theta_i,
                     res.theta_o_edges, res.phi_edges)  # fmt: skip


def _stack_difference(a: Stack, b: Stack) -> str:
    """First difference between two stacks, '' if none."""
    if len(a.layers) != len(b.layers):
        return f"{len(a.layers)} layers vs {len(b.layers)}"

    def same(x: float | None, y: float | None) -> bool:
        if x is None or y is None:
            return x is None and y is None
        return x == y or math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12)

    for i, (la, lb) in enumerate(zip(a.layers, b.layers, strict=True)):
        for key in ("optical_depth", "albedo", "g", "n", "thickness", "mu_a", "mu_s"):
            if not same(getattr(la, key), getattr(lb, key)):
                return f"layer.{i}.{key} = {getattr(la, key)} vs {getattr(lb, key)}"
    if not same(a.n_above, b.n_above):
        return f"stack.n_above = {a.n_above} vs {b.n_above}"
    if not a.semi_infinite and not same(a.n_below, b.n_below):
        return f"stack.n_below = {a.n_below} vs {b.n_below}"
    return ""


def check_analytic(prior: PriorConfig, theta_i: Sequence[float]) -> tuple[bool, str, float]:
    """Whether the single-scatter model suffices over the whole prior box.

    :func:`sss.auto.choose` is asked at every corner of the box and at its centre, with the
    prior config's ``simulation.tolerance``.

    Parameters
    ----------
    prior : PriorConfig
        The prior config.
    theta_i : sequence of float
        Incident angles to model, degrees.

    Returns
    -------
    ok : bool
        True when single scattering is chosen at every point.
    reason : str
        Why (the first refusal, or the largest error bound).
    epsilon : float
        The largest relative error bound of the single-scatter model over the points
        (``inf`` when refused).
    """
    from .auto import choose

    tol = prior.plan.simulation.tolerance
    worst = 0.0
    for point in prior.corners:
        stack = prior.stack_at(point)
        choice = choose(stack, list(theta_i), tol)
        label = ", ".join(f"{k} = {v:g}" for k, v in point.items())
        if choice.method != "single-scattering":
            return False, f"at the prior-box point ({label}): {choice.reason}", math.inf
        est = choice.estimates
        worst = max(worst, est.get("single.R", 0.0), est.get("single.table", 0.0))
    return (
        True,
        f"sss.auto.choose picks single scattering at every corner and the centre of the prior "
        f"box (error bound <= {worst:.2%}, tolerance {tol:.2%})",
        worst,
    )


class _Analytic:
    """The direct single-scatter table as a forward model (module docstring)."""

    kind = "analytic"

    def __init__(self, prior: PriorConfig, theta_i: NDArray[np.float64], epsilon: float,
                 reason: str) -> None:  # fmt: skip
        self.prior = prior
        self.theta_i = np.asarray(theta_i, dtype=np.float64)
        self.theta_o_edges = prior.theta_o_edges
        self.phi_edges = prior.phi_edges
        self.epsilon = float(epsilon)
        self.reason = reason
        self.path = None

    def columns(self, theta_i_index, o, p) -> NDArray[np.intp]:
        n_o, n_p = self.theta_o_edges.size - 1, self.phi_edges.size - 1
        return (np.asarray(theta_i_index) * n_o + np.asarray(o)) * n_p + np.asarray(p)

    def predictor(self, cols: NDArray[np.intp]) -> Callable:
        """``x (n, d) -> (mean, variance, error)`` like :meth:`Surrogate.predictor`.

        ``variance`` is zero and ``error`` ``(n, 1, M)`` is ``epsilon * mean``.
        """
        from .analytic import single_scatter_brdf_table

        cols = np.asarray(cols, dtype=np.intp)
        names = [u.path for u in self.prior.unknowns]

        def predict(x: NDArray[np.float64]):
            x = np.atleast_2d(x)
            mean = np.empty((x.shape[0], cols.size))
            for r, row in enumerate(x):
                stack = self.prior.stack_at(dict(zip(names, row.tolist(), strict=True)))
                table = single_scatter_brdf_table(
                    stack, self.theta_i, self.theta_o_edges, self.phi_edges
                )
                mean[r] = table.reshape(-1)[cols]
            return mean, np.zeros_like(mean), (self.epsilon * mean)[:, None, :]

        return predict


# ----------------------------------------------------------------------------------------------
# Inference


@dataclass
class InferenceResult:
    """The outcome of :func:`infer`.

    Attributes
    ----------
    names : tuple of str
        The unknowns' paths, the order of :attr:`samples`' columns.
    unknowns : tuple of Unknown
        The unknowns with their priors.
    median, p16, p84 : dict of str to float
        Posterior median and 16/84 percentiles per unknown, natural units.
    percentiles : dict of str to dict of float to float
        The :data:`PERCENTILES` (2.5, 16, 50, 84, 97.5) per unknown.
    samples : numpy.ndarray
        Posterior samples after burn-in and thinning, natural units, ``(n, d)``.
    map_params : dict of str to float
        The sample of highest posterior density met by the chain.
    acceptance_fraction : float
        Mean acceptance fraction of the walkers.
    autocorr_time : dict of str to float
        Integrated autocorrelation time per unknown, in steps (``tol=0`` estimate).
    warnings : list of str
        Everything doubtful (also issued with :func:`warnings.warn`).
    model : str
        ``"surrogate"`` or ``"analytic"``.
    model_reason : str
        Why and which forward model.
    n_walkers, n_steps, burn_in, thin, seed : int
        Sampler settings and the discarded / thinning steps.
    chain_path : pathlib.Path or None
        The HDF5 file of the chain.
    n_data : int
        Number of data.
    chi2_map : float
        ``sum (d - m)^2 / V`` at :attr:`map_params`.
    data : Observations
        The data.
    prior : PriorConfig
        The prior config.
    """

    names: tuple[str, ...]
    unknowns: tuple[Unknown, ...]
    median: dict[str, float]
    p16: dict[str, float]
    p84: dict[str, float]
    percentiles: dict[str, dict[float, float]]
    samples: NDArray[np.float64]
    map_params: dict[str, float]
    acceptance_fraction: float
    autocorr_time: dict[str, float]
    warnings: list[str]
    model: str
    model_reason: str
    n_walkers: int
    n_steps: int
    burn_in: int
    thin: int
    seed: int
    chain_path: pathlib.Path | None
    n_data: int
    chi2_map: float
    data: Observations = field(repr=False)
    prior: PriorConfig = field(repr=False)
    forward: Any = field(repr=False, default=None)

    def interval(self, name: str, level: float = 0.95) -> tuple[float, float]:
        """Central credible interval of one unknown from :attr:`samples`.

        Parameters
        ----------
        name : str
            The unknown's path.
        level : float
            Probability content, in (0, 1).

        Returns
        -------
        tuple of float
            ``(lower, upper)``, natural units.
        """
        if not 0.0 < level < 1.0:
            raise ValueError(f"level = {level!r} outside allowed range (0, 1)")
        col = self.samples[:, self.names.index(name)]
        q = 50.0 * (1.0 - level)
        lo, hi = np.percentile(col, [q, 100.0 - q])
        return float(lo), float(hi)

    def summary(self) -> str:
        """A text table: prior, median, 16/84 and 2.5/97.5 percentiles, tau per unknown."""
        w = max(12, *(len(n) for n in self.names))
        head = (
            f"{'parameter':<{w}s}  {'prior':<26s}  {'median':>10s}  {'16%':>10s}  "
            f"{'84%':>10s}  {'2.5%':>10s}  {'97.5%':>10s}  {'tau':>7s}"
        )
        lines = [head, "-" * len(head)]
        for u in self.unknowns:
            q = self.percentiles[u.path]
            lines.append(
                f"{u.path:<{w}s}  {u.describe():<26s}  {q[50.0]:10.5g}  {q[16.0]:10.5g}  "
                f"{q[84.0]:10.5g}  {q[2.5]:10.5g}  {q[97.5]:10.5g}  "
                f"{self.autocorr_time[u.path]:7.3g}"
            )
        lines.append(
            f"model: {self.model} ({self.model_reason}); data: {self.n_data} bins of "
            f"{self.data.source}; chi2 at MAP = {self.chi2_map:.4g}"
        )
        lines.append(
            f"emcee: {self.n_walkers} walkers x {self.n_steps} steps, burn-in {self.burn_in}, "
            f"thin {self.thin}, {self.samples.shape[0]} samples, mean acceptance "
            f"{self.acceptance_fraction:.3f}, seed {self.seed}"
            + (f"; chain in {self.chain_path}" if self.chain_path else "")
        )
        for note in self.warnings:
            lines.append(f"warning: {note}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """The summary as plain Python objects (JSON-ready)."""
        return {
            "parameters": {
                u.path: {
                    "prior": u.prior,
                    "low": u.low,
                    "high": u.high,
                    "median": self.median[u.path],
                    "p16": self.p16[u.path],
                    "p84": self.p84[u.path],
                    "percentiles": {str(k): v for k, v in self.percentiles[u.path].items()},
                    "map": self.map_params[u.path],
                    "autocorr_time": self.autocorr_time[u.path],
                }
                for u in self.unknowns
            },
            "model": self.model,
            "model_reason": self.model_reason,
            "acceptance_fraction": self.acceptance_fraction,
            "n_walkers": self.n_walkers,
            "n_steps": self.n_steps,
            "burn_in": self.burn_in,
            "thin": self.thin,
            "seed": self.seed,
            "n_data": self.n_data,
            "chi2_map": self.chi2_map,
            "data": self.data.source,
            "prior_config": str(self.prior.source),
            "warnings": list(self.warnings),
        }


def _forward_model(
    prior: PriorConfig,
    obs: Observations,
    model: str,
    surrogate: str | os.PathLike | None,
) -> tuple[Any, NDArray[np.intp]]:
    """The forward model and the data's columns in its table."""
    sur_path = pathlib.Path(surrogate) if surrogate is not None else prior.surrogate
    chosen = None
    refusal = ""
    if model in ("analytic", "auto"):
        ok, reason, eps = check_analytic(prior, obs.theta_i)
        if ok:
            chosen = _Analytic(prior, obs.theta_i, eps, reason)
        elif model == "analytic":
            raise InferError(
                f'{prior.source}: infer.model = "analytic" refused: the single-scatter model '
                f"does not meet simulation.tolerance over the whole prior box; {reason} (use "
                'model = "surrogate" with a surrogate table)'
            )
        else:
            refusal = reason
    if chosen is None:
        if sur_path is None:
            why = (
                f"the analytic model is refused ({refusal})"
                if refusal
                else f'infer.model = "{model}" needs one'
            )
            raise InferError(
                f"{prior.source}: no surrogate table (infer.surrogate or the surrogate "
                f"argument) and {why}; build a surrogate with sss.infer.make_surrogate or "
                "sss.infer.build_surrogate_config + run_sim.py"
            )
        chosen = load_surrogate(sur_path, prior)
        if refusal:
            chosen.reason += f"; analytic refused: {refusal}"
    tmap = _match_angles(obs.theta_i, chosen.theta_i)
    if tmap is None:  # pragma: no cover - load_data and load_surrogate checked this
        raise InferError(f"{obs.source}: theta_i not in the forward model's table")
    return chosen, chosen.columns(tmap[obs.ti], obs.o, obs.p)


class _LogPosterior:
    """Vectorized log posterior in the sampler coordinates (flat prior inside the box)."""

    def __init__(self, unknowns: Sequence[Unknown], predict: Callable, f, sigma) -> None:
        self.unknowns = tuple(unknowns)
        self.lo = np.array([float(u.to_sampler(u.low)) for u in self.unknowns])
        self.hi = np.array([float(u.to_sampler(u.high)) for u in self.unknowns])
        self.predict = predict
        self.f = np.asarray(f, dtype=np.float64)
        self.s2 = np.square(np.asarray(sigma, dtype=np.float64))

    def natural(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        z = np.atleast_2d(z)
        return np.column_stack([u.from_sampler(z[:, k]) for k, u in enumerate(self.unknowns)])

    def chi2_logl(self, x: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        """``chi2`` and ``log L`` with the covariance ``diag(D) + sum_k e_k e_k^T``.

        Woodbury: with ``K = I + E D^-1 E^T`` (``r x r``) and ``b = E D^-1 (d - m)``,
        ``chi2 = sum (d - m)^2 / D - b^T K^-1 b`` and
        ``log det C = sum log D + log det K``.
        """
        mean, var, err = self.predict(x)
        diag = self.s2[None, :] + var  # (n, M)
        resid = self.f[None, :] - mean
        scaled = err / diag[:, None, :]  # (n, r, M): E D^-1
        k_mat = np.eye(err.shape[1])[None] + np.einsum("nrm,nsm->nrs", scaled, err)
        b = np.einsum("nrm,nm->nr", scaled, resid)
        chi2 = np.sum(resid * resid / diag, axis=1) - np.einsum(
            "nr,nr->n", b, np.linalg.solve(k_mat, b[..., None])[..., 0]
        )
        logdet = np.sum(np.log(diag), axis=1) + np.linalg.slogdet(k_mat)[1]
        return chi2, -0.5 * (chi2 + logdet + resid.shape[1] * math.log(2.0 * math.pi))

    def __call__(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        z = np.atleast_2d(np.asarray(z, dtype=np.float64))
        out = np.full(z.shape[0], -np.inf)
        inside = np.all((z >= self.lo) & (z <= self.hi) & np.isfinite(z), axis=1)
        if inside.any():
            _, logl = self.chi2_logl(self.natural(z[inside]))
            out[inside] = np.where(np.isfinite(logl), logl, -np.inf)
        return out


def _moves() -> list:
    """emcee proposal mixture: differential evolution, with mode hopping, and snooker moves.

    The stretch move cannot carry a walker across a deep valley to a mode on the far side of
    the other walkers (it lands between them); a surrogate likelihood has such secondary
    modes (at cell centres, where the interpolation-error allowance is largest). A
    differential-evolution move with ``gamma = 1`` jumps by the exact difference of two
    walkers, moving a walker of one mode into another (ter Braak 2006); the snooker move
    adds large, direction-adaptive steps.
    """
    import emcee

    return [
        (emcee.moves.DEMove(), 0.7),
        (emcee.moves.DEMove(gamma0=1.0), 0.1),
        (emcee.moves.DESnookerMove(), 0.2),
    ]


def infer(
    data: Result | Results | str | os.PathLike,
    prior_config: str | os.PathLike | PriorConfig,
    *,
    surrogate: str | os.PathLike | None = None,
    n_walkers: int = 32,
    n_steps: int = 3000,
    seed: int = 0,
    out: str | os.PathLike | None = None,
    progress: bool = False,
    data_case: int = 0,
    model: str | None = None,
) -> InferenceResult:
    """Sample the posterior of the unknown layer parameters given a measured BRDF.

    Parameters
    ----------
    data : Result or sss.io.Results or str or os.PathLike
        An sss HDF5 table (case ``data_case``), a :class:`~sss.result.Result`, or a CSV file
        (module docstring).
    prior_config : str or os.PathLike or PriorConfig
        The prior config (scene plus ``[infer]``).
    surrogate : str or os.PathLike, optional
        Surrogate table; overrides ``infer.surrogate``.
    n_walkers : int
        emcee walkers (>= 2 x number of unknowns, even).
    n_steps : int
        Steps per walker.
    seed : int
        Seed of everything random (walker start, emcee's generator, thinning is
        deterministic).
    out : str or os.PathLike, optional
        HDF5 file for the chain (:class:`emcee.backends.HDFBackend`, group ``mcmc``,
        sampler coordinates) and the posterior samples (group ``infer``, natural units);
        replaced if it exists.
    progress : bool
        Show emcee's progress bar.
    data_case : int
        Case of an HDF5 data table.
    model : str, optional
        Overrides ``infer.model`` (one of :data:`MODELS`).

    Returns
    -------
    InferenceResult

    Raises
    ------
    sss.config.ConfigError
        A bad prior config.
    InferError
        Bad data, a missing or mismatched surrogate, a prior outside its grid, a refused
        analytic model.
    ValueError
        Bad sampler settings or argument types (``n_walkers``, ``n_steps``, ``seed``,
        ``data_case`` not integers in their ranges; a chain larger than half of this
        machine's memory, :func:`sss.mcmc.check_chain_size`; ``prior_config`` or
        ``surrogate`` not paths).
    """
    import emcee

    if not isinstance(prior_config, (str, os.PathLike, PriorConfig)):
        raise ValueError(
            f"prior_config must be the path of a prior config or a PriorConfig, got "
            f"{type(prior_config).__name__}"
        )
    if surrogate is not None and not isinstance(surrogate, (str, os.PathLike)):
        raise ValueError(
            f"surrogate must be the path of a surrogate table or None, got "
            f"{type(surrogate).__name__}"
        )
    n_walkers = check_int("n_walkers", n_walkers, 1)
    n_steps = check_int("n_steps", n_steps, 2)
    seed = check_int("seed", seed, 0)
    data_case = check_int("data_case", data_case, 0)
    prior = prior_config if isinstance(prior_config, PriorConfig) else load_prior(prior_config)
    d = len(prior.unknowns)
    if n_walkers < 2 * d or n_walkers % 2:
        raise ValueError(f"n_walkers = {n_walkers} (allowed: an even number >= 2 x {d} unknowns)")
    _mcmc.check_chain_size(n_walkers, n_steps, d)
    if model is not None and model not in MODELS:
        raise ValueError(f"model = {model!r} (allowed: {', '.join(MODELS)})")
    which = model or prior.model
    obs = load_data(data, prior, data_case)
    forward, cols = _forward_model(prior, obs, which, surrogate)
    post = _LogPosterior(prior.unknowns, forward.predictor(cols), obs.f, obs.sigma)

    rng = np.random.default_rng(seed)
    p0 = post.lo + (post.hi - post.lo) * rng.random((n_walkers, d))
    backend = None
    chain_path = None
    if out is not None:
        import h5py

        chain_path = pathlib.Path(out)
        chain_path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(chain_path, "w"):
            pass
        backend = emcee.backends.HDFBackend(str(chain_path), name="mcmc")
        backend.reset(n_walkers, d)
    # pre-run from the prior draw; walkers left far below the best are moved onto others
    pre = emcee.EnsembleSampler(n_walkers, d, post, vectorize=True, moves=_moves())
    # emcee draws from its own RandomState; seed it from the Generator (reproducible).
    pre.random_state = np.random.RandomState(int(rng.integers(2**32))).get_state()
    n_pre = max(PRE_RUN_MIN_STEPS, math.ceil(PRE_RUN_FRACTION * n_steps))
    state = pre.run_mcmc(p0, n_pre, progress=progress)
    p1, lp1 = np.array(state.coords), np.array(state.log_prob)
    if not np.isfinite(lp1).any():
        raise InferError(
            f"{obs.source}: the likelihood is zero (log L = -inf or NaN) at every walker after "
            f"the {n_pre}-step pre-run: the data values or standard errors are out of the range "
            "the forward model's floats can compare (allowed: finite chi2 somewhere in the "
            "prior box)"
        )
    notes = list(obs.notes)
    far = lp1 < np.max(lp1) - STUCK_LOG_PROB * max(1, d)
    if far.any():
        good = np.flatnonzero(~far)
        spread = np.std(p1[good], axis=0) if good.size > 1 else 1e-6 * (post.hi - post.lo)
        spread = np.where(spread > 0, spread, 1e-6 * (post.hi - post.lo))
        src = rng.choice(good, size=int(far.sum()))
        p1[far] = p1[src] + 1e-3 * spread * rng.standard_normal((int(far.sum()), d))
        p1 = np.clip(p1, post.lo, post.hi)
        notes.append(
            f"{int(far.sum())} of {n_walkers} walkers ended the {n_pre}-step pre-run far "
            f"below the best log posterior (by > {STUCK_LOG_PROB * max(1, d):g}, a secondary "
            "mode) and were restarted next to the others"
        )
    sampler = emcee.EnsembleSampler(
        n_walkers, d, post, vectorize=True, backend=backend, moves=_moves()
    )
    sampler.random_state = np.random.RandomState(int(rng.integers(2**32))).get_state()
    sampler.run_mcmc(p1, n_steps, progress=progress)
    tau, burn, thin = chain_layout(sampler, n_steps, notes, "unknown")
    z = sampler.get_chain(discard=burn, thin=thin, flat=True)
    samples = post.natural(z)
    acceptance = float(np.mean(sampler.acceptance_fraction))
    if acceptance < 0.1:
        notes.append(f"low mean acceptance fraction {acceptance:.3f} (< 0.1)")
    kept_lp = sampler.get_log_prob(discard=burn)  # (steps, walkers)
    stuck = np.mean(kept_lp, axis=0) < np.max(kept_lp) - STUCK_LOG_PROB * max(1, d)
    if stuck.any():
        notes.append(
            f"{int(stuck.sum())} of {n_walkers} walkers stayed in a region of much lower "
            f"posterior density (mean log posterior below the best by more than "
            f"{STUCK_LOG_PROB * max(1, d):g}): a secondary mode or stuck walkers; run longer"
        )
    log_p = sampler.get_log_prob(flat=True)
    best = int(np.argmax(log_p))
    x_map = post.natural(sampler.get_chain(flat=True)[best])
    chi2_map = float(post.chi2_logl(x_map)[0][0])
    noise_ratio = float(np.median(post.predict(x_map)[1][0] / post.s2))
    if noise_ratio > SURROGATE_NOISE_RATIO and math.isfinite(noise_ratio):
        notes.append(
            f"the surrogate's Monte Carlo variance is {noise_ratio:.2g} x the data's (median "
            "over the bins, at the MAP): a noisy surrogate lets the posterior follow the noise "
            "of its grid nodes, and credible intervals come out too narrow along weakly "
            "constrained directions; rebuild it with about "
            f"{math.ceil(noise_ratio / SURROGATE_NOISE_RATIO)} x its photons (make_surrogate "
            "photons=...)"
        )
    for note in notes:
        warnings.warn(f"infer: {note}", UserWarning, stacklevel=2)

    names = prior.names
    q = np.percentile(samples, PERCENTILES, axis=0)
    percentiles = {
        n: {p: float(q[j, k]) for j, p in enumerate(PERCENTILES)} for k, n in enumerate(names)
    }
    result = InferenceResult(
        names=names,
        unknowns=prior.unknowns,
        median={n: percentiles[n][50.0] for n in names},
        p16={n: percentiles[n][16.0] for n in names},
        p84={n: percentiles[n][84.0] for n in names},
        percentiles=percentiles,
        samples=samples,
        map_params={n: float(x_map[0, k]) for k, n in enumerate(names)},
        acceptance_fraction=acceptance,
        autocorr_time={n: float(tau[k]) for k, n in enumerate(names)},
        warnings=notes,
        model=forward.kind,
        model_reason=forward.reason,
        n_walkers=n_walkers,
        n_steps=n_steps,
        burn_in=burn,
        thin=thin,
        seed=int(seed),
        chain_path=chain_path,
        n_data=obs.size,
        chi2_map=chi2_map,
        data=obs,
        prior=prior,
        forward=forward,
    )
    if chain_path is not None:
        _write_chain_info(chain_path, result)
    return result


def _write_chain_info(path: pathlib.Path, result: InferenceResult) -> None:
    """Attributes of the chain group and the natural-unit samples next to it."""
    import h5py

    with h5py.File(path, "a") as f:
        g = f["mcmc"]
        g.attrs["parameter_names"] = json.dumps(list(result.names))
        g.attrs["coordinates"] = json.dumps({u.path: u.sample_scale for u in result.unknowns})
        g.attrs["note"] = (
            "emcee chain in the sampler coordinates: x for uniform priors, log(x) for "
            "loguniform ones (see 'coordinates'); natural-unit samples after burn-in and "
            "thinning are in /infer/samples"
        )
        info = f.require_group("infer")
        ds = info.create_dataset("samples", data=result.samples)
        ds.attrs["columns"] = json.dumps(list(result.names))
        info.attrs["summary_json"] = json.dumps(result.to_dict())


# ----------------------------------------------------------------------------------------------
# Surrogate construction


def build_surrogate_config(
    prior_config: str | os.PathLike | PriorConfig,
    points_per_axis: int | Mapping[str, int] = 5,
    *,
    photons: int | None = None,
) -> str:
    """The TOML text of the sweep config whose table is the surrogate of a prior config.

    The scene of the prior config with a grid ``[sweep]`` over the unknowns spanning the
    prior box, nodes from :func:`grid_nodes` (uniform in the interpolation coordinate). Run
    it with ``run_sim.py CONFIG --out TABLE.h5`` and name the table in ``infer.surrogate``
    (or use :func:`make_surrogate`).

    Parameters
    ----------
    prior_config : str or os.PathLike or PriorConfig
        The prior config.
    points_per_axis : int or mapping of str to int
        Nodes per unknown (>= :data:`MIN_GRID_POINTS`), one number for all or per path.
    photons : int, optional
        ``simulation.photons`` of the sweep (default: the prior config's).

    Returns
    -------
    str
        TOML text (checked with :func:`sss.config.parse_config`).
    """
    prior = prior_config if isinstance(prior_config, PriorConfig) else load_prior(prior_config)
    raw = copy.deepcopy(prior.raw)
    for u in prior.unknowns:
        parts = u.path.split(".")
        if parts[0] == "layer":
            raw["layer"][int(parts[1])].pop(parts[2], None)
        else:
            raw.get("stack", {}).pop(parts[1], None)
    sweep: dict[str, Any] = {"mode": "grid"}
    for u in prior.unknowns:
        n = (
            points_per_axis.get(u.path, 5)
            if isinstance(points_per_axis, Mapping)
            else points_per_axis
        )
        sweep[u.path] = [float(v) for v in grid_nodes(u, n)]
    raw["sweep"] = sweep
    if photons is not None:
        raw.setdefault("simulation", {})["photons"] = int(photons)
    raw.pop("output", None)
    text = (
        f"# Surrogate sweep for the prior config {prior.source} (sss.infer).\n"
        "# Run: python run_sim.py THIS_FILE --out TABLE.h5, then set infer.surrogate = "
        '"TABLE.h5".\n'
        "# Nodes are uniform in log(1 - albedo) for albedos, in log(x) for loguniform priors.\n"
        + tomli_w.dumps(raw)
    )
    parse_config(text, source=f"surrogate config of {prior.source}")
    return text


def make_surrogate(
    prior_config: str | os.PathLike,
    out_h5: str | os.PathLike,
    points_per_axis: int | Mapping[str, int] = 5,
    photons: int | None = None,
    *,
    overwrite: bool = False,
) -> pathlib.Path:
    """Build a surrogate table: write its sweep config next to ``out_h5`` and run it.

    Parameters
    ----------
    prior_config : str or os.PathLike
        The prior config.
    out_h5 : str or os.PathLike
        The table to write; the config goes to the same name with ``.toml``.
    points_per_axis : int or mapping of str to int
        Nodes per unknown (:func:`build_surrogate_config`).
    photons : int, optional
        Photons per incident angle and case (default: the prior config's).
    overwrite : bool
        Replace an existing table instead of resuming it.

    Returns
    -------
    pathlib.Path
        The table.

    Raises
    ------
    RuntimeError
        When ``run_sim.py`` fails.
    """
    from .cli import main as run_main

    out = pathlib.Path(out_h5)
    out.parent.mkdir(parents=True, exist_ok=True)
    config = out.with_suffix(".toml")
    config.write_text(build_surrogate_config(prior_config, points_per_axis, photons=photons),
                      encoding="utf-8")  # fmt: skip
    argv = [str(config), "--out", str(out), "--quiet"] + (["--overwrite"] if overwrite else [])
    status = run_main(argv)
    if status != 0:
        raise RuntimeError(f"run_sim.py {' '.join(argv)} failed with exit status {status}")
    return out


# ----------------------------------------------------------------------------------------------
# Figures


def _label(path: str) -> str:
    return path.replace("layer.", "L").replace(".", " ")


def corner_plot(
    result: InferenceResult,
    path: str | os.PathLike,
    *,
    truths: Mapping[str, float] | None = None,
) -> pathlib.Path:
    """Pair plot of the posterior samples, PNG.

    Uses the ``corner`` package if it is installed; otherwise a matplotlib pair plot:
    histograms on the diagonal (median and 16/84 percentiles dashed), 2-D histogram
    contours (39% and 86% of the samples, the 1 and 2 sigma levels of a 2-D Gaussian) over
    the scattered samples below it. Loguniform unknowns get log axes.

    Parameters
    ----------
    result : InferenceResult
        The inference.
    path : str or os.PathLike
        Output PNG; parent folders are created.
    truths : mapping of str to float, optional
        Values to mark (e.g. the truth of a test).

    Returns
    -------
    pathlib.Path
        The written file.
    """
    out = pathlib.Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    labels = [_label(n) for n in result.names]
    truth = None if truths is None else [truths.get(n, np.nan) for n in result.names]
    try:
        import corner  # type: ignore[import-not-found]
    except ImportError:
        corner = None
    if corner is not None:  # pragma: no cover - not installed in the test environment
        fig = corner.corner(result.samples, labels=labels, truths=truth,
                            quantiles=[0.16, 0.5, 0.84], show_titles=True)  # fmt: skip
        fig.savefig(out, dpi=120)
        return out
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .plot import DPI

    d = len(result.names)
    fig = Figure(figsize=(2.6 * d + 0.8, 2.6 * d + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(d, d, squeeze=False)
    s = result.samples
    logs = [u.prior == "loguniform" for u in result.unknowns]
    for i in range(d):
        for j in range(d):
            ax = axes[i, j]
            if j > i:
                ax.set_axis_off()
                continue
            xi = s[:, j]
            if i == j:
                bins = np.geomspace(xi.min(), xi.max(), 31) if logs[j] and xi.min() > 0 else 30
                ax.hist(xi, bins=bins, histtype="stepfilled", color="tab:blue", alpha=0.6)
                q = result.percentiles[result.names[j]]
                for p, ls in ((16.0, "--"), (50.0, "-"), (84.0, "--")):
                    ax.axvline(q[p], color="black", lw=1.0, ls=ls)
                ax.set_yticks([])
                ax.set_title(
                    f"{labels[j]} = {q[50.0]:.4g} (+{q[84.0] - q[50.0]:.2g} / "
                    f"-{q[50.0] - q[16.0]:.2g})",
                    fontsize=8,
                )
                if truth is not None and np.isfinite(truth[j]):
                    ax.axvline(truth[j], color="tab:red", lw=1.2)
            else:
                yi = s[:, i]
                ax.plot(xi, yi, ".", ms=1.5, color="tab:blue", alpha=0.25, rasterized=True)
                _contours(ax, xi, yi, logs[j], logs[i])
                if truth is not None and np.isfinite(truth[j]) and np.isfinite(truth[i]):
                    ax.plot(truth[j], truth[i], "s", color="tab:red", ms=5)
            if logs[j]:
                ax.set_xscale("log")
            if i != j and logs[i]:
                ax.set_yscale("log")
            if i == d - 1:
                ax.set_xlabel(labels[j], fontsize=9)
            if j == 0 and i > 0:
                ax.set_ylabel(labels[i], fontsize=9)
            ax.tick_params(labelsize=7)
    fig.suptitle(f"posterior ({result.model}), {s.shape[0]} samples", fontsize=10)
    fig.savefig(out, dpi=DPI)
    return out


def _contours(ax: Any, x: NDArray, y: NDArray, logx: bool, logy: bool) -> None:
    """Contours holding 39% and 86% of the samples (2-D histogram, highest density)."""
    if x.size < 50 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return
    tx = np.log(x) if logx else x
    ty = np.log(y) if logy else y
    h, ex, ey = np.histogram2d(tx, ty, bins=20)
    flat = np.sort(h.ravel())[::-1]
    cum = np.cumsum(flat) / flat.sum()
    levels = sorted(
        {float(flat[min(np.searchsorted(cum, p), flat.size - 1)]) for p in (0.86, 0.39)}
    )
    levels = [lv for lv in levels if lv > 0]
    if len(levels) < 1:
        return
    cx, cy = _centres(ex), _centres(ey)
    if logx:
        cx = np.exp(cx)
    if logy:
        cy = np.exp(cy)
    try:
        ax.contour(cx, cy, h.T, levels=levels, colors="black", linewidths=0.8)
    except ValueError:  # pragma: no cover - degenerate histogram
        pass


def predictive_plot(
    result: InferenceResult,
    path: str | os.PathLike,
    *,
    n_draws: int = 100,
) -> pathlib.Path:
    """Posterior predictive BRDF in the plane of incidence against the data, PNG.

    One panel per incident angle of the data, with the cut of
    :func:`sss.plot.plane_of_incidence` (light side at negative viewing angles): the data
    with 1-sigma error bars, the median and the 16-84 percentile band of the forward model
    over ``n_draws`` posterior samples, and the model at the MAP sample with its own
    uncertainty (surrogate noise and interpolation error, or the analytic model error) as a
    grey band.

    Parameters
    ----------
    result : InferenceResult
        The inference.
    path : str or os.PathLike
        Output PNG; parent folders are created.
    n_draws : int
        Posterior samples drawn (seeded by ``result.seed``).

    Returns
    -------
    pathlib.Path
        The written file.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .plot import DPI, plane_of_incidence

    out = pathlib.Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    obs, fwd = result.data, result.forward
    edges_o, edges_p = obs.theta_o_edges, obs.phi_edges
    n_o, n_p = edges_o.size - 1, edges_p.size - 1
    f_tab, s_tab = obs.table()
    rng = np.random.default_rng(result.seed)
    pick = rng.choice(result.samples.shape[0], size=min(n_draws, result.samples.shape[0]),
                      replace=False)  # fmt: skip
    draws = result.samples[pick]
    x_map = np.array([[result.map_params[n] for n in result.names]])
    tmap = _match_angles(obs.theta_i, fwd.theta_i)
    n_t = obs.theta_i.size
    fig = Figure(figsize=(4.2 * n_t + 0.6, 3.8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, n_t, squeeze=False)[0]
    for k in range(n_t):
        ax = axes[k]
        oo, pp = np.meshgrid(np.arange(n_o), np.arange(n_p), indexing="ij")
        cols = fwd.columns(np.full(oo.size, tmap[k]), oo.ravel(), pp.ravel())
        predict = fwd.predictor(cols)
        mean = predict(draws)[0]
        mean = mean.reshape(-1, n_o, n_p)
        b_mean, b_var, b_err = predict(x_map)
        best = b_mean.reshape(n_o, n_p)
        model_sd = np.sqrt(b_var[0] + np.sum(np.square(b_err[0]), axis=0)).reshape(n_o, n_p)
        angle, cut, (light, mirror) = plane_of_incidence(mean, edges_o, edges_p)
        _, best_cut, _ = plane_of_incidence(best, edges_o, edges_p)
        _, sd_cut, _ = plane_of_incidence(model_sd, edges_o, edges_p)
        if np.any(sd_cut > 0):
            ax.fill_between(angle, best_cut - sd_cut, best_cut + sd_cut, color="0.6",
                            alpha=0.25, lw=0, label="MAP ± model uncertainty")  # fmt: skip
        _, d_cut, _ = plane_of_incidence(f_tab[k], edges_o, edges_p)
        _, e_cut, _ = plane_of_incidence(s_tab[k], edges_o, edges_p)
        lo, med, hi = np.percentile(cut, [16.0, 50.0, 84.0], axis=0)
        ax.fill_between(angle, lo, hi, color="tab:orange", alpha=0.35, lw=0,
                        label="posterior predictive 16-84%")  # fmt: skip
        ax.plot(angle, med, "-", color="tab:orange", lw=1.2, label="median")
        ax.plot(angle, best_cut, ":", color="black", lw=1.0, label="MAP")
        ok = np.isfinite(d_cut)
        ax.errorbar(angle[ok], d_cut[ok], yerr=e_cut[ok], fmt="o", ms=3.5, color="tab:blue",
                    capsize=2.0, label="data (±1 sigma)")  # fmt: skip
        ax.axvline(-obs.theta_i[k], color="0.6", lw=0.8, ls=":", zorder=0)
        ax.axvline(obs.theta_i[k], color="0.6", lw=0.8, ls=":", zorder=0)
        ax.set_xlim(-90.0, 90.0)
        ax.set_xticks([-90, -60, -30, 0, 30, 60, 90])
        ax.set_title(rf"$\theta_i$ = {obs.theta_i[k]:g}$\degree$", fontsize=10)
        ax.grid(True, color="0.92", lw=0.6)
        ax.tick_params(labelsize=8)
        if k == 0:
            ax.set_ylabel(r"$f_r$ [1/sr]")
            ax.legend(fontsize=7, frameon=False)
    fig.supxlabel(
        r"viewing angle $\theta_o$ [deg] (negative: light side, $\phi$ bin "
        f"[{edges_p[light]:g}, {edges_p[light + 1]:g}]; positive: mirror side, "
        f"[{edges_p[mirror]:g}, {edges_p[mirror + 1]:g}])",
        fontsize=9,
    )
    values = ", ".join(
        f"{_label(n)} = {result.median[n]:.4g} [{result.p16[n]:.4g}, {result.p84[n]:.4g}]"
        for n in result.names
    )
    fig.suptitle(f"{result.model}: {values}", fontsize=9)
    fig.savefig(out, dpi=DPI)
    return out


# ----------------------------------------------------------------------------------------------
# Command line


EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``run_sim.py infer``."""
    p = argparse.ArgumentParser(
        prog="run_sim.py infer",
        description="Infer layer parameters from a measured BRDF (emcee posterior over the "
        "unknowns of a prior config's [infer] table).",
        epilog="examples:\n"
        "  run_sim.py infer measured.h5 --prior configs/infer/albedo_prior.toml\n"
        "  run_sim.py infer measured.csv --prior prior.toml --out chain.h5 --plots figs\n"
        "CSV columns: theta_i, theta_o, phi (deg, bin centres), f_r, sigma (1/sr).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("data", type=pathlib.Path, help="sss HDF5 table or CSV file of the BRDF")
    p.add_argument("--prior", type=pathlib.Path, required=True,
                   help="prior config: the scene plus an [infer] table")  # fmt: skip
    p.add_argument("--out", type=pathlib.Path, default=None, help="HDF5 file for the chain")
    p.add_argument("--steps", type=_positive("--steps"), default=3000, help="steps per walker")
    p.add_argument("--walkers", type=_positive("--walkers"), default=32, help="emcee walkers")
    p.add_argument("--seed", type=_seed, default=0, help="random seed")
    p.add_argument("--plots", type=pathlib.Path, default=None,
                   help="folder for corner.png and predictive.png")  # fmt: skip
    p.add_argument("--case", type=int, default=0, help="case of an HDF5 data table")
    p.add_argument("--surrogate", type=pathlib.Path, default=None,
                   help="surrogate table (overrides infer.surrogate)")  # fmt: skip
    p.add_argument("--model", choices=MODELS, default=None, help="overrides infer.model")
    p.add_argument("--progress", action="store_true", help="show emcee's progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``run_sim.py infer DATA --prior CONFIG [options]``: print the posterior summary.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments after ``infer`` (default ``sys.argv[1:]``; a leading ``"infer"`` is
        skipped).

    Returns
    -------
    int
        0 on success; 2 for bad input (missing file, bad prior table, data outside the
        surrogate grid, bad options), with a message on stderr; 1 for a failure at run time.
    """
    args_in = list(sys.argv[1:] if argv is None else argv)
    if args_in and args_in[0] == "infer":
        args_in = args_in[1:]
    parser = build_parser()
    try:
        args = parser.parse_args(args_in)
    except SystemExit as exc:
        return int(exc.code or 0)
    if not args.prior.is_file():
        print(f"error: {args.prior}: prior config not found", file=sys.stderr)
        return EXIT_USAGE
    if not args.data.is_file():
        print(f"error: {args.data}: data file not found", file=sys.stderr)
        return EXIT_USAGE
    from .diskspace import output_problem

    # checked before the sampling, not by a traceback (or an exit 1) after it
    files = {"--out": (args.out, args.out)}  # option: (its value, the file written)
    if args.plots is not None:  # the plots' folder: a file in it
        files["--plots"] = (args.plots, args.plots / "corner.png")
    for option, (given, target) in files.items():
        why = None if target is None else output_problem(target)
        if why:
            print(f"error: {option} = {given}: {why}", file=sys.stderr)
            return EXIT_USAGE
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = infer(
                args.data, args.prior, surrogate=args.surrogate, n_walkers=args.walkers,
                n_steps=args.steps, seed=args.seed, out=args.out, progress=args.progress,
                data_case=args.case, model=args.model,
            )  # fmt: skip
    except ConfigError as exc:
        for line in exc.problems:
            print(f"error: {line}", file=sys.stderr)
        return EXIT_USAGE
    except (InferError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # a run-time failure: a message, never a traceback
        if os.environ.get("SSS_DEBUG"):
            raise
        print(f"error: inference failed: {type(exc).__name__}: {exc} (set SSS_DEBUG=1 for "
              "the traceback)", file=sys.stderr)  # fmt: skip
        return EXIT_FAILURE
    print(result.summary())
    if args.plots is not None:
        try:
            c = corner_plot(result, args.plots / "corner.png")
            p = predictive_plot(result, args.plots / "predictive.png")
        except OSError as exc:  # the disk filled up, say: a message, never a traceback
            print(f"error: --plots = {args.plots}: cannot write the plots ({exc})",
                  file=sys.stderr)  # fmt: skip
            return EXIT_FAILURE
        print(f"wrote {c} and {p}")
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
