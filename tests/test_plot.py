"""Tests of sss.plot: the in-plane cut, the PNG figures and the summary table.

One small real simulation (a slab at two incident angles) feeds every test; the figures
are checked as files (PNG signature, decodable, expected shape), not pixel by pixel.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sss import analytic
from sss.engine import simulate
from sss.plot import DPI, plane_of_incidence, plot_brdf, plot_btdf, summary_table
from sss.stack import Layer, Stack

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
THETA_I = [0.0, 45.0]


@pytest.fixture(scope="module")
def slab():
    stack = Stack([Layer(optical_depth=1, albedo=0.9, g=0.5, n=1.4)])
    return simulate(stack, THETA_I, 20000, seed=1, theta_o_bins=9, phi_bins=6)


def read_png(path):
    """Check the file is a PNG and decode it; returns the (rows, cols, channels) image."""
    import matplotlib.image

    data = path.read_bytes()
    assert len(data) > 1000
    assert data[:8] == PNG_SIGNATURE
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[2] in (3, 4)
    assert float(np.std(image[..., :3])) > 0.0  # not a blank canvas
    return image


# --------------------------------------------------------------------------------------
# plane_of_incidence
# --------------------------------------------------------------------------------------


def test_plane_of_incidence_orders_light_side_then_mirror_side():
    theta_o_edges = np.array([0.0, 30.0, 60.0, 90.0])
    phi_edges = np.array([0.0, 60.0, 120.0, 180.0])
    # value = 10 * theta bin + phi bin
    table = 10.0 * np.arange(3)[:, None] + np.arange(3)[None, :]
    angle, cut, bins = plane_of_incidence(table[None], theta_o_edges, phi_edges)
    assert bins == (0, 2)
    np.testing.assert_allclose(angle, [-75, -45, -15, 15, 45, 75])
    np.testing.assert_allclose(cut, [[20, 10, 0, 2, 12, 22]])


def test_plane_of_incidence_checks_the_shape():
    with pytest.raises(ValueError, match="shape"):
        plane_of_incidence(np.zeros((3, 4)), [0, 45, 90], [0, 90, 180])


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------


def test_plot_brdf_writes_a_png(slab, tmp_path):
    path = plot_brdf(slab, tmp_path / "new" / "folder" / "brdf.png", title="slab case")
    assert path == tmp_path / "new" / "folder" / "brdf.png"
    image = read_png(path)
    rows, cols = image.shape[:2]
    # Two panels side by side, a title, the axis label and the legend strip: wider than high.
    assert 1.3 < cols / rows < 2.2
    # Saved at DPI dots per inch: two panels of a few inches each.
    assert 5 * DPI < cols < 10 * DPI


def test_plot_brdf_with_analytic_single_scattering(slab, tmp_path):
    single = analytic.single_scatter_brdf_table(
        slab.stack, slab.theta_i, slab.theta_o_edges, slab.phi_edges
    )
    assert single.shape == slab.brdf.shape
    path = plot_brdf(slab, str(tmp_path / "brdf_analytic.png"), analytic_single=single)
    read_png(path)


def test_plot_brdf_rejects_a_misshapen_analytic_table(slab, tmp_path):
    with pytest.raises(ValueError, match="analytic_single"):
        plot_brdf(slab, tmp_path / "x.png", analytic_single=np.zeros((1, 2, 3)))
    assert not (tmp_path / "x.png").exists()


def test_plot_btdf_of_a_slab_and_of_a_semi_infinite_medium(slab, tmp_path):
    single = analytic.single_scatter_btdf_table(
        slab.stack, slab.theta_i, slab.theta_o_edges, slab.phi_edges
    )
    path = plot_btdf(slab, tmp_path / "btdf.png", analytic_single=single)
    read_png(path)

    half_space = Stack([Layer(optical_depth=math.inf, albedo=0.5)])
    res = simulate(half_space, [30.0], 2000, seed=3, theta_o_bins=6, phi_bins=3)
    assert plot_btdf(res, tmp_path / "none.png") is None
    assert not (tmp_path / "none.png").exists()


def test_panels_wrap_after_six_per_row(tmp_path):
    stack = Stack([Layer(optical_depth=0.5, albedo=0.5, g=0.0, n=1.0)])
    res = simulate(stack, [0, 10, 20, 30, 40, 50, 60], 500, seed=2, theta_o_bins=6, phi_bins=2)
    image = read_png(plot_brdf(res, tmp_path / "seven.png"))
    rows, cols = image.shape[:2]
    # Six columns, two rows of panels.
    assert 2.0 < cols / rows < 4.5


# --------------------------------------------------------------------------------------
# Summary table
# --------------------------------------------------------------------------------------


def test_summary_table_lists_every_angle_and_total(slab):
    text = summary_table(slab)
    lines = text.splitlines()
    assert len(lines) == 2 + len(THETA_I)
    header = lines[0]
    for name in ("theta_i", "R_specular", "R_direct", "R_diffuse", "T_direct", "T_diffuse"):
        assert name in header
    assert "absorbed" in header and "closure" in header
    assert set(lines[1]) == {"-"}
    assert all(len(line) == len(header) for line in lines)
    for t, theta in enumerate(THETA_I):
        row = lines[2 + t].split()
        assert float(row[0]) == theta
        for name in ("R_direct", "R_diffuse", "T_direct", "T_diffuse"):
            value, stderr = getattr(slab, name)[t], getattr(slab, name + "_stderr")[t]
            assert f"{value:.5f} +- {stderr:.5f}" in lines[2 + t]
        assert f"{slab.absorbed[t].sum():.5f}" in lines[2 + t]
        assert abs(float(row[-1])) < 1e-10  # ledger closure


def _saved_figures(monkeypatch) -> list:
    """The list that every figure saved from now on is appended to (caught at
    ``savefig``)."""
    from matplotlib.figure import Figure

    saved = []
    real = Figure.savefig

    def catch(fig, *args, **kwargs):
        saved.append(fig)
        return real(fig, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", catch)
    return saved


def _dotted_marks(monkeypatch, draw):
    """The x positions of the dotted vertical marks of each panel of the figure ``draw``
    saves."""
    saved = _saved_figures(monkeypatch)
    draw()
    (fig,) = saved
    axes = [ax for sub in fig.subfigs[:1] for ax in sub.axes]
    return [
        sorted(float(line.get_xdata()[0]) for line in ax.lines if line.get_linestyle() == ":")
        for ax in axes
    ]


def test_btdf_marks_the_refracted_direction_of_the_unscattered_beam(monkeypatch, tmp_path):
    """Below a stack with n_below != n_above the unscattered beam leaves at theta_t
    (n_above sin theta_i = n_below sin theta_t), not at theta_i as the marks said; where
    it is totally reflected at the bottom there is no mark. Above, the marks stay at
    +-theta_i (retro and mirror directions)."""
    theta_i = [0.0, 60.0]
    stack = Stack([Layer(optical_depth=0.5, albedo=0.9, g=0.5, n=1.4)], n_below=1.4)
    res = simulate(stack, theta_i, 2000, seed=4, theta_o_bins=6, phi_bins=4)
    marks = _dotted_marks(monkeypatch, lambda: plot_btdf(res, tmp_path / "t.png"))
    for t, th in enumerate(theta_i):
        theta_t = math.degrees(math.asin(math.sin(math.radians(th)) / 1.4))
        np.testing.assert_allclose(marks[t], [-theta_t, theta_t], rtol=1e-12, atol=1e-12)
    assert abs(marks[1][1] - 60.0) > 20.0  # 38.2 deg: far from theta_i
    brdf_marks = _dotted_marks(monkeypatch, lambda: plot_brdf(res, tmp_path / "r.png"))
    assert brdf_marks == [[-th, th] for th in theta_i]

    # into a less dense medium below: past the critical angle no beam leaves
    thin = Stack([Layer(optical_depth=0.5, albedo=0.9, g=0.5, n=1.4)], n_above=1.4)
    res = simulate(thin, [20.0, 60.0], 2000, seed=5, theta_o_bins=6, phi_bins=4)
    marks = _dotted_marks(monkeypatch, lambda: plot_btdf(res, tmp_path / "tir.png"))
    theta_t = math.degrees(math.asin(1.4 * math.sin(math.radians(20.0))))
    np.testing.assert_allclose(marks[0], [-theta_t, theta_t], rtol=1e-12)
    assert marks[1] == []


def test_figures_need_no_mathtext(monkeypatch, slab, tmp_path):
    """The figures' labels are plain text (Greek letters, sub- and superscripts as
    Unicode characters; log-axis ticks as 10 with a superscript exponent): matplotlib's
    mathtext parser, about 0.1 s to build in each process, is a fixed cost of every run
    of ``run_sim.py``. Checked on a linear and on a log axis."""
    import matplotlib.mathtext

    import sss.plot

    def refuse(*args, **kwargs):
        raise AssertionError("mathtext used")

    monkeypatch.setattr(matplotlib.mathtext.MathTextParser, "parse", refuse)
    saved = _saved_figures(monkeypatch)
    single = analytic.single_scatter_brdf_table(
        slab.stack, slab.theta_i, slab.theta_o_edges, slab.phi_edges
    )
    read_png(plot_brdf(slab, tmp_path / "linear.png", analytic_single=single))
    read_png(plot_btdf(slab, tmp_path / "btdf.png"))
    monkeypatch.setattr(sss.plot, "LOG_DECADES", 0.5)  # a log axis for this table
    read_png(plot_brdf(slab, tmp_path / "log.png", analytic_single=single))
    scales = [fig.subfigs[0].axes[0].get_yscale() for fig in saved]
    assert scales[-1] == "log" and "linear" in scales
    labels = [t.get_text() for t in saved[-1].subfigs[0].axes[0].get_yticklabels()]
    assert any(label.startswith("10") and len(label) > 2 for label in labels)
    from sss.plot import _decade_label

    assert [_decade_label(y) for y in (1e-3, 1.0, 100.0, 2e-3, 0.0, math.nan)] == [
        "10⁻³", "10⁰", "10²", "", "", ""
    ]  # fmt: skip
