"""sss.mcml: MCML 1.2.2 input files, output totals, and running an executable (a stand-in
script here: MCML itself is not a dependency), and the benchmark's --mcml checks."""

from __future__ import annotations

import math
import os
import stat
import sys
import textwrap

import pytest

from sss import bench
from sss.mcml import SEMI_INFINITE_CM, mci_text, read_mco_totals, run_mcml
from sss.stack import Layer, Stack


def _data_lines(text: str) -> list[list[str]]:
    """The fields of the non-comment lines, as MCML's reader sees them."""
    out = []
    for line in text.splitlines():
        body = line.split("#", 1)[0].split()
        if body:
            out.append(body)
    return out


def test_mci_text_physical_layers():
    stack = Stack(
        [
            Layer(thickness=0.02, mu_a=10.0, mu_s=90.0, g=0.75, n=1.5),
            Layer(thickness=0.5, mu_a=0.1, mu_s=20.0, g=0.9, n=1.3),
        ],
        n_above=1.0,
        n_below=1.2,
    )
    rows = _data_lines(mci_text(stack, 12345, "out.mco"))
    assert rows[0] == ["1.0"] and rows[1] == ["1"]  # file version, runs
    assert rows[2] == ["out.mco", "A"]
    assert rows[3] == ["12345"]
    assert len(rows[4]) == 2 and len(rows[5]) == 3  # dz dr; nz nr na
    assert rows[6] == ["2"]
    assert float(rows[7][0]) == 1.0  # n above
    assert [float(v) for v in rows[8]] == [1.5, 10.0, 90.0, 0.75, 0.02]
    assert [float(v) for v in rows[9]] == [1.3, 0.1, 20.0, 0.9, 0.5]
    assert float(rows[10][0]) == 1.2  # n below
    assert len(rows) == 11


def test_mci_text_optical_depth_and_semi_infinite():
    stack = Stack([Layer(optical_depth=2.0, albedo=0.9, g=0.5, n=1.4),
                   Layer(optical_depth=math.inf, albedo=0.99, g=0.0, n=1.33)])  # fmt: skip
    rows = _data_lines(mci_text(stack, 10, "x.mco"))
    n, mu_a, mu_s, g, d = (float(v) for v in rows[8])
    assert (n, g, d) == (1.4, 0.5, 2.0)
    assert mu_a + mu_s == pytest.approx(1.0) and mu_s == 0.9  # mu_t = 1 per cm
    last = [float(v) for v in rows[9]]
    assert last[4] == SEMI_INFINITE_CM
    assert float(rows[10][0]) == 1.33  # below a semi-infinite layer: its own index


@pytest.mark.parametrize(
    ("photons", "name", "key"), [(0, "a.mco", "photons"), (5, "a b.mco", "output_name")]
)
def test_mci_text_rejects(photons, name, key):
    with pytest.raises(ValueError, match=key):
        mci_text(Stack([Layer(optical_depth=1.0, albedo=0.5)]), photons, name)


RAT = """\
InParm \t\t\t# Input parameters. cm is used.
RAT #Reflectance, absorption, transmission.
0.04           \t#Specular reflectance [-]
0.0870255      \t#Diffuse reflectance [-]
0.378          \t#Absorbed fraction [-]
0.494          \t#Transmittance [-]

A_l #Absorption as a function of layer. [-]
"""


def test_read_mco_totals(tmp_path):
    p = tmp_path / "r.mco"
    p.write_text(RAT)
    assert read_mco_totals(p) == {
        "R_specular": 0.04,
        "R_diffuse": 0.0870255,
        "absorbed": 0.378,
        "T_total": 0.494,
    }
    p.write_text(RAT.split("0.378")[0])
    with pytest.raises(ValueError, match="RAT"):
        read_mco_totals(p)


def _script(path, body: str):
    path.write_text(f"#!{sys.executable}\n" + textwrap.dedent(body))
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


FAKE = """\
import sys
rows = [l.split("#", 1)[0].split() for l in open(sys.argv[1])]
rows = [r for r in rows if r]
out, photons = rows[2][0], int(rows[3][0])
x = sum(i * i % 7 for i in range(200000))  # some CPU time
with open(out, "w") as f:
    f.write("RAT #\\n0.04 #\\n%r #\\n0.5 #\\n0.3 #\\n" % (photons * 1e-9))
"""


def test_run_mcml_with_a_stand_in(tmp_path):
    exe = _script(tmp_path / "mcml", FAKE)
    stack = Stack([Layer(thickness=0.02, mu_a=10.0, mu_s=90.0, g=0.75, n=1.5)])
    run = run_mcml(exe, stack, 4321, tmp_path)
    assert run.photons == 4321
    assert run.totals["R_diffuse"] == pytest.approx(4321e-9)  # it read the photon count
    assert run.totals["T_total"] == 0.3
    assert run.cpu_seconds > 0.0  # CPU time of the child process


def test_run_mcml_failure_is_reported(tmp_path):
    exe = _script(tmp_path / "bad", "import sys\nsys.stderr.write('cannot open')\nsys.exit(3)\n")
    stack = Stack([Layer(optical_depth=1.0, albedo=0.5)])
    with pytest.raises(RuntimeError, match="exit status 3: cannot open"):
        run_mcml(exe, stack, 100, tmp_path)
    quiet = _script(tmp_path / "quiet", "pass\n")  # exits 0 without an output file
    with pytest.raises(RuntimeError, match="no output file"):
        run_mcml(quiet, stack, 100, tmp_path)


def test_bench_mcml_argument_checked(tmp_path, capsys):
    not_exe = tmp_path / "mcml"
    not_exe.write_text("")
    os.chmod(not_exe, 0o644)
    for path in (not_exe, tmp_path / "missing"):
        with pytest.raises(SystemExit) as exc:
            bench.main(["--mcml", str(path), "--out", str(tmp_path / "b.json")])
        assert exc.value.code == 2
        assert "--mcml" in capsys.readouterr().err


def test_bench_mcml_summary_z():
    mine = {"R_diffuse": 0.10, "R_diffuse_stderr": 0.001, "T_total": 0.6,
            "T_total_stderr": 0.002, "photons": 1000}  # fmt: skip
    ref = {"R_specular": 0.0, "R_diffuse": 0.103, "absorbed": 0.3, "T_total": 0.6}
    m = bench._mcml_summary(2.0, 3000, 3.0, mine, ref)
    assert m["photons_per_s"] == 1500.0 and m["interactions_per_s"] == 4500.0
    # MCML's standard error: sss's scaled from 1000 to 3000 photons
    se = math.hypot(0.001, 0.001 * math.sqrt(1000 / 3000))
    assert m["z"]["R_diffuse"] == pytest.approx(0.003 / se)
    assert m["z"]["T_total"] == 0.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--min-seconds", "inf"], r"--min-seconds = inf outside allowed range \[0, inf\)"),
        (["--photons", str(2**44 + 1)], r"--photons = 17592186044417 outside allowed range"),
        (["--out", "{tmp}"], r"--out = .*: is a directory"),
        (["--out", "{tmp}/file/b.json"], r"--out = .*: cannot create its directory"),
    ],
)
def test_bench_arguments_checked_before_measuring(tmp_path, capsys, args, message):
    """Exit 2 with one line before anything is timed: --min-seconds inf repeated forever,
    2**44 + 1 photons failed in the engine, and an --out that cannot be written failed
    only after the whole benchmark."""
    import re

    from sss import bench_batch

    (tmp_path / "file").write_text("")
    args = [a.format(tmp=tmp_path) for a in args]
    mains = [bench.main]
    if args[0] != "--min-seconds":
        mains.append(bench_batch.main)
    for main in mains:
        with pytest.raises(SystemExit) as exc:
            main(args)
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert re.search(message, err), err


@pytest.mark.parametrize("cases", ["15", "5", "10"])
def test_bench_batch_cases_must_fill_its_grid(cases, capsys):
    """The sweep is albedos x 10 g values: --cases 15 ran 10 cases, silently. The
    per-case cost is the difference with a sweep of a tenth (at least 10 cases): --cases
    10 measured for minutes, then stopped on a ZeroDivisionError traceback."""
    from sss import bench_batch

    with pytest.raises(SystemExit) as exc:
        bench_batch.main(["--cases", cases])
    assert exc.value.code == 2
    assert "multiple of 10" in capsys.readouterr().err


def test_bench_names_the_cpu(tmp_path, monkeypatch):
    """The benchmark files name the CPU they were measured on (the ratios of one CPU do
    not carry over to another): /proc/cpuinfo's model name where there is one, the
    platform's processor name otherwise."""
    import builtins
    import platform

    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: X\nmodel name\t: Some CPU 9000\n")
    real_open = builtins.open

    def fake_open(path, *args, **kwargs):
        return real_open(info if path == "/proc/cpuinfo" else path, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", fake_open)
    assert bench.cpu_model() == "Some CPU 9000"
    info.write_text("processor\t: 0\n")  # no model name: the platform's name
    assert bench.cpu_model() == (platform.processor() or platform.machine())
    info.unlink()
    assert bench.cpu_model() == (platform.processor() or platform.machine())
