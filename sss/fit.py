r"""Fit the surface BRDF models of :mod:`sss.models` to a Monte Carlo BRDF table.

A table of :class:`sss.result.Result` holds bin averages ``f_b`` of the diffuse BRDF in
1/sr (PHYSICS.md section 2) with their standard errors. :func:`fit_model` fits one of the
closed forms of :data:`sss.models.MODELS` to it, so that a renderer can use a cheap
analytic BRDF in place of the table:

1. **Data.** Every bin ``b`` (of the selected incident angles) with a finite value and a
   finite, non-zero standard error ``e_b`` is a datum, with the variance

   .. math:: \sigma_b^2 = e_b^2 + (\epsilon f_b)^2, \qquad
             \epsilon = \text{min\_stderr\_fraction}.

   The second term is a floor: a long Monte Carlo run makes ``e_b`` tiny (it falls like
   ``1/sqrt(photons)``), while no closed-form model reproduces a multiple-scattering BRDF
   exactly; without the floor the few bins with the smallest errors would dominate the
   fit and ``chi2/dof`` would measure the photon count rather than the model. The floor
   uses the data value ``f_b`` (not the model) so that the weights do not depend on the
   parameters. It is stated in the result (:attr:`FitResult.min_stderr_fraction` and
   its JSON).

2. **Model.** The prediction for bin ``b`` is the bin average of the model BRDF weighted
   by ``cos(theta) dw``, exactly what the Monte Carlo tally estimates (PHYSICS.md
   section 2), never the value at the bin centre. The objective uses the tensor
   Gauss-Legendre rule of :func:`sss.analytic.bin_average` (``n_quad`` points per bin
   and axis, no breakpoints), with the nodes and weights computed once and the model
   evaluated on all nodes of all incident angles in one vectorized call. The reported
   :attr:`FitResult.model_table` is computed by :func:`sss.analytic.bin_average` itself,
   and a fit warns if the two differ.

3. **Least squares.** :func:`scipy.optimize.least_squares` (trust-region reflective,
   box bounds of the registry) on the weighted residuals ``(f_b - m_b) / sigma_b``, from
   the registry's initial guess and ``n_restarts`` uniform random starts inside the
   bounds; the lowest ``chi2`` wins.

4. **MCMC** (optional). :class:`emcee.EnsembleSampler` on the likelihood
   ``exp(-chi2/2)`` with flat priors inside the registry bounds, walkers started in a
   small ball around the least-squares optimum. Burn-in (``2 tau``) and thinning
   (``tau / 2``) come from the integrated autocorrelation time ``tau``
   (``get_autocorr_time(tol=0)``); the result warns when the chain is shorter than
   ``50 tau``. The (16, 50, 84) percentiles of the thinned chain are the uncertainties.

Everything random (restarts, walker ball, emcee's own generator) is drawn from one
``numpy.random.default_rng(seed)``, so a fit is reproducible for a given seed.

Conventions: angles in degrees; ``theta_i``, ``theta_o`` polar angles from the normal in
[0, 90]; ``phi = phi_o - phi_i`` folded onto [0, 180], 0 = viewer on the light's side,
180 = mirror side; BRDF in 1/sr.

Contents
--------
- :func:`fit_model`: the fit, returning a :class:`FitResult`.
- :class:`FitResult`: parameters, uncertainties, goodness of fit, tables;
  :meth:`FitResult.to_json` / :meth:`FitResult.save_json` for renderers.
- :func:`plot_fit`: the plane-of-incidence cut of data, model and residuals, PNG.
"""

from __future__ import annotations

import inspect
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
from numpy.polynomial.legendre import leggauss
from numpy.typing import ArrayLike, NDArray

from . import mcmc as _mcmc
from .checks import check_int
from .jsonvalue import jsonable
from .mcmc import chain_layout
from .models import MODELS, ModelSpec
from .result import Result

if TYPE_CHECKING:  # pragma: no cover
    from .io import Results

__all__ = ["FitResult", "fit_model", "plot_fit", "JSON_FORMAT", "JSON_FORMAT_VERSION"]

#: The ``format`` key of :meth:`FitResult.to_json`.
JSON_FORMAT = "sss-brdf-fit"
#: The ``format_version`` key of :meth:`FitResult.to_json`.
JSON_FORMAT_VERSION = "1"

#: A chain shorter than this many autocorrelation times gives a warning.
MIN_AUTOCORR_TIMES = _mcmc.MIN_AUTOCORR_TIMES  # see sss.mcmc
#: Relative agreement required between the fast objective and ``bin_average``.
_BIN_AVERAGE_RTOL = 1e-9
#: Residual used for a parameter set where the model is invalid or not finite.
_BAD_RESIDUAL = 1e10
#: Smallest datum sigma, 1/sr: sigma^2 and 1/sigma^2 must be finite and non-zero.
_SIGMA_MIN = math.sqrt(sys.float_info.min)

_PHI_CONVENTION = (
    "phi = phi_o - phi_i, folded onto [0, 180] deg (the BRDF is even in phi); "
    "0 = viewer on the light's side, 180 = mirror side"
)
_THETA_CONVENTION = "theta_i, theta_o: polar angles from the surface normal, deg in [0, 90]"
_BRDF_DEFINITION = (
    "f_r = dL_o / (L_i cos(theta_i) dw_i) in 1/sr (white Lambertian surface: 1/pi); "
    "the diffuse BRDF of the table (specular reflection excluded)"
)
_VARIANCE_NOTE = (
    "sigma_b^2 = stderr_b^2 + (min_stderr_fraction * f_b)^2: the Monte Carlo standard "
    "error plus a floor proportional to the data value f_b, so that bins whose Monte Carlo "
    "error is tiny compared with the model's inadequacy do not dominate the fit"
)


# --------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------


@dataclass
class FitResult:
    """The outcome of :func:`fit_model`.

    Attributes
    ----------
    model : str
        Key of :data:`sss.models.MODELS`.
    params : dict of str to float
        Best-fit (maximum-likelihood, least-squares) value of each parameter, in the
        units of :attr:`units`.
    stderr : dict of str to float
        One-sigma uncertainty of each parameter: half the 16-84 percentile range of the
        MCMC chain, or the square root of the diagonal of the least-squares covariance
        ``(J^T J)^-1`` when ``mcmc=False`` (not rescaled by ``chi2/dof``).
    percentiles : dict of str to tuple of float
        (16, 50, 84) percentiles of each parameter from the chain; without MCMC the
        Gaussian ``(value - stderr, value, value + stderr)``.
    chi2 : float
        ``sum(((f_b - m_b) / sigma_b)^2)`` over the data at :attr:`params`.
    dof : int
        ``n_data - n_params``.
    residual_table : numpy.ndarray
        ``(f_b - m_b) / sigma_b``, shape of the table's ``brdf`` ``(T, O, P)``; NaN where
        a bin is not a datum (zero or non-finite standard error, or an incident angle not
        fitted).
    model_table : numpy.ndarray
        Bin-averaged model BRDF at :attr:`params`, 1/sr, ``(T, O, P)``, for every incident
        angle of the table (fitted or not).
    acceptance_fraction : float or None
        Mean acceptance fraction of the walkers; None without MCMC.
    autocorr_time : dict of str to float or None
        Integrated autocorrelation time of each parameter, in steps; None without MCMC.
    warnings : list of str
        Everything the fit found doubtful (also issued with :func:`warnings.warn`).
    units : dict of str to str
        Unit of each parameter (``"1"``: dimensionless).
    meaning : dict of str to str
        What each parameter is, from the model's docstring.
    bounds : dict of str to tuple of float
        The box bounds of each parameter (the flat prior's support).
    n_data : int
        Number of bins fitted.
    p_value : float
        Probability of a ``chi2`` at least this large for ``dof`` degrees of freedom if
        the model and the variances were right.
    min_stderr_fraction : float
        The relative variance floor ``epsilon`` of the data (module docstring).
    covariance : numpy.ndarray
        Least-squares covariance ``(J^T J)^-1`` of the parameters, ``(n_params,) * 2``.
    samples : numpy.ndarray or None
        Thinned chain after burn-in, flattened, ``(n_samples, n_params)``; None without
        MCMC.
    burn_in, thin : int or None
        Steps discarded and thinning step of :attr:`samples`; None without MCMC.
    method : str
        ``"least-squares"`` or ``"least-squares+emcee"``.
    source : dict
        ``file`` (path or None), ``case`` (index or None), ``theta_i`` (deg, fitted) and
        ``theta_i_index`` (their indices in the table).
    options : dict
        The options of the call (``n_walkers``, ``n_steps``, ``seed``, ``n_quad``, ...).
    model_kwargs : dict
        Fixed keyword options passed to the model function.
    """

    model: str
    params: dict[str, float]
    stderr: dict[str, float]
    percentiles: dict[str, tuple[float, float, float]]
    chi2: float
    dof: int
    residual_table: NDArray[np.float64]
    model_table: NDArray[np.float64]
    acceptance_fraction: float | None
    autocorr_time: dict[str, float] | None
    warnings: list[str]
    units: dict[str, str] = field(default_factory=dict)
    meaning: dict[str, str] = field(default_factory=dict)
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    n_data: int = 0
    p_value: float = float("nan")
    min_stderr_fraction: float = 0.0
    covariance: NDArray[np.float64] | None = None
    samples: NDArray[np.float64] | None = None
    burn_in: int | None = None
    thin: int | None = None
    method: str = "least-squares"
    source: dict[str, Any] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)
    model_kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def chi2_per_dof(self) -> float:
        """``chi2 / dof`` (reduced chi-square, dimensionless)."""
        return self.chi2 / self.dof

    def to_dict(self) -> dict[str, Any]:
        """The JSON document of :meth:`to_json` as plain Python objects.

        Returns
        -------
        dict
            Keys ``format``, ``format_version``, ``model``, ``model_function``,
            ``model_description``, ``model_kwargs``, ``parameter_order``, ``parameters``
            (name -> ``value``, ``stderr``, ``percentiles`` {"16", "50", "84"},
            ``bounds``, ``units``, ``meaning``), ``fit`` (``chi2``, ``dof``,
            ``chi2_per_dof``, ``p_value``, ``n_data``, ``method``, ``uncertainty``,
            ``min_stderr_fraction``, ``variance``, ``mcmc``, ``warnings``),
            ``conventions`` (``angles``, ``brdf_units``, ``brdf``, ``theta``, ``phi``,
            ``table_values``, ``evaluate``) and ``source`` (``file``, ``case``,
            ``theta_i``, ``theta_i_index``). Non-finite numbers become None.
        """
        spec = MODELS[self.model]
        order = list(spec.params)
        parameters = {
            name: {
                "value": self.params[name],
                "stderr": self.stderr[name],
                "percentiles": dict(zip(("16", "50", "84"), self.percentiles[name], strict=True)),
                "bounds": list(self.bounds.get(name, spec.bounds[order.index(name)])),
                "units": self.units.get(name, "1"),
                "meaning": self.meaning.get(name, ""),
            }
            for name in order
        }
        mcmc = None
        if self.method.endswith("emcee"):
            mcmc = {
                "sampler": "emcee.EnsembleSampler (stretch move), flat priors inside bounds",
                "n_walkers": self.options.get("n_walkers"),
                "n_steps": self.options.get("n_steps"),
                "burn_in": self.burn_in,
                "thin": self.thin,
                "n_samples": None if self.samples is None else int(self.samples.shape[0]),
                "acceptance_fraction": self.acceptance_fraction,
                "autocorr_time": self.autocorr_time,
                "seed": self.options.get("seed"),
            }
        doc = {
            "format": JSON_FORMAT,
            "format_version": JSON_FORMAT_VERSION,
            "model": self.model,
            "model_function": f"{spec.func.__module__}.{spec.func.__name__}",
            "model_description": _description(spec.func),
            "model_kwargs": dict(self.model_kwargs),
            "parameter_order": order,
            "parameters": parameters,
            "fit": {
                "chi2": self.chi2,
                "dof": self.dof,
                "chi2_per_dof": self.chi2_per_dof,
                "p_value": self.p_value,
                "n_data": self.n_data,
                "method": self.method,
                "uncertainty": (
                    "16/50/84 percentiles of the MCMC chain; stderr = (p84 - p16) / 2"
                    if mcmc is not None
                    else "least-squares covariance (J^T J)^-1 (not rescaled by chi2/dof); "
                    "percentiles = value -/+ stderr"
                ),
                "min_stderr_fraction": self.min_stderr_fraction,
                "variance": _VARIANCE_NOTE,
                "n_quad": self.options.get("n_quad"),
                "mcmc": mcmc,
                "warnings": list(self.warnings),
            },
            "conventions": {
                "angles": "degrees",
                "brdf_units": "1/sr",
                "brdf": _BRDF_DEFINITION,
                "theta": _THETA_CONVENTION,
                "phi": _PHI_CONVENTION,
                "table_values": "bin averages weighted by cos(theta_o) dw_o (PHYSICS.md s. 2)",
                "evaluate": (
                    f"f_r = {spec.func.__module__}.{spec.func.__name__}(theta_i, theta_o, "
                    "phi, **parameters, **model_kwargs), angles in degrees, result in 1/sr"
                ),
            },
            "source": dict(self.source),
        }
        return jsonable(doc)

    def to_json(self, indent: int | None = 2) -> str:
        """The fit as a renderer-readable JSON document (strict JSON, no NaN).

        Parameters
        ----------
        indent : int or None
            Indentation of :func:`json.dumps`.

        Returns
        -------
        str
            The document described in :meth:`to_dict`.
        """
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    def save_json(self, path: str | os.PathLike) -> pathlib.Path:
        """Write :meth:`to_json` to ``path`` (UTF-8; parent folders are created).

        Parameters
        ----------
        path : str or os.PathLike
            Output file.

        Returns
        -------
        pathlib.Path
            The written file.
        """
        out = pathlib.Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(self.to_json() + "\n", encoding="utf-8")
        return out


# --------------------------------------------------------------------------------------
# Model documentation (parameter meaning and units)
# --------------------------------------------------------------------------------------


def _strip_rst(text: str) -> str:
    """Text without the reStructuredText roles and literals of the docstrings."""
    text = re.sub(r":[a-z]+:`~?([^`]*)`", r"\1", text)
    return re.sub(r"\s+", " ", text.replace("``", "")).strip()


def _doc_params(func: Callable[..., Any]) -> dict[str, str]:
    """Parameter descriptions of a numpydoc ``Parameters`` section, name -> text."""
    lines = inspect.cleandoc(func.__doc__ or "").splitlines()
    out: dict[str, str] = {}
    start = next(
        (
            i + 2
            for i in range(len(lines) - 1)
            if lines[i].strip() == "Parameters" and set(lines[i + 1].strip()) == {"-"}
        ),
        None,
    )
    if start is None:
        return out
    current: list[str] = []
    for j in range(start, len(lines)):
        line = lines[j]
        nxt = lines[j + 1].strip() if j + 1 < len(lines) else ""
        if line.strip() and not line.startswith(" ") and nxt and set(nxt) == {"-"}:
            break  # next section
        if not line.strip():
            continue
        if not line.startswith(" "):
            names = line.split(" : ")[0]
            current = [n.strip().lstrip("*") for n in names.split(",") if n.strip()]
            for n in current:
                out.setdefault(n, "")
        else:
            for n in current:
                out[n] = f"{out[n]} {line.strip()}".strip()
    return {k: _strip_rst(v) for k, v in out.items()}


def _description(func: Callable[..., Any]) -> str:
    """The summary and extended description of a docstring (before its first section)."""
    lines = inspect.cleandoc(func.__doc__ or "").splitlines()
    keep: list[str] = []
    for i, line in enumerate(lines):
        nxt = lines[i + 1].strip() if i + 1 < len(lines) else ""
        if line.strip() and nxt and set(nxt) == {"-"}:
            break
        keep.append(line)
    return _strip_rst(" ".join(keep))


def _param_meaning(spec: ModelSpec) -> dict[str, str]:
    """What each fitted parameter means: the model's docstring, else the functions it cites.

    :func:`sss.models.cook_torrance_mixture` documents itself as a restriction of
    :func:`sss.models.cook_torrance`, so parameters missing from a docstring are looked up
    in the docstrings of the functions it refers to (``:func:`name```).
    """
    docs = _doc_params(spec.func)
    module = sys.modules.get(spec.func.__module__)
    for ref in re.findall(r":func:`~?([\w.]+)`", spec.func.__doc__ or ""):
        target = getattr(module, ref.rsplit(".", 1)[-1], None) if module else None
        if callable(target):
            for k, v in _doc_params(target).items():
                docs.setdefault(k, v)
    out = {}
    for name, (lo, hi) in zip(spec.params, spec.bounds, strict=True):
        text = docs.get(name, "")
        out[name] = f"{text} Fitted within [{lo:g}, {hi:g}].".strip()
    return out


def _param_units(model: str, name: str, model_kwargs: Mapping[str, Any]) -> str:
    """Unit of a fitted parameter: all are dimensionless except the classic ``k_s``.

    The classic Phong and Blinn-Phong specular term ``k_s lobe / cos(theta_i)`` is a BRDF,
    so its ``k_s`` is in 1/sr; in the normalized forms the ``1/(2 pi)`` carries the 1/sr.
    """
    if name == "k_s" and model in ("phong", "blinn-phong"):
        return "1" if model_kwargs.get("normalized", False) else "1/sr"
    return "1"


# --------------------------------------------------------------------------------------
# Fast bin averages
# --------------------------------------------------------------------------------------


class _BinAverager:
    """The ``cos(theta) dw``-weighted bin averages of :func:`sss.analytic.bin_average`.

    The same tensor Gauss-Legendre rule (``n_quad`` points per bin in ``theta`` and in
    ``phi``, no breakpoints, normalized by ``Omega'_b = omega_perp / 2``), with the nodes
    and weights computed once and the model evaluated on the nodes of all incident angles
    in a single vectorized call.
    """

    def __init__(
        self,
        theta_i: NDArray[np.float64],
        theta_o_edges: NDArray[np.float64],
        phi_edges: NDArray[np.float64],
        n_quad: int,
    ) -> None:
        from .analytic import omega_perp

        x, w = leggauss(n_quad)
        u, wu = 0.5 * (x + 1.0), 0.5 * w
        t_lo, t_width = theta_o_edges[:-1, None], np.diff(theta_o_edges)[:, None]
        p_lo, p_width = phi_edges[:-1, None], np.diff(phi_edges)[:, None]
        theta = t_lo + t_width * u  # (O, q), degrees
        phi = p_lo + p_width * u  # (P, q)
        rad = np.radians(theta)
        w_theta = np.radians(t_width * wu) * np.cos(rad) * np.sin(rad)  # (O, q)
        w_phi = np.radians(p_width * wu)  # (P, q)
        n_o, n_p = theta.shape[0], phi.shape[0]
        # Block matrices: row b holds the weights of the q nodes of bin b.
        self._wt = np.zeros((n_o, n_o * n_quad))
        self._wp = np.zeros((n_p * n_quad, n_p))
        for b in range(n_o):
            self._wt[b, b * n_quad : (b + 1) * n_quad] = w_theta[b]
        for b in range(n_p):
            self._wp[b * n_quad : (b + 1) * n_quad, b] = w_phi[b]
        self._norm = 0.5 * omega_perp(theta_o_edges, phi_edges)  # (O, P), sr
        self._ti = np.asarray(theta_i, dtype=np.float64)[:, None, None]
        self._to = theta.ravel()[None, :, None]
        self._ph = phi.ravel()[None, None, :]
        self.shape = (self._ti.shape[0], self._to.shape[1], self._ph.shape[2])

    def __call__(
        self, func: Callable[..., ArrayLike], params: Mapping[str, Any]
    ) -> NDArray[np.float64]:
        """Bin averages of ``func(theta_i, theta_o, phi, **params)``, ``(T, O, P)``."""
        values = np.asarray(func(self._ti, self._to, self._ph, **params), dtype=np.float64)
        values = np.broadcast_to(values, self.shape)
        return np.matmul(self._wt, values @ self._wp) / self._norm


# --------------------------------------------------------------------------------------
# Argument checks
# --------------------------------------------------------------------------------------


def _resolve_table(
    table: Result | Results | str | os.PathLike, case: int
) -> tuple[Result, str | None, int | None]:
    """The Result to fit, the file it came from and its case index."""
    if isinstance(table, Result):
        return table, None, None
    if isinstance(table, (str, os.PathLike)):
        from .io import load

        try:
            table = load(table)
        except (OSError, KeyError) as exc:
            raise ValueError(
                f"table = {os.fspath(table)!r}: cannot read as an sss HDF5 results file ({exc})"
            ) from None
    from .io import Results

    if isinstance(table, Results):
        c = check_int("case", case, 0, table.cases - 1)
        return table.case(c), os.fspath(table.path), c
    raise ValueError(
        "table must be a sss.result.Result, an sss.io.Results or the path of an sss HDF5 "
        f"file, got {type(table).__name__}"
    )


def _select_theta(result: Result, theta_i_index: int | Sequence[int] | None) -> NDArray[np.intp]:
    """Indices of the incident angles to fit (sorted, unique)."""
    n_t = int(np.asarray(result.theta_i).size)
    if theta_i_index is None:
        return np.arange(n_t)
    raw = np.atleast_1d(np.asarray(theta_i_index, dtype=object))
    if raw.ndim != 1 or raw.size == 0:
        raise ValueError(
            "theta_i_index must be None, an integer or a non-empty sequence of integers in "
            f"[0, {n_t - 1}]"
        )
    idx = [check_int("theta_i_index", v, -n_t, n_t - 1) % n_t for v in raw]
    return np.unique(np.asarray(idx, dtype=np.intp))


def _check_model_kwargs(spec: ModelSpec, model_kwargs: Mapping[str, Any] | None) -> dict:
    """Fixed keyword options of the model function (not the fitted parameters)."""
    if model_kwargs is None:
        return {}
    if not isinstance(model_kwargs, Mapping):
        raise ValueError(f"model_kwargs must be a mapping or None, got {model_kwargs!r}")
    kw = dict(model_kwargs)
    clash = sorted(set(kw) & (set(spec.params) | {"theta_i", "theta_o", "phi"}))
    if clash:
        raise ValueError(
            f"model_kwargs may not set the fitted parameters or the angles: {clash}; "
            f"allowed: the other keyword options of {spec.func.__name__}"
        )
    sig = inspect.signature(spec.func)
    unknown = sorted(k for k in kw if k not in sig.parameters)
    if unknown:
        fixed = (*spec.params, "theta_i", "theta_o", "phi")
        options = [p for p in sig.parameters if p not in fixed]
        raise ValueError(
            f"model_kwargs {unknown} are not options of {spec.func.__name__}; allowed: {options}"
        )
    return kw


# --------------------------------------------------------------------------------------
# The fit
# --------------------------------------------------------------------------------------


class _Objective:
    """Weighted residuals and log-likelihood of one model on one set of bins."""

    def __init__(
        self,
        spec: ModelSpec,
        model_kwargs: Mapping[str, Any],
        averager: _BinAverager,
        mask: NDArray[np.bool_],
        data: NDArray[np.float64],
        sigma: NDArray[np.float64],
    ) -> None:
        self.spec = spec
        self.kwargs = dict(model_kwargs)
        self.averager = averager
        self.mask = mask
        self.data = data
        self.sigma = sigma
        self.lo = np.array([b[0] for b in spec.bounds], dtype=np.float64)
        self.hi = np.array([b[1] for b in spec.bounds], dtype=np.float64)

    def params(self, x: ArrayLike) -> dict[str, float]:
        """The parameter vector as a dict (plus the fixed options)."""
        return {**dict(zip(self.spec.params, map(float, x), strict=True)), **self.kwargs}

    def model(self, x: ArrayLike) -> NDArray[np.float64]:
        """Bin-averaged model of the data bins, 1/sr (ValueError for invalid params)."""
        return self.averager(self.spec.func, self.params(x))[self.mask]

    def residuals(self, x: ArrayLike) -> NDArray[np.float64]:
        """``(data - model) / sigma``; a large constant where the model is invalid."""
        try:
            r = (self.data - self.model(x)) / self.sigma
        except ValueError:
            return np.full(self.data.size, _BAD_RESIDUAL)
        return np.where(np.isfinite(r), r, _BAD_RESIDUAL)

    def log_prob(self, x: NDArray[np.float64]) -> float:
        """``-chi2 / 2`` inside the bounds (flat prior), ``-inf`` outside."""
        if not (np.all(x >= self.lo) and np.all(x <= self.hi)):
            return -np.inf
        try:
            r = (self.data - self.model(x)) / self.sigma
        except ValueError:
            return -np.inf
        chi2 = float(r @ r)
        return -0.5 * chi2 if math.isfinite(chi2) else -np.inf


def _least_squares(
    obj: _Objective, starts: Sequence[NDArray[np.float64]]
) -> tuple[NDArray[np.float64], float, NDArray[np.float64], list[str]]:
    """Best bounded least-squares solution over the starts: x, chi2, Jacobian, notes."""
    from scipy.optimize import least_squares

    best = None
    notes: list[str] = []
    for x0 in starts:
        x0 = np.clip(x0, obj.lo, obj.hi)
        try:
            sol = least_squares(
                obj.residuals, x0, bounds=(obj.lo, obj.hi), method="trf", x_scale="jac"
            )
        except ValueError as exc:  # e.g. an infeasible start for a degenerate bound
            notes.append(f"least-squares start {x0.tolist()} failed: {exc}")
            continue
        if best is None or sol.cost < best.cost:
            best = sol
    if best is None:
        raise RuntimeError("every least-squares start failed: " + "; ".join(notes))
    r = obj.residuals(best.x)
    return best.x.copy(), float(r @ r), np.asarray(best.jac, dtype=np.float64), notes


def _covariance(jac: NDArray[np.float64], names: Sequence[str]) -> tuple[NDArray, list[str]]:
    """``(J^T J)^-1`` of the weighted residuals (pseudo-inverse if singular) and notes."""
    jtj = jac.T @ jac
    notes = []
    rank = np.linalg.matrix_rank(jac) if jac.size else 0
    if rank < len(names):
        notes.append(
            f"the Jacobian has rank {rank} < {len(names)} parameters: some of {list(names)} "
            "are not constrained by the data (covariance from a pseudo-inverse)"
        )
    return np.linalg.pinv(jtj), notes


def fit_model(
    table: Result | Results | str | os.PathLike,
    model: str = "cook-torrance",
    *,
    case: int = 0,
    theta_i_index: int | Sequence[int] | None = None,
    mcmc: bool = True,
    n_walkers: int = 32,
    n_steps: int = 2000,
    seed: int = 0,
    n_quad: int = 4,
    min_stderr_fraction: float = 0.01,
    model_kwargs: Mapping[str, Any] | None = None,
    n_restarts: int = 4,
) -> FitResult:
    r"""Fit a registry BRDF model to the diffuse BRDF table of a simulation.

    See the module docstring for the data, the variance floor, the bin averages, the
    least-squares step and the MCMC step.

    Parameters
    ----------
    table : Result or sss.io.Results or str or os.PathLike
        The table: a :class:`sss.result.Result`, a loaded results file (case ``case`` is
        fitted) or the path of an sss HDF5 results file (read with :func:`sss.io.load`).
    model : str
        Key of :data:`sss.models.MODELS` (``"lambert"``, ``"phong"``, ``"blinn-phong"``,
        ``"cook-torrance"``).
    case : int
        Case of a results file, in ``[0, n_cases - 1]``; ignored for a Result.
    theta_i_index : int or sequence of int, optional
        Indices of the incident angles to fit (all by default).
    mcmc : bool
        Run the emcee step after the least squares (uncertainties from the chain);
        otherwise uncertainties come from the least-squares covariance.
    n_walkers : int
        Walkers of the ensemble, ``>= 2 * n_params``.
    n_steps : int
        Steps of every walker, ``>= 1``; with ``mcmc`` the chain,
        ``n_walkers x n_steps x (n_params + 1)`` floats, must fit in half of this
        machine's memory (:func:`sss.mcmc.check_chain_size`).
    seed : int
        Seed of the ``numpy.random.Generator`` behind every random choice, ``>= 0``.
    n_quad : int
        Gauss-Legendre points per bin and axis of the bin averages, in [1, 64].
    min_stderr_fraction : float
        Relative variance floor ``epsilon`` (``sigma^2 = stderr^2 + (epsilon f)^2``),
        dimensionless, finite and ``>= 0``.
    model_kwargs : mapping, optional
        Fixed keyword options of the model function (e.g. ``{"normalized": True}`` for
        ``"phong"``); the fitted parameters and the angles are not allowed.
    n_restarts : int
        Random least-squares starts (uniform inside the bounds) besides the registry's
        initial guess, ``>= 0``.

    Returns
    -------
    FitResult
        Best-fit parameters, uncertainties, ``chi2`` and ``dof``, the model and residual
        tables, MCMC diagnostics and warnings.

    Raises
    ------
    ValueError
        For an unknown model (listing the allowed names), an unreadable table file, a
        table with no usable bins (or no more bins than parameters), a datum whose
        ``sigma_b`` is below ``sqrt(sys.float_info.min)`` 1/sr (``1/sigma_b^2`` would
        overflow), a non-finite ``chi2`` at the best fit, or an option outside its allowed
        range (naming the argument and the range).

    Warns
    -----
    UserWarning
        Each entry of :attr:`FitResult.warnings` (e.g. a chain shorter than
        :data:`MIN_AUTOCORR_TIMES` autocorrelation times).

    Examples
    --------
    >>> import math
    >>> from sss import Layer, Stack, simulate
    >>> res = simulate(Stack([Layer(optical_depth=math.inf, albedo=0.9)]), [0.0], 20000,
    ...                seed=1, theta_o_bins=6, phi_bins=3)
    >>> fit = fit_model(res, "lambert", mcmc=False)
    >>> 0.0 < fit.params["albedo"] < 1.0
    True
    """
    if not isinstance(model, str) or model not in MODELS:
        raise ValueError(f"model = {model!r} is not one of the allowed names {sorted(MODELS)}")
    spec = MODELS[model]
    n_par = len(spec.params)
    if not isinstance(mcmc, (bool, np.bool_)):
        raise ValueError(f"mcmc must be True or False, got {mcmc!r}")
    n_walkers = check_int("n_walkers", n_walkers, 2 * n_par)
    n_steps = check_int("n_steps", n_steps, 1)
    seed = check_int("seed", seed, 0)
    n_quad = check_int("n_quad", n_quad, 1, 64)
    n_restarts = check_int("n_restarts", n_restarts, 0)
    if mcmc:
        _mcmc.check_chain_size(n_walkers, n_steps, n_par)
    try:
        floor = float(min_stderr_fraction)
        if isinstance(min_stderr_fraction, (bool, np.bool_)):
            floor = float("nan")
    except (TypeError, ValueError):
        floor = float("nan")
    if not (math.isfinite(floor) and floor >= 0.0):
        raise ValueError(
            f"min_stderr_fraction = {min_stderr_fraction!r} outside allowed range [0, inf)"
        )
    kwargs = _check_model_kwargs(spec, model_kwargs)

    result, file, case_index = _resolve_table(table, case)
    sel = _select_theta(result, theta_i_index)
    theta_i = np.asarray(result.theta_i, dtype=np.float64)
    t_edges = np.asarray(result.theta_o_edges, dtype=np.float64)
    p_edges = np.asarray(result.phi_edges, dtype=np.float64)
    brdf = np.asarray(result.brdf, dtype=np.float64)
    err = np.asarray(result.brdf_stderr, dtype=np.float64)
    if brdf.shape != err.shape or brdf.shape != (theta_i.size, t_edges.size - 1, p_edges.size - 1):
        raise ValueError(
            f"brdf {brdf.shape} and brdf_stderr {err.shape} must have the shape (T, O, P) = "
            f"({theta_i.size}, {t_edges.size - 1}, {p_edges.size - 1}) of the table's angles"
        )

    usable = np.isfinite(brdf) & np.isfinite(err) & (err > 0.0)
    rows = np.zeros(theta_i.size, dtype=bool)
    rows[sel] = True
    usable &= rows[:, None, None]
    n_data = int(usable.sum())
    if n_data == 0:
        raise ValueError(
            "the table has no usable bins: no bin of the selected incident angles has a "
            "finite value and a finite, non-zero standard error"
        )
    if n_data <= n_par:
        raise ValueError(
            f"the table has {n_data} usable bins, at most the {n_par} parameters of "
            f"{model!r}: at least {n_par + 1} are needed"
        )
    data = brdf[usable]
    sigma = np.hypot(err[usable], floor * data)  # no underflow of err^2 to 0
    if np.any(sigma < _SIGMA_MIN):
        raise ValueError(
            f"{int(np.sum(sigma < _SIGMA_MIN))} usable bin(s) have sigma = "
            f"{float(sigma.min()):g} 1/sr (brdf_stderr and the floor min_stderr_fraction * "
            f"brdf); allowed: sigma >= {_SIGMA_MIN:.3g} 1/sr, whose 1/sigma^2 is finite"
        )

    averager = _BinAverager(theta_i[sel], t_edges, p_edges, n_quad)
    obj = _Objective(spec, kwargs, averager, usable[sel], data, sigma)
    try:  # the model options are checked by one evaluation at the initial guess
        obj.model(np.asarray(spec.initial, dtype=np.float64))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"model {model!r} rejects model_kwargs {kwargs}: {exc}") from None

    rng = np.random.default_rng(seed)
    notes: list[str] = []
    starts = [np.asarray(spec.initial, dtype=np.float64)]
    starts += [rng.uniform(obj.lo, obj.hi) for _ in range(n_restarts)]
    x_best, chi2, jac, ls_notes = _least_squares(obj, starts)
    notes += ls_notes
    cov, cov_notes = _covariance(jac, spec.params)
    notes += cov_notes
    ls_err = np.sqrt(np.clip(np.diag(cov), 0.0, None))

    names = spec.params
    acceptance = None
    tau_out = None
    samples = None
    burn = thin = None
    if mcmc:
        samples, acceptance, tau, burn, thin, mc_notes, x_chain = _run_mcmc(
            obj, x_best, ls_err, n_walkers, n_steps, rng
        )
        notes += mc_notes
        tau_out = dict(zip(names, map(float, tau), strict=True))
        if x_chain is not None:  # the chain found a better optimum: polish it
            x_new, chi2_new, jac_new, _ = _least_squares(obj, [x_chain])
            if chi2_new < chi2:
                notes.append(
                    f"the MCMC chain found a lower chi2 than the least squares ({chi2_new:.6g} "
                    f"< {chi2:.6g}); the best-fit parameters were re-optimized from it"
                )
                x_best, chi2, jac = x_new, chi2_new, jac_new
                cov, _ = _covariance(jac, names)
        pct = np.percentile(samples, [16.0, 50.0, 84.0], axis=0)
        percentiles = {n: tuple(float(v) for v in pct[:, j]) for j, n in enumerate(names)}
        stderr = {n: 0.5 * float(pct[2, j] - pct[0, j]) for j, n in enumerate(names)}
    else:
        stderr = {n: float(ls_err[j]) for j, n in enumerate(names)}
        percentiles = {
            n: (float(x_best[j] - ls_err[j]), float(x_best[j]), float(x_best[j] + ls_err[j]))
            for j, n in enumerate(names)
        }

    params = dict(zip(names, map(float, x_best), strict=True))
    model_table = _model_table(spec, params, kwargs, theta_i, t_edges, p_edges, n_quad)
    fast = np.full(brdf.shape, np.nan)
    fast[sel] = averager(spec.func, obj.params(x_best))
    scale = float(np.nanmax(np.abs(model_table))) if np.any(np.isfinite(model_table)) else 0.0
    gap = float(np.nanmax(np.abs(fast[sel] - model_table[sel]))) if sel.size else 0.0
    if not gap <= _BIN_AVERAGE_RTOL * max(scale, 1e-300):
        notes.append(
            f"the fast bin averages of the objective differ from sss.analytic.bin_average by "
            f"{gap:.3g} 1/sr (table maximum {scale:.3g}); residual_table and chi2 use "
            "bin_average"
        )
    residual_table = np.full(brdf.shape, np.nan)
    residual_table[usable] = (data - model_table[usable]) / sigma
    chi2 = float(np.sum(residual_table[usable] ** 2))
    if not math.isfinite(chi2):
        raise ValueError(
            f"chi2 = {chi2} at the best fit of {model!r}: the table's values or standard "
            "errors are out of the range where (f_b - m_b) / sigma_b can be squared (allowed: "
            "finite brdf and brdf_stderr of a BRDF table, 1/sr)"
        )
    dof = n_data - n_par

    from scipy.stats import chi2 as chi2_dist

    p_value = float(chi2_dist.sf(chi2, dof))
    for note in notes:
        warnings.warn(f"fit_model({model!r}): {note}", UserWarning, stacklevel=2)

    return FitResult(
        model=model,
        params=params,
        stderr=stderr,
        percentiles=percentiles,
        chi2=chi2,
        dof=dof,
        residual_table=residual_table,
        model_table=model_table,
        acceptance_fraction=acceptance,
        autocorr_time=tau_out,
        warnings=notes,
        units={n: _param_units(model, n, kwargs) for n in names},
        meaning=_param_meaning(spec),
        bounds=dict(zip(names, (tuple(map(float, b)) for b in spec.bounds), strict=True)),
        n_data=n_data,
        p_value=p_value,
        min_stderr_fraction=floor,
        covariance=cov,
        samples=samples,
        burn_in=burn,
        thin=thin,
        method="least-squares+emcee" if mcmc else "least-squares",
        source={
            "file": file,
            "case": case_index,
            "theta_i": theta_i[sel].tolist(),
            "theta_i_index": sel.tolist(),
        },
        options={
            "mcmc": bool(mcmc),
            "n_walkers": n_walkers,
            "n_steps": n_steps,
            "seed": seed,
            "n_quad": n_quad,
            "n_restarts": n_restarts,
            "min_stderr_fraction": floor,
        },
        model_kwargs=kwargs,
    )


def _model_table(
    spec: ModelSpec,
    params: Mapping[str, float],
    kwargs: Mapping[str, Any],
    theta_i: NDArray[np.float64],
    t_edges: NDArray[np.float64],
    p_edges: NDArray[np.float64],
    n_quad: int,
) -> NDArray[np.float64]:
    """The bin-averaged model of every incident angle, by :func:`sss.analytic.bin_average`."""
    from .analytic import bin_average

    full = {**params, **kwargs}
    return bin_average(
        lambda ti, to, ph: spec.func(ti, to, ph, **full), theta_i, t_edges, p_edges, n_quad
    )


def _run_mcmc(
    obj: _Objective,
    x_best: NDArray[np.float64],
    ls_err: NDArray[np.float64],
    n_walkers: int,
    n_steps: int,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], float, NDArray[np.float64], int, int, list[str], NDArray | None]:
    """emcee step: flat samples, acceptance, tau, burn-in, thin, notes, better optimum."""
    import emcee

    n_par = x_best.size
    width = obj.hi - obj.lo
    # Ball: a tenth of the least-squares error, between 1e-6 and 1e-2 of the bound width.
    scale = np.where(np.isfinite(ls_err), 0.1 * ls_err, 1e-4 * width)
    scale = np.clip(scale, 1e-6 * width, 1e-2 * width)
    p0 = x_best + scale * rng.standard_normal((n_walkers, n_par))
    p0 = np.where(p0 < obj.lo, 2.0 * obj.lo - p0, p0)  # reflect into the bounds, then clip
    p0 = np.where(p0 > obj.hi, 2.0 * obj.hi - p0, p0)
    p0 = np.clip(p0, obj.lo, obj.hi)

    sampler = emcee.EnsembleSampler(n_walkers, n_par, obj.log_prob)
    # emcee draws from its own RandomState; seed it from the Generator (reproducible).
    sampler.random_state = np.random.RandomState(int(rng.integers(2**32))).get_state()
    sampler.run_mcmc(p0, n_steps, progress=False)

    notes: list[str] = []
    tau, burn, thin = chain_layout(sampler, n_steps, notes, "parameter")
    samples = sampler.get_chain(discard=burn, thin=thin, flat=True)
    acceptance = float(np.mean(sampler.acceptance_fraction))
    if acceptance < 0.1:
        notes.append(f"low mean acceptance fraction {acceptance:.3f} (< 0.1)")

    log_p = sampler.get_log_prob(flat=True)
    best = int(np.argmax(log_p))
    chi2_ls = -2.0 * obj.log_prob(x_best)
    x_chain = None
    if -2.0 * log_p[best] < chi2_ls - 1e-6 * max(1.0, chi2_ls):
        x_chain = sampler.get_chain(flat=True)[best].copy()
    return samples, acceptance, tau, burn, thin, notes, x_chain


# --------------------------------------------------------------------------------------
# Figure
# --------------------------------------------------------------------------------------


def plot_fit(
    fit: FitResult, table: Result | Results | str | os.PathLike, path: str | os.PathLike
) -> pathlib.Path:
    """Plot a fit in the plane of incidence: data, model and residuals, PNG.

    One panel per fitted incident angle, with the cut of :func:`sss.plot.plane_of_incidence`:
    the phi bin nearest 0 (light side) at negative viewing angles ``-theta_o``, the phi bin
    nearest 180 deg (mirror side) at positive ``+theta_o``. The upper axis shows the table
    (markers, 1-standard-error bars) and the bin-averaged model (line), the strip below
    the residuals ``(data - model) / sigma`` with the variance floor of the fit.

    Parameters
    ----------
    fit : FitResult
        The fit.
    table : Result or sss.io.Results or str or os.PathLike
        The table that was fitted (a results file is read at ``fit.source["case"]``).
    path : str or os.PathLike
        Output PNG file; parent folders are created.

    Returns
    -------
    pathlib.Path
        The written PNG.

    Raises
    ------
    ValueError
        If the table does not have the shape of the fit's tables.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .plot import DPI, plane_of_incidence

    case = fit.source.get("case")
    result, _, _ = _resolve_table(table, 0 if case is None else case)
    brdf = np.asarray(result.brdf, dtype=np.float64)
    if brdf.shape != fit.residual_table.shape:
        raise ValueError(
            f"table brdf has shape {brdf.shape}, the fit {fit.residual_table.shape}: not the "
            "fitted table"
        )
    edges_o, edges_p = result.theta_o_edges, result.phi_edges
    angle, data_cut, (light, mirror) = plane_of_incidence(brdf, edges_o, edges_p)
    _, err_cut, _ = plane_of_incidence(result.brdf_stderr, edges_o, edges_p)
    _, model_cut, _ = plane_of_incidence(fit.model_table, edges_o, edges_p)
    _, res_cut, _ = plane_of_incidence(fit.residual_table, edges_o, edges_p)

    theta_i = np.asarray(result.theta_i, dtype=np.float64)
    rows = fit.source.get("theta_i_index") or list(range(theta_i.size))
    n_panels = len(rows)
    ncols = min(n_panels, 4)
    nrows = math.ceil(n_panels / ncols)
    fig = Figure(figsize=(3.4 * ncols + 0.6, 3.6 * nrows + 1.0), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2 * nrows, ncols, height_ratios=[3.0, 1.0] * nrows)

    finite = np.concatenate([data_cut[rows].ravel(), model_cut[rows].ravel()])
    pos = finite[np.isfinite(finite) & (finite > 0.0)]
    log = pos.size > 0 and math.log10(pos.max() / pos.min()) > 2.0
    for k, t in enumerate(rows):
        r, c = divmod(k, ncols)
        ax = fig.add_subplot(grid[2 * r, c])
        axr = fig.add_subplot(grid[2 * r + 1, c], sharex=ax)
        ok = np.isfinite(data_cut[t]) & np.isfinite(err_cut[t])
        ax.errorbar(
            angle[ok],
            data_cut[t][ok],
            yerr=err_cut[t][ok],
            fmt="o",
            ms=3.5,
            color="tab:blue",
            capsize=2.0,
            label="table (±1 s.e.)",
        )
        okm = np.isfinite(model_cut[t])
        ax.plot(angle[okm], model_cut[t][okm], "-", color="black", lw=1.2, label=fit.model)
        for x in (-theta_i[t], theta_i[t]):
            ax.axvline(x, color="0.6", lw=0.8, ls=":", zorder=0)
        if log:
            ax.set_yscale("log")
        ax.set_title(rf"$\theta_i$ = {theta_i[t]:g}$\degree$", fontsize=10)
        ax.set_xlim(-90.0, 90.0)
        ax.tick_params(labelsize=8, labelbottom=False)
        ax.grid(True, color="0.92", lw=0.6)
        if c == 0:
            ax.set_ylabel(r"$f_r$ [1/sr]")
            axr.set_ylabel(r"resid. [$\sigma$]", fontsize=8)
        if k == 0:
            ax.legend(fontsize=7, frameon=False)
        okr = np.isfinite(res_cut[t])
        axr.axhline(0.0, color="0.5", lw=0.8)
        for y in (-3.0, 3.0):
            axr.axhline(y, color="0.75", lw=0.6, ls="--")
        axr.plot(angle[okr], res_cut[t][okr], "o", ms=3.0, color="tab:red")
        axr.set_xticks([-90, -60, -30, 0, 30, 60, 90])
        axr.tick_params(labelsize=8)
        axr.grid(True, color="0.92", lw=0.6)
    fig.supxlabel(
        r"viewing angle $\theta_o$ [deg] (negative: light side, $\phi$ bin "
        f"[{edges_p[light]:g}, {edges_p[light + 1]:g}]; positive: mirror side, "
        f"[{edges_p[mirror]:g}, {edges_p[mirror + 1]:g}])",
        fontsize=9,
    )
    values = ", ".join(f"{n} = {v:.4g} ± {fit.stderr[n]:.2g}" for n, v in fit.params.items())
    fig.suptitle(
        f"{fit.model}: {values};  chi2/dof = {fit.chi2:.4g}/{fit.dof} = {fit.chi2_per_dof:.3g}"
        f"  (floor {fit.min_stderr_fraction:g} of the value)",
        fontsize=9,
    )
    out = pathlib.Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI, format="png")
    return out
