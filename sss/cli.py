"""``run_sim.py``: run a config file (one scene or a sweep) into an HDF5 table.

Exit codes: 0 done, 2 usage or config error, 1 failure at run time (including an
interrupted run: the finished cases are kept and a rerun of the same command resumes).
"""

from __future__ import annotations

import argparse
import contextlib
import decimal
import json
import os
import re
import signal
import sys
import threading
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_FAILURE", "EXIT_USAGE"]

#: ``run_sim.py NAME ...`` runs ``main(argv)`` of these modules.
SUBCOMMANDS = {"infer": "sss.infer", "study": "sss.study", "validate": "sss.validate"}

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2

_EPILOG = """\
examples:
  run_sim.py configs/skin.toml
      run the two-layer skin scene; writes results/skin.h5 and results/skin.png
  run_sim.py configs/sweep_albedo_g.toml --dry-run
      list the expanded cases and the estimated cost, run nothing
  run_sim.py configs/marble.toml --photons 1000000 --seed 7 --out results/marble_1e6.h5
  run_sim.py configs/skin.toml --set layer.0.g=0.85 --set "simulation.theta_i=[0, 60]"
  run_sim.py configs/sweep_thickness.toml --scheduler local --workers 2
  run_sim.py configs/sweep_thickness.toml --scheduler tcp://10.0.0.5:8786 --scheduler-timeout 120
      a running Dask cluster; wait up to 120 s for it to answer and for a worker
  run_sim.py study accuracy          speed against accuracy (python -m sss.study)
  run_sim.py infer DATA --prior CFG  layer parameters from a measured BRDF (sss.infer)
  run_sim.py validate                the published validation table (sss.validate)

Rerunning an interrupted command computes only the cases that are missing; the file's
arrays are then bit-identical to an uninterrupted run. Config keys: configs/README.md.
"""


#: Default of ``--scheduler-timeout``, s (:data:`sss.executor.SCHEDULER_TIMEOUT_S`, which
#: imports numba; a test checks that they agree).
SCHEDULER_TIMEOUT_S = 10.0

#: Largest seed: ``simulation.seed``'s upper limit in :mod:`sss.config` (a test checks),
#: so that case ``k`` of a sweep, seeded ``seed + k``, stays below 2**63.
SEED_MAX = 2**62


class _UsageError(Exception):
    pass


#: A number in float notation, as ``--photons`` and ``--seed`` take it (no underscores:
#: ``decimal.Decimal`` would accept them anywhere).
_FLOAT_TEXT = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")

#: Most ``--workers`` (as ``simulation.threads``' bound, ``sss.config.MAX_THREADS``; a
#: test checks that they agree).
MAX_WORKERS = 4096


def _shown(text: str, width: int, head: int) -> str:
    """``text`` quoted for a message, or its first ``head`` characters when longer than
    ``width``."""
    return repr(text) if len(text) <= width else f"{text[:head]!r}... ({len(text)} characters)"


#: Integer options longer than this are refused as written (beyond every range, and
#: beyond what int() converts quickly).
_DIGITS_MAX = 30


def _integer(name: str, text: str, allowed: str) -> int:
    """An integer option: decimal digits, or a number in float notation whose value is an
    integer (``1e5``, as the config accepts it); a usage error naming ``name`` else."""
    t = text.strip()
    digits = t.lstrip("+-").lstrip("0")
    if digits.isdigit() and len(digits) > _DIGITS_MAX:  # beyond every range (and int()'s limit)
        raise argparse.ArgumentTypeError(
            f"{name} = an integer of {len(digits)} digits outside allowed range {allowed}, "
            f"{_DIGITS_MAX} digits at most"
        )
    try:  # digits, with "_" only between two of them (1_000_000), as TOML's integers
        return int(t)
    except ValueError:
        pass
    exact = None  # exactly an integer as written (2**62 - 1 as a float would be rounded)
    if _FLOAT_TEXT.fullmatch(t) and len(digits) <= 100:
        exact = decimal.Decimal(t)
    if exact is not None and exact == exact.to_integral_value():
        if exact == 0:
            return 0
        if exact.adjusted() > _DIGITS_MAX:  # beyond every range (and a huge int() otherwise)
            raise argparse.ArgumentTypeError(
                f"{name} = {t} outside allowed range {allowed}, {_DIGITS_MAX} digits at most"
            )
        return int(exact)
    shown = _shown(text, 30, 20)
    raise argparse.ArgumentTypeError(
        f"{name} must be an integer in allowed range {allowed}, got {shown}"
    )


def _positive_int(name: str, hi: int | None = None):
    allowed = ">= 1" if hi is None else f"[1, {hi}]"

    def parse(text: str) -> int:
        value = _integer(name, text, allowed)
        if value < 1 or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{name} = {value} outside allowed range {allowed}")
        return value

    return parse


def _timeout(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(
            f"--scheduler-timeout must be a number of seconds > 0, got {text!r}"
        )
    return value


def _seed(text: str) -> int:
    value = _integer("--seed", text, "[0, 2**62]")
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"--seed = {value} outside allowed range [0, 2**62]")
    return value


def _out_path(text: str) -> Path:
    if not text.strip():
        raise argparse.ArgumentTypeError(f"--out must be a file name ending in .h5, got {text!r}")
    return Path(text)


#: A scheduler address ``tcp://HOST:PORT`` or ``tls://HOST:PORT``: a host name, an IPv4
#: address or a bracketed IPv6 address, and a port of up to 5 digits (its range is checked).
_ADDRESS = re.compile(r"(tcp|tls)://(\[[0-9A-Za-z:.%]+\]|[0-9A-Za-z._-]+):([0-9]{1,5})")


def _scheduler(text: str) -> str:
    if text == "local":
        return text
    shown = _shown(text, 60, 50)
    allowed = "allowed 'local' or a scheduler address tcp://HOST:PORT (or tls://HOST:PORT)"
    match = _ADDRESS.fullmatch(text)
    if match is None:
        raise argparse.ArgumentTypeError(f"--scheduler = {shown}: {allowed}")
    if not 1 <= int(match.group(3)) <= 65535:
        raise argparse.ArgumentTypeError(
            f"--scheduler = {shown}: port {int(match.group(3))} outside allowed range [1, 65535]"
        )
    return text


def _set_item(text: str) -> str:
    if "=" not in text or not text.split("=", 1)[0].strip():
        raise argparse.ArgumentTypeError(
            f"--set {text!r}: expected KEY=VALUE, e.g. layer.0.g=0.5 or simulation.photons=1e5"
        )
    return text


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``run_sim.py`` (also used for ``--help``)."""
    p = argparse.ArgumentParser(
        prog="run_sim.py",
        description="Simulate the layered scene(s) of a TOML config and write an HDF5 table "
        "of BRDF/BTDF with standard errors, the totals and the Fresnel boundary terms.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("config", type=Path, help="TOML config file (keys: configs/README.md)")
    p.add_argument(
        "--out", type=_out_path, default=None,
        help="result file (.h5); default: [output] path of the config, else results/<name>.h5",
    )  # fmt: skip
    p.add_argument(
        "--photons", type=_positive_int("--photons"), default=None,
        help="photons per incident angle and case (overrides simulation.photons; for method "
        "monte-carlo), e.g. 1000000",
    )  # fmt: skip
    p.add_argument(
        "--seed", type=_seed, default=None,
        help="random seed (overrides simulation.seed); case k of a sweep uses seed + k",
    )  # fmt: skip
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], type=_set_item,
        metavar="KEY=VALUE",
        help="override any config key, same paths as [sweep]: layer.0.g=0.5, "
        "stack.n_above=1.33, 'simulation.theta_i=[0, 45]' (repeatable)",
    )  # fmt: skip
    p.add_argument(
        "--dry-run", action="store_true",
        help="print the expanded cases and the estimated cost; run nothing",
    )  # fmt: skip
    p.add_argument(
        "--workers", type=_positive_int("--workers", MAX_WORKERS), default=None,
        help="in-process: numba threads; with --scheduler local: worker processes "
        "(each gets NUMBA_NUM_THREADS = cores / workers); ignored with a tcp:// scheduler "
        "(its workers are as started); method = auto and the cheap models run in-process",
    )  # fmt: skip
    p.add_argument(
        "--scheduler", type=_scheduler, default=None, metavar="local|ADDRESS",
        help="run on Dask: 'local' starts a LocalCluster on this machine, tcp://HOST:PORT "
        "uses a running cluster (e.g. one started by dask-jobqueue on SLURM)",
    )  # fmt: skip
    p.add_argument(
        "--scheduler-timeout", type=_timeout, default=None,
        metavar="SECONDS",
        help="with a tcp:// scheduler: seconds to wait for it to answer, then for a first "
        "worker to join, and for a worker to join again if all leave mid-run (default "
        f"{SCHEDULER_TIMEOUT_S:g} each; then exit 1, finished cases kept)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="print nothing but errors and warnings")
    p.add_argument(
        "--overwrite", action="store_true",
        help="replace an existing result file instead of resuming it (the old file stays "
        "until the first new cases are stored, then the new, partial one takes its place)",
    )  # fmt: skip
    return p


#: Seconds between two progress lines within a case, when not on a terminal.
LOG_INTERVAL_S = 30.0
#: Cases listed in the summary a sweep prints at the end (all are in the file).
SUMMARY_CASES = 30


class _Progress:
    """tqdm bar on a terminal, plain log lines otherwise (one per finished case, and one
    every :data:`LOG_INTERVAL_S` seconds within a long case), nothing when quiet."""

    def __init__(self, total_photons: int, n_cases: int, quiet: bool) -> None:
        self.quiet = quiet
        self.total = total_photons
        self.n_cases = n_cases
        self.done_cases = 0
        self.bar = None
        self.t0 = time.perf_counter()
        self.last_log = self.t0
        self.photons = 0
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(
                total=total_photons, unit="photon", unit_scale=True, dynamic_ncols=True,
                desc=f"cases 0/{n_cases}",
            )  # fmt: skip

    def photons_done(self, n: int) -> None:
        self.photons += n
        if self.bar is not None:
            self.bar.update(n)
            return
        now = time.perf_counter()
        if not self.quiet and now - self.last_log >= LOG_INTERVAL_S and self.photons < self.total:
            self.last_log = now
            rate, eta = self._rate_eta(now)
            share = 100.0 * self.photons / self.total
            print(
                f"{self.photons:.4g} of {self.total:.4g} photons ({share:.1f}%); "
                f"{rate:.3g} photons/s, ETA {eta:.0f} s",
                file=sys.stderr, flush=True,
            )  # fmt: skip

    def _rate_eta(self, now: float) -> tuple[float, float]:
        elapsed = now - self.t0
        rate = self.photons / elapsed if elapsed > 0 else 0.0
        left = self.total - self.photons
        return rate, (left / rate if rate > 0 else float("nan"))

    def case_done(self, label: str, seconds: float) -> None:
        self.done_cases += 1
        if self.quiet:
            return
        if self.bar is not None:
            self.bar.set_description(f"cases {self.done_cases}/{self.n_cases}")
            return
        self.last_log = now = time.perf_counter()
        rate, eta = self._rate_eta(now)
        print(
            f"case {self.done_cases}/{self.n_cases} done{(' (' + label + ')') if label else ''}"
            f" in {seconds:.2f} s; {rate:.3g} photons/s, ETA {eta:.0f} s",
            file=sys.stderr, flush=True,
        )  # fmt: skip

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def log(self, msg: str) -> None:
        if not self.quiet:
            if self.bar is not None:
                self.bar.write(msg, file=sys.stderr)
            else:
                print(msg, file=sys.stderr, flush=True)


def _overrides(args) -> list[str]:
    out = list(args.overrides)
    if args.photons is not None:
        out.append(f"simulation.photons={args.photons}")
    if args.seed is not None:
        out.append(f"simulation.seed={args.seed}")
    if args.out is not None:  # a TOML basic string (JSON's escapes are TOML's)
        out.append(f"output.path={json.dumps(str(args.out), ensure_ascii=False)}")
    return out


def _dry_run(plan, out: Path) -> None:
    from .config import estimate_cost

    sim = plan.simulation
    cost = estimate_cost(plan)
    print(f"config: {plan.source}")
    print(f"output: {out}")
    # Monte Carlo photons of the method: photons, max_photons (a cap) under auto, or none
    at_most = "at most " if sim.method == "auto" else ""
    print(
        f"method {sim.method}, theta_i = {list(sim.theta_i)} deg, {sim.theta_o_bins} x "
        f"{sim.phi_bins} bins, max_order {sim.max_order}, {at_most}"
        f"{cost['photons_per_angle']} photons per angle, seed {sim.seed}"
    )
    print(f"{len(plan.cases)} case(s):")
    for case in plan.cases:
        layers = "; ".join(
            f"tau={lay.optical_depth:.4g} a={lay.albedo:.4g} g={lay.g:.3g} n={lay.n:.4g}"
            for lay in case.stack.layers
        )
        print(f"  [{case.index}] {case.label or '(single scene)'} :: {layers}")
    print(
        f"estimated cost: {cost['total_photons']:.4g} photons, "
        f"~{cost['total_interactions']:.3g} interactions "
        f"(~{cost['total_interactions'] / 2.5e7:.3g} core-seconds at 2.5e7 interactions/s)"
    )


def _kernel_cached() -> bool:
    """Whether numba's on-disk cache holds a compiled kernel for the current source.

    Asks the kernel's own cache (so ``NUMBA_CACHE_DIR`` and a changed source are taken
    into account); when that cannot be read, assumes it must compile.
    """
    from . import kernel

    try:
        return bool(kernel.run_block._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 (numba internals; only decides a log line)
        return False


def _run_models(plan, cases, writer, quiet: bool, threads: int | None) -> None:
    """Cases under ``method = auto`` or a forced cheap model (:func:`sss.auto.solve`),
    in this process (Monte Carlo rounds of ``auto`` on ``threads`` numba threads)."""
    from . import analytic
    from .auto import solve

    sim = plan.simulation
    for case in cases:
        res = solve(
            case.stack, sim.theta_i, sim.tolerance, max_photons=sim.max_photons,
            seed=sim.seed + case.index, theta_o_bins=sim.theta_o_bins, phi_bins=sim.phi_bins,
            max_order=sim.max_order, threads=threads, method=sim.method,
        )  # fmt: skip
        res.info["case_label"] = case.label
        edges = (res.theta_o_edges, res.phi_edges)
        brdf1 = analytic.single_scatter_brdf_table(res.stack, res.theta_i, *edges)
        btdf1 = analytic.single_scatter_btdf_table(res.stack, res.theta_i, *edges)
        writer.commit(case.index, res, case.params, case.channel or "", brdf1, btdf1)
        _check_interrupt()  # after the case is stored
        if not quiet:
            label = f" ({case.label})" if case.label else ""
            print(f"case {case.index}{label}: {res.method}: {res.info['reason']}")
            for note in res.info.get("notes", []):
                print(f"  simplified: {note}")
            if "warning" in res.info:
                print(f"  warning: {res.info['warning']}")


def plan_cases(plan, cases: Sequence) -> list:
    """``(case index, run plan)`` of each of ``cases`` with the config's simulation
    settings (case ``k`` runs with ``seed + k``)."""
    from .engine import plan_run

    sim = plan.simulation
    return [
        (case.index, plan_run(case.stack, sim.theta_i, sim.photons, sim.seed + case.index,
                              sim.theta_o_bins, sim.phi_bins, sim.max_order,
                              estimator=sim.estimator))
        for case in cases
    ]  # fmt: skip


def compute_cases(case_plans: Sequence, stacks: Mapping, executor, progress=None) -> Iterator:
    """The compute pipeline of a run: yields ``(indices, results, brdf1, btdf1)`` as cases
    finish, storing nothing (``run_sim.py`` stores them; ``sss.bench_batch`` times it).

    The executor runs the cases' jobs in waves; after a wave, where the executor runs it
    (so that it never overlaps a kernel), the finished cases' tallies are gathered and
    their analytic single-scatter BRDF and BTDF tables computed in one parallel call; the
    results are assembled here, in the caller's thread, while the next wave runs.

    Parameters
    ----------
    case_plans : sequence of (int, RunPlan)
        From :func:`plan_cases`.
    stacks : mapping of int to Stack
        The stack of each case index.
    executor : InProcessExecutor or DaskExecutor
        Where the jobs run.
    progress : callable, optional
        Called with the photons finished after each parallel batch (or job).
    """
    from . import analytic
    from .engine import assemble_many, fold_groups
    from .executor import split_jobs

    plans = dict(case_plans)
    pending = {idx: len(p.group_keys()) for idx, p in case_plans}
    partial: dict[int, dict] = {idx: {} for idx in pending}
    seconds: dict[int, float] = dict.fromkeys(pending, 0.0)

    def finish(wave):
        finished = []
        for job, tallies, sec in wave:
            idx = job.case_index
            partial[idx].update(tallies)
            fold_groups(plans[idx], partial[idx])  # jobs of a split case: bounded memory
            seconds[idx] += sec
            pending[idx] -= len(job.groups)
            if pending[idx] == 0:
                finished.append(idx)
        if not finished:
            return None
        first = plans[finished[0]]
        tables = analytic.single_scatter_tables(
            [stacks[idx] for idx in finished], first.theta_i, first.theta_o_edges,
            first.phi_edges,
        )  # fmt: skip
        return finished, [partial.pop(idx) for idx in finished], tables

    jobs = split_jobs(case_plans, executor.workers)
    for done in executor.run_waves(jobs, progress=progress, finish=finish):
        if done is None:
            continue
        finished, tallies, (brdf1, btdf1) = done
        results = assemble_many(
            [plans[idx] for idx in finished], tallies, [seconds[idx] for idx in finished]
        )
        yield finished, results, brdf1, btdf1


def _resume_hint(args) -> str:
    """How to resume a run that stopped: the same command, less ``--overwrite`` (with it,
    a rerun starts again and drops the finished cases)."""
    if getattr(args, "overwrite", False):
        return "rerun the same command without --overwrite to resume"
    return "rerun the same command to resume"


def _interrupted(writer, n_cases: int, out: Path, args=None) -> int:  # noqa: ANN001
    """After Ctrl-C: close the writer (its finished cases stay), say so; exit 1."""
    writer.close()
    print(
        f"interrupted: {len(writer.done_cases())} of {n_cases} case(s) saved in {out}; "
        f"{_resume_hint(args)}",
        file=sys.stderr,
    )
    return EXIT_FAILURE


def _scheduler_timeout(args) -> float:
    """``--scheduler-timeout``, s, or its default."""
    return SCHEDULER_TIMEOUT_S if args.scheduler_timeout is None else args.scheduler_timeout


def _import_plotting() -> None:
    """Import matplotlib for the figure at the end (a thread runs it during the run)."""
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.figure  # noqa: F401


def _run(args, plan, out: Path, prog: _Progress | None = None) -> int:
    import threading

    # matplotlib takes ~0.4 s to import: done meanwhile, while the kernels load and run
    threading.Thread(target=_import_plotting, name="sss-import", daemon=True).start()
    import numpy as np

    from .executor import DaskExecutor, InProcessExecutor
    from .io import ResultWriter
    from .kernel import KERNEL_REVISION
    from .plot import plot_brdf, summary_table

    sim = plan.simulation
    existed = out.is_file()
    writer = ResultWriter(
        out, plan.resolved_toml(), len(plan.cases), overwrite=args.overwrite,
        length_unit=plan.stack_settings.length_unit,
    )  # fmt: skip
    done = writer.done_cases()
    todo = [c for c in plan.cases if c.index not in done]
    any_todo = bool(todo) or not existed  # else the file is kept as it was
    quiet = args.quiet
    if done and not quiet:
        if todo:
            print(f"resuming {out}: {len(done)} of {len(plan.cases)} case(s) already done")
        else:
            older = writer.kept_revision
            walk = (
                ""
                if older is None
                else f" by revision {older} of the photon walk (this sss runs revision "
                f"{KERNEL_REVISION})"
            )
            print(
                f"nothing to compute: all {len(plan.cases)} case(s) already done in {out}"
                f"{walk} (--overwrite computes them again)"
            )
    threads = args.workers if args.scheduler is None and args.workers else sim.threads
    if sim.method != "monte-carlo":  # cheap models, or auto: per case, in this process
        try:
            _run_models(plan, todo, writer, quiet, threads)
        except KeyboardInterrupt:
            return _interrupted(writer, len(plan.cases), out, args)
        todo = []
    case_plans = plan_cases(plan, todo)
    prog = _Progress(sum(p.photons * p.theta_i.size for _, p in case_plans), len(todo), quiet)
    if case_plans and not _kernel_cached():
        prog.log("compiling the numba kernel (first run only; cached afterwards) ...")
    by_case = {c.index: c for c in plan.cases}
    stacks = {c.index: c.stack for c in plan.cases}
    case0 = None  # (Result, analytic single-scatter BRDF) of case 0, when run here
    executor = None
    try:
        try:
            computed = ()
            if case_plans:  # a cluster only for cases to compute (inside: Ctrl-C, wait)
                if args.scheduler is None:
                    executor = InProcessExecutor(threads)
                else:
                    timeout = _scheduler_timeout(args)
                    executor = DaskExecutor(args.scheduler, args.workers, timeout, prog.log)
                computed = compute_cases(case_plans, stacks, executor, prog.photons_done)
            for finished, results, brdf1, btdf1 in computed:
                cases = [by_case[idx] for idx in finished]
                for case, res in zip(cases, results, strict=True):
                    res.info["case_label"] = case.label
                writer.commit_many(
                    finished, results, [c.params for c in cases],
                    [c.channel or "" for c in cases], brdf1, btdf1,
                )  # fmt: skip
                for k, (idx, res) in enumerate(zip(finished, results, strict=True)):
                    if idx == 0:  # kept for the figure
                        case0 = (res, brdf1[k])
                    prog.case_done(by_case[idx].label, res.wall_time)
                _check_interrupt()  # after these cases are stored
        finally:  # first, so that the cluster's own last log lines come before ours
            if executor is not None:
                executor.close()
    except KeyboardInterrupt:
        prog.close()
        return _interrupted(writer, len(plan.cases), out, args)
    prog.close()
    writer.close()

    from .io import load

    if case0 is None:  # case 0 was done by an earlier run, or by a cheap model
        loaded = load(out)
        case0 = (loaded.case(0), loaded.brdf_single_analytic[0])
    first, brdf1 = case0
    png = out.with_suffix(".png")
    label = plan.cases[0].label
    title = f"{plan.source.stem}" + (f" (case 0: {label})" if label else "")
    plot_brdf(first, png, analytic_single=brdf1, title=title)
    if not quiet:
        names = ("R_diffuse", "R_diffuse_stderr", "T_diffuse", "T_diffuse_stderr", "wall_time")
        col = load(out, variables=names).variables  # only the columns of the summary
        if len(plan.cases) == 1:
            print(summary_table(first))
        else:
            print(f"{'case':>5s}  {'R_diffuse(theta_i[0])':>24s}  {'T_diffuse':>20s}  params")
            for i, case in enumerate(plan.cases[:SUMMARY_CASES]):
                r = col["R_diffuse"][i, 0]
                rs = col["R_diffuse_stderr"][i, 0]
                t = col["T_diffuse"][i, 0]
                ts = col["T_diffuse_stderr"][i, 0]
                print(f"{i:5d}  {r:12.5f} +- {rs:8.5f}  {t:9.5f} +- {ts:8.5f}  {case.label}")
            if len(plan.cases) > SUMMARY_CASES:
                more = len(plan.cases) - SUMMARY_CASES
                print(f"  ... and {more} more case(s): all of them are in {out}")
        total_wall = float(np.nansum(col["wall_time"]))
        what = f"{out} ({len(plan.cases)} case(s), {total_wall:.2f} s simulated)"
        print(f"wrote {what} and {png}" if any_todo else f"kept {what}; wrote {png}")
    return EXIT_OK


def _plain_warning(message, category, filename, lineno, line=None) -> str:  # noqa: ANN001
    """Warnings of a run as ``warning: ...`` lines, without source lines."""
    return f"warning: {message}\n"


def quiet_openmp() -> None:
    """Let idle OpenMP threads sleep instead of spinning (``OMP_WAIT_POLICY=PASSIVE``,
    unless the environment sets it).

    A batch run stores the cases one wave finished while the kernel runs the next wave;
    with spinning idle threads (libgomp's default), the numba threads between two
    parallel regions would take the cores that storing needs. Takes effect only before
    the first parallel region of the process.
    """
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


#: Set by a Ctrl-C during a run (:func:`_interruptible`).
_INTERRUPTED = threading.Event()


@contextlib.contextmanager
def _interruptible():
    """Ctrl-C during a run is not lost: SIGINT raises KeyboardInterrupt as usual and also
    sets :data:`_INTERRUPTED`, which the run checks after each wave
    (:func:`_check_interrupt`). A KeyboardInterrupt raised inside a callback that Python
    runs on its own (a weakref's, a finalizer) is dropped by Python, and the run went
    on to the end as if nothing had been pressed; Python also printed it, with a
    traceback ("Exception ignored in ..."): while the handler is installed, such a
    dropped KeyboardInterrupt is not printed (the event has it; other unraisable
    exceptions are, as before). Installed only over Python's default handler, in the
    main thread."""
    _INTERRUPTED.clear()
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is not signal.default_int_handler
    ):
        yield
        return

    def on_sigint(signum, frame):
        _INTERRUPTED.set()
        raise KeyboardInterrupt

    previous_hook = sys.unraisablehook

    def unraisable(info) -> None:  # noqa: ANN001 (sys.UnraisableHookArgs)
        if info.exc_type is KeyboardInterrupt and _INTERRUPTED.is_set():
            return
        previous_hook(info)

    try:  # installed inside: a Ctrl-C between the two still restores both
        signal.signal(signal.SIGINT, on_sigint)
        sys.unraisablehook = unraisable
        yield
    finally:
        try:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        finally:  # also after a Ctrl-C that the default handler raises right away
            sys.unraisablehook = previous_hook


def _check_interrupt() -> None:
    """Raise KeyboardInterrupt after a Ctrl-C that a callback swallowed."""
    if _INTERRUPTED.is_set():
        raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``run_sim.py``; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    where: dict = {}  # the parsed arguments and the output path, once known
    try:
        quiet_openmp()
        warnings.formatwarning = _plain_warning
        if argv and argv[0] in SUBCOMMANDS:  # run_sim.py infer ... / run_sim.py study ...
            import importlib

            return int(importlib.import_module(SUBCOMMANDS[argv[0]]).main(argv[1:]) or 0)
        try:
            args = where["args"] = build_parser().parse_args(argv)
        except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
            return int(exc.code or 0)
        with _interruptible():  # from the loading of the config to the figure
            rc = _main(args, where)
            if rc == EXIT_OK:  # not reported yet: one a callback swallowed after the run
                _check_interrupt()
            return rc
    except KeyboardInterrupt:  # outside the run's own handling: loading, the figure
        out = where.get("out")
        kept = None if out is None else _kept(out, where["args"])
        print(f"interrupted{f' ({kept})' if kept else ''}", file=sys.stderr)
        return EXIT_FAILURE


def _main(args, where: dict) -> int:  # noqa: ANN001
    """:func:`main` after the arguments are parsed; ``where["out"]``: the output path."""
    from .config import ConfigError, load_config

    try:
        plan = load_config(args.config, _overrides(args))
    except ConfigError as exc:
        for line in exc.problems:
            print(f"error: {line}", file=sys.stderr)
        return EXIT_USAGE
    out = where["out"] = plan.output_path
    problem = _option_problem(args, plan)
    if problem is None and args.dry_run:
        _dry_run(plan, out)
        return EXIT_OK
    problem = problem or _run_problem(args, plan, out)
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return EXIT_USAGE
    from .io import ResultFileConflict

    try:
        _check_interrupt()  # a Ctrl-C that a callback swallowed while the config loaded
        return _run(args, plan, out)
    except ResultFileConflict as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # a run-time failure: a message, never a traceback
        from .executor import SchedulerError  # loaded by _run

        kept = _kept(out, args)
        if isinstance(exc, SchedulerError):
            hint = (
                ""
                if args.scheduler == "local"
                else "; --scheduler-timeout SECONDS waits longer, --scheduler local runs on "
                "this machine"
            )
            print(
                f"error: --scheduler {args.scheduler}: {exc}{hint}"
                + (f" ({kept})" if kept else ""),
                file=sys.stderr,
            )
            return EXIT_FAILURE  # a run-time condition (not up yet, workers queued)
        if os.environ.get("SSS_DEBUG"):
            raise
        kept = kept or f"no case was finished, nothing was written to {out}"
        print(
            f"error: run failed: {type(exc).__name__}: {exc} ({kept}; set SSS_DEBUG=1 for "
            "the traceback)",
            file=sys.stderr,
        )
        return EXIT_FAILURE


def _kept(out: Path, args=None) -> str | None:  # noqa: ANN001
    """What a failed run left for its rerun to resume from, or None when nothing."""
    journal = out.with_name(out.name + ".journal")
    if journal.exists():
        both = f" and {out} (sss.io.load reads both)" if out.exists() else ""
        return f"finished cases are kept in {journal}{both}; {_resume_hint(args)}"
    if out.exists():
        return f"finished cases are kept in {out}; {_resume_hint(args)}"
    return None


def _option_problem(args, plan) -> str | None:
    """Options that contradict each other or the config (a usage error, also for
    ``--dry-run``), or None: ``--scheduler-timeout`` without a tcp:// scheduler, and
    ``--photons`` under a method that does not launch ``simulation.photons``, would have
    no effect."""
    method = plan.simulation.method
    if args.photons is not None and method != "monte-carlo":
        runs = (
            "runs Monte Carlo until simulation.tolerance is met, with at most "
            "simulation.max_photons photons (--set simulation.max_photons=N)"
            if method == "auto"
            else "launches no photons"
        )
        return (
            f"--photons = {args.photons} has no effect here: method = {method!r} {runs}; "
            "--photons is for method = 'monte-carlo'"
        )
    if args.scheduler_timeout is not None and args.scheduler in (None, "local"):
        return (
            f"--scheduler-timeout = {args.scheduler_timeout:g} has no effect here: it is for "
            "--scheduler tcp://HOST:PORT (a running cluster), not for "
            + ("--scheduler local" if args.scheduler else "a run in this process")
        )
    return None


def _run_problem(args, plan, out: Path) -> str | None:
    """What makes a valid config unrunnable here (a usage error), or None: more threads
    than numba has, tables whose least memory need exceeds this machine's memory, or an
    output directory that cannot be created or written in. The message names the option
    or config key, as the config's own messages do."""
    given = {item.split("=", 1)[0].strip() for item in _overrides(args)}

    def problem(key: str, what: str, allowed: str) -> str:
        cli = " [value from the command line]" if key in given else ""
        return f"{plan.source}: {key}: {what} (allowed: {allowed}){cli}"

    if args.scheduler is not None and args.scheduler.startswith("tls://"):
        from .executor import tls_problem

        tls = tls_problem(args.scheduler)
        if tls is not None:
            return f"--scheduler {args.scheduler}: {tls}"
    if args.scheduler == "local" and args.workers:
        cores = os.cpu_count() or 1
        if args.workers > cores:  # a process each, sharing the cores: memory, no speed
            return (
                f"--workers = {args.workers} outside allowed range [1, {cores}] with "
                "--scheduler local: the cores of this machine (a LocalCluster runs one "
                "worker process per core at most)"
            )
    if args.scheduler is None and (args.workers or plan.simulation.threads):
        import numba

        limit = numba.config.NUMBA_NUM_THREADS
        allowed = (
            f"[1, {limit}], the numba threads of this machine; set NUMBA_NUM_THREADS to raise it"
        )
        if args.workers and args.workers > limit:
            return f"--workers = {args.workers} outside allowed range {allowed}"
        if not args.workers and plan.simulation.threads > limit:
            return problem(
                "simulation.threads", f"{plan.simulation.threads} is out of range", allowed
            )
    from .engine import memory_shortfall

    sim = plan.simulation
    short = memory_shortfall(
        sim.theta_o_bins, sim.phi_bins, sim.max_order, max(len(c.stack) for c in plan.cases),
        len(sim.theta_i), sim.estimator == "next-event",
    )  # fmt: skip
    if short is not None:
        return problem("simulation.theta_o_bins", *short)
    try:  # the directories of a new output path
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return problem(
            "output.path",
            f"cannot create the directory {str(out.parent)!r} ({exc.strerror or exc})",
            "a path whose directories exist or can be created",
        )
    from .diskspace import probe_directory

    try:  # and that a file can be made there (the journal comes first)
        probe_directory(out)
    except OSError as exc:
        return problem(
            "output.path",
            f"cannot write in the directory {str(out.parent)!r} ({exc.strerror or exc})",
            "a path in a directory this user can write in",
        )
    return None


if __name__ == "__main__":
    sys.exit(main())
