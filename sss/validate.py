"""``python -m sss.validate``: the published and exact validation cases, side by side.

For each case it prints the Monte Carlo value with its standard error, the exact or
published value, and the z-score ``(mc - exact) / stderr``. It exits with status 1 when
any ``|z|`` reaches 4 (a 6e-5 two-sided chance per line for a correct engine).

References (PHYSICS.md section 6): van de Hulst (1980) via the MCML manual, Table 6.1;
Giovanelli (1955) via the MCML manual, Table 6.2; Chandrasekhar's H function
(:mod:`sss.analytic`); adding-doubling from iadpython when it is installed.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from . import analytic
from .engine import check_threads, plan_run, simulate
from .stack import Layer, Stack
from .stats import max_abs_z_bound

Z_FAIL = 4.0
TABLE_ALPHA = 1e-3


def _table_row(case, qty, mc, stderr, exact, source):
    """A table summarized as one row: chi-square/dof and max |z| over bins with data.

    The row's "z" is ``max|z|`` rescaled so that the Sidak bound for that many bins
    (false-alarm probability ``TABLE_ALPHA``) maps onto ``Z_FAIL``.
    """
    sel = stderr > 0
    z = (mc[sel] - exact[sel]) / stderr[sel]
    n = int(sel.sum())
    if n == 0:  # no bin saw a photon: nothing validated, which fails
        return case, f"{qty}: no bin with data", None, None, math.inf, source
    bound = max_abs_z_bound(n, TABLE_ALPHA)
    worst = float(np.max(np.abs(z)))
    scaled = worst * Z_FAIL / bound if worst == worst else math.inf  # a NaN fails
    label = f"{qty}: chi2/dof={np.sum(z**2) / n:.2f}, {n} bins"
    return case, label, None, None, scaled, source


def _rows(photons: int, seed: int, threads: int | None):
    """Yield ``(case, quantity, mc, stderr, exact, source)`` rows."""
    vdh = Stack([Layer(thickness=0.02, mu_a=10.0, mu_s=90.0, g=0.75, n=1.0)])
    r = simulate(vdh, [0.0], photons, seed, theta_o_bins=1, phi_bins=1, threads=threads)
    n = r.photons
    t1, t2 = r.T_direct[0], r.T_diffuse[0]
    var_tt = n * (r.T_direct_stderr[0] ** 2 + r.T_diffuse_stderr[0] ** 2) - 2 * t1 * t2
    case = "slab tau=2 a=0.9 g=0.75 n=1"
    src = "van de Hulst 1980"
    yield case, "R_diffuse", r.R_diffuse[0], r.R_diffuse_stderr[0], 0.09739, src
    yield case, "T_total", t1 + t2, math.sqrt(max(var_tt, 0.0) / n), 0.66096, src
    yield case, "T_direct", t1, r.T_direct_stderr[0], 0.13534, src

    gio = Stack([Layer(thickness=math.inf, mu_a=10.0, mu_s=90.0, g=0.0, n=1.5)])
    r = simulate(gio, [0.0], photons, seed, theta_o_bins=1, phi_bins=1, threads=threads)
    yield (
        "semi-inf a=0.9 g=0 n=1.5",
        "R_diffuse",
        r.R_diffuse[0],
        r.R_diffuse_stderr[0],
        0.2199,
        "Giovanelli 1955",
    )

    for albedo in (0.5, 0.9, 0.99):
        chs = Stack([Layer(optical_depth=math.inf, albedo=albedo, g=0.0, n=1.0)])
        angles = [0.0, 60.0]
        r = simulate(chs, angles, photons, seed, theta_o_bins=9, phi_bins=6, threads=threads)
        exact = analytic.chandrasekhar_reflectance(angles, albedo)
        for k, th in enumerate(angles):
            yield (
                f"semi-inf a={albedo} g=0 n=1 theta_i={th:g}",
                "R_diffuse",
                r.R_diffuse[k],
                r.R_diffuse_stderr[k],
                float(exact[k]),
                "Chandrasekhar H",
            )
        table = analytic.chandrasekhar_brdf_table(angles, r.theta_o_edges, r.phi_edges, albedo)
        yield _table_row(
            f"semi-inf a={albedo} g=0 n=1", "BRDF", r.brdf, r.brdf_stderr, table, "Chandrasekhar H"
        )

    single = Stack([Layer(optical_depth=2.0, albedo=0.9, g=0.75, n=1.5)])
    r = simulate(single, [45.0], photons, seed, theta_o_bins=9, phi_bins=6, threads=threads)
    table = analytic.single_scatter_brdf_table(single, [45.0], r.theta_o_edges, r.phi_edges)
    yield _table_row(
        "slab tau=2 a=0.9 g=0.75 n=1.5 theta_i=45",
        "single-scatter BRDF",
        r.brdf_single_direct,
        r.brdf_single_direct_stderr,
        table,
        "analytic (HK)",
    )

    try:
        import iadpython as iad
    except ImportError:  # optional reference
        return
    # quad_pts = 48, the most iadpython's rule takes (tests/test_engine.py): at 24 the
    # T_diffuse of the first case is 2.2e-4 off, half a standard error of 1e6 photons
    for a, tau, g, nn in ((0.9, 0.5, 0.9, 1.5), (0.99, 1.0, 0.75, 1.5), (0.6, 10.0, 0.0, 1.33)):
        s = iad.Sample(a=a, b=tau, g=g, n=nn, quad_pts=48)
        ur1, ut1, _, _ = s.rt()
        r_un, t_un = s.unscattered_rt()
        st = Stack([Layer(optical_depth=tau, albedo=a, g=g, n=nn)])
        r = simulate(st, [0.0], photons, seed, theta_o_bins=1, phi_bins=1, threads=threads)
        case = f"slab tau={tau:g} a={a} g={g} n={nn}"
        yield case, "R_diffuse", r.R_diffuse[0], r.R_diffuse_stderr[0], float(ur1 - r_un), "iad"
        yield case, "T_diffuse", r.T_diffuse[0], r.T_diffuse_stderr[0], float(ut1 - t_un), "iad"


def main(argv: list[str] | None = None) -> int:
    """Run the validation table; return 0 when every ``|z| < 4``, else 1."""
    p = argparse.ArgumentParser(
        prog="python -m sss.validate",
        description="Simulate the published validation cases and print MC +- stderr, the "
        "exact value and the z-score.",
    )
    p.add_argument("--photons", type=int, default=1_000_000, help="photons per case (>= 1000)")
    p.add_argument("--seed", type=int, default=1, help="random seed (>= 0)")
    p.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")
    args = p.parse_args(argv)
    if args.photons < 1000:
        p.error(f"--photons = {args.photons} outside allowed range >= 1000")
    if args.seed < 0:
        p.error(f"--seed = {args.seed} outside allowed range >= 0")
    try:  # the engine's own checks, before anything is printed
        plan_run(Stack([Layer(optical_depth=1.0, albedo=0.5)]), [0.0], args.photons, args.seed)
        check_threads(args.threads)
    except ValueError as exc:
        p.error(f"{exc} (--photons, --seed, --threads)")
    try:
        rows = _rows(args.photons, args.seed, args.threads)
        print(
            f"{'case':44s} {'quantity':30s} {'Monte Carlo':>21s} {'exact':>10s} {'z':>6s}  source"
        )
        worst = 0.0
        for case, qty, mc, se, exact, src in rows:
            if mc is None:  # a table row: "exact" holds the scaled max |z|
                worst = max(worst, exact)
                print(f"{case:44s} {qty:52s} {'':10s} {exact:6.2f}  {src} (max|z|, scaled)")
                continue
            z = (mc - exact) / se if se > 0 else (0.0 if mc == exact else math.inf)
            worst = max(worst, abs(z)) if z == z else math.inf  # a NaN fails
            mcs = f"{mc:.5f} +- {se:.5f}"
            print(f"{case:44s} {qty:30s} {mcs:>21s} {exact:10.5f} {z:+6.2f}  {src}", flush=True)
    except ValueError as exc:  # at run time: a failure, not a usage error
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"largest |z| = {worst:.2f} ({'ok' if worst < Z_FAIL else 'FAIL'}, bound {Z_FAIL})")
    return 0 if worst < Z_FAIL else 1


if __name__ == "__main__":
    sys.exit(main())
