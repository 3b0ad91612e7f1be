"""``python -m sss.bench_batch``: the fixed and per-case costs of the batch layer.

Measures, in one run on this machine:

- wall time of ``run_sim.py --help`` and of ``--dry-run`` on a 1,000-case sweep
  (fresh interpreters; nothing may be compiled for these);
- a cold first run (an empty numba cache of its own): its wall time and whether it says
  that it is compiling; then the fixed cost of a warm run: ``run_sim.py`` on a one-photon
  scene with numba's cache warm (fresh interpreter, best of 2 after one more run);
- a sweep of 1,000 small cases (1e4 photons each, albedo x g grid of a slab) through the
  batch layer (config expansion, engine, analytic tables, HDF5 commits), against the raw
  engine throughput on the same cases (``sss.simulate`` only, sampled cases, runs of 64
  whole chunks): over the whole run, and per case (the difference with a 100-case
  sweep, both after a warm-up run in the same process), into new files and over the
  last round's files (``--overwrite``); best of ``--rounds`` rounds;
- the same per-case figure for the sweep's compute pipeline alone (the executor's waves,
  the analytic tables and the assembling of the results, as ``run_sim.py`` runs them,
  storing nothing): the bound that storing the results is measured against;
- the per-case cost of each step after the kernel, timed alone on the sweep's cases:
  assembling the result, the analytic tables, the journal commit and the final snapshot.

Prints the figures and saves them to ``results/bench_batch.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SWEEP = """\
[simulation]
photons = {photons}
seed = 1
theta_i = [0.0]

[stack]
n_above = 1.0
n_below = 1.0

[[layer]]
name = "slab"
optical_depth = 1.0
albedo = 0.9
g = 0.5
n = 1.4

[sweep]
mode = "grid"
"layer.0.albedo" = {{ linspace = [0.5, 0.99, {n_albedo}] }}
"layer.0.g" = {{ linspace = [-0.5, 0.9, {n_g}] }}
"""

TINY = SWEEP.split("[sweep]")[0].format(photons=1)


def _wall(
    cmd: list[str], cwd: Path, env: dict | None = None
) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, env=env)
    return time.perf_counter() - t0, p


def run(
    n_cases: int = 1000, photons: int = 10_000, out: Path | None = None, rounds: int = 3
) -> dict:
    """Measure; return the figures (and write them to ``out`` as JSON).

    The raw engine rate and the sweep times are the best of ``rounds`` rounds (the
    machines are shared; the best round is the least disturbed one). ``n_cases`` must
    be at least 20: the per-case cost is the difference with a sweep of a tenth of the
    albedos (at least one, 10 cases)."""
    if n_cases < 20:
        raise ValueError(f"n_cases = {n_cases} outside allowed range >= 20")
    from .cli import main, quiet_openmp

    quiet_openmp()  # as run_sim.py does, before this process's first parallel region
    from .bench import cpu_model
    from .config import load_config
    from .engine import simulate
    from .kernel import CHUNK_SIZE

    root = Path(__file__).resolve().parents[1]
    run_sim = [sys.executable, str(root / "run_sim.py")] if (root / "run_sim.py").exists() else [
        sys.executable, "-m", "sss.cli"
    ]  # fmt: skip
    n_g = 10
    n_albedo = max(1, n_cases // n_g)
    report: dict = {"n_cases": n_albedo * n_g, "photons_per_case": photons}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sweep = tmp / "sweep.toml"
        sweep.write_text(SWEEP.format(photons=photons, n_albedo=n_albedo, n_g=n_g))
        tiny = tmp / "tiny.toml"
        tiny.write_text(TINY)

        report["help_s"] = min(_wall([*run_sim, "--help"], root)[0] for _ in range(3))
        report["dry_run_s"] = min(
            _wall([*run_sim, str(sweep), "--dry-run"], root)[0] for _ in range(3)
        )
        # a cold first run: an empty numba cache of its own
        env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "numba_cache"))
        t, p = _wall([*run_sim, str(tiny), "--out", str(tmp / "cold.h5")], root, env)
        report["cold_first_run_s"] = t
        report["first_run_says_compiling"] = "compiling" in p.stderr
        fixed = []
        for k in range(3):
            t, p = _wall([*run_sim, str(tiny), "--out", str(tmp / f"tiny{k}.h5")], root)
            fixed.append(t)
        report["warm_fixed_cost_s"] = min(fixed[1:])

        # In each round, interleaved so that all see the same machine: the raw engine on
        # a sample of the same cases (runs of 64 whole chunks, so that every thread gets
        # the same share), a tenth of the sweep and the whole sweep into new files, and
        # the same two over the last round's files (--overwrite: the pages of the file
        # it replaces are reused; on a virtual machine that hands freed memory back to
        # its host, fresh pages cost several times more). The difference of the best
        # sweep times isolates the per-case cost from the fixed cost of a run (the first
        # commit, the final plot). A warm-up run first: this process's first run imports
        # the output, plotting and analytic modules and loads their cached kernels.
        plan = load_config(sweep)
        sample = plan.cases[:: max(1, len(plan.cases) // 10)]
        simulate(sample[0].stack, [0.0], 1000, 1)  # compile / warm
        warm = tmp / "warm.toml"
        warm.write_text(SWEEP.format(photons=photons, n_albedo=1, n_g=n_g))
        if main([str(warm), "--out", str(tmp / "warm.h5"), "--quiet"]) != 0:
            raise RuntimeError("the warm-up sweep failed")
        small = tmp / "small.toml"
        small.write_text(SWEEP.format(photons=photons, n_albedo=max(1, n_albedo // 10), n_g=n_g))
        n_small = len(load_config(small).cases)

        def sweep_time(cfg: Path, out_name: str, *extra: str) -> float:
            t0 = time.perf_counter()
            rc = main([str(cfg), "--out", str(tmp / out_name), "--quiet", *extra])
            if rc != 0:
                raise RuntimeError(f"the sweep {cfg.name} failed")
            return time.perf_counter() - t0

        raw, small_t, sweep_t, small_o, sweep_o, small_c, sweep_c = ([] for _ in range(7))
        small_plan = load_config(small)
        for k in range(rounds):
            raw_photons, raw_time = 0, 0.0
            for case in sample:
                res = simulate(case.stack, [0.0], 64 * CHUNK_SIZE, 1)
                raw_photons += res.photons
                raw_time += res.wall_time
            raw.append(raw_photons / raw_time)
            small_t.append(sweep_time(small, f"small{k}.h5"))
            sweep_t.append(sweep_time(sweep, f"sweep{k}.h5"))
            small_o.append(sweep_time(small, "small0.h5", "--overwrite"))
            sweep_o.append(sweep_time(sweep, "sweep0.h5", "--overwrite"))
            small_c.append(_pipeline_time(small_plan))
            sweep_c.append(_pipeline_time(plan))
        report["rounds"] = rounds
        report["raw_engine_photons_per_s"] = max(raw)
        report["raw_engine_photons_per_s_all_rounds"] = raw
        raw_per_case = photons / report["raw_engine_photons_per_s"]
        per_case = (min(sweep_t) - min(small_t)) / (len(plan.cases) - n_small)
        report["per_case_marginal_s"] = per_case
        report["per_case_raw_engine_s"] = raw_per_case
        report["per_case_over_raw"] = raw_per_case / per_case
        report["sweep_wall_s"] = min(sweep_t)
        report["sweep_wall_s_all_rounds"] = sweep_t
        report["small_sweep_wall_s_all_rounds"] = small_t
        report["sweep_photons_per_s"] = photons * len(plan.cases) / min(sweep_t)
        report["sweep_over_raw"] = (
            report["sweep_photons_per_s"] / report["raw_engine_photons_per_s"]
        )
        per_case_o = (min(sweep_o) - min(small_o)) / (len(plan.cases) - n_small)
        report["per_case_marginal_overwrite_s"] = per_case_o
        report["per_case_over_raw_overwrite"] = raw_per_case / per_case_o
        per_case_c = (min(sweep_c) - min(small_c)) / (len(plan.cases) - n_small)
        report["per_case_compute_only_s"] = per_case_c
        report["per_case_over_raw_compute_only"] = raw_per_case / per_case_c
        report["per_case_storing_s"] = per_case - per_case_c
        report["per_case_parts_s"] = _parts(plan, photons, tmp)
    report["machine_cores"] = os.cpu_count()
    report["machine_cpu"] = cpu_model()
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=2) + "\n")
    return report


def _pipeline_time(plan) -> float:
    """Seconds of a sweep's compute pipeline alone, the one ``run_sim.py`` runs
    (:func:`sss.cli.compute_cases`, in-process), storing nothing."""
    from .cli import compute_cases, plan_cases
    from .executor import InProcessExecutor

    t0 = time.perf_counter()
    stacks = {c.index: c.stack for c in plan.cases}
    executor = InProcessExecutor(plan.simulation.threads)
    for _ in compute_cases(plan_cases(plan, plan.cases), stacks, executor):
        pass
    return time.perf_counter() - t0


def _parts(plan, photons: int, tmp: Path) -> dict:
    """Per-case seconds of the steps after the kernel, each timed alone on the sweep's
    cases and batched as the batch layer batches them (the cases of a wave together):
    assembling the results, the analytic tables, the journal commit and the final
    snapshot (``close``)."""
    from .analytic import single_scatter_tables
    from .engine import assemble_many, plan_run, run_groups
    from .executor import InProcessExecutor
    from .io import ResultWriter

    cases = plan.cases
    n = len(cases)
    plans = [plan_run(c.stack, [0.0], photons, 1) for c in cases]
    tallies = run_groups(plans[0])
    per_wave = max(1, InProcessExecutor.WAVE_CHUNKS // plans[0].n_chunks)
    waves = [range(k, min(n, k + per_wave)) for k in range(0, n, per_wave)]
    t0 = time.perf_counter()
    results = []
    for wave in waves:
        results += assemble_many([plans[k] for k in wave], [tallies] * len(wave),
                                 [0.0] * len(wave))  # fmt: skip
    t_assemble = (time.perf_counter() - t0) / n
    first = results[0]
    t0 = time.perf_counter()
    tables = [
        single_scatter_tables([cases[k].stack for k in wave], [0.0], first.theta_o_edges,
                              first.phi_edges)
        for wave in waves
    ]  # fmt: skip
    t_tables = (time.perf_counter() - t0) / n
    writer = ResultWriter(tmp / "parts.h5", plan.resolved_toml(), n)
    t0 = time.perf_counter()
    for wave, (brdf, btdf) in zip(waves, tables, strict=True):
        writer.commit_many(
            list(wave), [results[k] for k in wave], [cases[k].params for k in wave],
            [cases[k].channel or "" for k in wave], brdf, btdf,
        )  # fmt: skip
    t_commit = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    writer.close()
    t_close = (time.perf_counter() - t0) / n
    return {"assemble": t_assemble, "analytic_tables": t_tables, "commit": t_commit,
            "close": t_close}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Command-line entry: print the figures and save ``results/bench_batch.json``."""
    p = argparse.ArgumentParser(
        prog="python -m sss.bench_batch", description=__doc__.split("\n")[0]
    )
    p.add_argument(
        "--cases", type=int, default=1000,
        help="cases in the sweep: a multiple of 10 (albedos x 10 g values), >= 20 (the "
        "per-case cost is its difference with a sweep of a tenth, at least 10 cases)",
    )  # fmt: skip
    p.add_argument("--photons", type=int, default=10_000, help="photons per case (>= 100)")
    p.add_argument("--rounds", type=int, default=3, help="rounds; best of them (>= 1)")
    p.add_argument("--out", type=Path, default=Path("results/bench_batch.json"), help="JSON output")
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error(f"--rounds = {args.rounds} outside allowed range >= 1")
    if args.cases < 20 or args.cases % 10:
        p.error(f"--cases = {args.cases} outside allowed range: a multiple of 10, >= 20")
    from .diskspace import output_problem
    from .engine import MAX_PHOTONS

    if not 100 <= args.photons <= MAX_PHOTONS:
        p.error(f"--photons = {args.photons} outside allowed range [100, {MAX_PHOTONS}]")
    why = output_problem(args.out)
    if why:
        p.error(f"--out = {args.out}: {why}")
    try:
        rep = run(args.cases, args.photons, args.out, args.rounds)
    except (RuntimeError, OSError) as exc:  # a run of run_sim.py failed, or the report
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"run_sim.py --help:             {rep['help_s']:.3f} s")
    print(f"run_sim.py --dry-run ({rep['n_cases']} cases): {rep['dry_run_s']:.3f} s")
    print(f"warm fixed cost of a run:      {rep['warm_fixed_cost_s']:.3f} s")
    print(
        f"cold first run (empty cache):  {rep['cold_first_run_s']:.1f} s, says it compiles: "
        f"{rep['first_run_says_compiling']}"
    )
    print(f"raw engine:                    {rep['raw_engine_photons_per_s']:.4g} photons/s")
    print(
        f"sweep of {rep['n_cases']} x {rep['photons_per_case']} photons: "
        f"{rep['sweep_wall_s']:.2f} s, {rep['sweep_photons_per_s']:.4g} photons/s "
        f"= {rep['sweep_over_raw']:.2f} of raw"
    )
    print(
        f"per case (marginal, fixed costs removed): {rep['per_case_marginal_s'] * 1e3:.2f} ms "
        f"vs {rep['per_case_raw_engine_s'] * 1e3:.2f} ms raw engine "
        f"= {rep['per_case_over_raw']:.2f} of raw"
    )
    print(
        f"per case, over the last round's file (--overwrite): "
        f"{rep['per_case_marginal_overwrite_s'] * 1e3:.2f} ms "
        f"= {rep['per_case_over_raw_overwrite']:.2f} of raw"
    )
    print(
        f"per case, compute pipeline alone (no storing): "
        f"{rep['per_case_compute_only_s'] * 1e3:.2f} ms = "
        f"{rep['per_case_over_raw_compute_only']:.2f} of raw; storing adds "
        f"{rep['per_case_storing_s'] * 1e3:.2f} ms a case"
    )
    parts = ", ".join(f"{k} {v * 1e3:.3f}" for k, v in rep["per_case_parts_s"].items())
    print(f"per case, the steps after the kernel (ms): {parts}")
    print(f"saved {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
