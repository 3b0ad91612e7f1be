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


def test_a_file_system_without_reservations_is_left_to_the_free_space_check(tmp_path, monkeypatch):
    fake = _failing(errno.EOPNOTSUPP)
    monkeypatch.setattr(diskspace, "_fallocate", lambda: fake)
    path = tmp_path / "r.h5"
    write_all(path, 3)
    assert fake.calls  # asked, refused, carried on
    ref = tmp_path / "ref.h5"
    monkeypatch.setattr(diskspace, "_fallocate", lambda: None)
    write_all(ref, 3)
    assert_same_variables(path, ref)


def test_every_hdf5_data_write_stays_within_the_blocks_reserved_for_it(tmp_path, monkeypatch):
    """Each run of rows written into an HDF5 file grows it by no more than was reserved for
    it just before (measured on the real file, beyond a metadata allowance far below the
    chunks a write allocates): the reservation counts every chunk the rows fall in, not
    just their bytes. Cases of full-size tables (18 x 18 bins, 10 orders), committed in
    waves that start and end inside chunks."""
    if diskspace._fallocate() is None:
        pytest.skip("no fallocate on this platform")
    # beyond the table rows: HDF5 metadata (chunk-index nodes, heaps, attributes) and the
    # short strings, left to the margin (SPACE_MARGIN, 16 MiB) in use; a first write here
    # takes about 150 KiB of them
    allowance = 256 << 10
    real = diskspace.reserve
    asked = []

    def spy(fd, nbytes, what):
        asked.append((os.fstat(fd).st_size, nbytes, real(fd, nbytes, what)))
        return asked[-1][2]

    monkeypatch.setattr(diskspace, "reserve", spy)
    real_put = ResultWriter._put_run
    grown = []

    def put(self, f, first, segments, handles, by_path):
        f.flush()  # what came before (the layout) on disk first
        real_put(self, f, first, segments, handles, by_path)
        f.flush()
        size, need, _ = asked[-1]  # the reservation this run made first
        grown.append((os.path.getsize(f.filename) - size, need))

    monkeypatch.setattr(ResultWriter, "_put_run", put)
    res = simulate(Stack([Layer(optical_depth=1.0, albedo=0.9)]), [0.0], 200, seed=1)
    n = 40
    path = tmp_path / "r.h5"
    with ResultWriter(path, CONFIG, n, commit_interval_s=0.0) as w:
        for k0 in range(0, n, 7):
            cases = list(range(k0, min(n, k0 + 7)))
            w.commit_many(cases, [res] * len(cases))
    if not all(ok for _, _, ok in asked):
        pytest.skip("this file system cannot reserve blocks")
    assert len(grown) >= 6
    assert max(g for g, _ in grown) > 8 * allowance  # writes that allocate whole chunks
    assert all(g <= need + allowance for g, need in grown), grown
    assert os.stat(path).st_blocks * 512 < os.path.getsize(path) + (1 << 20)  # released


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
