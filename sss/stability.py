"""Stability map: where the cheap models agree with Monte Carlo, and by how much.

A scene should be modelled no more finely than it needs (PHYSICS.md section 7): direct
single scattering (:mod:`sss.analytic`) and diffusion (:mod:`sss.diffusion`) cost
microseconds, a Monte Carlo table seconds to hours. Which cheap model is good enough is a
measured question, so this module charts the relative error of each against a Monte Carlo
reference over one homogeneous layer in air (``n_above = n_below = 1``) on a grid of
``(g, n, albedo, tau, theta_i)``, stores the chart as plain JSON, and answers "how wrong is
method M for this scene" (:func:`error_estimate`) conservatively from it. That is what an
``"auto"`` method uses to pick the cheapest model whose error is below a tolerance.

Monte Carlo reference (per cell)
--------------------------------
Write the diffuse reflectance as ``R = S + M``: ``S`` the *direct* single-scatter paths
(one scattering event, no internal reflection), ``M`` the rest (two or more events, or
one event with a Fresnel reflection inside the layer). ``S`` has an exact closed form
(PHYSICS.md section 5; :func:`sss.analytic.single_scatter_brdf_table`, checked against
the kernel to 1e-5), so the reference is the control-variate estimator

.. math:: R_{ref} = S_{exact} + \\hat M, \\qquad \\hat M = \\hat R - \\hat S,

with ``R_hat, S_hat`` the Monte Carlo tallies of the same photons. It is unbiased and its
noise is that of ``M`` alone, which is small where single scattering dominates (thin or
dark layers), exactly where the plain ``R_hat`` would need millions of photons. Every
photon leaves the layer at most once, into one bin, as either an ``S`` or an ``M`` path
(:mod:`sss.kernel`), so the per-photon second moment of ``M`` is that of ``R`` minus that of
``S``, and both follow from the stored means and standard errors:
``E[x^2] = se^2 (N - 1) + mean^2``. One extra photon of the largest weight an ``M`` path
can carry, ``w = max(albedo (1 - F(theta_i)), 1e-3)`` (a roulette survivor carries at
most 1e-3), is added to the variance (``(w/N)^2``; in the bins spread in proportion to
their projected solid angle), so that the standard error of ``M`` is not zero, or too
small, when the run saw few ``M`` photons. The same split is made bin by bin for the
BRDF table, and for the transmission of a finite layer: ``T_ref`` from the exact direct
single-scatter transmission and the Monte Carlo of the rest, bin by bin for the BTDF
table. The photon count is raised (predicted from the ``1/sqrt(N)`` law, at least
doubled each time, always a fresh :func:`sss.engine.simulate` run so that the cell is
reproducible from its seed and photon count) until the relative standard errors of
``R_ref`` and ``T_ref`` are at most ``mc_tolerance`` and the relative noise of both
reference tables at most ``table_tolerance`` at every incident angle, or ``max_photons``
(or the next run would exceed the interaction budget ``max_cell_interactions``) is
reached; cells whose ``R_ref`` stops at the cap short of its tolerance are flagged
(``mc["converged"]`` false, listed by :meth:`StabilityMap.uncertain_cells`;
``mc["T_converged"]`` says the same of ``T_ref``). The plain Monte Carlo ``R_hat``
and its standard error are stored too, as is the z-score of ``S_hat`` against ``S_exact``
(a check of the split: it should look like a standard normal draw).

Errors
------
For each method and quantity the map stores the point estimate ``error``, its Monte
Carlo standard uncertainty ``sigma`` and the conservative ``bound = |error| + 3 sigma``
(:data:`UNCERTAIN_SIGMAS`), which is what :func:`error_estimate` and :func:`plot_map` use.

- ``"R"``: ``(R_model - R_ref) / R_ref``, signed; ``sigma = R_model se(R_ref) / R_ref^2``.
- ``"T"``: the same for the diffuse transmittance ``T_diffuse`` (the unscattered beam,
  ``T_direct``, is exact in every method and not charted), whose reference is built like
  ``R_ref``: exact direct single-scatter transmission plus Monte Carlo of the rest.
- ``"table"``: the projected-solid-angle weighted RMS relative error of the BRDF table
  (``O x P`` bins, ``Omega_b`` from :func:`sss.analytic.omega_perp`),

  .. math::

      E^2 = \\frac{\\sum_b \\Omega_b \\left[(f_b - f_{ref,b})^2 - s_b^2\\right]}
                 {\\sum_b \\Omega_b f_{ref,b}^2},

  where ``s_b`` is the standard error of the reference bin: the Monte Carlo noise is
  subtracted in quadrature (``E[(d + e)^2] = d^2 + s^2`` for noise ``e``), so ``E``
  estimates the model's own error rather than model error plus noise (clipped at 0).
  ``sigma`` is the delta-method standard deviation of ``E`` and never more than the
  table's relative noise ``eta = sqrt(sum Omega s^2 / sum Omega f_ref^2)`` (by the triangle
  inequality the unsubtracted norm is within about ``eta`` of the true one). ``eta`` is
  stored as ``mc["table_noise"]`` (``mc["table_noise_plain"]``: that of the plain table).
- ``"T_table"``: the same for the BTDF table (``mc["T_table_noise"]``).

For a semi-infinite layer nothing leaves through the bottom: ``T`` and ``T_table`` are 0
for the reference and every method, and so are their errors.

Methods
-------
- ``"single"``: :func:`sss.analytic.single_scatter_brdf_table` (direct order 1 only),
  ``R = sum_b f_b Omega_b``, and the same of
  :func:`sss.analytic.single_scatter_btdf_table` for ``T``. Its error is minus the share
  of ``M``, which grows with albedo and depth (PHYSICS.md section 7).
- ``"diffusion"``: :func:`sss.diffusion.dipole_reflectance` (semi-infinite) or
  :func:`sss.diffusion.dipole_slab` (finite: its ``R_diffuse`` and ``T_diffuse``), and the
  bin averages (:func:`sss.analytic.bin_average`) of :func:`sss.diffusion.dipole_brdf` and
  :func:`sss.diffusion.dipole_btdf`. Where :func:`sss.diffusion.validity` refuses the
  layer the cell is ``refused`` with the reason.

Storage
-------
Every array has the shape ``(len(g), len(n), len(albedo), len(tau), len(theta_i))``
(:data:`AXES`). JSON holds no NaN or infinity: ``NaN`` (a refused value) is written as
``null`` and ``inf`` (the semi-infinite optical depth) as the string ``"inf"``.

Run ``python -m sss.stability`` to compute the default map (:data:`DEFAULT_ALBEDOS`, ...)
into ``results/stability_map.json`` and ``.png``; ``--install`` also writes the packaged
copy ``sss/data/stability_map.json`` that :func:`packaged_map` loads.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib.resources
import json
import math
import os
import pathlib
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .checks import check_int
from .jsonvalue import jsonable
from .stack import Layer, Stack, check_stack

__all__ = [
    "AXES",
    "METHODS",
    "QUANTITIES",
    "CLASS_EDGES",
    "UNCERTAIN_SIGMAS",
    "DEFAULT_ALBEDOS",
    "DEFAULT_OPTICAL_DEPTHS",
    "DEFAULT_GS",
    "DEFAULT_NS",
    "DEFAULT_THETA_I",
    "DEFAULT_MC_TOLERANCE",
    "DEFAULT_TABLE_TOLERANCE",
    "DEFAULT_MAX_PHOTONS",
    "DEFAULT_MAX_CELL_INTERACTIONS",
    "MIN_PHOTONS",
    "PACKAGED_MAP",
    "StabilityMap",
    "compute_map",
    "error_estimate",
    "error_class",
    "packaged_map",
    "plot_map",
    "main",
]

#: Axes of every map array, in order.
AXES = ("g", "n", "albedo", "tau", "theta_i")
#: The cheap methods charted.
METHODS = ("single", "diffusion")
#: The quantities whose error is charted: diffuse reflectance, the BRDF table, diffuse
#: transmittance and the BTDF table (the last two: exactly 0, with no error, for a
#: semi-infinite layer).
QUANTITIES = ("R", "table", "T", "T_table")
#: Error class boundaries (relative): < 1%, 1-10%, > 10%.
CLASS_EDGES = (0.01, 0.1)
#: Monte Carlo standard errors added to ``|error|`` in the conservative ``bound``.
UNCERTAIN_SIGMAS = 3.0

#: Default grid (``tau = inf``: semi-infinite layer).
DEFAULT_ALBEDOS = (0.1, 0.3, 0.5, 0.7, 0.9, 0.95, 0.99, 0.999)
DEFAULT_OPTICAL_DEPTHS = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, math.inf)
DEFAULT_GS = (0.0, 0.5, 0.9)
DEFAULT_NS = (1.0, 1.4)
DEFAULT_THETA_I = (0.0, 30.0, 60.0)
#: Target relative standard error of the reference ``R`` (well below the 1% class edge).
DEFAULT_MC_TOLERANCE = 2e-3
#: Target relative noise of the reference BRDF table (photons permitting).
DEFAULT_TABLE_TOLERANCE = 2e-2
#: Photon cap per cell and incident angle (thin and dark layers need many, but they are
#: cheap: most photons cross them with few or no interactions).
DEFAULT_MAX_PHOTONS = 4_000_000
#: Interaction budget per cell and incident angle: bounds the time of the bright, thick
#: cells, whose photons scatter hundreds of times (about 2-5 s at 2-4e7 interactions/s).
DEFAULT_MAX_CELL_INTERACTIONS = 100_000_000
#: Photons of the first run of a cell (4 chunks).
MIN_PHOTONS = 4 * 4096

#: The packaged map (inside the ``sss`` package), read by :func:`packaged_map`.
PACKAGED_MAP = "data/stability_map.json"

_FORMAT = "sss.stability_map"
_VERSION = 2
#: Older versions :meth:`StabilityMap.from_dict` still reads (version 1 charted ``R`` and
#: ``table`` only: its transmission bounds read as missing, i.e. ``inf``).
_READ_VERSIONS = (1, 2)
_N_QUAD = 16
#: Smallest weight floor of one "rest" photon (roulette survivors carry up to 1e-3).
_WEIGHT_FLOOR = 1e-3
#: Growth margin on the predicted photon count.
_GROWTH_MARGIN = 1.15
_CHUNK = 4096  # sss.kernel.CHUNK_SIZE, without importing numba here


# --------------------------------------------------------------------------------------
# JSON encoding
# --------------------------------------------------------------------------------------


def _decode_numbers(value: Any) -> Any:
    """Inverse of ``jsonable(..., inf_as_text=True)`` for numeric nested lists (None ->
    NaN, "inf" -> inf)."""
    if isinstance(value, list):
        return [_decode_numbers(v) for v in value]
    if value is None:
        return math.nan
    if value == "inf":
        return math.inf
    if value == "-inf":
        return -math.inf
    return value


def _array(value: Any) -> np.ndarray:
    """A stored nested list as an array (bool, int or float)."""
    return np.asarray(_decode_numbers(value))


# --------------------------------------------------------------------------------------
# The map
# --------------------------------------------------------------------------------------


@dataclass
class StabilityMap:
    """Errors of the cheap methods against Monte Carlo over a grid of single layers.

    Every array has the shape :attr:`shape` = ``(G, Nn, A, T, Ti)`` over :data:`AXES`.

    Attributes
    ----------
    axes : dict of str to numpy.ndarray
        Grid values, ascending: ``g`` (HG asymmetry), ``n`` (layer index, in air),
        ``albedo``, ``tau`` (optical depth, ``inf`` for semi-infinite), ``theta_i``
        (incident polar angle, degrees).
    mc : dict of str to numpy.ndarray
        The Monte Carlo reference: ``R_reference``, ``R_reference_stderr`` (the
        control-variate estimate of the module docstring, fraction of incident power),
        ``R_reference_rel_stderr``, ``R_diffuse``, ``R_diffuse_stderr`` (plain Monte
        Carlo), ``R_single_exact`` (direct single scattering, exact), ``R_single_mc``
        and ``single_direct_z`` (its tally and z-score against the exact value),
        ``R_rest``, ``R_rest_stderr`` (everything else), ``table_noise``,
        ``table_noise_plain`` (relative noise of the reference and the plain BRDF
        tables), ``photons`` (of the run kept), ``photons_simulated`` (including the
        earlier, shorter runs), ``interactions``, ``wall_time`` (s), ``converged``
        (``R_reference_rel_stderr <= mc_tolerance``).
    methods : dict
        ``methods[method][quantity]`` for ``quantity`` in :data:`QUANTITIES` is a dict of
        arrays ``error`` (``R``: signed relative error; ``table``: noise-subtracted RMS
        relative error), ``sigma`` (its Monte Carlo standard uncertainty), ``bound``
        (``|error| + UNCERTAIN_SIGMAS sigma``), and for ``R`` also ``value`` (the model's
        ``R_diffuse``); ``methods[method]["refused"]`` (bool) and ``["reason"]`` (str,
        ``""`` where the method applies). Refused cells hold NaN.
    settings : dict
        How the map was computed (tolerances, photon caps, seed, table bins, definitions).
    run : dict
        Provenance: wall time, threads, totals, versions, creation time.
    """

    axes: dict[str, np.ndarray]
    mc: dict[str, np.ndarray]
    methods: dict[str, dict[str, Any]]
    settings: dict = field(default_factory=dict)
    run: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, ...]:
        """``(len(g), len(n), len(albedo), len(tau), len(theta_i))``."""
        return tuple(len(self.axes[a]) for a in AXES)

    def bound(self, method: str, quantity: str = "R") -> NDArray[np.float64]:
        """The conservative error bound of a method, ``inf`` where refused or missing.

        Parameters
        ----------
        method : str
            One of ``self.methods`` (:data:`METHODS`).
        quantity : {"R", "table", "T", "T_table"}
            Diffuse reflectance, BRDF table, diffuse transmittance or BTDF table.

        Returns
        -------
        numpy.ndarray
            Relative error bounds, shape :attr:`shape`.
        """
        entry = self._method(method)
        if quantity not in QUANTITIES:
            raise ValueError(f"quantity = {quantity!r}; allowed: {', '.join(QUANTITIES)}")
        b = np.array(entry[quantity]["bound"], dtype=np.float64)
        bad = np.asarray(entry["refused"], dtype=bool) | ~np.isfinite(b)
        b[bad] = math.inf
        return b

    def _method(self, method: str) -> dict[str, Any]:
        if method not in self.methods:
            raise ValueError(
                f"method = {method!r} is not in this map; allowed: {', '.join(self.methods)}"
            )
        return self.methods[method]

    def uncertain_cells(self) -> list[dict[str, float]]:
        """Cells whose Monte Carlo reference stopped at the photon cap before its tolerance.

        Returns
        -------
        list of dict
            ``{"g", "n", "albedo", "tau", "theta_i", "rel_stderr", "photons"}`` per cell.
        """
        out = []
        for idx in zip(*np.nonzero(~np.asarray(self.mc["converged"], dtype=bool)), strict=True):
            cell = {a: float(self.axes[a][i]) for a, i in zip(AXES, idx, strict=True)}
            cell["rel_stderr"] = float(self.mc["R_reference_rel_stderr"][idx])
            cell["photons"] = int(self.mc["photons"][idx])
            out.append(cell)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The map as a plain-JSON-serializable dict (see the module docstring)."""
        return jsonable(
            {
                "format": _FORMAT,
                "version": _VERSION,
                "axis_order": list(AXES),
                "axes": self.axes,
                "settings": self.settings,
                "run": self.run,
                "mc": self.mc,
                "methods": self.methods,
                "uncertain_cells": self.uncertain_cells(),
            },
            inf_as_text=True,
        )

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StabilityMap:
        """Rebuild a map from :meth:`to_dict` output.

        Raises
        ------
        ValueError
            When ``data`` is not a stability map of a known version.
        """
        if data.get("format") != _FORMAT or data.get("version") not in _READ_VERSIONS:
            raise ValueError(
                f"not a {_FORMAT} document of version "
                f"{', '.join(map(str, _READ_VERSIONS))} "
                f"(format {data.get('format')!r}, version {data.get('version')!r})"
            )
        if list(data.get("axis_order", ())) != list(AXES):
            raise ValueError(f"axis_order {data.get('axis_order')} differs from {list(AXES)}")
        axes = {a: np.asarray(_decode_numbers(data["axes"][a]), dtype=np.float64) for a in AXES}
        mc = {k: _array(v) for k, v in data["mc"].items()}
        methods: dict[str, dict[str, Any]] = {}
        shape = tuple(axes[a].size for a in AXES)
        missing = {"bound": np.full(shape, math.nan)}  # not charted (version 1): inf bounds
        for name, entry in data["methods"].items():
            methods[name] = {
                q: {k: _array(v).astype(np.float64) for k, v in entry[q].items()}
                if q in entry else dict(missing)
                for q in QUANTITIES
            }  # fmt: skip
            methods[name]["refused"] = np.asarray(entry["refused"], dtype=bool)
            methods[name]["reason"] = np.asarray(entry["reason"], dtype=object)
        out = cls(axes, mc, methods, dict(data.get("settings", {})), dict(data.get("run", {})))
        arrays = dict(out.mc)
        for m, e in methods.items():
            arrays.update({f"{m}.{q}.{k}": v for q in QUANTITIES for k, v in e[q].items()})
            arrays.update({f"{m}.refused": e["refused"], f"{m}.reason": e["reason"]})
        for key, arr in arrays.items():
            if arr.shape != out.shape:
                raise ValueError(f"array {key} has shape {arr.shape}, expected {out.shape}")
        return out

    def save(self, path: str | os.PathLike) -> pathlib.Path:
        """Write the map as strict JSON (no NaN/inf literals); return the path."""
        p = pathlib.Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(self.to_dict(), allow_nan=False, separators=(",", ":"))
        p.write_text(text + "\n", encoding="utf-8")
        return p

    @classmethod
    def load(cls, path: str | os.PathLike) -> StabilityMap:
        """Read a map written by :meth:`save`."""
        with open(path, encoding="utf-8") as fh:
            return cls.from_dict(json.load(fh))

    def summary(self) -> str:
        """A short text account: cells per error class for every method and quantity."""
        lines = [
            f"stability map over {' x '.join(f'{len(self.axes[a])} {a}' for a in AXES)} "
            f"= {int(np.prod(self.shape))} cells",
            f"MC reference: {int(np.sum(self.mc['converged']))} cells converged to "
            f"rel. stderr <= {self.settings.get('mc_tolerance')}, "
            f"{len(self.uncertain_cells())} stopped at a cap first (largest rel. stderr "
            f"{float(np.nanmax(self.mc['R_reference_rel_stderr'])):.2g}; listed under "
            "'uncertain_cells' in the JSON, their bounds include 3 sigma like all others)",
        ]
        for method in self.methods:
            for q in QUANTITIES:
                b = self.bound(method, q)
                refused = np.asarray(self.methods[method]["refused"], dtype=bool)
                ok = ~refused & np.isfinite(b)
                c1 = int(np.sum(ok & (b < CLASS_EDGES[0])))
                c2 = int(np.sum(ok & (b >= CLASS_EDGES[0]) & (b < CLASS_EDGES[1])))
                c3 = int(np.sum(ok & (b >= CLASS_EDGES[1])))
                lines.append(
                    f"  {method:9s} {q:5s}: <1% {c1:4d}   1-10% {c2:4d}   >10% {c3:4d}   "
                    f"refused {int(refused.sum()):4d}"
                )
        return "\n".join(lines)


def error_class(bound: ArrayLike) -> NDArray[np.int64]:
    """Error class of relative error bounds: 0 (< 1%), 1 (1-10%), 2 (> 10%), 3 (inf/NaN).

    Parameters
    ----------
    bound : array_like
        Relative errors (``bound`` values of a map).

    Returns
    -------
    numpy.ndarray
        Integer classes, the shape of ``bound``.
    """
    b = np.asarray(bound, dtype=np.float64)
    cls = np.digitize(b, CLASS_EDGES).astype(np.int64)
    cls[~np.isfinite(b)] = 3
    return cls


# --------------------------------------------------------------------------------------
# One cell
# --------------------------------------------------------------------------------------


def _second_moment(mean: NDArray, stderr: NDArray, n: int) -> NDArray:
    """Per-photon ``E[x^2]`` from a mean and its standard error (:mod:`sss.engine`)."""
    return stderr**2 * (n - 1.0) + mean**2


def _rest_stats(
    mean_all: NDArray, se_all: NDArray, mean_s: NDArray, se_s: NDArray, n: int, floor: NDArray
) -> tuple[NDArray, NDArray]:
    """Mean and standard error of ``M = X - S`` for a per-photon disjoint part ``S`` of ``X``.

    ``floor`` (the standard error one extra photon of the largest ``M`` weight would add)
    is added in quadrature.
    """
    mean = mean_all - mean_s
    q = np.maximum(_second_moment(mean_all, se_all, n) - _second_moment(mean_s, se_s, n), 0.0)
    var = np.maximum(q - mean**2, 0.0) * (n / (n - 1.0))
    return mean, np.sqrt(var / n + floor**2)


def _table_error(
    model: NDArray, ref: NDArray, ref_se: NDArray, omega: NDArray
) -> tuple[float, float, float]:
    """Noise-subtracted RMS relative table error, its uncertainty, and the table noise."""
    d = model - ref
    den = float(np.sum(omega * ref**2))
    if not den > 0.0:
        return math.nan, math.nan, math.nan
    noise2 = float(np.sum(omega * ref_se**2)) / den
    e2 = float(np.sum(omega * d**2)) / den - noise2
    err = math.sqrt(max(e2, 0.0))
    noise = math.sqrt(noise2)
    var_e2 = float(np.sum(omega**2 * (4.0 * d**2 * ref_se**2 + 2.0 * ref_se**4))) / den**2
    sigma = noise if err == 0.0 else min(noise, math.sqrt(var_e2) / (2.0 * err))
    return err, sigma, noise


def _entry_weight(theta_i: NDArray, n: float) -> NDArray:
    """Weight ``1 - F(theta_i)`` with which a photon enters a layer of index ``n`` from air."""
    from .fresnel import reflectance

    cos_i = np.cos(np.radians(theta_i))
    return 1.0 - np.asarray(reflectance(cos_i, 1.0, n), dtype=np.float64)


def _side_reference(
    res: Any,
    side: str,
    exact_table: NDArray,
    omega: NDArray,
    floor: NDArray,
    bin_share: NDArray,
) -> dict[str, NDArray]:
    """The control-variate reference of one side of a run (module docstring).

    ``side`` names the side's fields of the :class:`sss.result.Result`: ``"R"`` (the
    BRDF and ``R_diffuse``) or ``"T"`` (the BTDF and ``T_diffuse``); ``exact_table`` is
    the exact direct single-scatter table of that side. Returns the reference total
    ``ref`` (exact direct single scattering plus the Monte Carlo rest ``M = X - S``), its
    ``se`` and relative ``rel``, the rest ``rest``, the reference ``table``, its ``table_se``
    and relative noise ``noise`` per incident angle (inf for an all-zero table), and the
    Monte Carlo direct single-scatter total ``s_mean`` with its ``s_se``.
    """
    f = "brdf" if side == "R" else "btdf"
    n = res.photons
    m_all, se_all = getattr(res, f) * omega, getattr(res, f + "_stderr") * omega
    m_s = getattr(res, f + "_single_direct") * omega
    se_s = getattr(res, f + "_single_direct_stderr") * omega
    m_rest, se_rest = _rest_stats(m_all, se_all, m_s, se_s, n, floor[:, None, None] * bin_share)
    # totals: one exit per photon, so the bins' second moments add up
    s_mean = m_s.sum(axis=(1, 2))
    q_s = _second_moment(m_s, se_s, n).sum(axis=(1, 2))
    s_se = np.sqrt(np.maximum(q_s - s_mean**2, 0.0) * (n / (n - 1.0)) / n)
    total = getattr(res, f"{side}_diffuse")
    rest, rest_se = _rest_stats(total, getattr(res, f"{side}_diffuse_stderr"), s_mean, s_se, n,
                                floor)  # fmt: skip
    ref = np.sum(exact_table * omega, axis=(1, 2)) + rest
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(ref > 0, rest_se / ref, math.inf)
    table = exact_table + m_rest / omega
    table_se = se_rest / omega
    noise = np.array([_table_error(table[t], table[t], table_se[t], omega)[2]
                      for t in range(table.shape[0])])  # fmt: skip
    return {
        "ref": ref, "se": rest_se, "rel": rel, "rest": rest, "table": table,
        "table_se": table_se, "noise": np.where(np.isfinite(noise), noise, math.inf),
        "s_mean": s_mean, "s_se": s_se,
    }  # fmt: skip


def _reference(
    stack: Stack,
    theta_i: NDArray,
    single_table: NDArray,
    single_btdf: NDArray,
    omega: NDArray,
    tolerance: float,
    table_tolerance: float | None,
    max_photons: int,
    max_cell_interactions: int,
    seed: int,
    theta_o_bins: int,
    phi_bins: int,
    threads: int | None,
) -> dict[str, Any]:
    """The control-variate Monte Carlo reference of one cell (module docstring)."""
    from .engine import simulate

    layer = stack.layers[0]
    photon_floor = np.maximum(layer.albedo * _entry_weight(theta_i, layer.n), _WEIGHT_FLOOR)
    bin_share = np.sqrt(omega / np.sum(omega))  # the extra photon spread by projected solid angle
    r_single = np.sum(single_table * omega, axis=(1, 2))
    t_single = np.sum(single_btdf * omega, axis=(1, 2))
    finite = not stack.semi_infinite
    zero = np.zeros(theta_i.size)
    none = np.zeros_like(single_table)
    r_zero = {"ref": zero, "se": zero, "rel": zero, "rest": zero, "noise": zero,
              "table": none, "table_se": none}  # fmt: skip
    photons = min(MIN_PHOTONS, max_photons)
    simulated = 0
    interactions = 0
    wall = 0.0
    while True:
        res = simulate(stack, theta_i, photons, seed, theta_o_bins, phi_bins, threads=threads)
        simulated += photons
        interactions += int(np.sum(res.interactions))
        wall += res.wall_time
        n = res.photons
        floor = photon_floor / n
        # per-photon weights in each bin: the Result tables are weights / (N Omega)
        r = _side_reference(res, "R", single_table, omega, floor, bin_share)
        t = r_zero  # nothing leaves a semi-infinite layer through the bottom
        if finite:
            t = _side_reference(res, "T", single_btdf, omega, floor, bin_share)
        rel, noise, t_rel, t_noise = r["rel"], r["noise"], t["rel"], t["noise"]
        growth = max(float(np.max(rel)), float(np.max(t_rel))) / tolerance
        if table_tolerance is not None:
            growth = max(
                growth, max(float(np.max(noise)), float(np.max(t_noise))) / table_tolerance
            )
        per_photon = float(np.max(res.interactions)) / photons
        cap = max_photons
        if per_photon > 0.0:
            cap = min(cap, max(photons, int(max_cell_interactions / per_photon)))
        if not growth > 1.0 or photons >= cap:
            break
        need = _CHUNK * math.ceil(photons * growth**2 * _GROWTH_MARGIN / _CHUNK)
        photons = int(min(cap, max(2 * photons, need)))
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(r["s_se"] > 0, (r["s_mean"] - r_single) / r["s_se"], 0.0)
    noise_plain = [
        _table_error(res.brdf[t], res.brdf[t], res.brdf_stderr[t], omega)[2]
        for t in range(theta_i.size)
    ]
    return {
        "R_reference": r["ref"],
        "R_reference_stderr": r["se"],
        "R_reference_rel_stderr": rel,
        "R_diffuse": res.R_diffuse.copy(),
        "R_diffuse_stderr": res.R_diffuse_stderr.copy(),
        "R_single_exact": r_single,
        "R_single_mc": r["s_mean"],
        "single_direct_z": z,
        "R_rest": r["rest"],
        "R_rest_stderr": r["se"],
        "T_reference": t["ref"],
        "T_reference_stderr": t["se"],
        "T_reference_rel_stderr": t_rel,
        "T_diffuse": res.T_diffuse.copy(),
        "T_diffuse_stderr": res.T_diffuse_stderr.copy(),
        "T_single_exact": t_single,
        "T_table_noise": t_noise,
        "table_noise": noise,
        "table_noise_plain": np.array(noise_plain),
        "photons": np.full(theta_i.size, res.photons, dtype=np.int64),
        "photons_simulated": np.full(theta_i.size, simulated, dtype=np.int64),
        "interactions": res.interactions.astype(np.int64),
        "wall_time": np.full(theta_i.size, wall),
        "converged": rel <= tolerance,
        "T_converged": t_rel <= tolerance,
        "table_converged": (
            noise <= table_tolerance if table_tolerance is not None else np.isfinite(noise)
        ),
        "_table": r["table"],
        "_table_se": r["table_se"],
        "_T_table": t["table"],
        "_T_table_se": t["table_se"],
        "_interactions_total": interactions,
    }


def _relative_errors(model: NDArray, ref: NDArray, ref_se: NDArray) -> dict[str, NDArray]:
    """Signed relative error of a total, its Monte Carlo sigma and the bound; 0 where the
    reference is exactly 0 (no light on that side, e.g. below a semi-infinite layer)."""
    model = np.asarray(model, dtype=np.float64)
    none = ref == 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.where(none, 0.0, (model - ref) / ref)
        sigma = np.where(none, 0.0, np.abs(model) * ref_se / ref**2)
    return {
        "value": model,
        "error": err,
        "sigma": sigma,
        "bound": np.abs(err) + UNCERTAIN_SIGMAS * sigma,
    }


def _table_errors(
    model: NDArray, ref: NDArray, ref_se: NDArray, omega: NDArray, exact_zero: bool
) -> dict[str, NDArray]:
    """:func:`_table_error` per incident angle, as the map stores it (0 for a table that
    is exactly 0, e.g. the BTDF of a semi-infinite layer)."""
    if exact_zero:
        zero = np.zeros(model.shape[0])
        return {"error": zero, "sigma": zero.copy(), "bound": zero.copy()}
    stats = np.array(
        [_table_error(model[t], ref[t], ref_se[t], omega) for t in range(model.shape[0])]
    )
    err, sigma = stats[:, 0], stats[:, 1]
    return {"error": err, "sigma": sigma, "bound": err + UNCERTAIN_SIGMAS * sigma}


def _method_errors(
    r_model: NDArray,
    table_model: NDArray,
    t_model: NDArray,
    btdf_model: NDArray,
    ref: dict[str, Any],
    omega: NDArray,
    semi_infinite: bool,
) -> dict[str, dict[str, NDArray]]:
    """Errors of a model's ``R``, BRDF table, ``T`` and BTDF table against the reference,
    per incident angle."""
    return {
        "R": _relative_errors(r_model, ref["R_reference"], ref["R_reference_stderr"]),
        "table": _table_errors(table_model, ref["_table"], ref["_table_se"], omega, False),
        "T": _relative_errors(t_model, ref["T_reference"], ref["T_reference_stderr"]),
        "T_table": _table_errors(
            btdf_model, ref["_T_table"], ref["_T_table_se"], omega, semi_infinite
        ),
    }


def _diffusion_model(
    stack: Stack, theta_i: NDArray, t_edges: NDArray, p_edges: NDArray
) -> tuple[NDArray, NDArray, NDArray, NDArray] | str:
    """Diffusion ``R_diffuse``, bin-averaged BRDF table, ``T_diffuse`` and bin-averaged
    BTDF table (zeros for a semi-infinite layer), or the reason it refuses."""
    from .analytic import bin_average
    from .diffusion import (
        ModelRangeError,
        dipole_brdf,
        dipole_btdf,
        dipole_reflectance,
        dipole_slab,
        validity,
    )

    ok, reason = validity(stack)
    if not ok:
        return reason
    try:
        shape = (theta_i.size, t_edges.size - 1, p_edges.size - 1)
        if stack.semi_infinite:
            r = np.atleast_1d(np.asarray(dipole_reflectance(stack, theta_i), dtype=np.float64))
            t, btdf = np.zeros(theta_i.size), np.zeros(shape)
        else:
            slab = dipole_slab(stack, theta_i)
            r = np.atleast_1d(np.asarray(slab.R_diffuse, dtype=np.float64))
            t = np.atleast_1d(np.asarray(slab.T_diffuse, dtype=np.float64))
            btdf = bin_average(
                lambda ti, to, ph: dipole_btdf(stack, ti, to, ph), theta_i, t_edges, p_edges,
                _N_QUAD,
            )  # fmt: skip
        table = bin_average(
            lambda ti, to, ph: dipole_brdf(stack, ti, to, ph), theta_i, t_edges, p_edges, _N_QUAD
        )
    except ModelRangeError as err:
        return str(err)
    return r, table, t, btdf


def _cell(
    g: float,
    n: float,
    albedo: float,
    tau: float,
    theta_i: NDArray,
    mc_tolerance: float,
    table_tolerance: float | None,
    max_photons: int,
    max_cell_interactions: int,
    seed: int,
    theta_o_bins: int,
    phi_bins: int,
    threads: int | None,
) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """Reference and method errors of one layer, per incident angle."""
    from .analytic import omega_perp, single_scatter_brdf_table, single_scatter_btdf_table

    stack = Stack([Layer(optical_depth=tau, albedo=albedo, g=g, n=n)], n_above=1.0, n_below=1.0)
    t_edges = np.linspace(0.0, 90.0, theta_o_bins + 1)
    p_edges = np.linspace(0.0, 180.0, phi_bins + 1)
    omega = omega_perp(t_edges, p_edges)
    single = single_scatter_brdf_table(stack, theta_i, t_edges, p_edges, _N_QUAD)
    semi = stack.semi_infinite
    single_t = (
        np.zeros_like(single) if semi
        else single_scatter_btdf_table(stack, theta_i, t_edges, p_edges, _N_QUAD)
    )  # fmt: skip
    ref = _reference(
        stack, theta_i, single, single_t, omega, mc_tolerance, table_tolerance, max_photons,
        max_cell_interactions, seed, theta_o_bins, phi_bins, threads,
    )  # fmt: skip
    methods: dict[str, dict[str, Any]] = {}
    r_single = np.sum(single * omega, axis=(1, 2))
    t_single = np.sum(single_t * omega, axis=(1, 2))
    methods["single"] = _method_errors(r_single, single, t_single, single_t, ref, omega, semi)
    methods["single"]["refused"] = np.zeros(theta_i.size, dtype=bool)
    methods["single"]["reason"] = [""] * theta_i.size
    diff = _diffusion_model(stack, theta_i, t_edges, p_edges)
    if isinstance(diff, str):
        nan = np.full(theta_i.size, math.nan)
        methods["diffusion"] = {
            "R": {"value": nan, "error": nan, "sigma": nan, "bound": nan},
            "table": {"error": nan, "sigma": nan, "bound": nan},
            "T": {"value": nan, "error": nan, "sigma": nan, "bound": nan},
            "T_table": {"error": nan, "sigma": nan, "bound": nan},
            "refused": np.ones(theta_i.size, dtype=bool),
            "reason": [diff] * theta_i.size,
        }
    else:
        methods["diffusion"] = _method_errors(*diff, ref, omega, semi)
        methods["diffusion"]["refused"] = np.zeros(theta_i.size, dtype=bool)
        methods["diffusion"]["reason"] = [""] * theta_i.size
    return ref, methods


# --------------------------------------------------------------------------------------
# The map
# --------------------------------------------------------------------------------------


def _axis(name: str, values: Sequence[float], lo: float, hi: float, closed_hi: bool) -> np.ndarray:
    """Sorted, unique, checked grid values of one axis."""
    try:
        arr = np.asarray(values, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of numbers, got {values!r}") from None
    if arr.size == 0:
        raise ValueError(f"{name}: need at least one value")
    bad = arr[~((arr > lo) & ((arr <= hi) if closed_hi else (arr < hi)))]
    if bad.size:
        bracket = "]" if closed_hi else ")"
        raise ValueError(f"{name} = {bad[0]} outside allowed range ({lo}, {hi}{bracket}")
    return np.unique(arr)


def compute_map(
    albedos: Sequence[float] = DEFAULT_ALBEDOS,
    optical_depths: Sequence[float] = DEFAULT_OPTICAL_DEPTHS,
    gs: Sequence[float] = DEFAULT_GS,
    ns: Sequence[float] = DEFAULT_NS,
    theta_i: Sequence[float] = DEFAULT_THETA_I,
    mc_tolerance: float = DEFAULT_MC_TOLERANCE,
    max_photons: int = DEFAULT_MAX_PHOTONS,
    seed: int = 0,
    theta_o_bins: int = 9,
    phi_bins: int = 6,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
    *,
    table_tolerance: float | None = DEFAULT_TABLE_TOLERANCE,
    max_cell_interactions: int = DEFAULT_MAX_CELL_INTERACTIONS,
    threads: int | None = None,
) -> StabilityMap:
    """Chart the errors of the cheap methods against Monte Carlo over a grid of layers.

    Every cell is one homogeneous layer of the given ``(g, n, albedo, tau)`` in air
    (``n_above = n_below = 1``), lit at each ``theta_i``. See the module docstring for the
    reference (exact direct single scattering plus Monte Carlo of the rest) and for the
    error definitions.

    Parameters
    ----------
    albedos : sequence of float
        Single-scattering albedos, each in (0, 1).
    optical_depths : sequence of float
        Optical depths ``tau = mu_t d``, each in (0, inf] (``inf``: semi-infinite).
    gs : sequence of float
        Henyey-Greenstein asymmetry parameters, each in (-1, 1).
    ns : sequence of float
        Refractive indices of the layer, each in (0, inf).
    theta_i : sequence of float
        Incident polar angles, degrees in [0, 90).
    mc_tolerance : float
        Target relative standard error of the reference ``R_diffuse``, in (0, 1). A cell
        that misses it at ``max_photons`` has ``mc["converged"]`` false.
    max_photons : int
        Photon cap per cell and incident angle (>= 2).
    seed : int
        Seed of every cell's Monte Carlo run (the cells are different media, so a shared
        seed does not make their errors depend on each other beyond shared random numbers).
    theta_o_bins, phi_bins : int
        BRDF table bins (uniform in ``theta_o`` over [0, 90] and folded ``phi`` over [0, 180]).
    table_tolerance : float or None
        Also raise the photon count (up to ``max_photons``) until the relative noise of the
        reference BRDF table is at most this, in (0, 1); ``None``: ``R`` alone decides.
        ``mc["table_converged"]`` says whether it was met.
    max_cell_interactions : int
        Interaction budget per cell and incident angle (>= 1): no run is started that the
        interactions per photon of the previous run say would exceed it (the bright,
        thick cells; their flags say whether the tolerance was met all the same).
    progress : callable, optional
        Called after each cell as ``progress(done, total, info)`` with ``info`` a dict of
        the cell's parameters, photons, wall time and convergence.
    threads : int, optional
        Numba threads for the Monte Carlo runs (all by default).

    Returns
    -------
    StabilityMap
        The map; :meth:`StabilityMap.save` writes it as JSON.

    Raises
    ------
    ValueError
        Naming the argument and its allowed range.
    """
    from . import __version__
    from .engine import check_threads

    axes = {
        "g": _axis("gs", gs, -1.0, 1.0, False),
        "n": _axis("ns", ns, 0.0, math.inf, False),
        "albedo": _axis("albedos", albedos, 0.0, 1.0, False),
        "tau": _axis("optical_depths", optical_depths, 0.0, math.inf, True),
        "theta_i": np.unique(np.asarray(theta_i, dtype=np.float64).ravel()),
    }
    ti = axes["theta_i"]
    if ti.size == 0 or not np.all((ti >= 0.0) & (ti < 90.0)):
        raise ValueError(f"theta_i = {theta_i!r} outside allowed range [0, 90) degrees")
    if not (isinstance(mc_tolerance, (int, float)) and 0.0 < mc_tolerance < 1.0):
        raise ValueError(f"mc_tolerance = {mc_tolerance!r} outside allowed range (0, 1)")
    if table_tolerance is not None and not (
        isinstance(table_tolerance, (int, float)) and 0.0 < table_tolerance < 1.0
    ):
        raise ValueError(f"table_tolerance = {table_tolerance!r} outside allowed range (0, 1)")
    max_photons = check_int("max_photons", max_photons, 2)
    max_cell_interactions = check_int("max_cell_interactions", max_cell_interactions, 1)
    threads = check_threads(threads)
    shape = tuple(axes[a].size for a in AXES)
    mc: dict[str, np.ndarray] = {}
    methods: dict[str, dict[str, Any]] = {}
    total = int(np.prod(shape[:-1]))
    done = 0
    interactions = 0
    start = time.perf_counter()
    for ig, g in enumerate(axes["g"]):
        for i_n, n in enumerate(axes["n"]):
            for ia, a in enumerate(axes["albedo"]):
                for it, tau in enumerate(axes["tau"]):
                    idx = (ig, i_n, ia, it)
                    ref, cell = _cell(
                        float(g), float(n), float(a), float(tau), ti, mc_tolerance,
                        table_tolerance, int(max_photons), int(max_cell_interactions), seed,
                        theta_o_bins, phi_bins, threads,
                    )  # fmt: skip
                    interactions += ref["_interactions_total"]
                    _store(mc, methods, shape, idx, ref, cell)
                    done += 1
                    if progress is not None:
                        progress(
                            done,
                            total,
                            {
                                "g": float(g),
                                "n": float(n),
                                "albedo": float(a),
                                "tau": float(tau),
                                "photons": int(ref["photons"][0]),
                                "rel_stderr": float(np.max(ref["R_reference_rel_stderr"])),
                                "converged": bool(np.all(ref["converged"])),
                                "wall_time": float(ref["wall_time"][0]),
                            },
                        )
    wall = time.perf_counter() - start
    try:
        import numba

        numba_version = numba.__version__
        n_threads = threads or numba.get_num_threads()
    except ImportError:  # pragma: no cover - numba is a dependency
        numba_version, n_threads = None, threads
    settings = {
        "mc_tolerance": float(mc_tolerance),
        "table_tolerance": None if table_tolerance is None else float(table_tolerance),
        "max_photons": int(max_photons),
        "max_cell_interactions": int(max_cell_interactions),
        "min_photons": int(MIN_PHOTONS),
        "seed": int(seed),
        "theta_o_bins": int(theta_o_bins),
        "phi_bins": int(phi_bins),
        "n_quad": _N_QUAD,
        "n_above": 1.0,
        "n_below": 1.0,
        "uncertain_sigmas": UNCERTAIN_SIGMAS,
        "class_edges": list(CLASS_EDGES),
        "reference": (
            "R_ref = exact direct single scattering (sss.analytic) + Monte Carlo of all other "
            "paths (R_diffuse - direct single-scatter tally of the same photons); the same per "
            "BRDF bin"
        ),
        "error_R": "(R_model - R_ref) / R_ref, signed",
        "error_table": (
            "sqrt(sum Omega [(f - f_ref)^2 - se_ref^2] / sum Omega f_ref^2): projected-solid-"
            "angle weighted RMS relative error with the reference noise subtracted in quadrature"
        ),
        "bound": f"|error| + {UNCERTAIN_SIGMAS:g} sigma (sigma: Monte Carlo uncertainty)",
    }
    run = {
        "wall_time_s": wall,
        "mc_wall_time_s": float(np.sum(mc["wall_time"][..., 0])),
        "cells": total,
        "photons_simulated": int(np.sum(mc["photons_simulated"][..., 0])),
        "interactions": int(interactions),
        "threads": n_threads,
        "cpu_count": os.cpu_count(),
        "sss_version": __version__,
        "numba_version": numba_version,
        "python": platform.python_version(),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    return StabilityMap(axes, mc, methods, settings, run)


def _store(
    mc: dict[str, np.ndarray],
    methods: dict[str, dict[str, Any]],
    shape: tuple[int, ...],
    idx: tuple[int, ...],
    ref: dict[str, Any],
    cell: dict[str, dict[str, Any]],
) -> None:
    """Put one cell's per-angle results into the map arrays (created on first use)."""

    def put(store: dict, key: str, values: Any) -> None:
        values = np.asarray(values)
        if key not in store:
            if values.dtype.kind == "U":
                store[key] = np.full(shape, "", dtype=object)
            elif values.dtype.kind == "b":
                store[key] = np.zeros(shape, dtype=bool)
            elif values.dtype.kind in "iu":
                store[key] = np.zeros(shape, dtype=np.int64)
            else:
                store[key] = np.full(shape, math.nan)
        store[key][idx] = values

    for key, values in ref.items():
        if not key.startswith("_"):
            put(mc, key, values)
    for name, entry in cell.items():
        m = methods.setdefault(name, {q: {} for q in QUANTITIES})
        for q in QUANTITIES:
            for key, values in entry[q].items():
                put(m[q], key, values)
        put(m, "refused", entry["refused"])
        put(m, "reason", np.asarray(entry["reason"], dtype=str))


# --------------------------------------------------------------------------------------
# Using the map
# --------------------------------------------------------------------------------------


def _scene(stack: Stack, theta_i: float) -> tuple[float, ...] | None:
    """``(g, n, albedo, tau, theta_i)`` of a one-layer scene in the map's terms, or None.

    Several layers with equal albedo, g and n are one layer of the summed optical depth.
    Indices enter only as ratios, so ``n`` is ``n_layer / n_above``, which requires
    ``n_below = n_above`` unless the layer is semi-infinite.
    """
    check_stack(stack)
    top = stack.layers[0]
    for lay in stack.layers[1:]:
        for u, v in ((top.albedo, lay.albedo), (top.g, lay.g), (top.n, lay.n)):
            if not math.isclose(u, v, rel_tol=1e-12, abs_tol=0.0):
                return None
    tau = math.fsum(lay.optical_depth for lay in stack.layers)
    if stack.semi_infinite:
        tau = math.inf
    elif not math.isclose(stack.n_above, stack.n_below, rel_tol=1e-12):
        return None
    return (top.g, top.n / stack.n_above, top.albedo, tau, float(theta_i))


def _corners(grid: NDArray[np.float64], value: float) -> NDArray[np.intp] | None:
    """Indices of the grid points bracketing ``value`` (one if it is a grid point).

    ``None`` outside ``[grid[0], grid[-1]]``. The bracket is the same in any monotone
    coordinate (``log tau``, ``log(1 - albedo)``), so no transform is needed to find it.
    """
    if not math.isfinite(value) and not (value == math.inf and grid[-1] == math.inf):
        return None
    hit = np.nonzero(np.isclose(grid, value, rtol=1e-9, atol=1e-12) | (grid == value))[0]
    if hit.size:
        return hit[:1]
    if not grid[0] < value < grid[-1]:
        return None
    j = int(np.searchsorted(grid, value))
    return np.array([j - 1, j])


def error_estimate(
    stability_map: StabilityMap,
    stack: Stack,
    method: str,
    quantity: str = "R",
    *,
    theta_i: float = 0.0,
) -> float:
    """Conservative relative error of a cheap method for a scene, read off the map.

    The scene must be one homogeneous layer (several layers with equal albedo, g and n
    count as one of the summed optical depth; reduce anything else first). The estimate
    is the **maximum** of the map's ``bound`` (``|error| + 3 sigma``) over the corners of
    the grid cell that contains the scene in ``(g, n, albedo, tau, theta_i)``; on a grid
    point along an axis only that point counts. Taking the maximum is the conservative
    interpolation: it is the same whether the cell is spanned in ``log(tau)`` and
    ``log(1 - albedo)`` or in the raw values (the bracketing grid points do not change),
    and it does not assume the error varies monotonically inside the cell. For ``T`` and
    ``T_table`` a finite layer deeper than the deepest finite grid point is outside the
    chart: the semi-infinite column's transmission is 0 with no error, which says nothing
    of a finite slab's (diffusion's relative error in ``T_diffuse`` grows with the depth:
    -14 % at ``tau = 110``, ``a = 0.99``, ``g = 0.9``, ``n = 1``, where the map's
    ``tau = 30`` corners bound it at 6.3 %).

    Parameters
    ----------
    stability_map : StabilityMap
        The map (e.g. :func:`packaged_map`).
    stack : Stack
        The scene. Indices enter as the ratio ``n_layer / n_above``; a finite layer needs
        ``n_below = n_above`` (the map's layers are in air on both sides).
    method : str
        A method of the map (:data:`METHODS`).
    quantity : {"R", "table", "T", "T_table"}
        Diffuse reflectance, the BRDF table, diffuse transmittance or the BTDF table
        (these two are 0 with no error for a semi-infinite layer).
    theta_i : float
        Incident polar angle, degrees.

    Returns
    -------
    float
        Relative error (0.01 = 1%); ``inf`` outside the grid (for ``T`` and ``T_table``:
        a finite layer deeper than the deepest finite grid point), for a scene the map
        does not describe (several different layers, different media above and below), or
        where a corner is refused or missing.

    Raises
    ------
    ValueError
        For an unknown method or quantity, or when ``stack`` is not a Stack.
    """
    bound = stability_map.bound(method, quantity)
    scene = _scene(stack, theta_i)
    if scene is None:
        return math.inf
    idx = []
    for axis, value in zip(AXES, scene, strict=True):
        grid = stability_map.axes[axis]
        if axis == "tau" and quantity in ("T", "T_table") and math.isfinite(value):
            # the semi-infinite column transmits nothing (error 0 by definition): it
            # brackets no finite slab's transmission, whose relative error grows with tau
            grid = grid[np.isfinite(grid)]  # inf is last: the indices stay the same
        sel = _corners(grid, value)
        if sel is None:
            return math.inf
        idx.append(sel)
    return float(np.max(bound[np.ix_(*idx)]))


def packaged_map() -> StabilityMap:
    """The stability map shipped with sss (``sss/data/stability_map.json``).

    Raises
    ------
    FileNotFoundError
        When the package holds no map (run ``python -m sss.stability --install``).
    """
    resource = importlib.resources.files("sss").joinpath(PACKAGED_MAP)
    with resource.open("r", encoding="utf-8") as fh:
        return StabilityMap.from_dict(json.load(fh))


# --------------------------------------------------------------------------------------
# Figure
# --------------------------------------------------------------------------------------

_CLASS_COLORS = ("#8fd18f", "#ffd966", "#f08080")  # < 1%, 1-10%, > 10%
_REFUSED_COLOR = "#d9d9d9"


def _centers_edges(values: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """Cell centres and edges of an axis given its centre coordinates."""
    c = np.asarray(values, dtype=np.float64)
    if c.size == 1:
        return c, np.array([c[0] - 0.5, c[0] + 0.5])
    mid = 0.5 * (c[1:] + c[:-1])
    return c, np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


def _tau_coordinate(tau: NDArray[np.float64]) -> NDArray[np.float64]:
    """``log10(tau)``; ``inf`` one step beyond the largest finite value."""
    x = np.where(np.isfinite(tau), np.log10(np.where(np.isfinite(tau), tau, 1.0)), np.nan)
    fin = x[np.isfinite(x)]
    step = float(np.median(np.diff(fin))) if fin.size > 1 else 1.0
    far = (fin.max() if fin.size else 0.0) + max(step, 0.3) * 1.5
    return np.where(np.isfinite(x), x, far)


def _albedo_coordinate(albedo: NDArray[np.float64]) -> NDArray[np.float64]:
    """``log10(a / (1 - a))``: a log axis for dark media and, in ``1 - a``, for bright ones."""
    return np.log10(albedo / (1.0 - albedo))


def _fmt_tau(t: float) -> str:
    return "\u221e" if math.isinf(t) else f"{t:g}"


def _fmt_percent(b: float) -> str:
    p = 100.0 * b
    if p < 9.95:
        return f"{p:.1f}"
    if p < 999.5:
        return f"{p:.0f}"
    return ">999"


def plot_map(
    stability_map: StabilityMap,
    path: str | os.PathLike,
    *,
    quantities: Sequence[str] = QUANTITIES,
    theta_index: int = 0,
) -> pathlib.Path:
    """Draw the map's error classes, one panel per (method, quantity) and (g, n); PNG.

    Rows are the methods and quantities, columns the ``(g, n)`` pairs. Each panel has the
    optical depth on a log axis (``inf`` in its own column past a dashed break) and the
    albedo on a ``log(a / (1 - a))`` axis (logarithmic in ``1 - a`` toward albedo 1 and in
    ``a`` toward 0). Cells are coloured by the class of the conservative error bound
    (< 1%, 1-10%, > 10%) and print it in percent; refused cells are grey and hatched; a
    star marks a Monte Carlo reference that stopped at the photon cap. Black lines are the
    boundaries between classes.

    Parameters
    ----------
    stability_map : StabilityMap
        The map.
    path : str or os.PathLike
        Output PNG file.
    quantities : sequence of str
        Which of :data:`QUANTITIES` to draw (one row per method and quantity).
    theta_index : int
        Index into ``axes["theta_i"]`` of the incident angle drawn.

    Returns
    -------
    pathlib.Path
        The written file.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch, Rectangle

    m = stability_map
    for q in quantities:
        if q not in QUANTITIES:
            raise ValueError(f"quantity = {q!r}; allowed: {', '.join(QUANTITIES)}")
    n_theta = len(m.axes["theta_i"])
    if not 0 <= theta_index < n_theta:
        raise ValueError(f"theta_index = {theta_index} outside allowed range [0, {n_theta})")
    rows = [(meth, q) for meth in m.methods for q in quantities]
    cols = [(ig, i_n) for ig in range(len(m.axes["g"])) for i_n in range(len(m.axes["n"]))]
    tau, alb = m.axes["tau"], m.axes["albedo"]
    xc, xe = _centers_edges(_tau_coordinate(tau))
    yc, ye = _centers_edges(_albedo_coordinate(alb))
    converged = np.asarray(m.mc["converged"], dtype=bool)[..., theta_index]
    cmap = ListedColormap(list(_CLASS_COLORS))
    norm = BoundaryNorm([-0.5, 0.5, 1.5, 2.5], cmap.N)
    labels = {"R": "R_diffuse", "table": "BRDF table", "T": "T_diffuse", "T_table": "BTDF table"}

    panel_w, panel_h = 2.75, 2.35
    fig = Figure(figsize=(panel_w * len(cols) + 0.6, panel_h * len(rows) + 1.9))
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(
        len(rows), len(cols), left=0.06, right=0.99, top=1 - 1.05 / fig.get_figheight(),
        bottom=0.75 / fig.get_figheight(), wspace=0.08, hspace=0.22,
    )  # fmt: skip
    font = 6.0 if len(tau) * len(alb) <= 90 else 5.0
    for r, (meth, q) in enumerate(rows):
        bound = m.bound(meth, q)[..., theta_index]
        refused = np.asarray(m.methods[meth]["refused"], dtype=bool)[..., theta_index]
        for c, (ig, i_n) in enumerate(cols):
            ax = fig.add_subplot(grid[r, c])
            b = bound[ig, i_n]
            cls = error_class(b)
            cls[refused[ig, i_n]] = 3
            shown = np.ma.masked_where(cls > 2, cls)
            ax.pcolormesh(xe, ye, shown, cmap=cmap, norm=norm, shading="flat")
            for ia in range(len(alb)):
                for it in range(len(tau)):
                    x0, y0 = xe[it], ye[ia]
                    w, h = xe[it + 1] - x0, ye[ia + 1] - y0
                    if cls[ia, it] == 3:
                        ax.add_patch(
                            Rectangle((x0, y0), w, h, facecolor=_REFUSED_COLOR, hatch="///",
                                      edgecolor="#9a9a9a", linewidth=0.0)
                        )  # fmt: skip
                        continue
                    text = _fmt_percent(float(b[ia, it]))
                    if not converged[ig, i_n, ia, it]:
                        text += "*"
                    ax.text(xc[it], yc[ia], text, ha="center", va="center", fontsize=font)
            segments = []
            for ia in range(len(alb)):
                for it in range(len(tau) - 1):
                    if cls[ia, it] != cls[ia, it + 1]:
                        segments.append([(xe[it + 1], ye[ia]), (xe[it + 1], ye[ia + 1])])
            for ia in range(len(alb) - 1):
                for it in range(len(tau)):
                    if cls[ia, it] != cls[ia + 1, it]:
                        segments.append([(xe[it], ye[ia + 1]), (xe[it + 1], ye[ia + 1])])
            ax.add_collection(LineCollection(segments, colors="black", linewidths=1.4))
            if math.isinf(tau[-1]) and len(tau) > 1:
                ax.axvline(xe[-2], color="black", linestyle=(0, (2, 2)), linewidth=0.8)
            ax.set_xlim(xe[0], xe[-1])
            ax.set_ylim(ye[0], ye[-1])
            ax.set_xticks(xc)
            ax.set_xticklabels([_fmt_tau(t) for t in tau], fontsize=6.5)
            ax.set_yticks(yc)
            if c == 0:
                ax.set_yticklabels([f"{a:g}" for a in alb], fontsize=6.5)
                ax.set_ylabel(f"{meth}: {labels[q]}\nalbedo", fontsize=8.5)
            else:
                ax.set_yticklabels([])
            if r == len(rows) - 1:
                ax.set_xlabel("optical depth \u03c4", fontsize=8)
            if r == 0:
                g, n = m.axes["g"][ig], m.axes["n"][i_n]
                ax.set_title(f"g = {g:g}, n = {n:g}", fontsize=9)
            ax.tick_params(length=2, pad=1.5)
    theta = m.axes["theta_i"][theta_index]
    s = m.settings
    fig.suptitle(
        "Where cheap models hold: relative error against Monte Carlo of one homogeneous layer "
        f"in air, \u03b8_i = {theta:g}\u00b0\n"
        "cell value = conservative error bound |error| + "
        f"{s.get('uncertain_sigmas', UNCERTAIN_SIGMAS):g}\u03c3 in %; R_diffuse, T_diffuse: "
        "relative error of the total; BRDF, BTDF table: \u03a9\u22a5-weighted RMS relative "
        f"error ({s.get('theta_o_bins')}\u00d7{s.get('phi_bins')} bins, MC noise subtracted; "
        "T = 0 exactly at \u03c4 = \u221e)\n"
        "single = exact direct single scattering; diffusion = dipole / slab multipole "
        "(refused outside its validity range). MC reference: rel. stderr "
        f"\u2264 {100 * s.get('mc_tolerance', math.nan):g}% or "
        f"{s.get('max_photons', 0):,} photons or {s.get('max_cell_interactions', 0):.0e} "
        "interactions (* = cap reached first)",
        fontsize=9.5,
    )
    handles = [
        Patch(facecolor=_CLASS_COLORS[0], edgecolor="black", label="< 1%"),
        Patch(facecolor=_CLASS_COLORS[1], edgecolor="black", label="1 - 10%"),
        Patch(facecolor=_CLASS_COLORS[2], edgecolor="black", label="> 10%"),
        Patch(facecolor=_REFUSED_COLOR, hatch="///", edgecolor="#9a9a9a", label="refused"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8.5, frameon=False)
    out = pathlib.Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    return out


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------

_QUICK = {
    "albedos": (0.3, 0.9, 0.99),
    "optical_depths": (0.1, 1.0, 10.0, math.inf),
    "gs": (0.0, 0.9),
    "ns": (1.0, 1.4),
    "mc_tolerance": 5e-3,
    "max_photons": 400_000,
    "max_cell_interactions": 10_000_000,
}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sss.stability [--quick] [--out PATH] [--install] [--seed S]``.

    Computes the default map (``--quick``: a small one), writes it as JSON to ``--out``
    and the figure next to it (``.png``), prints a summary; ``--install`` also writes the
    packaged copy that :func:`packaged_map` reads (not with ``--quick``).
    """
    parser = argparse.ArgumentParser(
        prog="python -m sss.stability",
        description="Chart where single scattering and diffusion agree with Monte Carlo.",
    )
    parser.add_argument("--quick", action="store_true", help="small grid, fewer photons")
    parser.add_argument(
        "--out",
        default=None,
        help="output JSON, a name ending in .json; the figure goes beside it as .png "
        "(default results/stability_map.json, results/stability_map.quick.json with --quick)",
    )
    parser.add_argument(
        "--install", action="store_true", help="also write the packaged sss/data copy"
    )
    parser.add_argument("--seed", type=int, default=0, help="Monte Carlo seed (default 0)")
    parser.add_argument("--threads", type=int, default=None, help="numba threads")
    args = parser.parse_args(argv)
    if args.install and args.quick:
        parser.error("--install needs the full default map (drop --quick)")
    default = "results/stability_map.quick.json" if args.quick else "results/stability_map.json"
    out = pathlib.Path(args.out or default)
    # checked before the minutes of computing, not by a traceback (or after them)
    if not 0 <= args.seed <= 2**63 - 1:
        parser.error(f"--seed = {args.seed} outside allowed range [0, {2**63 - 1}]")
    from .diskspace import output_problem
    from .engine import check_threads

    try:
        check_threads(args.threads)
    except ValueError as exc:
        parser.error(f"--{exc}")
    why = output_problem(out)
    if not why and out.suffix.lower() != ".json":  # the figure goes beside it, as .png
        why = "must be a file name ending in .json (the figure is written beside it as .png)"
    if not why:
        png = out.with_suffix(".png")
        problem = output_problem(png)
        if problem:
            why = f"its figure {png}: {problem}"
    if why:
        parser.error(f"--out = {out}: {why}")
    kwargs: dict[str, Any] = dict(_QUICK) if args.quick else {}

    def report(done: int, total: int, info: dict[str, Any]) -> None:
        flag = "" if info["converged"] else "  (cap)"
        print(
            f"[{done:4d}/{total}] g={info['g']:<4g} n={info['n']:<4g} a={info['albedo']:<6g} "
            f"tau={info['tau']:<5g} photons={info['photons']:>8d} "
            f"rel.se={info['rel_stderr']:.2e} {info['wall_time']:6.2f}s{flag}",
            file=sys.stderr,
            flush=True,
        )

    start = time.perf_counter()
    smap = compute_map(seed=args.seed, progress=report, threads=args.threads, **kwargs)
    try:
        smap.save(out)
        png = plot_map(smap, out.with_suffix(".png"))
    except OSError as exc:  # a full disk, say: one line, not a traceback
        print(f"error: cannot write the map: {exc}", file=sys.stderr)
        return 1
    print(smap.summary())
    print(f"wall time {time.perf_counter() - start:.1f} s; wrote {out} and {png}")
    if args.install:
        target = pathlib.Path(__file__).resolve().parent / PACKAGED_MAP
        smap.save(target)
        print(f"installed {target}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
