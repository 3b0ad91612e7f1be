"""Figures and text summaries of a :class:`~sss.result.Result`.

The figures show the plane of incidence (PHYSICS.md section 1): the phi bin nearest 0
(viewer on the light's side) is drawn at negative viewing angles ``-theta_o`` and the phi
bin nearest 180 deg (mirror side) at positive ``+theta_o``, so one curve runs from -90 to
+90 deg. Each panel holds one incident angle and shows

- the Monte Carlo diffuse BRDF (all scattering orders) with 1-standard-error bars,
- the Monte Carlo tally of direct single-scatter paths (hollow markers), the part that
  :func:`sss.analytic.single_scatter_brdf` predicts exactly,
- optionally the analytic bin averages of that single-scatter part (a line).

Values are bin averages in 1/sr (PHYSICS.md section 2), drawn at the bin centres.
matplotlib is imported inside the functions and only its object-oriented API with the Agg
canvas is used (no pyplot, no display, no global figure state), so plotting is safe from
scripts, workers and threads.
"""

from __future__ import annotations

import math
import pathlib
import textwrap
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .fresnel import refracted_cosine
from .result import Result

__all__ = ["plane_of_incidence", "plot_brdf", "plot_btdf", "summary_table"]

#: Panels per row of a figure.
PANELS_PER_ROW = 6
#: Resolution of the saved PNG files, dots per inch.
DPI = 120
#: A y-axis turns logarithmic when the plotted positive values span more decades than this.
LOG_DECADES = 2.0

_PANEL_SIZE = (3.3, 2.9)  # inches per panel (width, height)
_COLOR_MC = "tab:blue"
_COLOR_SINGLE = "tab:orange"
_COLOR_ANALYTIC = "black"


# --------------------------------------------------------------------------------------
# Data selection
# --------------------------------------------------------------------------------------


def _nearest_bin(centers: NDArray[np.float64], angle: float) -> int:
    """Index of the bin whose centre lies nearest ``angle`` (degrees)."""
    return int(np.argmin(np.abs(centers - angle)))


def plane_of_incidence(
    table: ArrayLike, theta_o_edges: ArrayLike, phi_edges: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[int, int]]:
    """Cut a ``(..., O, P)`` table along the plane of incidence.

    Parameters
    ----------
    table : array_like
        Values on the (theta_o, phi) bins, shape ``(..., O, P)``; typically a BRDF in 1/sr.
    theta_o_edges, phi_edges : array_like
        Bin edges in degrees, ``O + 1`` over [0, 90] and ``P + 1`` over the folded [0, 180].

    Returns
    -------
    angle : numpy.ndarray
        Signed viewing angle in degrees, shape ``(2 O,)``, increasing: ``-theta_o`` centres
        of the phi bin nearest 0, then ``+theta_o`` centres of the phi bin nearest 180.
    values : numpy.ndarray
        The table along ``angle``, shape ``(..., 2 O)``.
    phi_bins : tuple of int
        Indices of the two phi bins used (equal when ``P = 1``).
    """
    values = np.asarray(table, dtype=np.float64)
    t_edges = np.asarray(theta_o_edges, dtype=np.float64)
    p_edges = np.asarray(phi_edges, dtype=np.float64)
    theta_c = 0.5 * (t_edges[1:] + t_edges[:-1])
    phi_c = 0.5 * (p_edges[1:] + p_edges[:-1])
    if values.shape[-2:] != (theta_c.size, phi_c.size):
        raise ValueError(
            f"table must end in shape (O, P) = ({theta_c.size}, {phi_c.size}) from the "
            f"edges, got {values.shape}"
        )
    light, mirror = _nearest_bin(phi_c, 0.0), _nearest_bin(phi_c, 180.0)
    angle = np.concatenate([-theta_c[::-1], theta_c])
    cut = np.concatenate([values[..., ::-1, light], values[..., :, mirror]], axis=-1)
    return angle, cut, (light, mirror)


# --------------------------------------------------------------------------------------
# Figure helpers
# --------------------------------------------------------------------------------------


def _default_title(result: Result) -> str:
    """A one-line description of the stack and the run."""
    stack = result.stack
    parts = []
    for layer in stack.layers:
        text = f"tau={layer.optical_depth:g}, a={layer.albedo:g}, g={layer.g:g}, n={layer.n:g}"
        parts.append(f"{layer.name}: {text}" if layer.name else text)
    env = f"n_above={stack.n_above:g}, n_below={stack.n_below:g}"
    return f"{' | '.join(parts)}  ({env};  {result.photons:,} photons per angle)"


def _transmitted_angle(result: Result) -> NDArray[np.float64]:
    """Polar angle (degrees, from the downward normal) at which the unscattered beam
    leaves the bottom of the stack: ``n_above sin(theta_i) = n_below sin(theta_t)``
    (Snell, ``n sin(theta)`` is the same in every layer, PHYSICS.md section 1); NaN where
    no beam leaves (total internal reflection at the bottom)."""
    stack = result.stack
    cos_i = np.clip(np.cos(np.radians(np.asarray(result.theta_i, dtype=np.float64))), 0.0, 1.0)
    cos_t = np.atleast_1d(refracted_cosine(cos_i, stack.n_above, stack.n_below))
    return np.where(cos_t >= 0.0, np.degrees(np.arccos(np.clip(cos_t, 0.0, 1.0))), np.nan)


def _bin_label(edges: NDArray[np.float64], index: int) -> str:
    """``[lo, hi]`` of one bin, degrees."""
    return f"[{edges[index]:g}, {edges[index + 1]:g}]"


def _use_log(values: Sequence[NDArray[np.float64]]) -> tuple[bool, tuple[float, float] | None]:
    """Whether the positive finite values span more than :data:`LOG_DECADES` decades.

    Returns the decision and, for a log axis, y-limits with a margin of a quarter decade.
    """
    flat = np.concatenate([np.ravel(v) for v in values])
    pos = flat[np.isfinite(flat) & (flat > 0.0)]
    if pos.size == 0:
        return False, None
    lo, hi = float(pos.min()), float(pos.max())
    if math.log10(hi / lo) <= LOG_DECADES:
        return False, None
    margin = 10.0**0.25
    return True, (lo / margin, hi * margin)


_SUPERSCRIPTS = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _decade_label(y: float, _pos: int | None = None) -> str:
    """Tick label of a log axis at a power of ten, ``10`` with a superscript exponent
    (plain text: the default labels go through matplotlib's mathtext, whose parser costs
    about 0.1 s to build in every process); no label elsewhere."""
    if not (y > 0.0 and math.isfinite(y)):
        return ""
    k = round(math.log10(y))
    if not math.isclose(y, 10.0**k, rel_tol=1e-9):
        return ""
    return "10" + str(k).translate(_SUPERSCRIPTS)


def _yerr(
    y: NDArray[np.float64], err: NDArray[np.float64], floor: float | None
) -> NDArray[np.float64]:
    """Error-bar extents; on a log axis (``floor`` given) a bar reaching 0 stops at ``floor``."""
    if floor is None:
        return err
    lower = np.where(y - err > 0.0, err, np.maximum(y - floor, 0.0))
    return np.vstack([lower, err])


def _plot_table(
    result: Result,
    path: str | pathlib.Path,
    kind: str,
    analytic_single: ArrayLike | None,
    title: str | None,
) -> pathlib.Path:
    """Draw the in-plane cut of ``brdf``/``btdf`` (``kind``) and save it as PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.ticker import FuncFormatter, NullFormatter

    mc = np.asarray(getattr(result, kind), dtype=np.float64)
    mc_err = np.asarray(getattr(result, f"{kind}_stderr"), dtype=np.float64)
    single = np.asarray(getattr(result, f"{kind}_single_direct"), dtype=np.float64)
    single_err = np.asarray(getattr(result, f"{kind}_single_direct_stderr"), dtype=np.float64)
    analytic = None
    if analytic_single is not None:
        analytic = np.asarray(analytic_single, dtype=np.float64)
        if analytic.shape != mc.shape:
            raise ValueError(
                f"analytic_single must have the shape of result.{kind}, {mc.shape}, "
                f"got {analytic.shape}"
            )

    edges_o, edges_p = result.theta_o_edges, result.phi_edges
    angle, mc_cut, (light, mirror) = plane_of_incidence(mc, edges_o, edges_p)
    _, err_cut, _ = plane_of_incidence(mc_err, edges_o, edges_p)
    _, single_cut, _ = plane_of_incidence(single, edges_o, edges_p)
    _, single_err_cut, _ = plane_of_incidence(single_err, edges_o, edges_p)
    ana_cut = None if analytic is None else plane_of_incidence(analytic, edges_o, edges_p)[1]

    plotted = [mc_cut, single_cut] + ([] if ana_cut is None else [ana_cut])
    log, ylim = _use_log(plotted)
    if not log:  # linear from 0 to the top of the highest error bar, plus a margin
        tops = np.concatenate([np.ravel(mc_cut + err_cut), np.ravel(single_cut + single_err_cut)]
                              + [np.ravel(a) for a in plotted[2:]])  # fmt: skip
        tops = tops[np.isfinite(tops)]
        top = float(tops.max()) if tops.size else 0.0
        ylim = (0.0, 1.05 * top if top > 0.0 else 1.0)

    theta_i = np.asarray(result.theta_i, dtype=np.float64)
    marks_at = theta_i if kind == "brdf" else _transmitted_angle(result)
    n_panels = theta_i.size
    ncols = min(n_panels, PANELS_PER_ROW)
    nrows = math.ceil(n_panels / PANELS_PER_ROW)
    # Legend entries in rows that fit the figure width; a strip at the bottom holds them.
    legend_cols = 4 if ncols >= 4 else (2 if ncols >= 2 else 1)
    n_entries = 4 if analytic is not None else 3
    legend_rows = math.ceil(n_entries / legend_cols)
    width = _PANEL_SIZE[0] * ncols + 0.6
    strip = 0.12 + 0.2 * legend_rows  # inches
    wrap_label = ncols <= 2
    label_lines = 3 if ncols == 1 else (2 if wrap_label else 1)
    height = _PANEL_SIZE[1] * nrows + 0.9 + strip + 0.17 * (label_lines - 1)
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    main, bottom = fig.subfigures(2, 1, height_ratios=[height - strip, strip])
    axes = main.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False).ravel()

    symbol = "fᵣ" if kind == "brdf" else "fₜ"
    side_neg = "light side" if kind == "brdf" else "backward side"
    side_pos = "mirror side" if kind == "brdf" else "forward side"
    marks = "retro / mirror" if kind == "brdf" else "backward / forward"
    for t, ax in enumerate(axes):
        if t >= n_panels:
            ax.remove()
            continue
        ax.axvline(0.0, color="0.85", lw=0.8, zorder=0)
        if np.isfinite(marks_at[t]):
            for x in (-marks_at[t], marks_at[t]):
                ax.axvline(x, color="0.6", lw=0.8, ls=":", zorder=0)
        floor = ylim[0] if log else None
        mc_handle = ax.errorbar(
            angle,
            mc_cut[t],
            yerr=_yerr(mc_cut[t], err_cut[t], floor),
            fmt="o",
            ms=3.5,
            color=_COLOR_MC,
            elinewidth=1.0,
            capsize=2.0,
            zorder=3,
            label="Monte Carlo, all orders (±1 s.e.)",
        )
        single_handle = ax.errorbar(
            angle,
            single_cut[t],
            yerr=_yerr(single_cut[t], single_err_cut[t], floor),
            fmt="o",
            ms=5.5,
            mfc="none",
            mec=_COLOR_SINGLE,
            ecolor=_COLOR_SINGLE,
            elinewidth=0.7,
            capsize=0.0,
            zorder=2,
            label="Monte Carlo, direct single scattering (±1 s.e.)",
        )
        if ana_cut is not None:
            ok = np.isfinite(ana_cut[t])
            ax.plot(angle[ok], ana_cut[t][ok], "-", color=_COLOR_ANALYTIC, lw=1.1, zorder=4)
        ax.set_title(f"θᵢ = {theta_i[t]:g}°", fontsize=10)
        ax.set_xlim(-90.0, 90.0)
        ax.set_xticks([-90, -60, -30, 0, 30, 60, 90])
        ax.grid(True, color="0.92", lw=0.6)
        ax.tick_params(labelsize=8, labelbottom=True)
        if log:
            ax.set_yscale("log")
            ax.yaxis.set_major_formatter(FuncFormatter(_decade_label))
            ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_ylim(*ylim)
        if t % ncols == 0:
            ax.set_ylabel(f"{symbol} [1/sr]")

    sides = (
        f"negative: {side_neg}, φ = 0, bin {_bin_label(edges_p, light)}",
        f"positive: {side_pos}, φ = 180, bin {_bin_label(edges_p, mirror)}",
    )
    if light == mirror:  # a single azimuth bin: both sides show the same azimuthal average
        sides = (f"one azimuth bin {_bin_label(edges_p, light)}", "both sides show its average")
    if ncols == 1:
        xlabel = "\n".join(("viewing angle θₒ [deg]",) + sides)
    else:
        sep = "\n" if wrap_label else " "
        xlabel = f"viewing angle θₒ [deg]{sep}({sides[0]}; {sides[1]})"
    main.supxlabel(xlabel, fontsize=9)
    text = title if title is not None else _default_title(result)
    chars = max(int(width * 11), 20)  # about 11 characters per inch at 10 pt
    main.suptitle("\n".join(textwrap.wrap(text, chars)) or text, fontsize=10)

    handles = [mc_handle, single_handle]
    if ana_cut is not None:
        handles.append(
            Line2D([], [], color=_COLOR_ANALYTIC, lw=1.1, label="analytic single scattering")
        )
    mark = "±θᵢ" if kind == "brdf" else "±θₜ, unscattered beam"
    handles.append(Line2D([], [], color="0.6", lw=0.8, ls=":", label=f"{mark} ({marks})"))
    bottom.legend(handles=handles, loc="center", ncols=legend_cols, fontsize=8, frameon=False)

    out = pathlib.Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI, format="png")
    return out


# --------------------------------------------------------------------------------------
# Public plots
# --------------------------------------------------------------------------------------


def plot_brdf(
    result: Result,
    path: str | pathlib.Path,
    analytic_single: ArrayLike | None = None,
    title: str | None = None,
) -> pathlib.Path:
    """Plot the BRDF in the plane of incidence, one panel per incident angle.

    Negative viewing angles are the phi bin nearest 0 (light side), positive ones the phi
    bin nearest 180 deg (mirror side); see :func:`plane_of_incidence`. Monte Carlo values
    (``result.brdf``, filled markers with 1-standard-error bars), the Monte Carlo direct
    single-scatter tally (``result.brdf_single_direct``, hollow markers) and, if given, the
    analytic single-scatter bin averages (line) share one y-axis, logarithmic when the
    plotted values span more than :data:`LOG_DECADES` decades. Up to
    :data:`PANELS_PER_ROW` panels per row; the legend sits below the panels.

    Parameters
    ----------
    result : Result
        A simulation result.
    path : str or pathlib.Path
        Output PNG file; parent folders are created.
    analytic_single : array_like, optional
        Analytic single-scatter BRDF, 1/sr, shape of ``result.brdf`` ``(T, O, P)``, e.g.
        ``sss.analytic.single_scatter_brdf_table(result.stack, result.theta_i,
        result.theta_o_edges, result.phi_edges)``.
    title : str, optional
        Figure title (e.g. the case label); by default the stack and photon count.

    Returns
    -------
    pathlib.Path
        The written PNG (``DPI`` dots per inch).

    Raises
    ------
    ValueError
        If ``analytic_single`` does not have the shape of ``result.brdf``.
    """
    return _plot_table(result, path, "brdf", analytic_single, title)


def plot_btdf(
    result: Result,
    path: str | pathlib.Path,
    analytic_single: ArrayLike | None = None,
    title: str | None = None,
) -> pathlib.Path | None:
    """Plot the BTDF in the plane of incidence, like :func:`plot_brdf`, below the stack.

    ``theta_o`` is measured from the downward normal; positive viewing angles are the phi
    bin nearest 180 deg (forward side, where the unscattered beam leaves), negative ones
    the phi bin nearest 0 (backward side). The dotted marks sit at ``+-theta_t``, where
    ``n_above sin(theta_i) = n_below sin(theta_t)``: the direction of the unscattered beam
    (``theta_i`` only when the indices above and below match; no marks where it is totally
    reflected). Nothing is written when the BTDF and its direct single-scatter tally are
    zero everywhere (e.g. a semi-infinite stack).

    Parameters
    ----------
    result : Result
        A simulation result.
    path : str or pathlib.Path
        Output PNG file; parent folders are created.
    analytic_single : array_like, optional
        Analytic single-scatter BTDF, 1/sr, shape of ``result.btdf``, e.g. from
        :func:`sss.analytic.single_scatter_btdf_table`.
    title : str, optional
        Figure title; by default the stack and photon count.

    Returns
    -------
    pathlib.Path or None
        The written PNG, or None when there is no transmitted light to show.

    Raises
    ------
    ValueError
        If ``analytic_single`` does not have the shape of ``result.btdf``.
    """
    if not (np.any(result.btdf != 0.0) or np.any(result.btdf_single_direct != 0.0)):
        return None
    return _plot_table(result, path, "btdf", analytic_single, title)


# --------------------------------------------------------------------------------------
# Text summary
# --------------------------------------------------------------------------------------

#: Decimal places of the fractions in :func:`summary_table`.
SUMMARY_DECIMALS = 5


def _fraction(x: float) -> str:
    return f"{x:.{SUMMARY_DECIMALS}f}"


def summary_table(result: Result) -> str:
    """Fixed-width table of the totals, one row per incident angle.

    Columns: ``theta_i`` [deg], ``R_specular`` (deterministic), ``R_direct +- stderr``,
    ``R_diffuse +- stderr``, ``T_direct +- stderr``, ``T_diffuse +- stderr``, ``absorbed``
    (sum over layers), all fractions
    of the incident power with :data:`SUMMARY_DECIMALS` decimals, and the ledger
    ``closure`` (1 minus everything accounted for; zero up to rounding).

    Parameters
    ----------
    result : Result
        A simulation result.

    Returns
    -------
    str
        A header line, a rule and one line per incident angle (no trailing newline).

    Examples
    --------
    >>> from sss import Layer, Stack, simulate
    >>> res = simulate(Stack([Layer(optical_depth=1, albedo=0.9)]), [0], 2000, seed=1)
    >>> print(summary_table(res).splitlines()[0].split()[:3])
    ['theta_i', 'R_specular', 'R_direct']
    """
    digits = SUMMARY_DECIMALS + 2  # "0.12345"
    w = max(digits, len("R_specular"))  # width of one fraction column
    pm = max(2 * digits + 4, len("R_diffuse +- stderr"))  # "value +- stderr"
    stochastic = ("R_direct", "R_diffuse", "T_direct", "T_diffuse")
    header = (
        f"{'theta_i':>7}  {'R_specular':>{w}}  "
        + "".join(f"{name + ' +- stderr':>{pm}}  " for name in stochastic)
        + f"{'absorbed':>{w}}  {'closure':>9}"
    )
    lines = [header, "-" * len(header)]
    absorbed = np.asarray(result.absorbed, dtype=np.float64).sum(axis=1)
    closure = np.asarray(result.ledger["closure"], dtype=np.float64)
    for t, theta in enumerate(np.asarray(result.theta_i, dtype=np.float64)):
        pairs = [(getattr(result, f)[t], getattr(result, f + "_stderr")[t]) for f in stochastic]
        values = "".join(f"{_fraction(v) + ' +- ' + _fraction(e):>{pm}}  " for v, e in pairs)
        lines.append(
            f"{theta:>7g}  {_fraction(result.R_specular[t]):>{w}}  {values}"
            f"{_fraction(absorbed[t]):>{w}}  {closure[t]:>9.1e}"
        )
    return "\n".join(lines)
