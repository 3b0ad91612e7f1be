"""Tests of sss.io: layout, bit-exact round trip, resume after a kill, conflicts."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest

import sss
from sss.fresnel import critical_angle, reflectance
from sss.io import FORMAT_VERSION, PHI_FOLDING, ResultFileConflict, ResultWriter, load
from sss.result import Result
from sss.stack import Layer, Stack

CONFIG = "seed = 7\n[[layers]]\nmu_a = 0.1\nmu_s = 10.0\n"
THETA_I = np.array([0.0, 30.0, 60.0])
THETA_O_EDGES = np.linspace(0.0, 90.0, 5)
PHI_EDGES = np.linspace(0.0, 180.0, 4)
K = 3

RESULT_ARRAYS = (
    "theta_i",
    "theta_o_edges",
    "phi_edges",
    "brdf",
    "brdf_stderr",
    "brdf_order",
    "brdf_single_direct",
    "brdf_single_direct_stderr",
    "btdf",
    "btdf_stderr",
    "btdf_order",
    "btdf_single_direct",
    "btdf_single_direct_stderr",
    "R_specular",
    "R_direct",
    "R_direct_stderr",
    "R_diffuse",
    "R_diffuse_stderr",
    "T_direct",
    "T_direct_stderr",
    "T_diffuse",
    "T_diffuse_stderr",
    "absorbed",
    "absorbed_stderr",
    "interactions",
)


def make_case(i: int):
    """A synthetic Result (2 layers: physical over optical) and its extras for case i."""
    rng = np.random.default_rng(1000 + i)
    t, o, p = THETA_I.size, THETA_O_EDGES.size - 1, PHI_EDGES.size - 1
    stack = Stack(
        [
            Layer(thickness=0.1 + i, mu_a=0.5, mu_s=20.0 + i, g=0.8, n=1.4, name="epidermis"),
            Layer(optical_depth=np.inf, albedo=0.9, g=0.0, n=1.33, name="dermis"),
        ],
        n_above=1.0,
        n_below=1.5,
    )

    def r(*shape):
        return rng.random(shape)

    result = Result(
        stack=stack,
        theta_i=THETA_I.copy(),
        theta_o_edges=THETA_O_EDGES.copy(),
        phi_edges=PHI_EDGES.copy(),
        brdf=r(t, o, p),
        brdf_stderr=r(t, o, p),
        brdf_order=r(K, t, o, p),
        brdf_single_direct=r(t, o, p),
        brdf_single_direct_stderr=r(t, o, p),
        btdf=np.zeros((t, o, p)),
        btdf_stderr=np.zeros((t, o, p)),
        btdf_order=np.zeros((K, t, o, p)),
        btdf_single_direct=np.zeros((t, o, p)),
        btdf_single_direct_stderr=np.zeros((t, o, p)),
        R_specular=r(t),
        R_direct=r(t),
        R_direct_stderr=r(t),
        R_diffuse=r(t),
        R_diffuse_stderr=r(t),
        T_direct=r(t),
        T_direct_stderr=r(t),
        T_diffuse=r(t),
        T_diffuse_stderr=r(t),
        absorbed=r(t, 2),
        absorbed_stderr=r(t, 2),
        ledger={
            "roulette_gain": r(t),
            "roulette_loss": r(t),
            "truncated": r(t),
            "closure": r(t) * 1e-16,
        },
        photons=10_000,
        interactions=rng.integers(0, 2**40, size=t),
        seed=2**63 + 5,
        wall_time=float(rng.random()),
        rng="philox",
        chunk_size=1024,
        max_interactions=100_000,
        info={"note": f"case {i}", "auto": True},
    )
    extras = {
        "params": {"layers.0.mu_s": 20.0 + i, "layers.0.thickness": 0.1 + i, "label": f"c{i}"},
        "channel": "RGB"[i % 3],
        "single_analytic_brdf": r(t, o, p),
        "single_analytic_btdf": np.zeros((t, o, p)),
    }
    return result, extras


def commit_case(w: ResultWriter, i: int) -> None:
    result, extras = make_case(i)
    w.commit(i, result, **extras)


def write_all(path: Path, n: int, **kw) -> None:
    with ResultWriter(path, CONFIG, n, **kw) as w:
        for i in range(n):
            if i not in w.done_cases():
                commit_case(w, i)


def assert_same_result(a: Result, b: Result) -> None:
    for name in RESULT_ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and x.dtype == y.dtype, name
        assert np.array_equal(x, y, equal_nan=True), name
    assert a.ledger.keys() == b.ledger.keys()
    for key in a.ledger:
        assert np.array_equal(a.ledger[key], b.ledger[key]), key
    assert a.stack == b.stack
    for name in ("photons", "seed", "wall_time", "rng", "chunk_size", "max_interactions"):
        assert getattr(a, name) == getattr(b, name), name
    assert a.method == b.method and a.info == b.info


def assert_same_variables(p1: Path, p2: Path) -> None:
    a, b = load(p1), load(p2)
    assert a.variables.keys() == b.variables.keys()
    for name, x in a.variables.items():
        y = b.variables[name]
        assert x.dtype == y.dtype, name
        if x.dtype.kind == "f":
            assert np.array_equal(x, y, equal_nan=True), name
        else:
            assert np.array_equal(x, y), name


def test01_round_trip_bit_exact(tmp_path):
    path = tmp_path / "r.h5"
    write_all(path, 3)
    res = load(path)
    assert res.cases == 3 and res.done.all()
    assert not (tmp_path / "r.h5.journal").exists()
    for i in range(3):
        result, extras = make_case(i)
        assert_same_result(result, res.case(i))
        assert res.params(i) == extras["params"]
        assert res.channel[i] == extras["channel"]
        assert np.array_equal(res.brdf_single_analytic[i], extras["single_analytic_brdf"])
        d = res.case_dict(i)
        assert np.array_equal(d["brdf"], result.brdf) and d["params"] == extras["params"]
    # layer given optically: NaN thickness and coefficients
    assert np.isnan(res.thickness[:, 1]).all() and np.isnan(res.mu_a[:, 1]).all()
    assert res.thickness[1, 0] == 1.1
    # swept parameters: a variable per path
    assert np.array_equal(res.layers__0__mu_s, [20.0, 21.0, 22.0])
    assert res.var_attrs["layers__0__mu_s"]["path"] == "layers.0.mu_s"
    assert res.var_attrs["layers__0__thickness"]["units"] == "mm"
    assert list(res.label) == ["c0", "c1", "c2"]


def test02_boundary_terms(tmp_path):
    path = tmp_path / "r.h5"
    write_all(path, 1)
    res = load(path)
    cos_i = np.cos(np.radians(THETA_I))
    assert np.array_equal(res.fresnel_R_top_theta_i[0], reflectance(cos_i, 1.0, 1.4))
    np.testing.assert_allclose(res.fresnel_T_top_theta_i[0], 1.0 - reflectance(cos_i, 1.0, 1.4))
    centres = 0.5 * (THETA_O_EDGES[1:] + THETA_O_EDGES[:-1])
    np.testing.assert_allclose(res.theta_o, centres)
    assert np.array_equal(
        res.fresnel_R_top_theta_o[0], reflectance(np.cos(np.radians(centres)), 1.0, 1.4)
    )
    expect = [critical_angle(1.4, 1.0), critical_angle(1.4, 1.33), critical_angle(1.5, 1.33)]
    assert np.array_equal(res.critical_angle[0], expect)
    matched = make_case(0)[0]
    matched.stack = Stack([Layer(optical_depth=1.0, albedo=0.5, n=1.0)] * 2)
    with ResultWriter(tmp_path / "m.h5", CONFIG, 1) as w:
        w.commit(0, matched)
    assert load(tmp_path / "m.h5").critical_angle[0].tolist() == [90.0, 90.0, 90.0]


def test03_xarray_layout_and_attributes(tmp_path):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    path = tmp_path / "r.h5"
    with ResultWriter(path, CONFIG, 4, length_unit="cm") as w:
        commit_case(w, 0)
        commit_case(w, 2)
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        assert ds["brdf"].dims == ("case", "theta_i", "theta_o", "phi")
        assert ds["brdf_order"].dims == ("case", "order", "theta_i", "theta_o", "phi")
        assert ds["absorbed"].dims == ("case", "theta_i", "layer")
        assert ds["critical_angle"].dims == ("case", "interface")
        assert ds["mu_s"].dims == ("case", "layer") and ds["wall_time"].dims == ("case",)
        assert ds["theta_o_bounds"].dims == ("theta_o", "nv")
        assert ds["theta_o"].attrs["bounds"] == "theta_o_bounds"
        assert ds["phi"].attrs["bounds"] == "phi_bounds"
        assert ds["brdf"].attrs["units"] == "1/sr"
        assert "specular excluded, bin average" in ds["brdf"].attrs["long_name"]
        assert ds["theta_i"].attrs["units"] == "deg"
        assert ds["thickness"].attrs["units"] == "cm"
        assert ds["mu_a"].attrs["units"] == "1/cm"
        assert ds["wall_time"].attrs["units"] == "s"
        assert ds["interactions"].attrs["units"] == "count"
        assert "optically" in ds["thickness"].attrs["long_name"]
        for name, var in ds.variables.items():
            assert "units" in var.attrs and "long_name" in var.attrs, name
        assert list(ds["case"].values) == [0, 1, 2, 3]
        assert list(ds["order"].values) == [1, 2, 3]
        assert list(ds["case_done"].values) == [1, 0, 1, 0]
        assert np.isnan(ds["brdf"].values[1]).all() and np.isnan(ds["R_diffuse"].values[3]).all()
        assert str(ds["channel"].values[0]) == "R" and str(ds["channel"].values[1]) == ""
        a = ds.attrs
    for key in (
        "sss_version",
        "seed",
        "rng",
        "chunk_size",
        "max_interactions",
        "photons",
        "python_version",
        "numpy_version",
        "numba_version",
        "scipy_version",
        "h5py_version",
        "host",
        "created",
        "total_wall_time",
        "method",
        "n_cases",
        "length_unit",
    ):
        assert key in a, key
    assert a["format_version"] == FORMAT_VERSION and a["config_toml"] == CONFIG
    assert a["phi_folding"] == PHI_FOLDING and a["n_cases"] == 4 and a["length_unit"] == "cm"
    assert int(a["seed"]) == 2**63 + 5 and a["rng"] == "philox" and a["photons"] == 10_000
    walls = [make_case(i)[0].wall_time for i in (0, 2)]
    assert a["total_wall_time"] == pytest.approx(sum(walls))
    ds2 = load(path).to_xarray()
    assert ds2["brdf"].dims == ("case", "theta_i", "theta_o", "phi")


def test04_single_case_file(tmp_path):
    path = tmp_path / "one.h5"
    with ResultWriter(path, CONFIG, 1) as w:
        assert w.done_cases() == set()
        commit_case(w, 0)
        assert path.exists()  # the first commit writes a main file at once
    res = load(path)
    assert res.brdf.shape == (1, 3, 4, 3)
    assert_same_result(make_case(0)[0], res.case(0))


def test_a_file_with_indices_outside_todays_range_is_read(tmp_path):
    """Indices that a file written before the range [0.01, 100] may hold (n = 150, an
    ambient 0.005) are read back as they are (the range applies to new input only)."""
    import h5py

    path = tmp_path / "old.h5"
    write_all(path, 1)
    with h5py.File(path, "r+") as f:
        f["n"][0, 0] = 150.0
        f["n_above"][0] = 0.005
    stack = load(path).stack(0)
    assert (stack.layers[0].n, stack.n_above) == (150.0, 0.005)
    assert load(path).case(0).stack == stack
    with pytest.raises(ValueError, match=r"n = 150\.0 outside allowed range \[0\.01, 100\]"):
        Layer(optical_depth=1.0, albedo=0.5, n=150.0)
    # such a stack is not simulated (where the range keeps the factors finite), nor does
    # its stored layer pass into a new stack unchecked
    with pytest.raises(ValueError, match=r"n_above = 0\.005 outside .* for a simulation"):
        sss.simulate(stack, [0.0], 4096, seed=1)
    with pytest.raises(ValueError, match=r"layer 0: n = 150\.0 outside allowed range"):
        Stack(list(stack.layers))


def _assert_resumes_with(path: Path, expected: set[int], n: int = 4) -> None:
    w = ResultWriter(path, CONFIG, n)
    assert w.done_cases() == expected
    for i in range(n):
        if i not in w.done_cases():
            commit_case(w, i)
    w.close()
    for left in (".journal", ".tmp", ".stage"):
        assert not Path(f"{path}{left}").exists(), left
    ref = path.with_name(f"ref{n}.h5")
    if not ref.exists():
        write_all(ref, n)
    assert_same_variables(path, ref)


def _kill(w: ResultWriter) -> None:
    """Drop a writer as a kill would: no close(), no final rebuild (only the journal and
    the staging file closed; the staging file is left behind, as a kill leaves it; the
    lock released by the operating system, its file left behind)."""
    w._close_journal()
    if w._lock_fd is not None:
        os.close(w._lock_fd)
        w._lock_fd = None
        assert w.lock_path.exists()
    if w._stage is not None:
        w._stage.close()
        w._stage = None
        assert w.stage_path.exists()
    del w


@pytest.mark.parametrize(
    "damage", ["none", "main_deleted", "stray_tmp", "stray_stage", "stale_main"]
)
def test05_resume_after_kill(tmp_path, damage):
    path = tmp_path / "r.h5"
    w = ResultWriter(path, CONFIG, 4, commit_interval_s=3600.0)
    commit_case(w, 0)  # the first commit writes the main file
    commit_case(w, 1)  # only in the journal (interval not elapsed)
    _kill(w)
    assert load(path, journal=False).done.tolist() == [True, False, False, False]
    assert load(path).done.tolist() == [True, True, False, False]  # journal cases added
    if damage == "main_deleted":
        path.unlink()
        assert load(path).done.tolist() == [True, True, False, False]  # journal alone
    elif damage == "stray_tmp":
        Path(f"{path}.tmp").write_bytes(b"half-written garbage")
    elif damage == "stray_stage":
        Path(f"{path}.stage").write_bytes(b"half-written garbage")
    elif damage == "stale_main":
        pass  # main has case 0, journal has 0 and 1
    _assert_resumes_with(path, {0, 1})


def _journal_records(journal: Path) -> list[tuple[int, int, int]]:
    """(case, start, end) of each record of a journal."""
    import struct

    data = journal.read_bytes()
    out, pos = [], 0
    while pos + 32 <= len(data):
        _magic, _v, case, length, _crc, _hcrc = struct.unpack_from("<4sIqQII", data, pos)
        out.append((case, pos, pos + 32 + length))
        pos += 32 + length
    return out


@pytest.mark.parametrize(
    "tail", ["truncated_record", "garbage", "bad_checksum", "zeros", "head_only"]
)
def test06_torn_journal_tail_is_ignored_and_truncated(tmp_path, tail):
    path, journal = _killed_run(tmp_path, 6, 3)
    records = _journal_records(journal)
    assert [r[0] for r in records] == [-1, 0, 1, 2]
    good = journal.read_bytes()
    case, start, end = records[-1]
    record = good[start:end]
    if tail == "truncated_record":  # killed mid-write: a prefix of the next record
        extra = record[: len(record) // 2]
    elif tail == "garbage":
        extra = np.random.default_rng(5).bytes(1000)
    elif tail == "bad_checksum":  # complete record, one payload byte flipped
        extra = bytearray(record)
        extra[len(extra) // 2] ^= 0xFF
        extra = bytes(extra)
    elif tail == "zeros":  # e.g. a file extended without its data (power loss)
        extra = bytes(5000)
    else:
        extra = record[:32]
    journal.write_bytes(good + extra)
    with pytest.warns(UserWarning, match="ignoring .* bytes after the last intact record"):
        w = ResultWriter(path, CONFIG, 6, commit_interval_s=3600.0)
    assert w.done_cases() == {0, 1, 2}
    assert load(path).done.tolist() == [True] * 3 + [False] * 3
    commit_case(w, 3)  # truncates the torn tail, then appends
    assert journal.read_bytes()[: len(good)] == good
    assert [r[0] for r in _journal_records(journal)] == [-1, 0, 1, 2, 3]
    _kill(w)
    _assert_resumes_with(path, {0, 1, 2, 3}, n=6)


def test07_conflicts_and_overwrite(tmp_path):
    path = tmp_path / "r.h5"
    with ResultWriter(path, CONFIG, 4) as w:
        commit_case(w, 0)
    with pytest.raises(ResultFileConflict, match=r"different config \(config_toml differs "
                       r"\(only in its text\)\).*--overwrite"):  # fmt: skip
        ResultWriter(path, CONFIG + "# changed\n", 4)
    with pytest.raises(ResultFileConflict):
        ResultWriter(path, CONFIG, 5)
    other = tmp_path / "other.h5"
    other.write_text("not hdf5")
    with pytest.raises(ResultFileConflict, match="not an sss results file"):
        ResultWriter(other, CONFIG, 4)
    plain = tmp_path / "plain.h5"
    with h5py.File(plain, "w") as f:
        f["x"] = 1
    with pytest.raises(ValueError, match="not an sss results file"):
        ResultWriter(plain, CONFIG, 4)
    # overwrite: the old file stays until the first commit, then is replaced
    new_config = CONFIG + "# v2\n"
    w = ResultWriter(path, new_config, 2, overwrite=True)
    assert w.done_cases() == set()
    assert load(path).attrs["config_toml"] == CONFIG
    commit_case(w, 1)
    res = load(path)
    assert res.attrs["config_toml"] == new_config and res.done.tolist() == [False, True]
    w.close()
    w = ResultWriter(path, new_config, 2)
    assert w.done_cases() == {1}
    w.close()
    # overwrite also replaces a foreign file
    with ResultWriter(other, CONFIG, 1, overwrite=True) as w:
        commit_case(w, 0)
    assert load(other).done.all()


def _killed_run(tmp_path: Path, n: int, committed: int) -> tuple[Path, Path]:
    """A run of ``n`` cases killed after committing cases ``0 .. committed - 1``
    (no snapshot after the first): its file and its journal."""
    path = tmp_path / "r.h5"
    w = ResultWriter(path, CONFIG, n, commit_interval_s=3600.0)
    for i in range(committed):
        commit_case(w, i)
    _kill(w)
    return path, Path(f"{path}.journal")


def _journal_only(tmp_path: Path, n: int) -> tuple[Path, Path]:
    """A killed run of ``n`` cases whose cases 0 and 1 are only in the journal."""
    path, journal = _killed_run(tmp_path, n, 2)
    path.unlink()  # only the journal is left: it carries the config
    return path, journal


def test08_journal_conflicts(tmp_path):
    path, journal = _journal_only(tmp_path, 4)
    for config, n in ((CONFIG + "# changed\n", 4), (CONFIG, 5)):
        with pytest.raises(ResultFileConflict, match="journal .*different config"):
            ResultWriter(path, config, n)
    with pytest.raises(ResultFileConflict, match="journal .*different config"):
        ResultWriter(path, CONFIG, 4, length_unit="cm")
    assert journal.exists()  # a refused resume changes nothing
    # a journal of another run (another config, or the same config and another run)
    # next to a complete main file is ignored: the main file is authoritative
    other = tmp_path / "o.h5"
    write_all(other, 2)
    for config in (CONFIG + "# other\n", CONFIG):
        x = tmp_path / "x.h5"
        w = ResultWriter(x, config, 2, commit_interval_s=3600.0, overwrite=True)
        commit_case(w, 1)
        _kill(w)
        Path(f"{other}.journal").write_bytes(Path(f"{x}.journal").read_bytes())
        w = ResultWriter(other, CONFIG, 2)
        assert w.done_cases() == {0, 1}
        assert load(other).done.all()
        w.close()
        assert not Path(f"{other}.journal").exists()
    # a journal directory of the older layout is refused, and removed by overwrite
    old = tmp_path / "old.h5"
    Path(f"{old}.journal").mkdir()
    with pytest.raises(ResultFileConflict, match="older sss"):
        ResultWriter(old, CONFIG, 1)
    with ResultWriter(old, CONFIG, 1, overwrite=True) as w:
        commit_case(w, 0)
    assert load(old).done.all() and not Path(f"{old}.journal").exists()


def test09_mismatched_case_rejected(tmp_path):
    path = tmp_path / "r.h5"
    w = ResultWriter(path, CONFIG, 3)
    commit_case(w, 0)
    result, extras = make_case(1)
    result.theta_i = np.array([0.0, 30.0, 61.0])
    with pytest.raises(ValueError, match="theta_i differs"):
        w.commit(1, result, **extras)
    with pytest.raises(ValueError, match="already stored"):
        commit_case(w, 0)
    with pytest.raises(ValueError, match="outside"):
        commit_case(w, 3)
    w.close()
    assert load(path).done.tolist() == [True, False, False]


def _varied_case(i: int):
    """Cases whose ledger terms and swept parameters differ from case to case."""
    result, extras = make_case(i)
    if i % 3 == 1:
        result.ledger["extra_term"] = np.full(THETA_I.size, 0.25 * i)
    if i % 4 == 2:
        del result.ledger["truncated"]
    params = {"layers.0.mu_s": 20.0 + i}
    if i % 2:
        params["label"] = f"c{i}"  # a string parameter some cases lack
    if i % 5 == 3:
        params["weights"] = [1, i]  # JSON-valued
    extras["params"] = params
    return result, extras


def _write_varied(path: Path, n: int, **kw) -> None:
    """A file of the ``n`` cases of :func:`_varied_case`, committed one by one in order
    (the reference of the tests that commit them otherwise)."""
    with ResultWriter(path, CONFIG, n, **kw) as w:
        for i in range(n):
            result, extras = _varied_case(i)
            w.commit(i, result, **extras)


@pytest.mark.parametrize("mode", ["each", "once", "small_runs", "compressed", "journal"])
def test10_rebuild_schedules_give_the_same_file(tmp_path, monkeypatch, mode):
    import sss.io

    n, order = 12, [3, 0, 1, 2, 7, 11, 5, 4, 6, 10, 9, 8]  # out of order, with gaps
    ref = tmp_path / "ref.h5"
    _write_varied(ref, n, commit_interval_s=3600.0)
    if mode == "small_runs":  # a run of cases written to the main file: at most 2 cases
        monkeypatch.setattr(sss.io, "_RUN_BYTES", 1)
    if mode == "compressed":
        monkeypatch.setattr(sss.io, "_COMPRESS_BYTES", 256)
    if mode == "each":
        monkeypatch.setattr(sss.io, "_REBUILD_WAIT_FACTOR", 0.0)
    if mode == "journal":  # no staging file: every snapshot is built from the journal
        monkeypatch.setattr(ResultWriter, "_stage_add", lambda self, batches: None)
    path = tmp_path / "r.h5"
    interval = 0.0 if mode == "each" else 3600.0
    w = ResultWriter(path, CONFIG, n, commit_interval_s=interval)
    for j, i in enumerate(order):
        result, extras = _varied_case(i)
        w.commit(i, result, **extras)
        if j == 5 and mode != "each":
            w.flush()
    w.close()
    assert_same_variables(path, ref)
    res = load(path)
    if mode == "compressed":
        with h5py.File(path, "r") as f:
            assert f["brdf"].compression == "gzip" and f["brdf"].chunks[0] == 1
    for i in range(n):
        result, extras = _varied_case(i)
        got = res.case(i)
        assert_same_result(result, got)
        assert res.params(i) == extras["params"]
    assert np.isnan(res.ledger_extra_term[0]).all() and res.ledger_extra_term[1][0] == 0.25
    assert list(res.label[:3]) == ["", "c1", ""] and np.isnan(res.ledger_truncated[2]).all()


def test11_compressed_chunk_writes_match_hdf5_filters(tmp_path):
    from sss.io import _write_rows

    rows = np.random.default_rng(3).random((7, 4, 5))
    rows[:, 1] = 0.0
    with h5py.File(tmp_path / "c.h5", "w") as f:
        for shuffle in (False, True):
            ds = f.create_dataset(
                f"x{shuffle}",
                shape=(9, 4, 5),
                dtype="f8",
                chunks=(1, 4, 5),
                compression="gzip",
                compression_opts=1,
                shuffle=shuffle,
                fillvalue=np.nan,
            )
            _write_rows(ds, 1, rows)
    with h5py.File(tmp_path / "c.h5", "r") as f:
        for shuffle in (False, True):
            got = f[f"x{shuffle}"][()]
            assert np.array_equal(got[1:8], rows) and np.isnan(got[[0, 8]]).all()


def test12_durable_and_load_without_main(tmp_path):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    path = tmp_path / "r.h5"
    w = ResultWriter(path, CONFIG, 3, commit_interval_s=3600.0, durable=True)
    for i in range(3):
        commit_case(w, i)
    _kill(w)
    path.unlink()
    res = load(path)  # from the journal alone, nothing written
    assert res.done.all() and not path.exists()
    for i in range(3):
        assert_same_result(make_case(i)[0], res.case(i))
    assert res.attrs["config_toml"] == CONFIG
    ds = res.to_xarray()
    assert isinstance(ds, xr.Dataset) and ds["case_done"].values.tolist() == [1, 1, 1]
    with pytest.raises(FileNotFoundError):
        load(path, journal=False)
    _assert_resumes_with(path, {0, 1, 2}, n=3)


_CHILD = textwrap.dedent(
    """
    import os, sys, time
    sys.path.insert(0, {tests!r})
    from test_io import commit_case, CONFIG
    import sss.io
    from sss.io import ResultWriter
    mode = {mode!r}
    sss.io._REBUILD_WAIT_FACTOR = 0.0  # rebuild at every commit: kills land mid-rebuild
    if mode == "torn":  # the 6th case record is written in two halves, 60 s apart
        real_write, seen = os.write, []
        def write(fd, data):  # only case records of the journal (w._jfd) count
            if fd == getattr(globals().get("w"), "_jfd", None) and len(data) > 4096:
                seen.append(1)
                if len(seen) == 6:
                    half = len(data) // 2
                    real_write(fd, data[:half])
                    print("half", flush=True)
                    time.sleep(60)
            return real_write(fd, data)
        def writev(fd, buffers):  # the journal's gathering write, as one write
            return write(fd, b"".join(buffers))
        sss.io.os.write = write
        sss.io.os.writev = writev
    if mode == "replace":  # stop right before the 4th snapshot replaces the main file
        real_replace, seen = os.replace, []
        def replace(src, dst):  # only the main file counts (numba's cache uses it too)
            if str(dst) == {path!r}:
                seen.append(1)
                if len(seen) == 4:
                    print("replacing", flush=True)
                    time.sleep(60)
            return real_replace(src, dst)
        sss.io.os.replace = replace
    if mode == "fill":  # stop inside the 4th rebuild, the temporary file half written
        real_attrs, seen = ResultWriter._write_attrs, []
        def write_attrs(self, f):
            seen.append(1)
            if len(seen) == 4:
                f.flush()
                print("filling", flush=True)
                time.sleep(60)
            return real_attrs(self, f)
        ResultWriter._write_attrs = write_attrs
    w = ResultWriter({path!r}, CONFIG, {n}, commit_interval_s={interval})
    print("ready", flush=True)
    for i in range({n}):
        if i not in w.done_cases():
            commit_case(w, i)
            print(i, flush=True)
    w.close()
    print("closed", flush=True)
    """
)


def _run_and_kill(path: Path, n: int, mode: str, after: int, delay: float, interval: float):
    """Start a writer in a child, SIGKILL it; return the highest committed case index."""
    code = _CHILD.format(
        tests=str(Path(__file__).parent), path=str(path), n=n, mode=mode, interval=interval
    )
    root = str(Path(__file__).parents[1])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, *sys.path]))
    cmd = [sys.executable, "-c", code]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    try:
        committed = -1
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = proc.stdout.readline().strip()
            assert line, "child ended early"
            if line.isdigit():
                committed = int(line)
                if mode == "plain" and committed >= after:
                    break
            elif line in ("half", "replacing", "filling"):
                break
        time.sleep(delay)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    return committed


# (mode, kill after case, extra delay s, commit_interval_s); random delays, seeded
_KILLS = [("plain", 2 + 5 * k, float(d), 0.0) for k, d in enumerate([0.0, 0.0031, 0.0117, 0.0293])]
_KILLS += [("plain", 9, 0.0017, 0.05), ("torn", 0, 0.0, 3600.0)]
_KILLS += [("replace", 0, 0.0, 0.0), ("fill", 0, 0.0, 0.0)]


def test13_sigkill_then_resume_is_bit_identical(tmp_path):
    n = 30
    ref = tmp_path / "ref.h5"
    write_all(ref, n)
    for trial, (mode, after, delay, interval) in enumerate(_KILLS):
        path = tmp_path / f"killed{trial}.h5"
        committed = _run_and_kill(path, n, mode, after, delay, interval)
        assert committed >= (4 if mode == "torn" else 2), (mode, committed)
        if path.exists():  # absent, or a complete snapshot
            with h5py.File(path, "r") as f:
                assert f.attrs["format_version"] == FORMAT_VERSION
            snap = load(path, journal=False)
            assert snap.done.sum() >= 1
        if mode == "replace":
            assert Path(f"{path}.tmp").exists()  # the rebuild was cut short
        if mode == "fill":  # killed while the staging file was being finished
            assert Path(f"{path}.stage").exists()
        assert set(np.flatnonzero(load(path).done)) >= set(range(committed + 1))
        with warnings.catch_warnings(record=True) as caught:  # a kill may tear a record
            warnings.simplefilter("always")
            w = ResultWriter(path, CONFIG, n, commit_interval_s=0.5)
        torn = [c for c in caught if "cut short by a kill" in str(c.message)]
        assert len(caught) == len(torn) and (torn or mode != "torn"), caught
        done = w.done_cases()
        assert set(range(committed + 1)) <= done and len(done) < n, (mode, committed, done)
        if mode == "torn":
            assert done == set(range(committed + 1))  # the torn record is not a case
        for i in range(n):
            if i not in w.done_cases():
                commit_case(w, i)
        w.close()
        assert_same_variables(path, ref)
        for left in (".journal", ".tmp", ".stage"):
            assert not Path(f"{path}{left}").exists(), left


def test14_commit_cost_report(tmp_path):
    """Prints the cost of commit() and close() (see it with -s); asserts nothing on time.

    The case has the size of a small sweep case: 1 angle, 18 x 18 bins, K = 10, 1 layer.
    """
    n, o, p, k = 300, 18, 18, 10
    rng = np.random.default_rng(0)

    def r(*shape):
        return rng.random(shape)

    tables = ("brdf", "brdf_stderr", "brdf_single_direct", "brdf_single_direct_stderr")
    tables += tuple(name.replace("brdf", "btdf") for name in tables)
    totals = ("R_specular", "R_direct", "R_direct_stderr", "R_diffuse", "R_diffuse_stderr")
    totals += ("T_direct",)
    totals += ("T_direct_stderr", "T_diffuse", "T_diffuse_stderr")
    result = Result(
        stack=Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=1.4)]),
        theta_i=np.array([0.0]),
        theta_o_edges=np.linspace(0.0, 90.0, o + 1),
        phi_edges=np.linspace(0.0, 180.0, p + 1),
        brdf_order=r(k, 1, o, p),
        btdf_order=r(k, 1, o, p),
        absorbed=r(1, 1),
        absorbed_stderr=r(1, 1),
        ledger={"roulette_gain": r(1), "closure": r(1)},
        photons=10_000,
        interactions=np.array([123456]),
        seed=1,
        wall_time=0.01,
        rng="philox",
        chunk_size=1024,
        max_interactions=100_000,
        **{name: r(1, o, p) for name in tables},
        **{name: r(1) for name in totals},
    )
    analytic = {"single_analytic_brdf": r(1, o, p), "single_analytic_btdf": r(1, o, p)}
    w = ResultWriter(tmp_path / "perf.h5", CONFIG, n)
    start = time.perf_counter()
    w.commit(0, result, {"x": 0.0}, **analytic)  # the first commit writes the main file
    first = time.perf_counter() - start
    costs = []
    for i in range(1, n):
        start = time.perf_counter()
        w.commit(i, result, {"x": float(i)}, **analytic)
        costs.append(time.perf_counter() - start)
    start = time.perf_counter()
    w.close()
    closing = time.perf_counter() - start
    print(
        f"\nsss.io, {n} cases of 1 x {o} x {p} bins, K = {k}: commit() median "
        f"{np.median(costs) * 1e3:.3f} ms, mean {np.mean(costs) * 1e3:.3f} ms (first "
        f"{first * 1e3:.1f} ms: creates the main file, loads numba code); close() "
        f"{closing * 1e3:.1f} ms"
    )
    res = load(tmp_path / "perf.h5")
    assert res.done.all() and np.array_equal(res.brdf_order[-1], result.brdf_order)


def test_load_selected_variables(tmp_path):
    """``load(..., variables=...)`` reads those variables (and the case index and done
    flags) with the values of a full load."""
    path = tmp_path / "sel.h5"
    write_all(path, 4)
    full = load(path)
    part = load(path, variables=("R_diffuse", "wall_time"))
    assert set(part.variables) == {"R_diffuse", "wall_time", "case", "case_done"}
    for name in part.variables:
        np.testing.assert_array_equal(part.variables[name], full.variables[name])
    assert part.cases == full.cases and np.array_equal(part.done, full.done)


def test15_commit_many_one_record_per_layout_and_resume(tmp_path):
    n = 12
    ref = tmp_path / "ref.h5"
    _write_varied(ref, n)

    def many(w, indices):
        cases = [_varied_case(i) for i in indices]
        w.commit_many(
            indices, [c[0] for c in cases], [c[1]["params"] for c in cases],
            [c[1]["channel"] for c in cases], [c[1]["single_analytic_brdf"] for c in cases],
            [c[1]["single_analytic_btdf"] for c in cases],
        )  # fmt: skip

    path = tmp_path / "r.h5"
    journal = Path(f"{path}.journal")
    w = ResultWriter(path, CONFIG, n, commit_interval_s=3600.0)
    many(w, [3, 8])  # cases 3 and 8 store the same variables: one record
    assert [r[0] for r in _journal_records(journal)] == [-1, 3]
    many(w, [0, 1, 2, 4])  # layouts 0 | 1 (extra ledger term) | 2 (no truncated) | 4
    assert [r[0] for r in _journal_records(journal)] == [-1, 3, 0, 1, 2, 4]
    # refused as a whole: nothing of the call is stored
    before = journal.read_bytes()
    bad, extras = _varied_case(5)
    bad.brdf = bad.brdf[:, :2]
    good = _varied_case(6)[0]
    with pytest.raises(ValueError, match="case 5: brdf: shape"):
        w.commit_many([6, 5], [good, bad])
    with pytest.raises(ValueError, match="repeat"):
        w.commit_many([6, 6], [good, good])
    with pytest.raises(ValueError, match="already stored"):
        w.commit_many([6, 4], [good, good])
    with pytest.raises(ValueError, match="one entry per case"):
        w.commit_many([6, 7], [good])
    assert journal.read_bytes() == before and w.done_cases() == {0, 1, 2, 3, 4, 8}
    _kill(w)
    assert load(path).done.tolist() == [i in {0, 1, 2, 3, 4, 8} for i in range(n)]
    w = ResultWriter(path, CONFIG, n)  # resumed from the multi-case records
    assert w.done_cases() == {0, 1, 2, 3, 4, 8}
    many(w, [5, 6, 7, 9, 10, 11])
    w.close()
    assert_same_variables(path, ref)
    for left in (".journal", ".tmp", ".stage"):
        assert not Path(f"{path}{left}").exists(), left


def staged_writer(tmp_path: Path, n: int) -> tuple[Path, ResultWriter]:
    """A reference file of ``n`` cases (``ref.h5``), and a writer of ``r.h5`` with cases 0
    and 1 committed and its staging file open (no snapshot due before ``close``)."""
    write_all(tmp_path / "ref.h5", n)
    w = ResultWriter(tmp_path / "r.h5", CONFIG, n, commit_interval_s=3600.0)
    commit_case(w, 0)
    commit_case(w, 1)
    assert w.stage_path.exists()
    return tmp_path / "ref.h5", w


def test16_staging_failure_falls_back_to_the_journal(tmp_path, monkeypatch):
    n = 6
    ref, w = staged_writer(tmp_path, n)
    path = w.path
    real = ResultWriter._write_items

    def failing(self, f, items, handles, by_path):
        if f is self._stage:
            raise OSError("no space left on device (simulated)")
        return real(self, f, items, handles, by_path)

    monkeypatch.setattr(ResultWriter, "_write_items", failing)
    with pytest.warns(UserWarning, match="built from the journal"):
        commit_case(w, 2)  # committed all the same (it is in the journal)
    assert w._stage is None and not w.stage_path.exists()
    assert w.done_cases() == {0, 1, 2}
    for i in range(3, n):
        commit_case(w, i)  # no staging file any more: nothing to fail
    w.close()
    assert_same_variables(path, ref)


def test17_journal_of_another_format_is_refused_not_overwritten(tmp_path):
    import struct
    import zlib

    path, journal = _journal_only(tmp_path, 3)
    data = bytearray(journal.read_bytes())
    head = bytearray(data[:28])
    struct.pack_into("<I", head, 4, 1)  # the header record of journal format 1
    data[:28] = head
    data[28:32] = struct.pack("<I", zlib.crc32(bytes(head)))
    journal.write_bytes(bytes(data))
    with pytest.raises(ResultFileConflict, match="another sss version.*--overwrite"):
        ResultWriter(path, CONFIG, 3)
    assert journal.read_bytes() == bytes(data)  # refused: nothing changed
    with pytest.warns(UserWarning, match="ignoring the journal .*journal format 1"):
        with pytest.raises(FileNotFoundError):
            load(path)
    with ResultWriter(path, CONFIG, 3, overwrite=True) as w:
        commit_case(w, 2)
    assert load(path).done.tolist() == [False, False, True]


def test18_file_of_format_1_loads_and_is_not_resumed(tmp_path):
    """Format 2 added R_direct_stderr: a format-1 file (made here by removing it) still
    loads, that variable reading as NaN, and a run refuses to extend it."""
    path = tmp_path / "old.h5"
    write_all(path, 3)
    new = load(path)
    assert new.attrs["format_version"] == FORMAT_VERSION == "2"
    assert np.all(np.isfinite(new.R_direct_stderr))
    with h5py.File(path, "r+") as f:
        del f["R_direct_stderr"]
        f.attrs["format_version"] = "1"
    old = load(path)
    assert "R_direct_stderr" not in old.variables
    for i in range(3):
        a, b = old.case(i), new.case(i)
        assert np.all(np.isnan(a.R_direct_stderr)) and a.R_direct_stderr.shape == (3,)
        assert np.array_equal(a.brdf, b.brdf) and np.array_equal(a.R_direct, b.R_direct)
    with pytest.raises(ResultFileConflict, match="format_version '1'.*--overwrite"):
        ResultWriter(path, CONFIG, 3)


def test_one_writer_per_file_a_stale_lock_does_not_block(tmp_path):
    """A second writer of the same file is refused while the first is open (before it
    touches anything); after close() the lock file is gone. A lock file left by a killed
    run (no process holds its lock) does not block a new writer."""
    path = tmp_path / "r.h5"
    w = ResultWriter(path, CONFIG, 2)
    with pytest.raises(ResultFileConflict, match="is being written by another run"):
        ResultWriter(path, CONFIG, 2, overwrite=True)
    w.close()
    assert not w.lock_path.exists()
    w.lock_path.write_text("")  # as a kill leaves it
    w2 = ResultWriter(path, CONFIG, 2)
    w2.close()
    assert not w2.lock_path.exists()


def test_conflict_message_names_the_keys_that_differ(tmp_path):
    path = tmp_path / "r.h5"
    old = "[simulation]\nseed = 1\nphotons = 100\n\n[[layer]]\ng = 0.5\n"
    with ResultWriter(path, old, 1) as w:
        commit_case(w, 0)
    new = old.replace("seed = 1", "seed = 2").replace("g = 0.5", "g = 0.9")
    msg = r"\(simulation\.seed: 1 in the file, 2 now; layer\.0\.g: 0\.5 in the file, 0\.9 now\)"
    with pytest.raises(ResultFileConflict, match=msg):
        ResultWriter(path, new, 1)


def test_a_journal_of_another_config_with_no_finished_case_is_replaced(tmp_path):
    """A run killed before its first case leaves a journal with its header alone: a run
    of another config (or walk revision) has nothing to mix with or lose there, so it
    starts (it was refused as a conflict, asking for --overwrite)."""
    path = tmp_path / "r.h5"
    old = "[simulation]\nseed = 1\n"
    w = ResultWriter(path, old, 2)
    w._open_journal()  # the header, as the first commit writes it
    _kill(w)
    assert path.with_name("r.h5.journal").stat().st_size > 0 and not path.exists()
    _assert_resumes_with(path, set(), n=2)
    # with a finished case in it, it is still refused
    w = ResultWriter(path, old, 2, overwrite=True)
    commit_case(w, 0)
    _kill(w)
    path.unlink()
    with pytest.raises(ResultFileConflict, match="journal"):
        ResultWriter(path, CONFIG, 2)


def test_a_file_of_another_walk_revision_is_not_resumed(tmp_path, monkeypatch):
    """Files and journals store sss.kernel.KERNEL_REVISION; one made by another revision of
    the walk (or before the attribute existed: revision 1) is not resumed, so that a file
    never mixes cases of two walks; --overwrite replaces it."""
    from sss.kernel import KERNEL_REVISION

    path = tmp_path / "r.h5"
    with ResultWriter(path, CONFIG, 3) as w:
        commit_case(w, 0)
    assert load(path).attrs["kernel_revision"] == KERNEL_REVISION
    with h5py.File(path, "r+") as f:
        del f.attrs["kernel_revision"]  # as a file written before the attribute
    msg = rf"computed by revision 1 of the photon walk, this sss runs revision {KERNEL_REVISION}"
    with pytest.raises(ResultFileConflict, match=msg + r".*--overwrite"):
        ResultWriter(path, CONFIG, 3)
    ResultWriter(path, CONFIG, 3, overwrite=True).close()
    # a journal alone (killed before any snapshot) of another revision
    only = tmp_path / "j.h5"
    w = ResultWriter(only, CONFIG, 3, commit_interval_s=3600.0)
    commit_case(w, 0)
    _kill(w)
    only.unlink(missing_ok=True)
    assert only.with_name(only.name + ".journal").exists()
    monkeypatch.setattr("sss.io.KERNEL_REVISION", KERNEL_REVISION + 1)  # a later sss
    msg = rf"the journal .*computed by revision {KERNEL_REVISION} of the photon walk"
    with pytest.raises(ResultFileConflict, match=msg):
        ResultWriter(only, CONFIG, 3)
    assert load(only).done.tolist() == [True, False, False]  # reading it is fine


def test_a_complete_file_of_another_walk_revision_is_kept_as_it_is(tmp_path):
    """A file of another revision that holds every case: nothing is computed, so nothing
    would mix; the writer opens it (done_cases all), leaves it byte for byte as it is,
    and refuses a commit (it used to refuse the file, so that rerunning a finished
    command after an upgrade needed --overwrite). One case missing: refused as before."""
    import hashlib

    from sss.kernel import KERNEL_REVISION

    path = tmp_path / "done.h5"
    write_all(path, 3)
    with h5py.File(path, "r+") as f:
        f.attrs["kernel_revision"] = np.int64(KERNEL_REVISION - 1)
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    w = ResultWriter(path, CONFIG, 3)
    assert w.done_cases() == {0, 1, 2}
    with pytest.raises(ResultFileConflict, match=rf"computed by revision {KERNEL_REVISION - 1}"):
        commit_case(w, 0)
    w.close()
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    assert not path.with_name(path.name + ".journal").exists()
    partial = tmp_path / "partial.h5"
    with ResultWriter(partial, CONFIG, 3) as w:
        commit_case(w, 0)
    with h5py.File(partial, "r+") as f:
        f.attrs["kernel_revision"] = np.int64(KERNEL_REVISION - 1)
    with pytest.raises(ResultFileConflict, match=r"computed by revision .*--overwrite"):
        ResultWriter(partial, CONFIG, 3)


def test_a_damaged_record_costs_only_its_own_cases(tmp_path):
    """A record damaged in the middle of the journal is skipped, and the intact records
    after it are still read (found again by their magic and checksums); a damaged header
    in front of intact records is refused with a clear message instead of being
    overwritten, and load() says why it ignores such a journal."""
    path, journal = _killed_run(tmp_path, 6, 4)
    path.unlink(missing_ok=True)
    good = journal.read_bytes()
    records = _journal_records(journal)
    assert [r[0] for r in records] == [-1, 0, 1, 2, 3]
    damaged = bytearray(good)
    _, start, end = records[2]  # case 1
    damaged[(start + end) // 2] ^= 0xFF
    journal.write_bytes(bytes(damaged))
    with pytest.warns(UserWarning, match=r"skipping \d+ bytes of damaged records between intact"):
        w = ResultWriter(path, CONFIG, 6, commit_interval_s=3600.0)
    assert w.done_cases() == {0, 2, 3}
    commit_case(w, 1)
    w.close()
    ref = tmp_path / "ref.h5"
    write_all(ref, 6)
    got = load(path)
    assert got.done.tolist() == [True] * 4 + [False] * 2
    for i in range(4):
        assert_same_result(got.case(i), load(ref).case(i))

    # the header damaged: its intact cases are not overwritten without a word
    journal.write_bytes(good)
    path.unlink(missing_ok=True)
    head = bytearray(good)
    head[40] ^= 0xFF  # inside the header's payload
    journal.write_bytes(bytes(head))
    msg = r"header record is damaged, but it holds 4 intact finished case\(s\).*--overwrite"
    with pytest.raises(ResultFileConflict, match=msg):
        ResultWriter(path, CONFIG, 6)
    assert journal.read_bytes() == bytes(head)  # untouched
    with pytest.warns(UserWarning, match="ignoring the journal .*header record is damaged"):
        with pytest.raises(FileNotFoundError):
            load(path)


def test_a_damaged_results_file_beside_its_journal_resumes_from_the_journal(tmp_path):
    """A results file cut short (a damaged snapshot) next to an intact journal of the same
    batch: the journal's cases are not lost. load() reads them (with a warning), and a
    writer resumes from them, keeping the damaged file as <path>.damaged."""
    path = tmp_path / "r.h5"
    w = ResultWriter(path, CONFIG, 4, commit_interval_s=3600.0)
    for i in range(3):
        commit_case(w, i)
    w.flush()  # a snapshot with cases 0-2
    _kill(w)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.warns(UserWarning, match="is damaged .*taken from there"):
        assert load(path).done.tolist() == [True, True, True, False]
    with pytest.warns(UserWarning, match=r"is damaged .*it is kept as .*r\.h5\.damaged"):
        w = ResultWriter(path, CONFIG, 4)
    assert w.done_cases() == {0, 1, 2}
    commit_case(w, 3)
    w.close()
    ref = tmp_path / "ref.h5"
    write_all(ref, 4)
    assert_same_variables(path, ref)
    assert path.with_name("r.h5.damaged").read_bytes() == data[: len(data) // 2]
    # damaged again: the first damaged file is kept, the second goes beside it
    second = path.read_bytes()
    w = ResultWriter(path, CONFIG, 4, commit_interval_s=3600.0, overwrite=True)
    commit_case(w, 0)
    w.flush()
    _kill(w)
    path.write_bytes(second[:100])
    with pytest.warns(UserWarning, match=r"it is kept as .*r\.h5\.damaged\.2\)"):
        ResultWriter(path, CONFIG, 4).close()
    assert path.with_name("r.h5.damaged").read_bytes() == data[: len(data) // 2]
    assert path.with_name("r.h5.damaged.2").read_bytes() == second[:100]
    # without a journal, a damaged file is still refused
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ResultFileConflict, match="is not an sss results file"):
        ResultWriter(path, CONFIG, 4)


def _free_space(monkeypatch, free: int) -> dict:
    """Make sss.io see ``room["free"]`` bytes free on every file system (the returned
    dict, changed by the test as it goes)."""
    import shutil as sh

    real = sh.disk_usage
    room = {"free": free}

    def disk_usage(path):
        u = real(path)
        return type(u)(u.total, u.total - room["free"], room["free"])

    monkeypatch.setattr("sss.io.shutil.disk_usage", disk_usage)
    return room


def test_a_full_disk_keeps_the_cases_in_the_journal_and_fails_cleanly(tmp_path, monkeypatch):
    """Too little free space for the staging file or a snapshot (simulated by the free
    space reported): HDF5 is never left to meet a full disk mid-write. The staging file
    is given up with a warning, the final snapshot fails with a clear OSError naming the
    journal, nothing but the journal is left, load() reads every case from it, and once
    there is room a rerun writes the file, equal to an uninterrupted run."""
    room = _free_space(monkeypatch, 1 << 20)  # 1 MiB: less than the margin
    path = tmp_path / "r.h5"
    w = ResultWriter(path, CONFIG, 4)
    full = r"cannot write the results file .*safe in the journal"
    with pytest.warns(UserWarning, match=r"\.stage: \[Errno 28\] .* bytes free .*built from the "):
        with pytest.raises(OSError, match=full):  # the first snapshot, at the first commit
            commit_case(w, 0)
    with pytest.raises(OSError, match=full):
        w.close()
    del w
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.h5.journal"]
    assert load(path).done.tolist() == [True, False, False, False]
    room["free"] = 1 << 40
    with ResultWriter(path, CONFIG, 4) as w2:
        assert w2.done_cases() == {0}
        for i in range(1, 4):
            commit_case(w2, i)
    ref = tmp_path / "ref.h5"
    write_all(ref, 4)
    assert_same_variables(path, ref)


def test_a_failed_close_keeps_the_lock_and_can_be_retried(tmp_path, monkeypatch):
    """close() that fails (the final file cannot be written: a full disk) released the
    lock while the writer still held its open journal: a second writer of the file could
    start beside it. Now the lock stays with the writer until a close succeeds (or the
    writer is dropped); once there is room again, close() writes the file, equal to an
    uninterrupted run, and removes the journal and the lock."""
    room = _free_space(monkeypatch, 1 << 40)
    path = tmp_path / "r.h5"
    w = ResultWriter(path, CONFIG, 3)
    for i in range(3):
        commit_case(w, i)
    # the staging file fails at the end (an I/O error), and there is no room to build
    # the file from the journal instead
    real_fsync = sss.io._fsync_file

    def failing_fsync(p):
        if p == w.stage_path:
            raise OSError(errno.EIO, "Input/output error (simulated)")
        real_fsync(p)

    monkeypatch.setattr(sss.io, "_fsync_file", failing_fsync)
    room["free"] = 1 << 20  # 1 MiB: less than the margin
    with pytest.warns(UserWarning, match=r"\.stage: .*simulated"):
        with pytest.raises(OSError, match="safe in the journal"):
            w.close()
    assert w.lock_path.exists()
    with pytest.raises(ResultFileConflict, match="being written by another run"):
        ResultWriter(path, CONFIG, 3)
    room["free"] = 1 << 40
    w.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.h5"]
    ref = tmp_path / "ref.h5"
    write_all(ref, 3)
    assert_same_variables(path, ref)
    with ResultWriter(path, CONFIG, 3) as w2:  # the file is free again
        assert w2.done_cases() == {0, 1, 2}


def test_load_of_a_missing_file_names_it_and_says_whether_a_journal_held_nothing(tmp_path):
    path = tmp_path / "r.h5"
    with pytest.raises(FileNotFoundError, match=r"no sss results file .*r\.h5$"):
        load(path)
    w = ResultWriter(path, CONFIG, 2)
    w._open_journal()  # a run that ended before its first case was stored
    w._close_journal()
    assert path.with_name("r.h5.journal").is_file() and not path.exists()
    with pytest.raises(FileNotFoundError, match=r"r\.h5 \(its journal holds no finished case\)"):
        load(path)


def test_load_names_a_file_that_is_not_an_sss_results_file(tmp_path):
    """Empty, garbage, cut-short and foreign HDF5 files, a directory and a path of the
    wrong type: a clear error naming the path, never h5py's bare message or a KeyError."""
    good = tmp_path / "good.h5"
    write_all(good, 1)
    data = good.read_bytes()
    for name, raw in (("empty", b""), ("garbage", b"not hdf5 " * 100), ("head", data[:600])):
        path = tmp_path / f"{name}.h5"
        path.write_bytes(raw)
        with pytest.raises(OSError, match=rf"cannot read .*{name}\.h5 as an sss results file"):
            load(path)
    cut = tmp_path / "cut.h5"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(OSError, match=r"cut\.h5 as an sss results file: a damaged .*truncated"):
        load(cut)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["case"] = np.arange(3)
        f["case_done"] = np.ones(3, dtype=np.int8)
    with pytest.raises(ValueError, match=r"other\.h5 is not a readable sss .*'format_version'"):
        load(other)
    (tmp_path / "dir.h5").mkdir()
    with pytest.raises(IsADirectoryError, match=r"dir\.h5 is a directory"):
        load(tmp_path / "dir.h5")
    with pytest.raises(TypeError, match=r"path = 5: the name of a results file"):
        load(5)


def test_load_refuses_a_damaged_layout_naming_the_variable(tmp_path):
    """A variable deleted, of the wrong shape or type, a newer format or done flags other
    than 0/1 are named at load, not met later as a KeyError, an IndexError or a case read
    from the wrong element; a format-1 file without R_direct_stderr still loads."""
    good = tmp_path / "good.h5"
    write_all(good, 2)

    def damaged(name, edit):
        path = tmp_path / f"{name}.h5"
        path.write_bytes(good.read_bytes())
        with h5py.File(path, "r+") as f:
            edit(f)
        return path

    def flat(name):
        def edit(f):
            a = f[name][()]
            del f[name]
            f[name] = a.reshape(-1)[: max(1, a.size // 2)]

        return edit

    def retype(f):
        a = f["photons"][()]
        del f["photons"]
        f["photons"] = np.array([str(x) for x in a], dtype=h5py.string_dtype())

    cases = {
        "brdf": (lambda f: f.__delitem__("brdf"), r"variable 'brdf' is missing"),
        "bounds": (lambda f: f.__delitem__("phi_bounds"), r"'phi_bounds' is missing"),
        "layer": (lambda f: f.__delitem__("layer"), r"dimension 'layer' is missing"),
        "stderr": (lambda f: f.__delitem__("R_direct_stderr"), r"'R_direct_stderr' is missing"),
        "shape": (flat("R_diffuse"), r"'R_diffuse' has shape \(3,\), not \(2, 3\)"),
        "param": (flat("layers__0__mu_s"), r"'layers__0__mu_s' has shape \(1,\), not \(2,\)"),
        "dtype": (retype, r"'photons' has dtype object, not i8"),
        "newer": (lambda f: f.attrs.__setitem__("format_version", "99"), r"format_version '99'"),
        "done": (lambda f: f["case_done"].__setitem__(0, 2), r"case_done holds values other"),
    }
    for name, (edit, message) in cases.items():
        with pytest.raises(ValueError, match=rf"{name}\.h5 is not a readable sss .*{message}"):
            load(damaged(name, edit))

    def version_1(f):
        f.attrs["format_version"] = "1"
        del f["R_direct_stderr"]

    old = load(damaged("v1", version_1))
    assert np.isnan(old.case(0).R_direct_stderr).all()
    bad_json = load(damaged("json", lambda f: f["info"].__setitem__(1, "{oops")))
    with pytest.raises(ValueError, match=r"json\.h5: info of case 1 is not valid JSON"):
        bad_json.case(1)


def test_load_checks_the_variables_it_is_asked_for(tmp_path):
    """``variables`` must be a sequence of names in the file: one string (which would be
    read as its letters, i.e. nothing) and unknown names are refused, not ignored."""
    path = tmp_path / "r.h5"
    write_all(path, 1)
    with pytest.raises(TypeError, match=r"variables = 'R_diffuse': .* e\.g\. \['R_diffuse'\]"):
        load(path, variables="R_diffuse")
    with pytest.raises(TypeError, match=r"variables: 3 is not a variable name"):
        load(path, variables=["R_diffuse", 3])
    with pytest.raises(ValueError, match=r"variables: 'R_difuse' not in .*r\.h5 \(it has R_"):
        load(path, variables=["R_difuse"])
    assert set(load(path, variables=["R_diffuse"]).variables) == {"R_diffuse", "case", "case_done"}


def test_long_names_say_what_interactions_and_their_cap_count(tmp_path):
    """``interactions`` counts scattering events, while ``max_interactions`` caps
    scatterings and internal reflections together (sss.engine.simulate): the file called
    both "interactions", and the cap "per photon" of the same events."""
    path = tmp_path / "r.h5"
    write_all(path, 1)
    attrs = load(path).var_attrs
    assert "reflections" in attrs["max_interactions"]["long_name"]
    assert "scattering events" in attrs["interactions"]["long_name"]
    assert attrs["interactions"]["units"] == attrs["max_interactions"]["units"] == "count"


def test_an_interrupt_between_the_records_of_commit_many_keeps_the_first(tmp_path, monkeypatch):
    """Ctrl-C (or a full disk) at the second journal record of a commit_many: the cases of
    the first record are committed (done_cases says so), so close() -- the CLI closes
    the writer after Ctrl-C -- must keep them, though the staging file never got them."""
    n = 8
    ref = tmp_path / "ref.h5"
    _write_varied(ref, n)
    path = tmp_path / "r.h5"
    w = ResultWriter(path, CONFIG, n, commit_interval_s=3600.0)
    result, extras = _varied_case(7)
    w.commit(7, result, **extras)
    assert w._stage is not None
    real = ResultWriter._append
    calls = []

    def interrupted(self, cases, parts):
        calls.append(cases)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, cases, parts)

    monkeypatch.setattr(ResultWriter, "_append", interrupted)
    cases = [_varied_case(i) for i in (0, 1)]  # two layouts: two records
    with pytest.raises(KeyboardInterrupt):
        w.commit_many([0, 1], [c[0] for c in cases], [c[1]["params"] for c in cases],
                      [c[1]["channel"] for c in cases],
                      [c[1]["single_analytic_brdf"] for c in cases],
                      [c[1]["single_analytic_btdf"] for c in cases])  # fmt: skip
    monkeypatch.setattr(ResultWriter, "_append", real)
    assert w.done_cases() == {0, 7}
    w.close()
    assert load(path).done.tolist() == [i in {0, 7} for i in range(n)]
    with ResultWriter(path, CONFIG, n) as w:
        assert w.done_cases() == {0, 7}
        for i in range(n):
            if i not in w.done_cases():
                result, extras = _varied_case(i)
                w.commit(i, result, **extras)
    assert_same_variables(path, ref)


def test_commit_many_checks_parameter_kinds_across_its_records(tmp_path):
    """A swept parameter numeric in one record of a commit_many and text in another (two
    layouts): refused before anything is written, as within one record; the journal was
    left holding both, and every resume then failed on it."""
    path = tmp_path / "r.h5"
    w = ResultWriter(path, CONFIG, 4, commit_interval_s=3600.0)
    commit_case(w, 3)
    journal = Path(f"{path}.journal")
    before = journal.read_bytes()
    a, b = _varied_case(0), _varied_case(1)  # two layouts: two records
    with pytest.raises(ValueError, match="case 1: swept parameter 'p': mixed numeric and text"):
        w.commit_many([0, 1], [a[0], b[0]], [{"p": 1.0}, {"p": "x"}])
    assert journal.read_bytes() == before and w.done_cases() == {3}
    _kill(w)
    _assert_resumes_with(path, {3})


def test_a_failed_journal_header_is_written_again_by_the_next_commit(tmp_path, monkeypatch):
    """A full disk at the journal's header (the first commit fails): a later commit, once
    there is room, must start the journal with its header again, else its records lie in
    a journal without one, which no resume accepts."""
    import errno

    import sss.io

    real = os.writev
    fail = {"left": 1}

    def writev(fd, buffers):
        if fail["left"]:
            fail["left"] -= 1
            raise OSError(errno.ENOSPC, "No space left on device (simulated)")
        return real(fd, buffers)

    monkeypatch.setattr(sss.io.os, "writev", writev)
    path = tmp_path / "r.h5"
    w = ResultWriter(path, CONFIG, 4, commit_interval_s=3600.0)
    with pytest.raises(OSError, match="simulated"):
        commit_case(w, 0)
    assert w.done_cases() == set()
    commit_case(w, 1)
    commit_case(w, 2)
    _kill(w)
    _assert_resumes_with(path, {1, 2})


def test_a_snapshot_that_cannot_replace_the_file_says_the_journal_has_the_cases(
    tmp_path, monkeypatch
):
    """The atomic replace of the main file fails (e.g. a permission error): the error names
    the journal, no ``.tmp`` is left behind, and a rerun resumes every case."""
    import sss.io

    real = os.replace
    path = tmp_path / "r.h5"

    def replace(src, dst):
        if Path(src).name == "r.h5.tmp":
            raise PermissionError(13, "Permission denied (simulated)")
        return real(src, dst)

    w = ResultWriter(path, CONFIG, 4)
    monkeypatch.setattr(sss.io.os, "replace", replace)
    with pytest.raises(OSError, match=r"cannot write the results file .*safe in the journal"):
        commit_case(w, 0)
    assert not w.tmp_path.exists() and w.done_cases() == {0}
    monkeypatch.setattr(sss.io.os, "replace", real)
    _kill(w)
    _assert_resumes_with(path, {0})
