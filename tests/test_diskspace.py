"""Disk blocks reserved ahead of HDF5 writes (sss.diskspace) and a disk that fills up
between the free-space check and the write."""

from __future__ import annotations

import ctypes
import errno
import os

import pytest

from sss import Layer, Stack, diskspace, simulate
from sss.io import ResultWriter, load
from tests.test_io import CONFIG, assert_same_variables, commit_case, staged_writer, write_all


def _failing(err: int):
    """A stand-in for libc's fallocate that fails with ``err``; records its calls."""
    calls = []

    def fn(fd, mode, offset, length):
        calls.append((fd, mode, offset, length))
        ctypes.set_errno(err)
        return -1

    fn.calls = calls
    return fn


def test_reserve_allocates_blocks_past_the_end_and_release_frees_them(tmp_path):
    path = tmp_path / "f.bin"
    path.write_bytes(b"x" * 10_000)
    fd = os.open(path, os.O_RDWR)
    try:
        if not diskspace.reserve(fd, 1 << 20, path):
            pytest.skip("this file system cannot reserve blocks")
        st = os.fstat(fd)
        assert st.st_size == 10_000  # the size is unchanged
        assert st.st_blocks * 512 >= 10_000 + (1 << 20) + diskspace.SPACE_MARGIN
    finally:
        os.close(fd)
    diskspace.release(path)
    assert path.read_bytes() == b"x" * 10_000
    assert os.stat(path).st_blocks * 512 < 1 << 20


def test_a_reservation_interrupted_by_a_signal_is_repeated(tmp_path, monkeypatch):
    calls = []

    def fn(fd, mode, offset, length):
        calls.append(length)
        if len(calls) == 1:
            ctypes.set_errno(errno.EINTR)
            return -1
        return 0

    monkeypatch.setattr(diskspace, "_fallocate", lambda: fn)
    path = tmp_path / "f.bin"
    path.write_bytes(b"x")
    fd = os.open(path, os.O_RDWR)
    try:
        assert diskspace.reserve(fd, 10, path) is True
    finally:
        os.close(fd)
    assert calls == [10 + diskspace.SPACE_MARGIN] * 2


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EDQUOT])
def test_a_reservation_that_fails_is_a_clean_oserror(tmp_path, monkeypatch, err):
    fake = _failing(err)
    monkeypatch.setattr(diskspace, "_fallocate", lambda: fake)
    path = tmp_path / "f.bin"
    path.write_bytes(b"x" * 100)
    fd = os.open(path, os.O_RDWR)
    try:
        asked = 1000 + diskspace.SPACE_MARGIN
        message = rf"cannot reserve {asked} bytes of disk past the end of .*f\.bin"
        with pytest.raises(OSError, match=message) as info:
            diskspace.reserve(fd, 1000, path)
    finally:
        os.close(fd)
    assert info.value.errno == err
    assert fake.calls == [(fd, 1, 100, 1000 + diskspace.SPACE_MARGIN)]  # KEEP_SIZE, from EOF


@pytest.mark.parametrize("err", [errno.EOPNOTSUPP, errno.EPERM])
def test_a_file_system_without_reservations_is_left_to_the_free_space_check(
    tmp_path, monkeypatch, err
):
    """No such call on this file system, or one that fails for another reason than space
    (a sandbox's EPERM): the run goes on as without reservations."""
    fake = _failing(err)
    monkeypatch.setattr(diskspace, "_fallocate", lambda: fake)
    path = tmp_path / "r.h5"
    write_all(path, 3)
    assert fake.calls  # asked, refused, carried on
    ref = tmp_path / "ref.h5"
    monkeypatch.setattr(diskspace, "_fallocate", lambda: None)
    write_all(ref, 3)
    assert_same_variables(path, ref)


@pytest.mark.parametrize("info_bytes,extras", [(0, False), (50_000, False), (0, True)])
def test_hdf5_never_writes_past_the_blocks_reserved_for_it(
    tmp_path, monkeypatch, info_bytes, extras
):
    """Whenever a reservation is made, the file has not grown past the previous one, and
    the finished file ends within the last: nothing HDF5 writes later (its chunk cache,
    several MiB a dataset, flushed at close; the strings' heap) lands outside reserved
    blocks. Measured on the real files with a margin of 256 KiB, far below what a wave of
    these cases writes (full-size tables: 18 x 18 bins, 10 orders, 3 incident angles;
    waves that start and end inside chunks; with and without long text per case; with
    swept parameters and a config of 2 MB, stored as an attribute)."""
    if diskspace._fallocate() is None:
        pytest.skip("no fallocate on this platform")
    monkeypatch.setattr(diskspace, "SPACE_MARGIN", 256 << 10)
    real = diskspace.reserve
    ends: dict[str, list[tuple[int, int]]] = {}  # file -> (size at the call, reserved end)

    def spy(fd, nbytes, what):
        size = os.fstat(fd).st_size
        ends.setdefault(str(what), []).append((size, size + nbytes + diskspace.SPACE_MARGIN))
        if not real(fd, nbytes, what):
            pytest.skip("this file system cannot reserve blocks")
        return True

    monkeypatch.setattr(diskspace, "reserve", spy)
    res = simulate(Stack([Layer(optical_depth=1.0, albedo=0.9)]), [0.0, 40.0, 70.0], 200,
                   seed=1)  # fmt: skip
    res.info["note"] = "x" * info_bytes
    n = 120
    path = tmp_path / "r.h5"
    config = CONFIG + ("# " + "x" * 2_000_000 + "\n" if extras else "")
    with ResultWriter(path, config, n, commit_interval_s=3600.0) as w:
        for k0 in range(0, n, 17):
            cases = list(range(k0, min(n, k0 + 17)))
            params = [{f"layers.0.p{j}": float(i) for j in range(8)} for i in cases]
            w.commit_many(cases, [res] * len(cases), params if extras else None)
    stage = ends[str(w.stage_path)]
    assert len(stage) >= 6
    for (_, end), (size, _) in zip(stage[:-1], stage[1:], strict=True):
        assert size <= end
    assert os.path.getsize(path) <= stage[-1][1]  # the staging file became the results file
    sizes = [size for size, _ in stage]
    grown = [b - a for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    assert max(grown) > 2 * diskspace.SPACE_MARGIN  # waves that grow the file by more than
    # the margin: the bound is what holds
    assert os.stat(path).st_blocks * 512 < os.path.getsize(path) + (1 << 20)  # released
    assert load(path).case(0).info["note"] == "x" * info_bytes


def test_a_disk_that_fills_up_during_a_run_keeps_the_cases_and_resumes(tmp_path, monkeypatch):
    """The disk fills up after the free-space check (another process, or a quota the check
    cannot see): the reservation fails, not HDF5. The staging file is given up with a
    warning, the final snapshot fails with an OSError naming the journal, the journal
    holds every case (the main file keeps its last snapshot), and once there is room a
    rerun writes the file, equal to an uninterrupted run."""
    n = 4
    ref, w = staged_writer(tmp_path, n)
    path = w.path
    fake = _failing(errno.EDQUOT)
    monkeypatch.setattr(diskspace, "_fallocate", lambda: fake)
    with pytest.warns(UserWarning, match=r"\.stage: \[Errno 122\] cannot reserve .*journal"):
        commit_case(w, 2)  # committed all the same: it is in the journal
    commit_case(w, 3)
    with pytest.raises(OSError, match=r"cannot write the results file .*cannot reserve .*"
                                      r"safe in the journal"):  # fmt: skip
        w.close()
    del w
    # the last snapshot (case 0, the first commit's) and the journal, nothing else
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.h5", "r.h5.journal", "ref.h5"]
    assert load(path).done.tolist() == [True] * n
    monkeypatch.undo()
    with ResultWriter(path, CONFIG, n) as w2:
        assert w2.done_cases() == set(range(n))
    assert_same_variables(path, ref)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.h5", "ref.h5"]
