"""run_sim.py: exit codes, messages, resume after SIGKILL, Dask vs in-process equality."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import weakref
from pathlib import Path

import numpy as np
import pytest
from test_config import MALFORMED

from sss.cli import main
from sss.io import load

ROOT = Path(__file__).resolve().parents[1]
RUN_SIM = ROOT / "run_sim.py"

SMALL = """\
[simulation]
photons = 3000
seed = 5
theta_i = [0.0, 50.0]
theta_o_bins = 6
phi_bins = 4
max_order = 3

[stack]
n_above = 1.0
n_below = 1.0
length_unit = "mm"

[[layer]]
name = "coat"
optical_depth = 0.3
albedo = 0.5
g = 0.2
n = 1.5

[[layer]]
name = "base"
optical_depth = 2.0
albedo = 0.95
g = 0.6
n = 1.4
"""

SWEEP = (
    SMALL
    + """
[sweep]
mode = "grid"
"layer.1.albedo" = [0.5, 0.8, 0.9, 0.99]
"layer.0.g" = [0.0, 0.5, 0.9]
"""
)

# arrays that depend on the run's timing or machine, not on its numbers
_TIMING = {"wall_time"}


def _write(tmp_path: Path, text: str, name: str = "run.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(RUN_SIM), *args],
        capture_output=True, text=True, timeout=timeout, cwd=ROOT,
    )  # fmt: skip


def _assert_same_numbers(path_a: Path, path_b: Path) -> None:
    a, b = load(path_a), load(path_b)
    assert set(a.variables) == set(b.variables)
    for name, arr in a.variables.items():
        if name in _TIMING:
            continue
        other = b.variables[name]
        if arr.dtype.kind == "f":
            np.testing.assert_array_equal(arr, other, err_msg=name)
        else:
            assert np.array_equal(arr, other), name


# ---------------------------------------------------------------------------------------


def test_help_and_dry_run_do_not_compile(tmp_path):
    cfg = _write(tmp_path, SWEEP)
    code = (
        "import sys; from sss.cli import main; rc = main(sys.argv[1:]); "
        "print('NUMBA_LOADED' if 'numba' in sys.modules else 'NO_NUMBA'); sys.exit(rc)"
    )
    for argv in (["--help"], [str(cfg), "--dry-run"]):
        p = subprocess.run(
            [sys.executable, "-c", code, *argv], capture_output=True, text=True, cwd=ROOT
        )
        assert p.returncode == 0, p.stderr
        assert "NO_NUMBA" in p.stdout
    p = _cli(str(cfg), "--dry-run")
    assert p.returncode == 0
    assert "12 case(s)" in p.stdout and "estimated cost" in p.stdout
    assert "layer.1.albedo=0.99, layer.0.g=0.9" in p.stdout


@pytest.mark.parametrize(
    ("name", "text", "key", "fragment"), MALFORMED, ids=[m[0] for m in MALFORMED]
)
def test_malformed_configs_exit_2_with_message(tmp_path, capsys, name, text, key, fragment):
    (tmp_path / "afile").write_text("not a directory")
    path = _write(tmp_path, text.replace("{tmp}", tmp_path.as_posix()))
    assert main([str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert f"{path}: {key}: " in err and fragment in err
    assert "Traceback" not in err


def test_more_local_workers_than_cores_is_a_usage_error(tmp_path):
    """A LocalCluster worker per process: more than the cores only costs memory (and
    --workers 4096 would start 4096 processes)."""
    cores = os.cpu_count() or 1
    cfg = _write(tmp_path, SMALL)
    out = str(tmp_path / "w.h5")
    p = _cli(str(cfg), "--scheduler", "local", "--workers", str(cores + 1), "--quiet", "--out", out)
    assert p.returncode == 2, p.stderr
    assert f"--workers = {cores + 1} outside allowed range [1, {cores}] with --scheduler local" in (
        p.stderr
    )
    assert "Traceback" not in p.stderr


@pytest.mark.parametrize(
    "argv,fragment",
    [
        (["--photons", "0"], "--photons = 0 outside allowed range >= 1"),
        (["--photons", "many"], "--photons must be an integer in allowed range >= 1"),
        (["--photons", "1.25"], "--photons must be an integer in allowed range >= 1, got '1.25'"),
        (["--photons", "1" * 5000], "--photons = an integer of 5000 digits outside allowed range"),
        (["--seed", "9" * 5000], "--seed = an integer of 5000 digits outside allowed range [0, 2"),
        (["--seed", "x" * 5000], "--seed must be an integer in allowed range [0, 2**62], got 'xx"),
        (["--photons", "1e30"], "simulation.photons"),  # an integer, out of the config's range
        (["--photons", "1e400"], "--photons = 1e400 outside allowed range >= 1"),
        (["--seed", "_10"], "--seed must be an integer in allowed range [0, 2**62], got '_10'"),
        (["--seed", "1_0.0"], "--seed must be an integer in allowed range"),
        (["--photons", "0e31"], "--photons = 0 outside allowed range >= 1"),
        (["--workers", "1" * 40], "--workers = an integer of 40 digits outside allowed range"),
        (["--photons", "1" * 31], "of 31 digits outside allowed range >= 1, 30 digits at most"),
        (["--photons", "1e31"], "--photons = 1e31 outside allowed range >= 1, 30 digits at most"),
        (["--workers", "4097"], "--workers = 4097 outside allowed range [1, 4096]"),
        # "_" only between digits, as in TOML's integers (1_000 is taken: a test below)
        (["--workers", "1__0"], "--workers must be an integer in allowed range [1, 4096]"),
        (["--seed", "4611686018427387903.5"], "--seed must be an integer in allowed range"),
        (["--seed", "-3"], "--seed = -3 outside allowed range"),
        (["--workers", "0"], "--workers = 0 outside allowed range [1, 4096]"),
        (["--scheduler", "nowhere"], "allowed 'local' or a scheduler address"),
        (["--set", "layer.0.g"], "expected KEY=VALUE"),
        # --photons where simulation.photons is not used (was silently ignored)
        (
            ["--set", "simulation.method='auto'", "--photons", "5000"],
            "--photons = 5000 has no effect here: method = 'auto' runs Monte Carlo until",
        ),
        (["--set", "layer.0.g=1.5"], "layer.0.g"),
        (["--set", "layer.7.g=0.5"], "layer.7"),
        (["--out", "results/x.txt"], "output.path"),
        (["--out", ""], "--out must be a file name ending in .h5, got ''"),
        (["--seed", str(2**62 + 1)], "--seed = 4611686018427387905 outside allowed range"),
    ],
)
def test_bad_arguments_exit_2(tmp_path, argv, fragment):
    cfg = _write(tmp_path, SMALL)
    p = _cli(str(cfg), "--dry-run", *argv)
    assert p.returncode == 2, p.stderr
    assert fragment in p.stderr
    assert "Traceback" not in p.stderr


def test_integer_options_take_float_notation_of_an_integer():
    """--photons 1e5 and --seed 7.0 as the config takes them (it reads photons = 1e4);
    --photons 1e5 used to be refused."""
    from sss.cli import build_parser

    args = build_parser().parse_args(["x.toml", "--photons", "1.5e3", "--seed", "7.0"])
    assert (args.photons, args.seed) == (1500, 7)
    assert isinstance(args.photons, int) and isinstance(args.seed, int)
    # exactly as written: 2**62 - 1 in float notation is not rounded to 2**62
    args = build_parser().parse_args(["x.toml", "--seed", "4611686018427387903.0"])
    assert args.seed == 2**62 - 1
    args = build_parser().parse_args(["x.toml", "--photons", "0" * 40 + "12"])
    assert args.photons == 12
    args = build_parser().parse_args(["x.toml", "--photons", "0" * 98 + "1.0", "--seed", "1_000"])
    assert (args.photons, args.seed) == (1, 1000)


def test_the_workers_bound_is_the_threads_bound():
    import sss.cli
    import sss.config

    assert sss.cli.MAX_WORKERS == sss.config.MAX_THREADS


def test_out_creates_missing_directories_and_keeps_odd_names(tmp_path):
    """--out into directories that do not exist yet creates them; a name with a quote and
    a backslash reaches the file system unchanged (it passes through the TOML override)."""
    cfg = _write(tmp_path, SMALL.replace("photons = 3000", "photons = 200"))
    out = tmp_path / "new" / "deeper" / 'we"ird\\name.h5'
    assert main([str(cfg), "--out", str(out), "--quiet"]) == 0
    assert out.is_file() and load(out).done.all()


@pytest.mark.parametrize(
    ("n_above", "n_coat", "n_base"), [(100.0, 0.01, 100.0), (0.01, 100.0, 0.01), (1.0, 100.0, 0.01)]
)
def test_indices_at_the_ends_of_their_range_give_finite_numbers(tmp_path, n_above, n_coat, n_base):
    """Index ratios up to 1e4 (the ends of the allowed [0.01, 100]) at normal, oblique and
    grazing incidence: every number in the file is finite and the ledger closes (a ratio
    past about 1e77 gave NaN at normal incidence; the range stops far inside)."""
    import h5py

    text = (
        SMALL.replace("photons = 3000", "photons = 500")
        .replace("theta_i = [0.0, 50.0]", "theta_i = [0.0, 50.0, 89.9]")
        .replace("n_above = 1.0", f"n_above = {n_above}")
        .replace("n = 1.5", f"n = {n_coat}")
        .replace("n = 1.4", f"n = {n_base}")
    )
    cfg = _write(tmp_path, text)
    out = tmp_path / "ends.h5"
    assert main([str(cfg), "--out", str(out), "--quiet"]) == 0
    bad = []

    def check(name, obj):
        if name in ("mu_a", "mu_s", "thickness"):  # NaN: the layers give optical_depth, albedo
            return
        if isinstance(obj, h5py.Dataset) and obj.dtype.kind == "f":
            if not np.all(np.isfinite(obj[()])):
                bad.append(name)

    with h5py.File(out, "r") as f:
        f.visititems(check)
        closure = f["ledger_closure"][()]
    assert bad == []
    np.testing.assert_allclose(closure, 0.0, atol=1e-12)


def test_out_directory_that_cannot_be_created_exits_2(tmp_path, monkeypatch, capsys):
    cfg = _write(tmp_path, SMALL)

    def refuse(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "mkdir", refuse)
    assert main([str(cfg), "--out", str(tmp_path / "locked" / "x.h5"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "output.path: cannot create the directory" in err and "Permission denied" in err
    assert "Traceback" not in err and not (tmp_path / "locked").exists()


def test_a_finished_file_of_an_older_walk_says_so(tmp_path):
    """Rerunning a finished command on a file that an older revision of the walk computed
    keeps the file byte for byte (nothing to compute), and the message says whose numbers
    it holds, with the way to recompute them."""
    import h5py

    from sss.kernel import KERNEL_REVISION

    cfg = _write(tmp_path, SMALL)
    out = tmp_path / "small.h5"
    assert _cli(str(cfg), "--out", str(out), "--quiet").returncode == 0
    with h5py.File(out, "r+") as f:
        f.attrs["kernel_revision"] = np.int64(KERNEL_REVISION - 1)
    before = out.read_bytes()
    p = _cli(str(cfg), "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert (
        f"nothing to compute: all 1 case(s) already done in {out} by revision "
        f"{KERNEL_REVISION - 1} of the photon walk (this sss runs revision {KERNEL_REVISION}) "
        "(--overwrite computes them again)"
    ) in p.stdout
    assert out.read_bytes() == before


def test_missing_config_exits_2(tmp_path):
    p = _cli(str(tmp_path / "nope.toml"))
    assert p.returncode == 2 and "cannot read" in p.stderr and "Traceback" not in p.stderr


def test_run_resume_conflict_and_overwrite(tmp_path):
    cfg = _write(tmp_path, SMALL)
    out = tmp_path / "small.h5"
    p = _cli(str(cfg), "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert out.exists() and out.with_suffix(".png").exists()
    assert "R_diffuse" in p.stdout
    first = out.read_bytes()
    # same command again: nothing to compute, the file is kept
    p = _cli(str(cfg), "--out", str(out))
    assert p.returncode == 0 and "2 of 2" not in p.stdout
    assert "nothing to compute: all 1 case(s) already done" in p.stdout
    assert "revision" not in p.stdout
    assert f"kept {out}" in p.stdout
    # a different config is refused, not mixed in; the message names what differs
    p = _cli(str(cfg), "--out", str(out), "--seed", "99")
    assert p.returncode == 2 and "--overwrite" in p.stderr and "Traceback" not in p.stderr
    assert "(simulation.seed: 5 in the file, 99 now)" in p.stderr
    assert out.read_bytes() == first
    p = _cli(str(cfg), "--out", str(out), "--seed", "99", "--overwrite", "--quiet")
    assert p.returncode == 0 and p.stdout == ""
    assert load(out).attrs["seed"] in (99, "99")


def test_sigkill_mid_sweep_then_resume_is_bit_identical(tmp_path):
    cfg = _write(tmp_path, SWEEP.replace("photons = 3000", "photons = 300000"))
    ref = tmp_path / "ref.h5"
    assert _cli(str(cfg), "--out", str(ref), "--quiet").returncode == 0
    out = tmp_path / "killed.h5"
    proc = subprocess.Popen(
        [sys.executable, str(RUN_SIM), str(cfg), "--out", str(out), "--quiet"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.monotonic() + 300
    journal = Path(str(out) + ".journal")
    while time.monotonic() < deadline and proc.poll() is None:
        # kill once some (not all) cases are durable
        if out.exists() or journal.exists():
            time.sleep(0.3)
            break
        time.sleep(0.02)
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    if out.exists():  # whatever is there must be a readable file
        partial = load(out)
        assert int(partial.done.sum()) < 12
    p = _cli(str(cfg), "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert "resuming" in p.stdout or not out.exists()
    _assert_same_numbers(out, ref)


def test_dask_local_cluster_equals_in_process(tmp_path):
    pytest.importorskip("dask.distributed")
    sweep = _write(tmp_path, SWEEP.replace('"layer.0.g" = [0.0, 0.5, 0.9]\n', ""))
    single = _write(tmp_path, SMALL.replace("photons = 3000", "photons = 600000"), "big.toml")
    # one angle of 3 groups on 2 workers: parts of 1 and 2 groups, the second folded by
    # the client when it arrives (sss.engine.fold_groups)
    one = SMALL.replace("photons = 3000", "photons = 600000").replace(
        "theta_i = [0.0, 50.0]", "theta_i = [30.0]"
    )
    for cfg in (sweep, single, _write(tmp_path, one, "one.toml")):
        a, b = tmp_path / f"{cfg.stem}_inproc.h5", tmp_path / f"{cfg.stem}_dask.h5"
        assert _cli(str(cfg), "--out", str(a), "--quiet").returncode == 0
        p = _cli(str(cfg), "--out", str(b), "--quiet", "--scheduler", "local", "--workers", "2")
        assert p.returncode == 0, p.stderr
        _assert_same_numbers(a, b)


def test_result_opens_in_xarray_with_named_dims(tmp_path):
    xr = pytest.importorskip("xarray")
    cfg = _write(tmp_path, SMALL)
    out = tmp_path / "x.h5"
    assert _cli(str(cfg), "--out", str(out), "--quiet").returncode == 0
    ds = xr.open_dataset(out, engine="h5netcdf")
    assert ds["brdf"].dims == ("case", "theta_i", "theta_o", "phi")
    assert ds["brdf"].attrs["units"] == "1/sr"
    assert "dL_o/(L_i cos theta_i dw_i)" in ds["brdf"].attrs["long_name"]
    assert ds["absorbed"].dims == ("case", "theta_i", "layer")
    np.testing.assert_array_equal(ds["theta_i"].values, [0.0, 50.0])
    assert "phi folded onto [0, 180]" in ds.attrs["phi_folding"]
    ds.close()


def test_runtime_failure_exits_1_without_traceback(tmp_path, monkeypatch, capsys):
    cfg = _write(tmp_path, SMALL)

    def boom(*args, **kwargs):
        raise RuntimeError("kernel exploded")

    monkeypatch.setattr("sss.engine.run_many", boom)
    monkeypatch.delenv("SSS_DEBUG", raising=False)
    out = tmp_path / "f.h5"
    assert main([str(cfg), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "kernel exploded" in err and "Traceback" not in err
    # it failed before any case was finished: it says so, and promises no file
    assert f"no case was finished, nothing was written to {out}" in err
    assert "kept in" not in err and not out.exists()


def test_next_event_tables_are_stored(tmp_path):
    cfg = _write(
        tmp_path, SMALL.replace("max_order = 3", 'max_order = 3\nestimator = "next-event"')
    )
    out = tmp_path / "nee.h5"
    assert _cli(str(cfg), "--out", str(out), "--quiet").returncode == 0
    from sss.config import load_config
    from sss.engine import simulate

    plan = load_config(cfg)
    sim = plan.simulation
    ref = simulate(plan.cases[0].stack, sim.theta_i, sim.photons, sim.seed, sim.theta_o_bins,
                   sim.phi_bins, sim.max_order, estimator="next-event")  # fmt: skip
    got = load(out).case(0)
    assert got.estimator == "next-event"
    for name in ("brdf_nee", "brdf_nee_stderr", "btdf_nee", "brdf_nee_order", "brdf"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)


def test_sweep_cases_equal_standalone_runs(tmp_path):
    """Cases batched into shared kernel waves, assembled together and given their
    analytic tables in one parallel call are bit-identical to running each case alone."""
    from sss import analytic, simulate
    from sss.config import load_config

    cfg = _write(tmp_path, SWEEP)
    out = tmp_path / "sweep.h5"
    assert main([str(cfg), "--out", str(out), "--quiet"]) == 0
    loaded = load(out)
    plan = load_config(cfg)
    sim = plan.simulation
    for case in plan.cases[::5]:
        ref = simulate(case.stack, sim.theta_i, sim.photons, sim.seed + case.index,
                       sim.theta_o_bins, sim.phi_bins, sim.max_order)  # fmt: skip
        got = loaded.case(case.index)
        for name in ("brdf", "brdf_stderr", "btdf", "brdf_order", "R_diffuse", "absorbed"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
        want = analytic.single_scatter_brdf_table(
            case.stack, sim.theta_i, ref.theta_o_edges, ref.phi_edges
        )
        np.testing.assert_array_equal(loaded.brdf_single_analytic[case.index], want)


def test_cold_first_run_says_it_compiles_and_a_warm_one_does_not(tmp_path):
    """With an empty numba cache of its own (NUMBA_CACHE_DIR) the first run announces the
    compilation; the next run, from that cache, does not."""
    import os

    cfg = _write(tmp_path, SMALL.replace("photons = 3000", "photons = 10"))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"))
    runs = []
    for k in range(2):
        p = subprocess.run(
            [sys.executable, str(RUN_SIM), str(cfg), "--out", str(tmp_path / f"r{k}.h5")],
            capture_output=True, text=True, timeout=900, cwd=ROOT, env=env,
        )  # fmt: skip
        assert p.returncode == 0, p.stderr
        runs.append(p.stderr)
    assert "compiling the numba kernel" in runs[0]
    assert "compiling" not in runs[1]


def test_sweep_summary_lists_the_first_cases_and_says_where_the_rest_are(
    tmp_path, monkeypatch, capsys
):
    import sss.cli

    monkeypatch.setattr(sss.cli, "SUMMARY_CASES", 5)
    cfg = _write(tmp_path, SWEEP.replace("photons = 3000", "photons = 300"))
    out = tmp_path / "sweep.h5"
    assert main([str(cfg), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    loaded = load(out)
    for i in range(5):
        r, rs = loaded.R_diffuse[i, 0], loaded.R_diffuse_stderr[i, 0]
        assert f"{i:5d}  {r:12.5f} +- {rs:8.5f}" in text
    assert f"{5:5d}  " not in text
    assert f"... and 7 more case(s): all of them are in {out}" in text
    assert "wrote" in text and "12 case(s)" in text


def test_plain_progress_lines_within_a_long_case(tmp_path, monkeypatch, capsys):
    """Not on a terminal, a long case logs its photons, rate and ETA every LOG_INTERVAL_S
    seconds (here: after every parallel batch), besides the line when it is done."""
    import sss.cli

    monkeypatch.setattr(sss.cli, "LOG_INTERVAL_S", 0.0)
    cfg = _write(tmp_path, SMALL.replace("photons = 3000", "photons = 700000"))
    assert main([str(cfg), "--out", str(tmp_path / "long.h5")]) == 0
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if " photons (" in line]
    assert lines, err
    assert all(" of 1.4e+06 photons (" in line and "ETA" in line for line in lines)
    assert "case 1/1 done" in err


def test_too_many_threads_and_unwritable_output_exit_2(tmp_path, monkeypatch, capsys):
    """Usage errors that only the machine reveals are found before anything runs: more
    threads than numba has (from the config or --set), and an output directory this user
    cannot write in (an attempt to make a file there fails)."""
    import numba

    cfg = _write(tmp_path, SMALL)
    limit = numba.config.NUMBA_NUM_THREADS
    out = tmp_path / "t.h5"
    assert main([str(cfg), "--out", str(out), "--set", f"simulation.threads={limit + 1}"]) == 2
    err = capsys.readouterr().err
    assert f"simulation.threads: {limit + 1} is out of range (allowed: [1, {limit}]" in err
    assert "[value from the command line]" in err and "Traceback" not in err
    assert not out.exists()

    real_open = os.open

    def refuse(path, *args, **kwargs):  # a file in tmp_path (named or not) is refused
        where = Path(os.fsdecode(path))
        if where == tmp_path or where.parent == tmp_path:
            raise PermissionError(13, "Permission denied")
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(os, "open", refuse)
    assert main([str(cfg), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"output.path: cannot write in the directory {str(tmp_path)!r}" in err
    assert "(Permission denied)" in err and "allowed: " in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == [cfg]


@pytest.mark.skipif(not hasattr(os, "O_TMPFILE"), reason="Linux O_TMPFILE")
def test_a_kill_while_the_output_directory_is_probed_leaves_no_file(tmp_path, monkeypatch):
    """The probe of the output directory (can a file be made there?) makes an unnamed
    file: a kill right after it was made, stood for by an exception out of the close of
    its descriptor, leaves nothing behind (a named probe stayed there for good, beside
    the finished results of every later run)."""
    try:
        os.close(os.open(tmp_path, os.O_TMPFILE | os.O_WRONLY, 0o600))
    except OSError:
        pytest.skip("no unnamed files on this file system")

    class Killed(BaseException):
        pass

    cfg = _write(tmp_path, SMALL)
    real_close = os.close

    def close(fd):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            target = ""
        real_close(fd)
        if target.startswith(str(tmp_path)):
            raise Killed

    monkeypatch.setattr(os, "close", close)
    with pytest.raises(Killed):
        main([str(cfg), "--out", str(tmp_path / "p.h5"), "--quiet"])
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == [cfg.name]


def test_tables_that_cannot_fit_in_memory_exit_2(tmp_path, monkeypatch, capsys):
    """The table layout's least memory need (sss.engine.memory_floor) above what this
    machine has is a usage error before anything runs; the machine's memory is read."""
    from sss import memory

    have = memory.available_bytes()
    assert have is None or have > 2**20
    cfg = _write(tmp_path, SMALL)
    monkeypatch.setattr(memory, "available_bytes", lambda: 2**20)  # 1 MiB
    out = tmp_path / "m.h5"
    assert main([str(cfg), "--out", str(out), "--set", "simulation.phi_bins=90"]) == 2
    err = capsys.readouterr().err
    assert "simulation.theta_o_bins: tables of 6 x 90 bins and 3 orders need at least" in err
    assert "this machine has 0.000977 GiB (allowed: theta_o_bins x phi_bins" in err
    assert "Traceback" not in err and not out.exists()


def test_seed_limit_of_the_option_is_the_configs():
    from sss.cli import SEED_MAX
    from sss.config import SCHEMA

    spec = next(k for k in SCHEMA if (k.section, k.name) == ("simulation", "seed"))
    assert spec.hi == SEED_MAX


def test_second_run_on_the_same_output_is_refused_while_the_first_runs(tmp_path, capsys):
    """One writer per file: a run whose output another run is writing exits 2 at once
    (the lock of the first), and the first run's file is not touched."""
    from sss.io import ResultWriter

    cfg = _write(tmp_path, SMALL)
    out = tmp_path / "busy.h5"
    holder = ResultWriter(out, "x = 1\n", 1)  # stands for a run in progress
    try:
        assert main([str(cfg), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert f"{out} is being written by another run" in err and "Traceback" not in err
        assert not out.exists()
    finally:
        holder.close()
    assert main([str(cfg), "--out", str(out), "--quiet", "--overwrite"]) == 0
    assert load(out).done.all() and not out.with_name(out.name + ".lock").exists()


def test_workers_reach_the_cheap_models_and_warnings_are_plain_lines(tmp_path, monkeypatch):
    """In-process --workers is the thread count of method = auto (and the forced cheap
    models) too; a warning of the run is printed as one 'warning: ...' line, without a
    source line."""
    import warnings

    import sss.auto

    seen = {}
    real = sss.auto.solve

    def spy(*args, **kwargs):
        seen["threads"] = kwargs.get("threads")
        warnings.warn("a test warning", stacklevel=2)
        return real(*args, **kwargs)

    monkeypatch.setattr(sss.auto, "solve", spy)
    monkeypatch.setattr(warnings, "formatwarning", warnings.formatwarning)  # restored after
    cfg = _write(
        tmp_path, SMALL.replace("[simulation]", '[simulation]\nmethod = "single-scattering"')
    )
    with pytest.warns(UserWarning, match="a test warning"):
        assert main([str(cfg), "--out", str(tmp_path / "m.h5"), "--quiet", "--workers", "1"]) == 0
    assert seen["threads"] == 1
    shown = warnings.formatwarning(UserWarning("a test warning"), UserWarning, "x.py", 7, "code")
    assert shown == "warning: a test warning\n"


def test_a_ctrl_c_that_a_callback_swallowed_still_stops_the_run(tmp_path, monkeypatch, capsys):
    """A KeyboardInterrupt raised inside a callback Python runs on its own (a weakref's)
    is printed and dropped: the run used to go on to the end. The SIGINT handler of a run
    also sets a flag, checked once the cases of each wave are stored: the run stops there,
    exit 1, with the finished cases kept (the 'interrupted' message)."""
    import signal

    from sss import cli
    from sss.io import ResultWriter, load

    cfg = tmp_path / "s.toml"
    cfg.write_text(SMALL + '\n[sweep]\n"layer.1.optical_depth" = [0.5, 1.0, 2.0, 4.0]\n')
    out = tmp_path / "s.h5"
    real = ResultWriter.commit_many
    pressed = []

    def commit_many(self, *args, **kwargs):
        real(self, *args, **kwargs)
        if not pressed:  # Ctrl-C after the first wave, lost in a callback
            pressed.append(True)
            handler = signal.getsignal(signal.SIGINT)
            assert handler is not signal.default_int_handler  # the run's own
            try:
                handler(signal.SIGINT, None)
            except KeyboardInterrupt:
                pass

    monkeypatch.setattr(ResultWriter, "commit_many", commit_many)
    monkeypatch.setattr("sss.executor.InProcessExecutor.WAVE_CHUNKS", 1)  # a wave a chunk
    rc = cli.main([str(cfg), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert err.strip().splitlines()[-1].startswith("interrupted: ")
    done = int(load(out).done.sum())
    assert 1 <= done < 4
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


def test_ctrl_c_during_a_run_of_cheap_models_keeps_the_finished_cases(
    tmp_path, monkeypatch, capsys
):
    """method = "single-scattering" runs case by case in this process: a Ctrl-C there (also
    one a callback swallowed) stops after the current case with the 'interrupted' message
    and exit 1 (it was a traceback), the finished cases kept."""
    import signal

    from sss import cli
    from sss.io import ResultWriter, load

    cfg = tmp_path / "s.toml"
    cfg.write_text(
        SMALL.replace("[simulation]\n", '[simulation]\nmethod = "single-scattering"\n')
        + '\n[sweep]\n"layer.1.optical_depth" = [0.5, 1.0, 2.0, 4.0]\n'
    )
    out = tmp_path / "s.h5"
    real = ResultWriter.commit

    def commit(self, *args, **kwargs):
        real(self, *args, **kwargs)
        try:  # Ctrl-C after the first case, lost in a callback
            signal.getsignal(signal.SIGINT)(signal.SIGINT, None)
        except KeyboardInterrupt:
            pass

    monkeypatch.setattr(ResultWriter, "commit", commit)
    rc = cli.main([str(cfg), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("interrupted: 1 of 4 case(s) saved")
    assert int(load(out).done.sum()) == 1


@pytest.mark.parametrize(
    ("address", "fragment"),
    [
        ("tcp://foo", "allowed 'local' or a scheduler address tcp://HOST:PORT"),  # no port
        ("tcp://a:b", "allowed 'local' or a scheduler address"),
        ("tcp://[::1", "allowed 'local' or a scheduler address"),
        ("tcp://:8786", "allowed 'local' or a scheduler address"),
        ("inproc://x", "allowed 'local' or a scheduler address"),  # only within a process
        ("ucx://127.0.0.1:8786", "allowed 'local' or a scheduler address"),
        ("tcp://127.0.0.1:99999", "port 99999 outside allowed range [1, 65535]"),
        ("tcp://127.0.0.1:0", "port 0 outside allowed range [1, 65535]"),
    ],
)
def test_malformed_scheduler_addresses_are_usage_errors(tmp_path, capsys, address, fragment):
    """An address that no scheduler can have is a usage error naming --scheduler (exit 2,
    also for --dry-run); it used to pass the parser and fail at connect time with exit 1,
    'run failed: ValueError: missing port number ...', or wait for the timeout."""
    cfg = _write(tmp_path, SMALL)
    assert main([str(cfg), "--dry-run", "--scheduler", address]) == 2
    err = capsys.readouterr().err
    assert f"--scheduler = {address!r}: " in err and fragment in err


def test_well_formed_scheduler_addresses_pass_the_parser(tmp_path, capsys):
    cfg = _write(tmp_path, SMALL)
    for address in ("tcp://10.0.0.5:8786", "tcp://[::1]:8786", "tls://node-3.cluster:1"):
        assert main([str(cfg), "--dry-run", "--scheduler", address]) == 0, address
    capsys.readouterr()


def test_a_tls_scheduler_without_certificates_is_a_usage_error(tmp_path, capsys):
    """tls:// with no TLS settings in the Dask config: exit 2 naming the config keys (it
    was exit 1, 'run failed: TypeError: TLS expects a `ssl_context` argument')."""
    pytest.importorskip("dask.distributed")
    import dask

    cfg = _write(tmp_path, SMALL)
    out = tmp_path / "t.h5"
    keys = {"distributed.comm.tls.ca-file": None, "distributed.comm.tls.client.cert": None}
    with dask.config.set(keys):
        rc = main([str(cfg), "--out", str(out), "--scheduler", "tls://127.0.0.1:1"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "--scheduler tls://127.0.0.1:1: a tls:// scheduler needs TLS certificates" in err
    assert "distributed.comm.tls.ca-file" in err and "Traceback" not in err
    assert not out.exists()


def test_ctrl_c_before_or_after_the_run_exits_1_with_a_message(tmp_path, monkeypatch, capsys):
    """Ctrl-C while the config loads, or while the figure is drawn after the run: exit 1
    and one 'interrupted' line (it was a KeyboardInterrupt traceback, exit 130)."""
    import sss.config
    import sss.plot

    def press(*args, **kwargs):
        raise KeyboardInterrupt

    cfg = _write(
        tmp_path, SMALL.replace("[simulation]\n", '[simulation]\nmethod = "single-scattering"\n')
    )
    out = tmp_path / "k.h5"
    with monkeypatch.context() as m:
        m.setattr(sss.config, "load_config", press)
        try:
            rc = main([str(cfg), "--out", str(out), "--quiet"])
        except KeyboardInterrupt:
            pytest.fail("Ctrl-C while loading the config escaped main()")
    err = capsys.readouterr().err
    assert rc == 1 and err.strip() == "interrupted", err
    assert not out.exists()
    monkeypatch.setattr(sss.plot, "plot_brdf", press)
    try:
        rc = main([str(cfg), "--out", str(out), "--quiet"])
    except KeyboardInterrupt:
        pytest.fail("Ctrl-C while drawing the figure escaped main()")
    err = capsys.readouterr().err
    assert rc == 1, err
    assert err.strip().startswith(f"interrupted (finished cases are kept in {out}"), err
    assert bool(load(out).done.all())


def test_an_interrupted_overwrite_run_says_to_resume_without_overwrite(
    tmp_path, monkeypatch, capsys
):
    """A run with --overwrite that is interrupted: rerunning 'the same command' (with
    --overwrite) would start again and drop the finished cases, so the message says to
    rerun it without --overwrite; that rerun resumes."""
    import signal

    from sss.io import ResultWriter

    cfg = _write(
        tmp_path,
        SMALL.replace("[simulation]\n", '[simulation]\nmethod = "single-scattering"\n')
        + '\n[sweep]\n"layer.1.optical_depth" = [0.5, 1.0, 2.0, 4.0]\n',
    )
    out = tmp_path / "o.h5"
    real = ResultWriter.commit

    def commit(self, *args, **kwargs):
        real(self, *args, **kwargs)
        try:  # Ctrl-C after the first case
            signal.getsignal(signal.SIGINT)(signal.SIGINT, None)
        except KeyboardInterrupt:
            pass

    with monkeypatch.context() as m:
        m.setattr(ResultWriter, "commit", commit)
        rc = main([str(cfg), "--out", str(out), "--quiet", "--overwrite"])
    err = capsys.readouterr().err
    assert rc == 1, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("interrupted: 1 of 4 case(s) saved")
    assert last.endswith("rerun the same command without --overwrite to resume"), last
    assert main([str(cfg), "--out", str(out)]) == 0
    assert "resuming" in capsys.readouterr().out


class _Thing:
    """Something a weakref can point to."""


def _ctrl_c(ref) -> None:  # noqa: ANN001 (a weakref callback)
    """A weakref callback during which SIGINT arrives."""
    os.kill(os.getpid(), signal.SIGINT)
    for _ in range(10_000):  # the handler runs in this frame
        pass


def _after_a_swallowed_ctrl_c(fn):  # noqa: ANN001, ANN202
    """``fn``, called after a Ctrl-C that a weakref callback swallows (Python drops the
    KeyboardInterrupt raised there)."""

    def wrapped(*args, **kwargs):
        thing = _Thing()
        ref = weakref.ref(thing, _ctrl_c)
        del thing  # the callback runs here
        assert ref() is None
        return fn(*args, **kwargs)

    return wrapped


def test_a_ctrl_c_that_a_weakref_callback_swallows_is_kept_and_not_printed(monkeypatch):
    """SIGINT while Python runs a weakref callback: the KeyboardInterrupt the handler
    raises there is dropped by Python and went to sys.unraisablehook, which printed it
    with a traceback among the run's last lines (a Dask test saw it once in six CI
    runs). The run's handler records the Ctrl-C (the run stops after its wave, as
    before) and no longer hands that KeyboardInterrupt to the hook; other unraisable
    exceptions still reach it."""
    from sss.cli import _check_interrupt, _interruptible

    seen = []
    monkeypatch.setattr(sys, "unraisablehook", lambda info: seen.append(info.exc_type))

    def fails(ref):
        raise ValueError("a callback's own error")

    with pytest.raises(KeyboardInterrupt):
        with _interruptible():
            a, b = _Thing(), _Thing()
            refs = [weakref.ref(a, _ctrl_c), weakref.ref(b, fails)]
            del a, b
            _check_interrupt()  # the run's check after a wave
    assert seen == [ValueError] and len(refs) == 2
    assert sys.unraisablehook is not None and signal.getsignal(signal.SIGINT) is (
        signal.default_int_handler
    )


def test_interruptible_restores_unraisablehook_when_ctrl_c_hits_the_restore(monkeypatch):
    """A Ctrl-C right after the default SIGINT handler is back (here: raised as the
    restoring ``signal.signal`` returns) skipped restoring ``sys.unraisablehook``: the
    run's hook stayed installed for the rest of the process."""
    from sss import cli

    real_signal = signal.signal

    def signal_then_ctrl_c(signum, handler):
        previous = real_signal(signum, handler)
        if handler is signal.default_int_handler:
            raise KeyboardInterrupt
        return previous

    before = sys.unraisablehook
    monkeypatch.setattr(signal, "signal", signal_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt), cli._interruptible():
        assert sys.unraisablehook is not before
    assert sys.unraisablehook is before
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_interruptible_restores_both_when_ctrl_c_hits_the_install(monkeypatch):
    """A Ctrl-C right after the run's SIGINT handler is installed (here: raised, through
    that handler, as the installing ``signal.signal`` returns): the handler and the hook
    were installed before the ``try`` that restores them, so both stayed for the rest of
    the process, and the next run's ``_interruptible`` installed nothing."""
    from sss import cli

    real_signal = signal.signal

    def signal_then_ctrl_c(signum, handler):
        previous = real_signal(signum, handler)
        if handler is not signal.default_int_handler:
            handler(signum, None)  # the Ctrl-C arrives: the new handler runs
        return previous

    before = sys.unraisablehook
    monkeypatch.setattr(signal, "signal", signal_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt), cli._interruptible():
        pytest.fail("the body runs after a Ctrl-C in the install")
    assert sys.unraisablehook is before
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_ctrl_c_swallowed_after_the_last_wave_exits_1(tmp_path, monkeypatch, capsys):
    """SIGINT while a weakref callback runs as the figure is drawn, after the last case
    was stored: Python drops the KeyboardInterrupt, and the run exited 0 as if nothing
    had been pressed. Now it exits 1 with the 'interrupted' line (the file is whole)."""
    import sss.plot

    monkeypatch.setattr(sss.plot, "plot_brdf", _after_a_swallowed_ctrl_c(sss.plot.plot_brdf))
    monkeypatch.setattr(sys, "unraisablehook", lambda info: None)
    out = tmp_path / "s.h5"
    rc = main([str(_write(tmp_path, SMALL)), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert err.strip().startswith(f"interrupted (finished cases are kept in {out}"), err
    assert bool(load(out).done.all())


def test_ctrl_c_at_any_point_of_a_run_exits_1_and_the_rerun_resumes(tmp_path, capsys):
    """A Ctrl-C at the k-th Python call of a sweep's run (the SIGINT handler of the
    moment called there, as Python calls it between bytecodes: parsing, loading, the
    cases, the tables, the commits, the closing of the file), for k spread over the whole
    run: exit 1 with 'interrupted' last and no other message, and the rerun of the same
    command ends the sweep with the numbers of an uninterrupted run. (Ctrl-C while the
    parser was built escaped main(); one while the tables compared stacks was reported as
    a failed run.)"""
    cfg = _write(tmp_path, SWEEP)
    ref = tmp_path / "ref.h5"
    assert main([str(cfg), "--out", str(ref), "--quiet"]) == 0
    capsys.readouterr()
    calls = [0, 0]  # calls so far, the call to interrupt (0: none)

    def trace(frame, event, arg):
        calls[0] += 1
        if calls[0] == calls[1]:  # what Python does on SIGINT: call the handler of now
            signal.getsignal(signal.SIGINT)(signal.SIGINT, frame)
        return None

    def run(out: Path, k: int) -> int:
        argv = [str(cfg), "--out", str(out), "--quiet"]
        calls[:] = [0, k]
        sys.settrace(trace)
        try:
            return main(argv)
        finally:
            sys.settrace(None)

    assert run(tmp_path / "count.h5", 0) == 0
    total = calls[0]
    assert total > 10_000
    capsys.readouterr()
    # from call 2: call 1 enters main() itself (run_sim.py catches that one)
    for i, k in enumerate(np.unique(np.geomspace(2, total - 1, 14).astype(int))):
        out = tmp_path / f"int{i}.h5"
        try:
            rc = run(out, int(k))
        except KeyboardInterrupt:
            pytest.fail(f"a Ctrl-C at call {k} of {total} escaped main()")
        err = capsys.readouterr().err
        if calls[0] < k:  # this run made fewer calls than the first (caches were warm)
            assert rc == 0 and not err, err
            continue
        lines = err.strip().splitlines()
        assert rc == 1 and len(lines) == 1 and lines[0].startswith("interrupted"), (k, err)
        assert main([str(cfg), "--out", str(out), "--quiet"]) == 0, capsys.readouterr().err
        _assert_same_numbers(out, ref)


def test_a_ctrl_c_swallowed_while_the_config_loads_stops_the_run(tmp_path, monkeypatch, capsys):
    """SIGINT while a weakref callback runs during the loading of the config: Python drops
    the KeyboardInterrupt, and the run used to start and end as if nothing had been
    pressed (the handler that records it was installed only for the run itself). Now the
    run does not start: exit 1, 'interrupted', nothing written."""
    import sss.config

    monkeypatch.setattr(
        sss.config, "load_config", _after_a_swallowed_ctrl_c(sss.config.load_config)
    )
    monkeypatch.setattr(sys, "unraisablehook", lambda info: None)
    out = tmp_path / "s.h5"
    rc = main([str(_write(tmp_path, SMALL)), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1 and err.strip() == "interrupted", err
    assert not out.exists()
