"""``python -m sss.bench``: engine throughput on the four classic MCML cases.

Cases (normal incidence, lengths in cm, MCML manual / Wang et al. 1995):

a. slab n = 1, mu_a = 10, mu_s = 90 /cm, g = 0.75, d = 0.02 cm;
b. the same with n = 1.5;
c. semi-infinite, n = 1.5, mu_a = 10, mu_s = 90 /cm, g = 0;
d. slab n = 1.4, mu_a = 0.01, mu_s = 100 /cm, g = 0.9, d = 1 cm.

For each case it measures photons/s and interactions/s of :func:`sss.simulate` on 1
thread and on all cores with every tally of a real run on (18 x 18 bins, 10 orders,
single-scatter and per-layer tallies), and compares with a "floor" kernel
(:func:`sss.kernel.floor_kernel`) that does only the irreducible work of an interaction
(random draws, free path, HG sample, azimuth, rotation) with the same code as the walk.

How it is measured (the machine may be shared, so every figure is the best of at
least ``--repeats`` runs and ``--min-seconds`` of repeating, and the runs being compared
alternate so that a slow spell hits both):

- 1-thread rates and the engine/floor ratio use CPU time (``time.process_time``), which
  does not count the time the process spends descheduled. Engine and floor runs are
  interleaved.
- The all-cores rates and the speedup (all cores over 1 thread) use wall time
  (``time.perf_counter``), with the 1-thread and all-cores runs interleaved.
- The floor is run through a ``prange`` kernel, as the engine's
  :func:`sss.kernel.run_block`, so both are compiled the same way; its 1-thread rate
  comes from one numba thread, like the engine's.

MCML. ``--mcml PATH`` also times the original C MCML 1.2.2 (an executable the user
builds; :mod:`sss.mcml` writes its input files) on the same four cases, on one core and
in the same rounds as the engine, by the CPU time of the MCML process. MCML does not
count its interactions, so its interactions/s are its photons/s times the engine's
interactions per photon on the same case (the same physics and roulette, so the same
expected count); the "x MCML" column is then the measured ratio. MCML's totals are
saved beside sss's, with a z-score as a check that the two ran the same case. Without
``--mcml`` the ratio is to ``MCML_PER_CORE``, a figure quoted for this class of machine.

The figures are printed and saved to ``results/bench.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numba
import numpy as np

from .diskspace import output_problem
from .engine import MAX_PHOTONS, simulate
from .kernel import CHUNK_SIZE, floor_kernel
from .mcml import run_mcml
from .stack import Layer, Stack

CASES = {
    "a": Stack([Layer(thickness=0.02, mu_a=10.0, mu_s=90.0, g=0.75, n=1.0)]),
    "b": Stack([Layer(thickness=0.02, mu_a=10.0, mu_s=90.0, g=0.75, n=1.5)]),
    "c": Stack([Layer(thickness=math.inf, mu_a=10.0, mu_s=90.0, g=0.0, n=1.5)]),
    "d": Stack([Layer(thickness=1.0, mu_a=0.01, mu_s=100.0, g=0.9, n=1.4)]),
}

#: Photons per timed run: 64 whole chunks, which split evenly over 1, 2, 4, ... threads
#: (a partial last chunk, or an odd chunk count, would leave a thread idle at the end and
#: understate the parallel speedup).
PHOTONS = 64 * CHUNK_SIZE


def cpu_model() -> str:
    """The CPU's model name (Linux: ``/proc/cpuinfo``), else the platform's processor
    name: the ratios of one CPU do not carry over to another."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


#: Original C MCML 1.2.2 interactions/s per core quoted for this class of machine
#: (1.1-1.8e7/s); the reference when no MCML executable is given (``--mcml``).
MCML_PER_CORE = 1.2e7

#: Interactions per timed MCML run (photons = this / the case's interactions per photon).
MCML_INTERACTIONS = 4_000_000

#: Floor work per timed run: chunks of ``FLOOR_PER_CHUNK`` interactions, per thread.
FLOOR_CHUNKS_PER_THREAD = 4
FLOOR_PER_CHUNK = 1 << 19


@contextmanager
def _threads(n: int):
    old = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield
    finally:
        numba.set_num_threads(old)


def _timed(clock, fn):
    t0 = clock()
    out = fn()
    return clock() - t0, out


def _engine(stack, photons: int, threads: int) -> int:
    """One engine run; returns its interaction count."""
    return int(_engine_run(stack, photons, threads).interactions.sum())


def _engine_run(stack, photons: int, threads: int):
    return simulate(stack, [0.0], photons, seed=1, threads=threads)


def _totals(res) -> dict[str, float]:
    """sss's totals at normal incidence in MCML's grouping, with standard errors.

    MCML's diffuse reflectance is all that leaves the top but the specular part, so it
    is sss's ``R_direct + R_diffuse``. Its error, and the transmittance's, are those of
    the two parts in quadrature (an upper bound: the parts of one photon exclude each
    other).
    """
    return {
        "R_specular": float(res.R_specular[0]),
        "R_diffuse": float(res.R_direct[0] + res.R_diffuse[0]),
        "R_diffuse_stderr": float(math.hypot(res.R_direct_stderr[0], res.R_diffuse_stderr[0])),
        "T_total": float(res.T_direct[0] + res.T_diffuse[0]),
        "T_total_stderr": float(math.hypot(res.T_direct_stderr[0], res.T_diffuse_stderr[0])),
    }


def _mcml_summary(best_cpu: float, photons: int, per_photon: float, mine: dict, ref: dict):
    """MCML's figures of one case, and the z-scores of its totals against sss's: the
    standard error of MCML's estimate is taken as sss's scaled to MCML's photon count."""
    rate = photons / best_cpu
    out = {
        "photons_per_run": photons,
        "photons_per_s": rate,
        "interactions_per_s": rate * per_photon,
        "totals": ref,
        "sss_totals": mine,
    }
    z = {}
    for key, se_key in (("R_diffuse", "R_diffuse_stderr"), ("T_total", "T_total_stderr")):
        se = mine[se_key] * math.sqrt(1.0 + mine["photons"] / photons)
        if se > 0.0:
            z[key] = (ref[key] - mine[key]) / se
    out["z"] = z
    return out


def _floor(g: float, threads: int) -> int:
    """One floor run on ``threads`` numba threads; returns its interaction count."""
    n_chunks = FLOOR_CHUNKS_PER_THREAD * threads
    with _threads(threads):
        floor_kernel(n_chunks, FLOOR_PER_CHUNK, g, 1)
    return n_chunks * FLOOR_PER_CHUNK


def _rounds(repeats: int, min_seconds: float):
    """Round numbers: at least ``repeats`` rounds and ``min_seconds`` of wall time (at
    most ``20 * repeats`` rounds), so that cheap cases get more rounds to pick from."""
    start = time.perf_counter()
    k = 0
    while k < repeats or (time.perf_counter() - start < min_seconds and k < 20 * repeats):
        yield k
        k += 1


def measure_case(
    stack: Stack,
    photons: int,
    repeats: int,
    cores: int,
    min_seconds: float = 1.0,
    mcml: str | os.PathLike | None = None,
) -> dict:
    """Figures of one case (see the module docstring for how they are measured).

    With ``mcml`` (the path of an MCML 1.2.2 executable) MCML runs in the 1-thread
    rounds too, and the ratio to MCML is measured.
    """
    g = stack.layers[0].g
    cpu = {"engine": math.inf, "floor": math.inf, "mcml": math.inf}
    wall = {"engine_1": math.inf, "engine_all": math.inf, "floor_all": math.inf}
    inter = floor_work = floor_work_all = 0
    ref = None
    with tempfile.TemporaryDirectory(prefix="sss-mcml-") as work:
        # 1 thread, CPU time: engine, floor (and MCML) alternating
        for _ in _rounds(repeats, min_seconds):
            t, res = _timed(time.process_time, lambda: _engine_run(stack, photons, 1))
            inter = int(res.interactions.sum())
            cpu["engine"] = min(cpu["engine"], t)
            t, floor_work = _timed(time.process_time, lambda: _floor(g, 1))
            cpu["floor"] = min(cpu["floor"], t)
            if mcml is not None:
                n_mcml = max(1000, round(MCML_INTERACTIONS * photons / max(inter, 1)))
                ref = run_mcml(mcml, stack, n_mcml, work)
                cpu["mcml"] = min(cpu["mcml"], ref.cpu_seconds)
    for _ in _rounds(repeats, min_seconds):  # wall time, 1 thread and all cores alternating
        t, _ = _timed(time.perf_counter, lambda: _engine(stack, photons, 1))
        wall["engine_1"] = min(wall["engine_1"], t)
        t, _ = _timed(time.perf_counter, lambda: _engine(stack, photons, cores))
        wall["engine_all"] = min(wall["engine_all"], t)
        t, floor_work_all = _timed(time.perf_counter, lambda: _floor(g, cores))
        wall["floor_all"] = min(wall["floor_all"], t)
    one = inter / cpu["engine"]
    floor1 = floor_work / cpu["floor"]
    figures = {
        "1_thread": {
            "photons_per_s": photons / cpu["engine"],
            "interactions_per_s": one,
            "interactions_per_photon": inter / photons,
        },
        "all_cores": {
            "photons_per_s": photons / wall["engine_all"],
            "interactions_per_s": inter / wall["engine_all"],
            "interactions_per_photon": inter / photons,
        },
        "floor_1_thread_interactions_per_s": floor1,
        "floor_all_cores_interactions_per_s": floor_work_all / wall["floor_all"],
        "engine_over_floor_1_thread": one / floor1,
        "speedup_all_cores": wall["engine_1"] / wall["engine_all"],
        "per_core_over_mcml_quoted": one / MCML_PER_CORE,
    }
    if ref is not None:
        mine = _totals(res) | {"photons": photons}
        m = _mcml_summary(cpu["mcml"], ref.photons, inter / photons, mine, ref.totals)
        figures["mcml"] = m
        figures["per_core_over_mcml"] = one / m["interactions_per_s"]
        figures["mcml_reference"] = "measured (--mcml), same rounds"
    else:
        figures["per_core_over_mcml"] = figures["per_core_over_mcml_quoted"]
        figures["mcml_reference"] = f"quoted figure, {MCML_PER_CORE:.2g} interactions/s"
    return figures


def run(
    photons: int = PHOTONS,
    repeats: int = 5,
    out: Path | None = None,
    min_seconds: float = 1.0,
    mcml: str | os.PathLike | None = None,
) -> dict:
    """Measure every case; return the figures (and write them to ``out`` as JSON).

    ``mcml``: path of an MCML 1.2.2 executable to time on the same cases (optional).
    """
    cores = numba.config.NUMBA_NUM_THREADS
    # compile (or load from cache) and start the thread pool before timing
    for threads in (1, cores):
        simulate(CASES["a"], [0.0], 20_000, seed=1, threads=threads)
        _floor(0.75, threads)
    report = {
        "machine": {
            "cores": cores,
            "python": platform.python_version(),
            "numba": numba.__version__,
            "numpy": np.__version__,
            "processor": platform.processor() or platform.machine(),
            "cpu": cpu_model(),
        },
        "photons_per_run": photons,
        "timing": {
            "repeats": repeats,
            "min_seconds": min_seconds,
            "rounds": "at least `repeats` rounds and `min_seconds` of wall time per case "
            "and clock (at most 20 x repeats)",
            "1_thread": "CPU time (time.process_time), best of the rounds, engine and floor "
            "runs interleaved",
            "all_cores": "wall time (time.perf_counter), best of the rounds, 1-thread and "
            "all-cores runs interleaved; speedup = 1-thread wall / all-cores wall",
            "floor": "sss.kernel.floor_kernel (prange, like sss.kernel.run_block), "
            f"{FLOOR_CHUNKS_PER_THREAD} chunks of {FLOOR_PER_CHUNK} interactions per thread",
        },
        "cases": {},
    }
    if mcml is not None:
        report["timing"]["mcml"] = (
            f"{Path(mcml).name}: CPU time of the MCML process (user + system), best of the "
            f"1-thread rounds; {MCML_INTERACTIONS:.0e} interactions per run; interactions/s "
            "= photons/s x the engine's interactions per photon"
        )
    for name, stack in CASES.items():
        report["cases"][name] = measure_case(stack, photons, repeats, cores, min_seconds, mcml)
    best = math.inf
    for _ in _rounds(repeats, min_seconds):
        t, work = _timed(time.perf_counter, lambda: _floor(0.75, cores))
        best = min(best, t)
    report["floor_all_cores_interactions_per_s"] = work / best
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=2) + "\n")
    return report


def main(argv: list[str] | None = None) -> int:
    """Command-line entry: print the table and save ``results/bench.json``."""
    p = argparse.ArgumentParser(prog="python -m sss.bench", description=__doc__.split("\n")[0])
    p.add_argument(
        "--photons", type=int, default=PHOTONS, help=f"photons per timed run ({PHOTONS})"
    )
    p.add_argument("--repeats", type=int, default=5, help="best of at least N runs")
    p.add_argument(
        "--min-seconds",
        type=float,
        default=1.0,
        help="keep repeating each measurement for at least this long (best of all runs)",
    )
    p.add_argument("--out", type=Path, default=Path("results/bench.json"), help="JSON output")
    p.add_argument(
        "--mcml",
        type=Path,
        default=None,
        help="an MCML 1.2.2 executable to time on the same cases (measured x MCML)",
    )
    args = p.parse_args(argv)
    if not 1000 <= args.photons <= MAX_PHOTONS:
        p.error(f"--photons = {args.photons} outside allowed range [1000, {MAX_PHOTONS}]")
    if args.repeats < 1:
        p.error(f"--repeats = {args.repeats} outside allowed range >= 1")
    if not 0.0 <= args.min_seconds < math.inf:
        p.error(f"--min-seconds = {args.min_seconds} outside allowed range [0, inf)")
    why = output_problem(args.out)
    if why:
        p.error(f"--out = {args.out}: {why}")
    if args.mcml is not None and not (args.mcml.is_file() and os.access(args.mcml, os.X_OK)):
        p.error(f"--mcml = {args.mcml}: not an executable file")
    try:
        rep = run(args.photons, args.repeats, args.out, args.min_seconds, args.mcml)
    except (RuntimeError, OSError) as exc:  # MCML failed, or the report (a full disk)
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"cores: {rep['machine']['cores']}  photons per run: {args.photons}")
    hdr = (
        f"{'case':4s} {'inter/photon':>12s} {'1-thr inter/s':>14s} {'all inter/s':>12s} "
        f"{'speedup':>8s} {'floor 1-thr':>12s} {'eng/floor':>9s} {'x MCML':>7s}"
    )
    print(hdr)
    for name, e in rep["cases"].items():
        one, allc = e["1_thread"], e["all_cores"]
        print(
            f"{name:4s} {one['interactions_per_photon']:12.1f} {one['interactions_per_s']:14.3e} "
            f"{allc['interactions_per_s']:12.3e} {e['speedup_all_cores']:8.2f} "
            f"{e['floor_1_thread_interactions_per_s']:12.3e} "
            f"{e['engine_over_floor_1_thread']:9.2f} {e['per_core_over_mcml']:7.2f}"
        )
    print(f"floor on all cores: {rep['floor_all_cores_interactions_per_s']:.3e} interactions/s")
    if args.mcml is None:
        print(f"(x MCML: against the quoted {MCML_PER_CORE:.2g} interactions/s per core; "
              "--mcml PATH measures it)")  # fmt: skip
    else:
        print(f"MCML ({args.mcml}), 1 core, CPU time:")
        cols = ("Rd MCML", "Rd sss", "z", "Tt MCML", "Tt sss", "z")
        widths = (8, 8, 5, 8, 8, 5)
        head = " ".join(f"{c:>{w}s}" for c, w in zip(cols, widths, strict=True))
        print(f"{'case':4s} {'photons/s':>10s} {'inter/s':>10s} {'x MCML':>7s} {head}")
        for name, e in rep["cases"].items():
            m = e["mcml"]
            ref, mine, z = m["totals"], m["sss_totals"], m["z"]
            print(
                f"{name:4s} {m['photons_per_s']:10.3e} {m['interactions_per_s']:10.3e} "
                f"{e['per_core_over_mcml']:7.2f} {ref['R_diffuse']:8.5f} "
                f"{mine['R_diffuse']:8.5f} {z.get('R_diffuse', math.nan):5.1f} "
                f"{ref['T_total']:8.5f} {mine['T_total']:8.5f} {z.get('T_total', math.nan):5.1f}"
            )
    print(
        f"(1-thread figures and eng/floor: CPU time; all cores and speedup: wall time; "
        f"best of >= {args.repeats} runs and >= {args.min_seconds:g} s, interleaved)"
    )
    print(f"saved {args.out}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    sys.exit(main())
