"""Executors: where the photon groups of a batch run (in-process threads or Dask).

The seam is small: an executor takes a list of :class:`Job` (a case's run plan and some
of its reduction groups) and yields ``(job, group tallies, seconds)`` as jobs finish.
Because every executor computes whole groups with :func:`sss.engine.run_groups` and the
caller reduces them with :func:`sss.engine.assemble`, results are bit-identical whichever
executor, worker count or thread count is used.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from .engine import GroupKeys, RunPlan

__all__ = [
    "Job",
    "InProcessExecutor",
    "DaskExecutor",
    "SchedulerError",
    "client_security",
    "tls_problem",
    "SCHEDULER_TIMEOUT_S",
    "split_jobs",
    "walk_identity",
    "JOB_GROUPS",
]


@dataclass(frozen=True)
class Job:
    """Part of a case: its run plan and the ``(angle, group)`` keys to compute.

    Attributes
    ----------
    case_index : int
        Index of the case in the batch.
    plan : RunPlan
        The case's run plan (:func:`sss.engine.plan_run`).
    groups : sequence of (int, int)
        ``(angle index, group index)`` keys of the groups this job computes, in
        reduction order: a :class:`sss.engine.GroupKeys` range (as :func:`split_jobs`
        makes them, for any photon count) or a tuple.
    """

    case_index: int
    plan: RunPlan
    groups: Sequence[tuple[int, int]]

    @property
    def photons(self) -> int:
        """Photons this job launches."""
        if isinstance(self.groups, GroupKeys):
            return self.groups.photons(self.plan)
        return sum(self.plan.group_photons(j) for _, j in self.groups)


#: Most groups in one job of a case cut into parts (about 17 million photons).
JOB_GROUPS = 64


def split_jobs(case_plans: Sequence[tuple[int, RunPlan]], workers: int) -> list[Job]:
    """Cut cases into jobs: whole cases, or parts of a case when cases are fewer than workers.

    A case that is cut becomes at least ``workers`` parts of consecutive groups in
    reduction order, each of at most :data:`JOB_GROUPS` groups. The part with an angle's
    first group sums its groups in its job (:class:`sss.engine.Reduced`) and the caller
    adds the other parts as they arrive (:func:`sss.engine.fold_groups`), so memory holds
    the few parts that finish out of order, not every group of a large case.

    Parameters
    ----------
    case_plans : sequence of (int, RunPlan)
        Case index and plan of each case to run.
    workers : int
        Number of parallel workers the jobs are for (>= 1).

    Returns
    -------
    list of Job
        The jobs, case by case in the given order, a case's parts in reduction order.
    """
    jobs = []
    split = len(case_plans) < workers
    for idx, plan in case_plans:
        groups = plan.group_keys()
        if not split or len(groups) == 1:
            jobs.append(Job(idx, plan, groups))
            continue
        n = len(groups)
        n_parts = min(n, max(workers, math.ceil(n / JOB_GROUPS)))
        for p in range(n_parts):
            jobs.append(Job(idx, plan, groups[n * p // n_parts : n * (p + 1) // n_parts]))
    return jobs


def walk_identity() -> tuple:
    """What the tallies of a given seed depend on besides the job itself: the walk's
    revision (:data:`sss.kernel.KERNEL_REVISION`), the chunk size and the random number
    generator. Workers of a cluster must agree with the client on it."""
    from .kernel import CHUNK_SIZE, KERNEL_REVISION
    from .rng import RNG_NAME

    return (KERNEL_REVISION, CHUNK_SIZE, RNG_NAME)


#: One job at a time per process: a worker with several threads (``dask worker``'s
#: default is one per core) would otherwise run several parallel kernels at once, each on
#: every numba thread (which numba's workqueue threading layer does not allow at all).
_JOB_LOCK = threading.Lock()


def run_job(job: Job, threads: int | None = None, progress=None, identity: tuple | None = None):
    """Compute a job's group tallies (runs on whichever worker gets the job).

    Parameters
    ----------
    job : Job
        The job.
    threads : int, optional
        Numba threads (the tallies do not depend on it).
    progress : callable, optional
        Called with the number of photons finished after each parallel batch.
    identity : tuple, optional
        The client's :func:`walk_identity`; a worker whose own differs (another sss
        installed there) refuses the job rather than compute other numbers.

    Returns
    -------
    tallies : dict
        The job's group tallies (:func:`sss.engine.run_groups`).
    seconds : float
        Wall-clock time of the computation, s.

    Raises
    ------
    RuntimeError
        When ``identity`` differs from this process's :func:`walk_identity`.
    """
    from .engine import run_groups

    mine = walk_identity()
    if identity is not None and tuple(identity) != mine:
        import socket

        raise RuntimeError(
            f"the worker on {socket.gethostname()} (pid {os.getpid()}) runs another sss walk: "
            f"kernel revision, chunk size and generator {mine}, this run {tuple(identity)}; "
            "install the same sss on the workers as on this machine"
        )
    with _JOB_LOCK:
        t0 = time.perf_counter()
        tallies = run_groups(job.plan, job.groups, threads=threads, progress=progress)
        return tallies, time.perf_counter() - t0


class InProcessExecutor:
    """Run jobs one after another in this process, on numba threads.

    Parameters
    ----------
    threads : int, optional
        Numba threads (default: all cores).
    """

    workers = 1

    def __init__(self, threads: int | None = None) -> None:
        self.threads = threads

    #: Chunks run between two hand-backs of finished jobs.
    WAVE_CHUNKS = 512
    #: At most this many bytes of group tallies started in one wave (large tables: fewer
    #: cases a wave, so that a sweep's memory does not grow with its table size times
    #: ``WAVE_CHUNKS``); a wave holds at least one chunk. The waves do not change the
    #: tallies.
    WAVE_BYTES = 128 << 20

    def run(
        self, jobs: Sequence[Job], progress: Callable[[int], None] | None = None
    ) -> Iterator[tuple[Job, dict, float]]:
        """Yield ``(job, tallies, seconds)`` for each job, in order."""
        for wave in self.run_waves(jobs, progress):
            yield from wave

    def run_waves(
        self,
        jobs: Sequence[Job],
        progress: Callable[[int], None] | None = None,
        finish: Callable[[list[tuple[Job, dict, float]]], Any] | None = None,
    ) -> Iterator[Any]:
        """Yield, after each wave of ``WAVE_CHUNKS`` chunks, the jobs it finished.

        Jobs of the same table layout share the kernel's parallel batches (many small
        sweep cases then keep every thread busy); jobs are handed back as they finish,
        as lists of ``(job, tallies, seconds)`` in job order, or as what ``finish`` makes
        of such a list.

        The waves run in a worker thread, one wave ahead of the caller: while the caller
        stores what one wave finished, the next one runs (the kernel releases the GIL).
        ``finish`` (e.g. the analytic tables of the finished cases) runs in the worker
        thread too, after its wave: numba's parallel regions then never run from two
        threads at once (which numba's workqueue threading layer does not allow).
        When the caller stops early (an exception, Ctrl-C), the worker stops after its
        current parallel batch.
        """
        from .engine import _slot_bytes, run_many

        size = self.WAVE_CHUNKS

        def waves() -> Iterator[tuple[list, list[int]]]:
            """The ``(job, angle, chunk)`` triples of the waves, listed as they are run,
            and the jobs whose last chunk each wave holds."""
            wave: list[tuple[int, int, int]] = []
            ends: list[int] = []
            held = 0  # bytes of the group tallies the wave has started
            for i, job in enumerate(jobs):
                slot = _slot_bytes(job.plan)
                for t, j in job.groups:
                    for k, c in enumerate(job.plan.group_chunks(j)):
                        if wave and (
                            len(wave) == size or (k == 0 and held + slot > self.WAVE_BYTES)
                        ):
                            yield wave, ends
                            wave, ends, held = [], [], 0
                        if k == 0 or not wave:
                            held += slot
                        wave.append((i, t, c))
                ends.append(i)
            if wave or ends:
                yield wave, ends

        outs: list[dict] = [{} for _ in jobs]
        stop = threading.Event()

        def tick(n: int) -> None:  # after each parallel batch
            if stop.is_set():
                raise _StoppedError
            if progress is not None:
                progress(n)

        def compute(item: tuple[list, list[int]]) -> Any:
            wave, ends = item
            local = sorted({i for i, _, _ in wave})
            index = {i: k for k, i in enumerate(local)}
            t0 = time.perf_counter()
            if wave:
                run_many(
                    [jobs[i].plan for i in local],
                    [(index[i], t, c) for i, t, c in wave],
                    [outs[i] for i in local],
                    self.threads,
                    tick,
                )
            seconds = (time.perf_counter() - t0) / max(1, len(local))
            finished = []
            for i in ends:  # the job's last chunk has run
                finished.append((jobs[i], outs[i], seconds))
                outs[i] = {}
            if not finished:
                return _NOTHING
            return finished if finish is None else finish(finished)

        ahead = _Ahead(compute, waves(), stop)
        try:
            for value in ahead:
                if value is not _NOTHING:
                    yield value
        finally:
            ahead.close()

    def close(self) -> None:
        """Nothing to release."""


class _StoppedError(Exception):
    """The consumer of :meth:`InProcessExecutor.run_waves` stopped early."""


_NOTHING = object()  # a wave that finished no job
_DONE = object()  # the worker's last item


class _Ahead:
    """``fn(x) for x in items``, computed in a worker thread one item ahead."""

    def __init__(self, fn: Callable[[Any], Any], items, stop: threading.Event) -> None:
        self._fn = fn
        self._items = iter(items)  # consumed in the worker thread
        self._q: queue.Queue = queue.Queue(maxsize=1)
        self._stop = stop
        self._thread = threading.Thread(target=self._work, name="sss-waves", daemon=True)
        self._thread.start()

    def _put(self, item: tuple[bool, Any]) -> None:
        """Hand ``item`` to the consumer; give up once it has stopped."""
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def _work(self) -> None:
        try:
            for x in self._items:
                if self._stop.is_set():
                    return
                self._put((True, self._fn(x)))
        except _StoppedError:
            return
        except BaseException as exc:  # noqa: BLE001 (handed to the consumer)
            self._put((False, exc))
            return
        self._put((True, _DONE))

    def __iter__(self) -> Iterator[Any]:
        while True:
            ok, value = self._q.get()
            if not ok:
                raise value
            if value is _DONE:
                return
            yield value

    def close(self) -> None:
        """Stop the worker (after its current parallel batch) and wait for it."""
        self._stop.set()
        self._thread.join()


def _worker_threads() -> int:
    import numba

    return numba.config.NUMBA_NUM_THREADS


def _quiet_logs() -> None:
    logging.getLogger("distributed").setLevel(logging.ERROR)


def _no_lost_connection(record: logging.LogRecord) -> bool:
    """Drop a client-side "Exception in callback" record of the event loop whose exception
    is a closed connection (``distributed``'s ``as_completed`` gathering a result while
    the scheduler goes away logs it with its traceback, depending on timing): the run
    reports a lost scheduler itself, in one line."""
    exc = record.exc_info[1] if record.exc_info else None
    if exc is None:
        return True
    from distributed.comm.core import CommClosedError

    return not isinstance(exc, CommClosedError)


#: Seconds :class:`DaskExecutor` waits by default for a scheduler at an address to
#: answer, and then again for its first worker to join; also how long a cluster that
#: lost all its workers mid-run waits for one to join.
SCHEDULER_TIMEOUT_S = 10.0

#: Seconds between two counts of the cluster's workers while :class:`DaskExecutor`
#: waits for a job to finish.
WORKER_CHECK_S = 1.0

#: Seconds a LocalCluster may have no worker while jobs are left before the run fails:
#: its nanny restarts a worker that died, but gives it up if it is not back within
#: distributed's ``lost-worker-timeout`` (15 s by default), and none comes back then.
LOCAL_WORKER_TIMEOUT_S = 60.0


def _timeout_errors() -> tuple[type[BaseException], ...]:
    """What a Dask call that ran out of time raises: asyncio's timeout is the built-in
    TimeoutError from Python 3.11 on, not before."""
    import asyncio

    return (TimeoutError, asyncio.TimeoutError)


class SchedulerError(RuntimeError):
    """A Dask scheduler that cannot run jobs: it does not answer, or no worker joins it."""


def dask_setup(worker) -> None:  # noqa: ANN001 (a distributed.Worker)
    """Preload of the LocalCluster's workers: they ignore SIGINT, and do not log the
    traceback of a job that failed (the client reports it).

    Ctrl-C at a terminal signals the whole process group, the workers too; the client
    process alone handles it (it stores what is finished and shuts the cluster down),
    so that the workers do not print tracebacks of their own. Applies to workers that
    the nanny restarts, too.

    Parameters
    ----------
    worker : distributed.Worker
        The starting worker (unused).
    """
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.getLogger("distributed.worker").addFilter(_no_compute_failed)


def _no_compute_failed(record: logging.LogRecord) -> bool:
    """Drop a worker's "Compute Failed" log record (a job's traceback, printed by the
    LocalCluster's worker on this terminal): the client raises the job's exception, which
    ``run_sim.py`` reports in one line (its traceback with ``SSS_DEBUG=1``)."""
    return not str(record.msg).startswith("Compute Failed")


def client_security(address: str):  # noqa: ANN201 (a distributed.security.Security)
    """The security settings a ``distributed.Client`` of ``address`` uses when given none:
    those of the Dask config's security loader, else of its ``distributed.comm.tls``
    keys (certificates for a ``tls://`` scheduler).

    Parameters
    ----------
    address : str
        Scheduler address, e.g. ``tls://HOST:PORT``.

    Returns
    -------
    distributed.security.Security
        The settings.
    """
    from distributed.security import Security

    try:
        from distributed.client import _maybe_call_security_loader
    except ImportError:  # distributed without security loaders
        security = None
    else:
        security = _maybe_call_security_loader(address)
    return Security() if security is None else security


def tls_problem(address: str) -> str | None:
    """Why a ``tls://`` address cannot be reached with the Dask config's settings (it has
    no TLS certificates), or None (also for any other scheme).

    Parameters
    ----------
    address : str
        Scheduler address.

    Returns
    -------
    str or None
        The problem, naming the Dask config keys to set.
    """
    if not address.startswith("tls://"):
        return None
    if client_security(address).get_connection_args("client")["ssl_context"] is not None:
        return None
    return (
        "a tls:// scheduler needs TLS certificates in the Dask config "
        "(distributed.comm.tls.ca-file, distributed.comm.tls.client.cert and .key, e.g. "
        "in ~/.config/dask/distributed.yaml or DASK_DISTRIBUTED__COMM__TLS__CA_FILE); "
        "none are set"
    )


async def _handshake(address: str, timeout: float, security=None) -> None:  # noqa: ANN001
    """Open and close a connection to the Dask server at ``address``, in ``timeout`` s,
    with the connection arguments of ``security`` (a ``distributed.security.Security``;
    default: :func:`client_security`, which a ``tls://`` address needs).

    ``distributed.Client``'s timeout does not bound the handshake: a server that accepts
    the connection and never answers (a dashboard's port, say) would keep it waiting
    forever (dask/distributed#8071).
    """
    import asyncio

    from distributed.comm import connect

    if security is None:
        security = client_security(address)
    args = security.get_connection_args("client")
    comm = await asyncio.wait_for(connect(address, timeout=timeout, **args), timeout)
    await comm.close()


class DaskExecutor:
    """Run jobs as Dask tasks on an embedded LocalCluster or an existing cluster.

    Parameters
    ----------
    scheduler : str
        ``"local"`` starts a LocalCluster on this machine (loopback only) with
        ``workers`` processes, each with ``NUMBA_NUM_THREADS`` set to its share of the
        cores (also a worker that the nanny restarts after it died) and ignoring SIGINT
        (:func:`dask_setup`); any other value is the address of a running scheduler
        (``tcp://HOST:PORT``), whose workers use the numba threads they were started with.
    workers : int, optional
        Worker processes of the LocalCluster (default: 2, or the core count if smaller).
        More workers than cores share them, with one numba thread each (``run_sim.py``
        allows at most the core count).
    timeout : float, optional
        With an address: seconds to wait for the scheduler to answer, then, if it has no
        worker, for one to join, and, while jobs run, for a worker to join a cluster that
        has none left or whose scheduler stopped answering (s; default
        :data:`SCHEDULER_TIMEOUT_S`, 10 s each). A LocalCluster, whose nanny restarts a
        worker that died, waits :data:`LOCAL_WORKER_TIMEOUT_S` for one instead.
    log : callable, optional
        Called with a line of text before waiting for a worker to join.

    Raises
    ------
    SchedulerError
        When the scheduler does not answer within ``timeout``, or no worker joins it
        within ``timeout`` more; from :meth:`run`, when no worker was seen for
        ``timeout`` (:data:`LOCAL_WORKER_TIMEOUT_S` on a LocalCluster) while jobs were left.

    Notes
    -----
    The LocalCluster's workers get ``NUMBA_NUM_THREADS`` through the nanny's ``env``,
    which outranks the environment they inherit; this process's environment is not
    changed (two clusters open at once leave it as it was).
    """

    def __init__(
        self,
        scheduler: str,
        workers: int | None = None,
        timeout: float = SCHEDULER_TIMEOUT_S,
        log: Callable[[str], None] | None = None,
    ) -> None:
        from dask.distributed import Client

        self._timeout = timeout if scheduler != "local" else LOCAL_WORKER_TIMEOUT_S
        self._log = log
        self._cluster = self._start_local(workers) if scheduler == "local" else None
        client = None
        try:  # nothing left running on a failure
            if self._cluster is not None:
                client = Client(self._cluster)
            else:
                client = self._connect(scheduler, timeout, log)
            info = client.scheduler_info()
        except BaseException:
            try:
                if client is not None:
                    client.close()
            except Exception:  # noqa: BLE001 (the first failure is the one to report)
                pass
            finally:
                if self._cluster is not None:
                    self._cluster.close()
            raise
        self.client = client
        self.workers = max(1, len(info.get("workers", {})))
        logging.getLogger("tornado.application").addFilter(_no_lost_connection)

    def _start_local(self, workers: int | None):
        """Start the LocalCluster; its workers (and those the nanny restarts) get their
        share of the cores as ``NUMBA_NUM_THREADS``, this process's environment is left
        as it is."""
        from dask.distributed import LocalCluster

        cores = os.cpu_count() or 1
        n = workers or min(2, cores)
        return LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            # its HTTP server (metrics, no dashboard) on a free port: no warning
            # when another cluster holds the default one
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
            preload=[__name__],  # dask_setup: the workers ignore SIGINT
            # the nanny's env outranks this process's environment and the dask config,
            # also in a worker it restarts; set in the worker before numba is imported
            env={"NUMBA_NUM_THREADS": str(max(1, cores // n))},
        )

    def _connect(self, scheduler: str, timeout: float, log):
        """A client of the scheduler at ``scheduler`` that has at least one worker."""
        import asyncio

        from dask.distributed import Client

        timeouts = (OSError, *_timeout_errors())
        t0 = time.monotonic()
        security = client_security(scheduler)
        try:
            # in a thread of its own (also when the caller's thread runs an event loop), a
            # daemon: Ctrl-C while it waits leaves at once, nothing waits for the handshake
            failed: list[BaseException] = []

            def handshake() -> None:
                try:
                    asyncio.run(_handshake(scheduler, timeout, security))
                except BaseException as exc:  # noqa: BLE001 (raised in the caller's thread)
                    failed.append(exc)

            thread = threading.Thread(target=handshake, name="sss-handshake", daemon=True)
            thread.start()
            thread.join()
            if failed:
                raise failed[0]
            client = Client(
                scheduler,
                timeout=max(1.0, timeout - (time.monotonic() - t0)),
                security=security,
            )
        except timeouts as exc:
            if time.monotonic() - t0 < 0.9 * timeout:  # an answer, but not a scheduler's
                raise SchedulerError(
                    f"no Dask scheduler there ({type(exc).__name__}: {exc}; check that this "
                    "is the scheduler's address, not its dashboard's)"
                ) from None
            raise SchedulerError(
                f"no Dask scheduler answered within {timeout:g} s (check that it is running "
                "and that this is its address, the scheduler's, not its dashboard's)"
            ) from None
        try:
            if not client.scheduler_info().get("workers"):
                if log is not None:
                    log(f"waiting up to {timeout:g} s for a worker to join {scheduler} ...")
                client.wait_for_workers(1, timeout=timeout)
        except timeouts[1:]:
            client.close()
            raise SchedulerError(
                f"the scheduler has no worker (none joined within {timeout:g} s; start "
                f"workers, e.g. 'dask worker {scheduler}')"
            ) from None
        except BaseException:
            client.close()
            raise
        return client

    def worker_threads(self) -> dict:
        """``{worker address: NUMBA_NUM_THREADS}`` as seen by each worker."""
        return self.client.run(_worker_threads)

    def run(
        self, jobs: Sequence[Job], progress: Callable[[int], None] | None = None
    ) -> Iterator[tuple[Job, dict, float]]:
        """Submit every job; yield ``(job, tallies, seconds)`` as they complete."""
        from dask.distributed import as_completed

        futures = {}
        identity = walk_identity()
        for job in jobs:
            fut = self.client.submit(run_job, job, identity=identity, pure=False)
            futures[fut] = job
        # results gathered by as_completed itself: this thread then waits only on its
        # condition, where Ctrl-C is safe (in distributed's sync() it may log a traceback)
        done = as_completed(futures, with_results=True)
        while self._wait(done):
            fut, result = next(done)
            if isinstance(result, BaseException):  # cancelled: e.g. the scheduler was lost
                reason = getattr(result, "reason", type(result).__name__)
                raise RuntimeError(f"Dask cancelled a job (reason: {reason})") from result
            tallies, seconds = result
            job = futures[fut]
            if progress is not None:
                progress(job.photons)
            yield job, tallies, seconds

    def run_waves(
        self,
        jobs: Sequence[Job],
        progress: Callable[[int], None] | None = None,
        finish: Callable[[list[tuple[Job, dict, float]]], Any] | None = None,
    ) -> Iterator[Any]:
        """:meth:`run`, one finished job per list (jobs finish one at a time here), or
        what ``finish`` makes of the list (run here, in the caller's thread)."""
        for item in self.run(jobs, progress):
            yield [item] if finish is None else finish([item])

    def _wait(self, done) -> bool:  # noqa: ANN001 (a distributed.as_completed)
        """Wait until ``done`` has a finished job (True) or none is left (False).

        The cluster's workers are counted every :data:`WORKER_CHECK_S` s of waiting;
        once none is seen (none left, or the scheduler does not answer the count within
        the executor's timeout), the wait goes on for that timeout (a worker that joins
        meanwhile takes over the jobs), then raises :class:`SchedulerError`. Without this,
        a cluster whose workers all left (killed, or their batch jobs ended) waited
        forever. On a LocalCluster the timeout is :data:`LOCAL_WORKER_TIMEOUT_S`, beyond
        the time its nanny takes to restart a worker or give it up.
        """
        gone = None  # when no worker was first seen
        check = time.monotonic() + WORKER_CHECK_S
        while not done.has_ready():
            if done.is_empty():
                return False
            now = time.monotonic()
            if now >= check:
                check = now + WORKER_CHECK_S
                n = self._count_workers()
                if n is None or n > 0:
                    gone = None
                elif gone is None:
                    gone = now
                    if self._log is not None:
                        why = (
                            ""
                            if self._cluster is not None
                            else " (or its scheduler does not answer)"
                        )
                        self._log(
                            f"the cluster has no worker left{why}; waiting up to "
                            f"{self._timeout:g} s for one ..."
                        )
                elif now - gone >= self._timeout:
                    why = (
                        "its workers died and were not restarted"
                        if self._cluster is not None
                        else "all workers left the cluster, or its scheduler stopped answering"
                    )
                    raise SchedulerError(f"no worker for {self._timeout:g} s ({why})")
            with done.thread_condition:
                done.thread_condition.wait(timeout=0.1)
        return True

    def _count_workers(self) -> int | None:
        """The cluster's workers (0 when the scheduler does not answer within
        ``timeout``), or None when the connection is gone (a lost scheduler: its
        cancelled jobs then end the run)."""
        if self.client.status != "running":
            return None
        try:  # Client.nthreads() has no timeout: a stopped scheduler would block it
            ncores = self.client.sync(self.client.scheduler.ncores, callback_timeout=self._timeout)
        except _timeout_errors():
            return 0
        except Exception:  # noqa: BLE001 (a lost scheduler; reported by the jobs)
            return None
        return len(ncores)

    def close(self) -> None:
        """Close the client and, if embedded, the cluster (also if the client fails to).

        An embedded cluster's workers log errors only from here on, and the client
        nothing while it closes: closing them while they run a job (after Ctrl-C, or an
        error), or ending the client's attempts to reconnect to a lost scheduler, is no
        news to report.
        """
        try:
            if self._cluster is not None:
                try:
                    self.client.run(_quiet_logs)
                except Exception:  # noqa: BLE001 (only decides some log lines)
                    pass
            log = logging.getLogger("distributed.client")
            level = log.level
            log.setLevel(logging.CRITICAL)  # not its reconnection attempts, cancelled here
            try:
                self.client.close()
            finally:
                log.setLevel(level)
        finally:
            if self._cluster is not None:
                self._cluster.close()
