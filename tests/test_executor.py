"""Batched assembly and the in-process executor's worker thread."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from sss import Layer, Stack
from sss.engine import Reduced, assemble, assemble_many, plan_run, run_groups
from sss.executor import InProcessExecutor, Job

FIELDS = (
    "brdf", "brdf_stderr", "brdf_order", "brdf_single_direct", "btdf", "btdf_stderr",
    "btdf_order", "R_specular", "R_direct", "R_direct_stderr", "R_diffuse",
    "R_diffuse_stderr", "T_direct", "T_diffuse", "T_diffuse_stderr", "absorbed",
    "absorbed_stderr", "interactions",
    "brdf_nee", "brdf_nee_order",
)  # fmt: skip


def _plans():
    slab = Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=1.4)])
    two = Stack(
        [
            Layer(optical_depth=0.4, albedo=0.8, g=0.7, n=1.3),
            Layer(optical_depth=2.0, albedo=0.95, g=-0.2, n=1.5),
        ]
    )
    return [
        plan_run(slab, [0.0, 50.0], 9000, 1),
        plan_run(Stack([Layer(optical_depth=1.0, albedo=0.6, g=0.5, n=1.4)]), [0.0, 50.0], 9000, 2),
        plan_run(slab, [0.0, 50.0], 5000, 3),  # other photons: assembled apart
        plan_run(slab, [20.0], 9000, 4),  # other angles
        plan_run(slab, [0.0, 50.0], 9000, 5, estimator="next-event"),
        plan_run(two, [0.0, 50.0], 300_000, 6),  # several groups per angle
    ]


def test_assemble_many_equals_assemble_case_by_case():
    plans = _plans()
    assert plans[-1].n_groups > 1
    tallies = [run_groups(p) for p in plans]
    walls = [0.5 + k for k in range(len(plans))]
    batched = assemble_many(plans, tallies, walls)
    for plan, tally, wall, got in zip(plans, tallies, walls, batched, strict=True):
        want = assemble(plan, tally, wall)
        for name in FIELDS:
            a, b = getattr(want, name), getattr(got, name)
            if a is None:
                assert b is None, name
                continue
            assert a.shape == b.shape and a.dtype == b.dtype, name
            assert np.array_equal(a, b), name
        assert want.ledger.keys() == got.ledger.keys()
        for key in want.ledger:
            assert np.array_equal(want.ledger[key], got.ledger[key]), key
        assert (got.seed, got.wall_time, got.photons) == (plan.seed, wall, plan.photons)
    with pytest.raises(ValueError, match="missing"):
        assemble_many(plans[:2], [tallies[0], {}], walls[:2])


def _jobs(n: int) -> list[Job]:
    slab = Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=1.4)])
    plans = [plan_run(slab, [0.0], 3 * 4096, k) for k in range(n)]
    return [Job(k, p, tuple(p.groups())) for k, p in enumerate(plans)]


def test_waves_finish_in_the_worker_and_match_run_groups(monkeypatch):
    monkeypatch.setattr(InProcessExecutor, "WAVE_CHUNKS", 4)  # several waves, jobs split
    jobs = _jobs(5)
    threads = []

    def finish(wave):
        threads.append(threading.current_thread())
        return [(job.case_index, tallies) for job, tallies, _ in wave]

    got = {}
    for wave in InProcessExecutor(2).run_waves(jobs, finish=finish):
        got.update(wave)
    assert sorted(got) == list(range(5))
    assert all(t is not threading.main_thread() for t in threads)
    for job in jobs:
        assert_same_tallies(got[job.case_index], run_groups(job.plan))


def _arrays(value) -> tuple:
    """A tally dict value: a group's arrays, or a reduced prefix's count and arrays."""
    return (value.count, *value.tally) if isinstance(value, Reduced) else tuple(value)


def assert_same_tallies(got: dict, want: dict) -> None:
    assert got.keys() == want.keys()
    for key, value in want.items():
        for a, b in zip(_arrays(value), _arrays(got[key]), strict=True):
            assert np.array_equal(a, b), key


def test_waves_stop_when_the_caller_stops(monkeypatch):
    monkeypatch.setattr(InProcessExecutor, "WAVE_CHUNKS", 3)
    before = {t for t in threading.enumerate() if t.name == "sss-waves"}
    waves = InProcessExecutor(2).run_waves(_jobs(8))
    next(waves)
    waves.close()  # the caller stops: the worker ends after its current batch
    assert not {t for t in threading.enumerate() if t.name == "sss-waves"} - before

    def fail(wave):
        raise RuntimeError("finish failed")

    with pytest.raises(RuntimeError, match="finish failed"):
        for _ in InProcessExecutor(2).run_waves(_jobs(2), finish=fail):
            pass
    assert not {t for t in threading.enumerate() if t.name == "sss-waves"} - before


def test_waves_worker_does_not_hang_when_the_caller_fails_near_the_end(monkeypatch):
    monkeypatch.setattr(InProcessExecutor, "WAVE_CHUNKS", 3)
    before = {t for t in threading.enumerate() if t.name == "sss-waves"}
    jobs = _jobs(2)  # 6 chunks: two waves, then the end
    with pytest.raises(KeyError):
        for _ in InProcessExecutor(2).run_waves(jobs):
            raise KeyError("the caller failed")  # while the worker hands on the rest
    assert not {t for t in threading.enumerate() if t.name == "sss-waves"} - before


def test_groups_are_reduced_as_they_complete_with_the_same_bits():
    """A run keeps one reduced prefix per angle instead of every group's tally (memory
    that does not grow with the photons), with the bits of the sum in group order."""
    from sss.engine import REDUCED, _run_chunks, fold_groups

    slab = Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=1.4)])
    plan = plan_run(slab, [0.0, 40.0], 5 * 64 * 4096 - 100, 7, theta_o_bins=6, phi_bins=4)
    assert plan.n_groups == 5
    whole = run_groups(plan)
    assert set(whole) == {(REDUCED, 0), (REDUCED, 1)}
    assert all(whole[(REDUCED, t)].count == 5 for t in range(2))
    # every group on its own (only group 0 starts a prefix), then summed by hand in order
    alone = {key: run_groups(plan, [key]) for key in plan.groups()}
    for t in range(2):
        parts = [alone[(t, 0)][(REDUCED, t)].tally] + [alone[(t, j)][(t, j)] for j in range(1, 5)]
        total = [a.copy() for a in parts[0]]
        for part in parts[1:]:
            for acc, p in zip(total, part, strict=True):
                acc += p
        for a, b in zip(total, whole[(REDUCED, t)].tally, strict=True):
            assert np.array_equal(a, b)
    # merged out of order, as the jobs of a split case arrive, then folded
    merged: dict = {}
    for key in [(1, 3), (0, 2), (1, 0), (0, 4), (0, 0), (1, 1), (0, 1), (0, 3), (1, 2), (1, 4)]:
        merged.update(alone[key])
        fold_groups(plan, merged)
    assert_same_tallies(merged, whole)
    a, b = assemble(plan, merged, 1.0), assemble(plan, whole, 1.0)
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None and y is None) or np.array_equal(x, y), name
    # a chunk of a group already reduced, or a plan with fewer groups, is refused
    with pytest.raises(ValueError, match="already reduced"):
        _run_chunks(plan, [(0, 3)], whole, None, None)
    short = plan_run(slab, [0.0, 40.0], 3 * 64 * 4096, 7, theta_o_bins=6, phi_bins=4)
    with pytest.raises(ValueError, match="more groups than the plan has"):
        assemble(short, whole, 1.0)


class _First(Exception):
    """Raised by the stand-in kernel call of the two tests below."""


def _watch(monkeypatch, name: str) -> dict:
    """Count the groups whose chunks are listed, and stop at the first call of
    ``sss.engine.<name>`` (recording the chunks it was given)."""
    from sss import engine

    seen: dict = {"groups": 0}
    real = engine.RunPlan.group_chunks

    def counted(self, j):
        seen["groups"] += 1
        return real(self, j)

    def first_call(plans, chunks, *args):
        seen["chunks"] = list(chunks)
        raise _First

    monkeypatch.setattr(engine.RunPlan, "group_chunks", counted)
    monkeypatch.setattr(engine, name, first_call)
    return seen


def test_run_groups_lists_chunks_a_slice_at_a_time(monkeypatch):
    """Planning a huge run does not list all its chunks before the first kernel call."""
    from sss import engine

    plan = plan_run(Stack([Layer(optical_depth=1.0, albedo=0.5)]), [0.0], 2**40, 1)
    seen = _watch(monkeypatch, "run_many")
    with pytest.raises(_First):
        run_groups(plan)
    per_call = engine._RUN_BATCHES * engine._batch_size(plan)
    assert seen["chunks"] == [(0, 0, c) for c in range(per_call)]
    assert seen["groups"] <= per_call // engine.GROUP_CHUNKS + 1


def test_waves_are_listed_as_they_run(monkeypatch):
    """The executor lists a wave's chunks when it runs it, not every job's up front."""
    from sss import engine

    slab = Stack([Layer(optical_depth=1.0, albedo=0.5)])
    jobs = [Job(k, p, tuple(p.groups())) for k, p in enumerate(
        [plan_run(slab, [0.0], 2**36, 1), plan_run(slab, [0.0], 2**36, 2)])]  # fmt: skip
    seen = _watch(monkeypatch, "run_many")
    with pytest.raises(_First):
        next(InProcessExecutor(1).run_waves(jobs))
    wave = InProcessExecutor.WAVE_CHUNKS
    assert seen["chunks"] == [(0, 0, c) for c in range(wave)]
    assert seen["groups"] <= wave // engine.GROUP_CHUNKS + 2


def test_split_cases_are_cut_into_consecutive_parts():
    """Parts of consecutive groups in reduction order, at least one per worker and at
    most JOB_GROUPS groups each; whole cases when there are enough of them."""
    from sss.executor import JOB_GROUPS, split_jobs

    slab = Stack([Layer(optical_depth=1.0, albedo=0.5)])
    big = plan_run(slab, [0.0, 30.0], 100 * 64 * 4096, 1)  # 100 groups per angle
    small = plan_run(slab, [0.0], 3 * 64 * 4096, 2)
    for plan, workers, parts in ((big, 2, 4), (big, 5, 5), (small, 2, 2), (small, 8, 3)):
        jobs = split_jobs([(0, plan)], workers)
        assert len(jobs) == parts
        assert [key for job in jobs for key in job.groups] == plan.groups()
        assert all(0 < len(job.groups) <= JOB_GROUPS for job in jobs)
        assert sum(job.photons for job in jobs) == plan.photons * plan.theta_i.size
    whole = split_jobs([(0, big), (1, small)], 2)
    assert [list(job.groups) for job in whole] == [big.groups(), small.groups()]


def test_large_tables_make_smaller_batches_and_waves_with_the_same_bits(monkeypatch):
    """Tally sizes: the planning arithmetic equals the arrays; tables too large for
    ``BATCH_CHUNKS`` slots in ``BATCH_BYTES`` get fewer chunks a call (at least one a
    thread), and the waves of a sweep stop at ``WAVE_BYTES`` of group tallies. Neither
    changes a bit of the tallies."""
    import numba

    from sss import engine

    slab = Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.5, n=1.4)])
    for est in ("binned", "next-event"):
        p = plan_run(slab, [0.0, 30.0], 10, 1, theta_o_bins=7, phi_bins=5, max_order=4,
                     estimator=est)  # fmt: skip
        assert engine._slot_bytes(p) == sum(a.nbytes for a in p.empty_tally(1))
    big = plan_run(slab, [0.0], 10, 1, theta_o_bins=200, phi_bins=100, max_order=20)
    slot = engine._slot_bytes(big)
    assert engine.BATCH_CHUNKS * slot > engine.BATCH_BYTES
    size = engine._batch_size(big)
    assert size >= numba.config.NUMBA_NUM_THREADS
    assert size == numba.config.NUMBA_NUM_THREADS or size * slot <= engine.BATCH_BYTES
    assert engine.memory_floor(200, 100, 20, 1, 1) >= slot * (size + 3)

    jobs = _jobs(5)  # 3 chunks a job, 15 in all
    want = {}
    for wave in InProcessExecutor(2).run_waves(jobs):
        want.update({job.case_index: tallies for job, tallies, _ in wave})
    monkeypatch.setattr(InProcessExecutor, "WAVE_BYTES", 2 * engine._slot_bytes(jobs[0].plan))
    calls = _count_calls(monkeypatch, "run_many")
    got = {}
    for wave in InProcessExecutor(2).run_waves(jobs):
        got.update({job.case_index: tallies for job, tallies, _ in wave})
    assert calls["n"] == 3  # two jobs (two groups) a wave
    for k in range(5):
        assert_same_tallies(got[k], want[k])


def _count_calls(monkeypatch, name: str) -> dict:
    """Count the calls of ``sss.engine.<name>``."""
    from sss import engine

    calls = {"n": 0}
    real = getattr(engine, name)

    def counted(*args, **kwargs):
        calls["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(engine, name, counted)
    return calls


def test_each_local_cluster_gives_its_workers_their_share_of_the_cores():
    """Workers get NUMBA_NUM_THREADS = cores // workers, also for a second cluster made in
    the same process (distributed writes its pre-spawn environment into this process's,
    where it would override the next cluster's share), and this process's own setting is
    left as it was."""
    import os

    pytest.importorskip("dask.distributed")
    from sss.executor import DaskExecutor

    cores = os.cpu_count() or 1
    before = os.environ.get("NUMBA_NUM_THREADS")
    for n in (1, 2):
        ex = DaskExecutor("local", n)
        try:
            seen = ex.worker_threads()
        finally:
            ex.close()
        assert len(seen) == n
        share = max(1, cores // n)
        assert all(v == share for v in seen.values()), seen
        assert os.environ.get("NUMBA_NUM_THREADS") == before


def test_jobs_hold_their_groups_as_a_range_for_any_photon_count():
    """A job's groups were a tuple of every (angle, group) key: a case of the most
    photons (2**26 groups an angle) took gigabytes to plan, and as much to ship to a
    Dask worker. They are now a GroupKeys range: the same keys, in the same order, of a
    few numbers whatever the photon count."""
    import pickle

    from sss.engine import MAX_PHOTONS, GroupKeys
    from sss.executor import split_jobs

    slab = Stack([Layer(optical_depth=1.0, albedo=0.5)])
    plan = plan_run(slab, [0.0, 30.0], 2**30 + 5, 1)  # 4097 groups an angle, the last short
    (job,) = split_jobs([(0, plan)], 1)
    assert isinstance(job.groups, GroupKeys) and len(pickle.dumps(job)) < len(
        pickle.dumps(tuple(plan.groups()))
    )
    assert len(pickle.dumps(job.groups)) < 200
    assert list(job.groups) == plan.groups() and len(job.groups) == 2 * 4097
    assert job.photons == 2 * plan.photons
    keys, listed = job.groups, plan.groups()
    for sl in (slice(3, 4100), slice(4095, 4099), slice(-5, None), slice(10, 2, -3)):
        assert list(keys[sl]) == listed[sl]
        part = Job(0, plan, keys[sl])
        assert part.photons == sum(plan.group_photons(j) for _, j in listed[sl])
    assert keys[4097] == (1, 0) and keys[-1] == (1, 4096)
    assert keys[2:5] == GroupKeys(4097, 2, 5) and hash(keys[2:5]) == hash(GroupKeys(4097, 2, 5))
    assert GroupKeys(5, 1, 3) == GroupKeys(6, 1, 3) and GroupKeys(5, 3, 6) != GroupKeys(6, 3, 6)
    with pytest.raises(IndexError):
        keys[2 * 4097]
    huge = plan_run(slab, [0.0, 30.0], MAX_PHOTONS, 1)
    jobs = split_jobs([(0, huge)], 1) + split_jobs([(0, huge), (1, huge)], 2)
    assert [len(j.groups) for j in jobs] == [2 * 2**26] * 3
    assert all(j.photons == 2 * MAX_PHOTONS for j in jobs)


def test_group_keys_empty_slices_of_any_step():
    """An empty slice of a GroupKeys is an empty GroupKeys, as for a list, whatever its
    step: a reversed empty slice at position 0 (``range(0, n)[-n - 1 :: -1]`` starts at
    -1) raised ValueError."""
    from sss.engine import GroupKeys

    keys = GroupKeys(3, 0, 7)
    listed = list(keys)
    bounds = (None, -10, -7, -3, -1, 0, 1, 3, 7, 10)
    for start in bounds:
        for stop in bounds:
            for step in (None, 1, -1, 2, -2):
                assert list(keys[start:stop:step]) == listed[start:stop:step]
    assert list(GroupKeys(3, 0, 0)[::-1]) == [] and len(GroupKeys(2, 0, 4)[-9::-1]) == 0


def test_group_keys_equality_is_that_of_their_lists_without_listing_them(monkeypatch):
    """GroupKeys of different group counts are equal exactly when their key lists are
    (compared in closed form: the lists of a plan of the most photons are gigabytes),
    and equal ones hash alike; every small range of counts 1-7 is compared."""
    import itertools

    from sss.engine import GroupKeys

    for n1, n2 in itertools.product([1, 2, 3, 5, 7], repeat=2):
        for s1, s2, length in itertools.product(range(12), range(12), range(14)):
            a, b = GroupKeys(n1, s1, s1 + length), GroupKeys(n2, s2, s2 + length)
            assert (a == b) is (list(a) == list(b)), (a, b)
            assert a != b or hash(a) == hash(b)

    def listed(self):
        raise AssertionError("the keys were listed")

    monkeypatch.setattr(GroupKeys, "__iter__", listed)
    big = GroupKeys(2**26, 0, 2**27)
    assert big != GroupKeys(2**26 + 1, 0, 2**27)
    assert GroupKeys(2**26, 5, 2**20) == GroupKeys(2**26 + 1, 5, 2**20)
