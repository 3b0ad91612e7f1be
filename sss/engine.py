"""The engine: run the random walk for a stack and assemble the :class:`Result`.

Data flow: :func:`plan_run` validates the arguments and fixes the layout of chunks and
reduction groups (:class:`RunPlan`); :func:`run_groups` runs the chunks of any set of
groups on numba threads; :func:`assemble` reduces group tallies in canonical order into a
:class:`~sss.result.Result`. :func:`simulate` does all three in-process; the batch layer
can hand groups to other executors and get the same bits back.
"""

from __future__ import annotations

import functools
import itertools
import math
import numbers
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace

import numba
import numpy as np

from . import kernel
from .analytic import omega_perp
from .checks import check_int
from .escape import escape_tables
from .fresnel import _fresnel_reflectance
from .result import Result
from .rng import RNG_NAME
from .stack import Stack, check_stack

__all__ = [
    "simulate",
    "plan_run",
    "run_groups",
    "assemble",
    "simulate_to_precision",
    "run_many",
    "table_relative_error",
    "RunPlan",
    "GroupKeys",
    "GROUP_CHUNKS",
    "DEFAULT_MAX_INTERACTIONS",
    "MAX_PHOTONS",
    "REDUCED",
    "Reduced",
    "fold_groups",
]

#: Table estimators: exit binning (bin averages) and, in addition, next-event (bin centres).
ESTIMATORS = ("binned", "next-event")

#: Largest ``|g|`` of a layer for the next-event estimator. Each scattering event scores
#: the phase function toward every table direction, whose peak value grows like
#: ``1 / (1 - |g|)^2``: the estimator stays unbiased, but its relative variance grows
#: alike, and at ``|g| = 0.999`` runs of 1e6 photons were off by factors of 2 to 5 with
#: standard errors that did not show it (rare packets near a table direction carry the
#: mean). At 0.95, 16 runs of 2e4 photons all agreed with the binned tables within 3
#: standard errors; at 0.99 up to 3 of 16 did not (use more photons there).
NEE_MAX_ABS_G = 0.99

#: Chunks per reduction group (fixed: part of the result's identity, see RunPlan).
GROUP_CHUNKS = 64

#: Chunks per parallel kernel call (any value gives the same tallies): at least
#: ``BATCH_CHUNKS``, and up to ``BATCH_CHUNKS_MAX`` while their tally slots take at most
#: ``BATCH_BYTES``. Fewer, larger calls cost less Python between them; in a batch run
#: that stores results while the kernel runs, each call also waits for the GIL. Tables so
#: large that ``BATCH_CHUNKS`` slots exceed ``BATCH_BYTES`` get fewer chunks a call, but
#: at least one per numba thread.
BATCH_CHUNKS = 64
BATCH_CHUNKS_MAX = 128
BATCH_BYTES = 16 << 20
#: Chunks a thread takes at a time within a call (numba's parallel chunk size): 1, so
#: that threads slowed by other work (storing results) do not hold up the others.
PARALLEL_CHUNKSIZE = 1

#: Default cap on events per photon (scatterings and internal reflections: a clear slab
#: near its critical angle reflects a packet about 1/(1 - F) times); the weight still
#: alive there is counted in ``ledger["truncated"]``.
DEFAULT_MAX_INTERACTIONS = 1_000_000

_STREAM_STRIDE = 2**32

#: Most photons per incident angle: chunk ``c`` of angle ``t`` draws from stream
#: ``t * 2**32 + c``, so an angle may have at most ``2**32`` chunks (more would reuse the
#: streams of the next angle).
MAX_PHOTONS = _STREAM_STRIDE * kernel.CHUNK_SIZE


def _check_progress(progress) -> None:
    """Refuse a ``progress`` that is neither None nor callable (before anything runs)."""
    if progress is not None and not callable(progress):
        raise TypeError(
            f"progress must be None or a callable taking the photons done, got {progress!r}"
        )


def _all_real(values) -> bool:
    """Whether every item is a real number (booleans are not)."""
    return all(isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_)) for v in values)


def _check_theta_i(theta_i) -> np.ndarray:
    if isinstance(theta_i, numbers.Real) and not isinstance(theta_i, bool):
        theta_i = [theta_i]
    if isinstance(theta_i, (str, bytes)) or not isinstance(theta_i, (Sequence, np.ndarray)):
        raise ValueError(
            f"theta_i must be a number or a list of numbers (degrees), got {theta_i!r}"
        )
    if np.ma.is_masked(theta_i):  # np.asarray would run the hidden values
        raise ValueError(
            f"theta_i must not hold masked angles (degrees in [0, 90)), got {theta_i!r}"
        )
    try:
        arr = np.asarray(theta_i)
    except (TypeError, ValueError):  # ragged nesting
        arr = np.empty((0, 0))
    if arr.ndim != 1 or not (arr.size == 0 or arr.dtype.kind in "iuf" or _all_real(theta_i)):
        raise ValueError(
            "theta_i must be a number or a flat list of numbers (degrees in [0, 90)), "
            f"got {theta_i!r}"
        )
    try:
        arr = arr.astype(np.float64)
    except OverflowError:  # an int beyond the float range (10**400)
        raise ValueError(
            "theta_i outside allowed range [0, 90) degrees: it holds an integer beyond the "
            "float range"
        ) from None
    if arr.size == 0:
        raise ValueError("theta_i must hold at least one angle (degrees in [0, 90))")
    bad = arr[~((arr >= 0.0) & (arr < 90.0))]
    if bad.size:
        raise ValueError(f"theta_i = {bad[0]} outside allowed range [0, 90) degrees")
    return arr


class GroupKeys(Sequence):
    """Consecutive ``(angle index, group index)`` keys of a plan in reduction order
    (angle by angle, groups in order): positions ``start .. stop - 1`` of that order, with
    ``n_groups`` groups an angle, held as the range, not as a list (a plan of the most
    photons has 2**26 groups an angle).

    A read-only sequence of tuples: ``len``, iteration, indexing and slices (a slice of
    step 1 is a ``GroupKeys``). Equal to another ``GroupKeys`` of the same keys, as
    ``range`` objects are; compare with a list or tuple through ``list(keys)``.
    """

    __slots__ = ("n_groups", "start", "stop")

    def __init__(self, n_groups: int, start: int, stop: int) -> None:
        if n_groups < 1 or not 0 <= start <= stop:
            raise ValueError(f"GroupKeys({n_groups}, {start}, {stop}): need n_groups >= 1 "
                             "and 0 <= start <= stop")  # fmt: skip
        self.n_groups = int(n_groups)
        self.start = int(start)
        self.stop = int(stop)

    def __len__(self) -> int:
        return self.stop - self.start

    def __getitem__(self, i):  # noqa: ANN001, ANN204 (int or slice)
        positions = range(self.start, self.stop)[i]  # IndexError, TypeError as range's
        if isinstance(positions, range):
            if not positions:  # of any step (a reversed one may start at -1)
                return GroupKeys(self.n_groups, self.start, self.start)
            if positions.step == 1 or len(positions) == 1:
                return GroupKeys(self.n_groups, positions.start, positions.start + len(positions))
            return [divmod(p, self.n_groups) for p in positions]
        return divmod(positions, self.n_groups)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        for p in range(self.start, self.stop):
            yield divmod(p, self.n_groups)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GroupKeys):
            return NotImplemented
        if len(self) != len(other):
            return False
        if not len(self):
            return True
        if self.n_groups == other.n_groups:
            return self.start == other.start
        # of different group counts, the keys are equal only while neither passes an
        # angle's last group (the next key differs there): same first key, no wrap
        first = self[0]
        return first == other[0] and first[1] + len(self) <= min(self.n_groups, other.n_groups)

    def __hash__(self) -> int:  # equal key sequences share their length and ends
        return hash((len(self), self[0], self[-1]) if len(self) else ())

    def __repr__(self) -> str:
        return f"GroupKeys(n_groups={self.n_groups}, start={self.start}, stop={self.stop})"

    def __reduce__(self) -> tuple:  # pickles as its three numbers
        return (GroupKeys, (self.n_groups, self.start, self.stop))

    def photons(self, plan: RunPlan) -> int:
        """Photons of these groups of ``plan`` (every group is full but the last of each
        angle): the sum of :meth:`RunPlan.group_photons` over the keys, without listing
        them."""
        g = self.n_groups
        last = self.stop // g - self.start // g  # keys whose group is an angle's last
        full = GROUP_CHUNKS * kernel.CHUNK_SIZE
        return (len(self) - last) * full + last * plan.group_photons(g - 1)


@dataclass(frozen=True)
class RunPlan:
    """A validated run: the stack as kernel arrays and the fixed chunk/group layout.

    The photons of incident angle ``t`` are cut into ``n_chunks`` chunks of
    :data:`sss.kernel.CHUNK_SIZE` (the last may be shorter); chunk ``c`` draws from
    random stream ``t * 2**32 + c``. Consecutive chunks form *groups* of
    :data:`GROUP_CHUNKS`: a group's tally is the sum of its chunks in chunk order, and the
    angle's total is the sum of its groups in group order (added as they complete, see
    :class:`Reduced`). Any executor that computes whole groups (threads, processes, Dask
    workers) therefore reproduces the in-process result bit for bit.

    Built by :func:`plan_run`; the attributes are the checked arguments of
    :func:`simulate` and the stack's kernel arrays.

    Attributes
    ----------
    stack : Stack
        The layered medium.
    theta_i : numpy.ndarray
        Incident polar angles, degrees in [0, 90), ``(T,)``.
    cos_i : numpy.ndarray
        Their cosines (dimensionless), ``(T,)``.
    photons : int
        Photons per incident angle.
    seed : int
        Seed of the random streams.
    theta_o_bins, phi_bins : int
        Table bins ``O`` over polar angle [0, 90] degrees and ``P`` over the folded
        relative azimuth [0, 180] degrees.
    max_order : int
        Scattering-order entries ``K`` (the last collects orders ``>= K``).
    max_interactions : int
        Cap on events per photon: scatterings and internal (Fresnel) reflections.
    tau, albedo, g : numpy.ndarray
        Per layer, ``(L,)``: optical depth (dimensionless, ``inf`` for a semi-infinite
        last layer), single-scattering albedo and Henyey-Greenstein asymmetry
        (dimensionless).
    n : numpy.ndarray
        Refractive indices ``[n_above, n_0, ..., n_{L-1}, n_below]`` (dimensionless),
        ``(L + 2,)``.
    estimator : str
        ``"binned"`` or ``"next-event"``.
    esc_top, esc_bottom : numpy.ndarray
        Packed escape tables ``(L, 10, O)`` toward the bin-centre directions above and
        below (:meth:`sss.escape.EscapeTables.pack`); zero placeholders ``(1, 10, 1)``
        unless ``estimator == "next-event"``.
    cos_phi, sin_phi : numpy.ndarray
        Cosine and sine of the azimuth bin centres, ``(P,)``; zero placeholders ``(1,)``
        unless ``estimator == "next-event"``.
    """

    stack: Stack
    theta_i: np.ndarray
    cos_i: np.ndarray
    photons: int
    seed: int
    theta_o_bins: int
    phi_bins: int
    max_order: int
    max_interactions: int
    tau: np.ndarray
    albedo: np.ndarray
    g: np.ndarray
    n: np.ndarray
    estimator: str = "binned"
    esc_top: np.ndarray = field(default_factory=lambda: np.zeros((1, 10, 1)))
    esc_bottom: np.ndarray = field(default_factory=lambda: np.zeros((1, 10, 1)))
    cos_phi: np.ndarray = field(default_factory=lambda: np.zeros(1))
    sin_phi: np.ndarray = field(default_factory=lambda: np.zeros(1))

    @property
    def theta_o_edges(self) -> np.ndarray:
        """Polar bin edges of the tables, degrees (read-only)."""
        return _table_grid(self.theta_o_bins, self.phi_bins)[0]

    @property
    def phi_edges(self) -> np.ndarray:
        """Relative-azimuth bin edges of the tables, degrees (read-only)."""
        return _table_grid(self.theta_o_bins, self.phi_bins)[1]

    @property
    def nee(self) -> bool:
        """Whether the next-event estimator is scored too."""
        return self.estimator == "next-event"

    @property
    def n_chunks(self) -> int:
        """Chunks per incident angle."""
        return math.ceil(self.photons / kernel.CHUNK_SIZE)

    @property
    def n_groups(self) -> int:
        """Groups per incident angle."""
        return math.ceil(self.n_chunks / GROUP_CHUNKS)

    def groups(self) -> list[tuple[int, int]]:
        """Every ``(angle index, group index)`` in reduction order."""
        return list(self.group_keys())

    def group_keys(self) -> GroupKeys:
        """:meth:`groups` as a :class:`GroupKeys` range (no list, for any photon count)."""
        return GroupKeys(self.n_groups, 0, self.theta_i.size * self.n_groups)

    def iter_groups(self) -> Iterator[tuple[int, int]]:
        """:meth:`groups`, one at a time."""
        return iter(self.group_keys())

    def group_chunks(self, j: int) -> range:
        """The chunks of group ``j`` of an angle."""
        return range(j * GROUP_CHUNKS, min((j + 1) * GROUP_CHUNKS, self.n_chunks))

    def group_photons(self, j: int) -> int:
        """Photons in group ``j`` of an angle."""
        size = GROUP_CHUNKS * kernel.CHUNK_SIZE
        return min((j + 1) * size, self.photons) - j * size

    def chunk_photons(self, c: int) -> int:
        """Photons in chunk ``c`` of an angle."""
        return min(kernel.CHUNK_SIZE, self.photons - c * kernel.CHUNK_SIZE)

    def empty_tally(self, batch: int | None = None) -> tuple[np.ndarray, ...]:
        """Zeroed tally arrays of one group (or uninitialized slots of ``batch`` chunks,
        which :func:`sss.kernel.run_block` zeroes itself).

        ``(tab, order, scalars, absorbed, nee_tab, nee_order)`` with the layouts of
        :mod:`sss.kernel`; the next-event arrays are placeholders of size 1 when that
        estimator is off.
        """
        o, p, k, L = self.theta_o_bins, self.phi_bins, self.max_order, self.tau.size
        lead = () if batch is None else (batch,)
        make = np.zeros if batch is None else np.empty
        eo, ep, ek = (o, p, k) if self.nee else (1, 1, 1)
        return (
            make((*lead, o, p, 8)),
            make((*lead, 2, k, o, p)),
            make((*lead, kernel.N_SCALARS)),
            make((*lead, 2, L)),
            make((*lead, 8, eo, ep)),
            make((*lead, 2, ek, eo, ep)),
        )


def plan_run(
    stack: Stack,
    theta_i,
    photons: int,
    seed: int,
    theta_o_bins: int = 18,
    phi_bins: int = 18,
    max_order: int = 10,
    max_interactions: int = DEFAULT_MAX_INTERACTIONS,
    estimator: str = "binned",
) -> RunPlan:
    """Validate the arguments of :func:`simulate` and lay out chunks and groups.

    Parameters
    ----------
    stack : Stack
        The layered medium.
    theta_i : float or sequence of float
        Incident polar angles in degrees, each in [0, 90).
    photons : int
        Photons per incident angle, 1..:data:`MAX_PHOTONS`.
    seed : int
        Seed of the random streams, in [0, 2**63 - 1].
    theta_o_bins : int
        Uniform polar bins over [0, 90] degrees (1..1000).
    phi_bins : int
        Uniform relative-azimuth bins over the folded [0, 180] degrees (1..1000).
    max_order : int
        Scattering orders tallied separately, the last collecting ``>= max_order``
        (1..1000).
    max_interactions : int
        Cap on events per photon, scatterings and internal (Fresnel) reflections
        (>= 1).
    estimator : {"binned", "next-event"}
        Table estimator (see :func:`simulate`); ``"next-event"`` needs
        ``|g| <= NEE_MAX_ABS_G`` in every layer and computes the escape tables.

    Returns
    -------
    RunPlan
        The checked run and its chunk/group layout.

    Raises
    ------
    ValueError
        Naming the argument and its allowed range.
    """
    check_stack(stack)
    stack.check_simulable()
    angles = _check_theta_i(theta_i)
    if not isinstance(estimator, str) or estimator not in ESTIMATORS:
        raise ValueError(f"estimator = {estimator!r}: allowed {', '.join(ESTIMATORS)}")
    tau, albedo, g, n = stack.arrays()
    extra = {}
    if estimator == "next-event":
        for k, gk in enumerate(g):
            if abs(gk) > NEE_MAX_ABS_G:
                raise ValueError(
                    f"layer {k}: g = {gk} outside allowed range [-{NEE_MAX_ABS_G}, "
                    f"{NEE_MAX_ABS_G}] for estimator = 'next-event' (its variance grows like "
                    "1 / (1 - |g|)^2; use the binned estimator)"
                )
        o = check_int("theta_o_bins", theta_o_bins, 1, 1000)
        p = check_int("phi_bins", phi_bins, 1, 1000)
        centres = (np.arange(o) + 0.5) * (90.0 / o)
        phi = np.radians((np.arange(p) + 0.5) * (180.0 / p))
        extra = {
            "esc_top": escape_tables(stack, centres, "top").pack(),
            "esc_bottom": escape_tables(stack, centres, "bottom").pack(),
            "cos_phi": np.cos(phi),
            "sin_phi": np.sin(phi),
        }
    return RunPlan(
        stack=stack,
        theta_i=angles,
        cos_i=np.cos(np.radians(angles)),
        photons=check_int("photons", photons, 1, MAX_PHOTONS),
        seed=check_int("seed", seed, 0, 2**63 - 1),
        theta_o_bins=check_int("theta_o_bins", theta_o_bins, 1, 1000),
        phi_bins=check_int("phi_bins", phi_bins, 1, 1000),
        max_order=check_int("max_order", max_order, 1, 1000),
        max_interactions=check_int("max_interactions", max_interactions, 1, 2**63 - 1),
        tau=tau,
        albedo=albedo,
        g=g,
        n=n,
        estimator=estimator,
        **extra,
    )


def check_threads(threads: int | None) -> int | None:
    """Validate a thread count against ``numba.config.NUMBA_NUM_THREADS``.

    Parameters
    ----------
    threads : int or None
        Numba threads, 1..``numba.config.NUMBA_NUM_THREADS``; None for all.

    Returns
    -------
    int or None
        The count as an ``int``, or None.

    Raises
    ------
    ValueError
        Naming the allowed range.
    """
    if threads is None:
        return None
    return check_int("threads", threads, 1, numba.config.NUMBA_NUM_THREADS)


class Reduced:
    """Groups ``0 .. count - 1`` of one incident angle, already added in group order.

    A tally dict (see :func:`run_groups`) holds it under ``(REDUCED, t)``: a group that
    completes while it is the next one of its angle is added into it and dropped, so a
    run keeps only a few group tallies however many photons it has. The additions are
    those :func:`assemble` makes (group 0, then each later group added in group order),
    so the result has the same bits.

    Attributes
    ----------
    count : int
        Groups summed (``0 .. count - 1``).
    tally : tuple of numpy.ndarray
        Their sum, laid out as one group's tally (:meth:`RunPlan.empty_tally`).
    """

    __slots__ = ("count", "tally")

    def __init__(self, tally: tuple[np.ndarray, ...]) -> None:
        self.count = 1
        self.tally = tally

    def __getstate__(self) -> tuple:  # Dask ships it between processes
        return self.count, self.tally

    def __setstate__(self, state: tuple) -> None:
        self.count, self.tally = state


#: First item of the key of angle ``t``'s reduced prefix in a tally dict: ``(REDUCED, t)``.
REDUCED = "reduced"


def _reduced_count(tallies: dict, t: int) -> int:
    red = tallies.get((REDUCED, t))
    return 0 if red is None else red.count


def _fold(tallies: dict, t: int, j: int) -> None:
    """Group ``j`` of angle ``t`` (complete, in ``tallies``) joins the reduced prefix if
    it is the next group in order."""
    key = (REDUCED, t)
    red = tallies.get(key)
    if j != (0 if red is None else red.count):
        return
    part = tallies.pop((t, j))
    if red is None:
        tallies[key] = Reduced(part)
        return
    for acc, p in zip(red.tally, part, strict=True):
        acc += p
    red.count += 1


def fold_groups(plan: RunPlan, tallies: dict) -> None:
    """Add every group of ``tallies`` that follows its angle's reduced prefix into it.

    For tally dicts whose groups are all complete, e.g. those merged from several jobs
    of a case (each job returns whole groups): keeps memory bounded while a large case
    comes in. The result of :func:`assemble` does not change.

    Parameters
    ----------
    plan : RunPlan
        The case's plan.
    tallies : dict
        Its tally dict (as :func:`run_groups` returns), changed in place.
    """
    for t in range(plan.theta_i.size):
        j = _reduced_count(tallies, t)
        while (t, j) in tallies:
            _fold(tallies, t, j)
            j += 1


def run_groups(
    plan: RunPlan,
    groups: Sequence[tuple[int, int]] | None = None,
    threads: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict[tuple[int, int], tuple]:
    """Run the chunks of the given groups; return each group's tally.

    Parameters
    ----------
    plan : RunPlan
        From :func:`plan_run`.
    groups : sequence of (int, int), optional
        ``(angle index, group index)`` pairs; all groups of the plan by default.
    threads : int, optional
        Numba threads for this call (the tallies do not depend on it).
    progress : callable, optional
        Called with the number of photons finished after each parallel batch.

    Returns
    -------
    dict
        ``{(t, j): (tab, order, scalars, absorbed, nee_tab, nee_order)}``; the groups
        ``0 .. m - 1`` of an angle, when they were all run, are summed (in group order)
        into one :class:`Reduced` record under ``(REDUCED, t)`` instead.
    """
    threads = check_threads(threads)
    out: dict = {}
    chunks = (
        (t, c) for t, j in (plan.iter_groups() if groups is None else groups)
        for c in plan.group_chunks(j)
    )  # fmt: skip
    _run_chunks(plan, chunks, out, threads, progress)
    return out


def _run_chunks(
    plan: RunPlan,
    chunks: Iterable[tuple[int, int]],
    out: dict,
    threads: int | None,
    progress: Callable[[int], None] | None,
) -> None:
    """Run ``(angle, chunk)`` pairs and add each chunk's tally to its group in ``out``.

    Within a group, chunks must come in increasing order (also across calls), which keeps
    the sum of every group in canonical chunk order. The pairs are taken a slice at a
    time (a whole number of parallel batches), so that planning does not grow with the
    photon count.
    """
    per_call = _RUN_BATCHES * _batch_size(plan)
    it = iter(chunks)
    while part := list(itertools.islice(it, per_call)):
        run_many([plan], [(0, t, c) for t, c in part], [out], threads, progress)


#: Parallel batches per :func:`run_many` call of :func:`run_groups`.
_RUN_BATCHES = 16


def tally_bytes(
    theta_o_bins: int, phi_bins: int, max_order: int, n_layers: int, nee: bool = False
) -> int:
    """Bytes of one chunk's (or one group's) tally arrays, :meth:`RunPlan.empty_tally`.

    Parameters
    ----------
    theta_o_bins, phi_bins, max_order, n_layers : int
        Table layout ``O``, ``P``, ``K`` and layer count ``L``.
    nee : bool
        Whether the next-event arrays are full size (else placeholders).

    Returns
    -------
    int
        Bytes (float64 cells).
    """
    o, p, k = theta_o_bins, phi_bins, max_order
    cells = (8 + 2 * k) * o * p + kernel.N_SCALARS + 2 * n_layers
    cells += (8 + 2 * k) * o * p if nee else 8 + 2
    return 8 * cells


def _slot_bytes(plan: RunPlan) -> int:
    return tally_bytes(plan.theta_o_bins, plan.phi_bins, plan.max_order, plan.tau.size, plan.nee)


def _batch_chunks(slot_bytes: int) -> int:
    """Chunks per parallel kernel call for tally slots of ``slot_bytes`` (see
    :data:`BATCH_CHUNKS`)."""
    fit = BATCH_BYTES // slot_bytes
    if fit >= BATCH_CHUNKS:
        return min(BATCH_CHUNKS_MAX, fit)
    return max(fit, numba.config.NUMBA_NUM_THREADS)


def _batch_size(plan: RunPlan) -> int:
    """Chunks per parallel kernel call of ``plan``."""
    return _batch_chunks(_slot_bytes(plan))


def memory_floor(
    theta_o_bins: int,
    phi_bins: int,
    max_order: int,
    n_layers: int,
    n_angles: int,
    nee: bool = False,
) -> int:
    """Bytes a run of one case needs at least, whatever its photon count: the tally
    slots of one parallel call (at least one per numba thread), the group being summed
    and the running sum of each angle, and the result's tables (about one tally per
    angle). Sweeps and large runs hold a few more; so this is a lower bound, used to
    refuse a table layout that cannot fit in memory before anything runs.

    Parameters
    ----------
    theta_o_bins, phi_bins, max_order, n_layers : int
        Table layout ``O``, ``P``, ``K`` and layer count ``L``.
    n_angles : int
        Incident angles ``T`` of the case.
    nee : bool
        Whether the next-event estimator is on.

    Returns
    -------
    int
        Bytes.
    """
    slot = tally_bytes(theta_o_bins, phi_bins, max_order, n_layers, nee)
    return slot * (_batch_chunks(slot) + 1 + 2 * n_angles)


def memory_shortfall(
    theta_o_bins: int,
    phi_bins: int,
    max_order: int,
    n_layers: int,
    n_angles: int,
    nee: bool = False,
) -> tuple[str, str] | None:
    """Why tables of this layout cannot run in the memory this process may use, or None.

    Parameters
    ----------
    theta_o_bins, phi_bins, max_order, n_layers, n_angles, nee
        As for :func:`memory_floor`.

    Returns
    -------
    tuple of str or None
        ``(what, allowed)``: the need of :func:`memory_floor` against
        :func:`sss.memory.available_bytes`, and the allowed range, as text for a message
        that names the settings its caller knows them by; None when the tables fit (or
        the memory is not known).
    """
    from .memory import available_bytes

    need = memory_floor(theta_o_bins, phi_bins, max_order, n_layers, n_angles, nee)
    have = available_bytes()
    if have is None or need <= have:
        return None
    return (
        f"tables of {theta_o_bins} x {phi_bins} bins and {max_order} orders need at least "
        f"{need / 2**30:.3g} GiB of memory to run, this machine has {have / 2**30:.3g} GiB",
        "theta_o_bins x phi_bins x (max_order + 4) small enough to fit in memory",
    )


def _check_memory(plan: RunPlan) -> None:
    """ValueError when the plan's table layout needs more memory than this machine has
    (:func:`memory_shortfall`, as the command line checks it), before anything runs: the
    tally slots of a parallel call could otherwise take all memory (and the process be
    killed) or fail in the middle of the run."""
    short = memory_shortfall(
        plan.theta_o_bins, plan.phi_bins, plan.max_order, plan.tau.size, plan.theta_i.size,
        plan.nee,
    )  # fmt: skip
    if short is not None:
        what, allowed = short
        raise ValueError(f"theta_o_bins, phi_bins, max_order: {what} (allowed: {allowed})")


def run_many(
    plans: Sequence[RunPlan],
    chunks: Sequence[tuple[int, int, int]],
    outs: Sequence[dict],
    threads: int | None = None,
    progress: Callable[[int], None] | None = None,
    done: Callable[[int], None] | None = None,
) -> None:
    """Run ``(plan index, angle, chunk)`` triples of several plans in shared batches.

    The plans (cases of a sweep) must agree in bins, orders, layer count, estimator and
    interaction cap; chunks of different plans share the parallel batches, so many small
    cases keep every thread busy. Each chunk's tally is added to its group in
    ``outs[plan index]`` in the order given (increasing chunk order within a group keeps
    the canonical sum); a group whose last chunk has run and that is the next group of
    its angle is added into the angle's :class:`Reduced` prefix. ``done(i)`` is called
    once the last listed chunk of plan ``i`` ran.

    Parameters
    ----------
    plans : sequence of RunPlan
        The plans, alike in ``theta_o_bins``, ``phi_bins``, ``max_order``, layer count,
        ``estimator`` and ``max_interactions``.
    chunks : sequence of (int, int, int)
        ``(plan index, angle index, chunk index)`` triples, run in this order.
    outs : sequence of dict
        One tally dict per plan (as :func:`run_groups` returns), changed in place.
    threads : int, optional
        Numba threads for this call (the tallies do not depend on it).
    progress : callable, optional
        Called with the number of photons finished after each parallel batch.
    done : callable, optional
        Called with a plan index once the last of its listed chunks has run.

    Raises
    ------
    ValueError
        When the plans differ in table layout, layers, estimator or interaction cap, or a
        chunk belongs to a group already added into its angle's reduced prefix.
    """
    first = plans[0]
    for p in plans[1:]:
        if (p.theta_o_bins, p.phi_bins, p.max_order, p.tau.size, p.estimator,
                p.max_interactions) != (first.theta_o_bins, first.phi_bins, first.max_order,
                                        first.tau.size, first.estimator,
                                        first.max_interactions):  # fmt: skip
            raise ValueError("run_many: plans differ in table layout, layers or estimator")
    tau = np.stack([p.tau for p in plans])
    albedo = np.stack([p.albedo for p in plans])
    g = np.stack([p.g for p in plans])
    n = np.stack([p.n for p in plans])
    esc_top = np.stack([p.esc_top for p in plans])
    esc_bottom = np.stack([p.esc_bottom for p in plans])
    last = {}
    for pos, (i, _, _) in enumerate(chunks):
        last[i] = pos
    # without the argument the kernel is compiled with nee=False fixed (no estimator code)
    nee = {"nee": True} if first.nee else {}
    old_threads = numba.get_num_threads()
    old_chunksize = numba.set_parallel_chunksize(PARALLEL_CHUNKSIZE)
    try:
        if threads is not None:
            numba.set_num_threads(threads)
        size = _batch_size(first)
        for b0 in range(0, len(chunks), size):
            batch = chunks[b0 : b0 + size]
            nb = len(batch)
            b_scene = np.array([i for i, _, _ in batch], dtype=np.int64)
            b_cos = np.array([plans[i].cos_i[t] for i, t, _ in batch])
            b_phot = np.array([plans[i].chunk_photons(c) for i, _, c in batch], dtype=np.int64)
            b_seed = np.array([plans[i].seed for i, _, _ in batch], dtype=np.int64)
            b_stream = np.array([t * _STREAM_STRIDE + c for _, t, c in batch], dtype=np.int64)
            slots = first.empty_tally(nb)
            kernel.run_block(
                tau, albedo, g, n, b_scene, b_cos, b_phot, b_seed, b_stream, first.max_order,
                first.max_interactions, *slots[:4], esc_top, esc_bottom,
                first.cos_phi, first.sin_phi, *slots[4:], **nee,
            )  # fmt: skip
            k0 = 0
            while k0 < nb:  # runs of chunks of one group, added in chunk order
                i, t, c = batch[k0]
                j = c // GROUP_CHUNKS
                key = (t, j)
                k1 = k0 + 1
                while k1 < nb and batch[k1][:2] == (i, t) and batch[k1][2] // GROUP_CHUNKS == j:
                    k1 += 1
                out = outs[i]
                if key in out:
                    kernel.add_slots(*out[key], *slots, k0, k1)
                else:
                    if j < _reduced_count(out, t):
                        raise ValueError(f"chunk {c} of angle {t}: its group is already reduced")
                    # a new group's tally starts as a copy of its first chunk's: the bits of
                    # adding it to zeros (0.0 + x is x except for x = -0.0, and no slot
                    # holds -0.0: run_block zeroes them to +0.0 and only adds to them)
                    out[key] = tuple(s[k0].copy() for s in slots)
                    if k1 > k0 + 1:
                        kernel.add_slots(*out[key], *slots, k0 + 1, k1)
                if batch[k1 - 1][2] == min((j + 1) * GROUP_CHUNKS, plans[i].n_chunks) - 1:
                    _fold(out, t, j)  # the group's last chunk has run
                if done is not None and b0 + k0 <= last[i] < b0 + k1:
                    done(i)
                k0 = k1
            if progress is not None:
                progress(int(b_phot.sum()))
    finally:
        numba.set_num_threads(old_threads)
        numba.set_parallel_chunksize(old_chunksize)


def table_relative_error(values: np.ndarray, stderr: np.ndarray, omega: np.ndarray) -> float:
    """Relative standard error of a whole table, weighted by projected solid angle.

    ``sqrt(sum_b Omega_b se_b^2 / sum_b Omega_b f_b^2)``: the L2 norm of the error over the
    norm of the table, with each bin counted by the projected solid angle it covers (so
    near-grazing bins with few photons do not dominate). ``inf`` for an all-zero table.

    Parameters
    ----------
    values : numpy.ndarray
        Table values ``f_b``, 1/sr, e.g. ``(O, P)``.
    stderr : numpy.ndarray
        Their standard errors ``se_b``, 1/sr, same shape.
    omega : numpy.ndarray
        Projected solid angle ``Omega_b`` of each bin, sr, same shape (or broadcastable).

    Returns
    -------
    float
        Relative standard error of the table (dimensionless); ``inf`` when
        ``sum_b Omega_b f_b^2 == 0``.
    """
    num = float(np.sum(omega * stderr**2))
    den = float(np.sum(omega * values**2))
    return math.sqrt(num / den) if den > 0 else math.inf


def simulate_to_precision(
    stack: Stack,
    theta_i,
    tolerance: float,
    max_photons: int,
    seed: int,
    theta_o_bins: int = 18,
    phi_bins: int = 18,
    max_order: int = 10,
    threads: int | None = None,
    *,
    max_interactions: int = DEFAULT_MAX_INTERACTIONS,
    progress: Callable[[int], None] | None = None,
    transmission: bool = False,
) -> Result:
    """Run chunks until the relative standard errors meet ``tolerance`` (or the cap).

    Doubling the photon count each round, it stops when, at every incident angle, the
    relative standard error of ``R_diffuse`` and the table error of the BRDF
    (:func:`table_relative_error`) are at most ``tolerance`` (with ``transmission``, also
    those of ``T_diffuse`` and the BTDF), or when ``max_photons`` per angle are spent.
    The result is bit-identical to :func:`simulate` with the photon count it reports (a
    whole number of chunks, or ``max_photons``). ``info["converged"]`` says whether the
    tolerance was met.

    Parameters
    ----------
    stack : Stack
        The layered medium.
    theta_i : float or sequence of float
        Incident polar angles in degrees, each in [0, 90).
    tolerance : float
        Target relative standard error (dimensionless), in (0, 1).
    max_photons : int
        Photon cap per incident angle, 1..:data:`MAX_PHOTONS`.
    seed : int
        Seed of the random streams, in [0, 2**63 - 1].
    theta_o_bins : int
        Uniform polar bins over [0, 90] degrees (1..1000).
    phi_bins : int
        Uniform relative-azimuth bins over the folded [0, 180] degrees (1..1000).
    max_order : int
        Scattering orders tallied separately, the last collecting ``>= max_order``
        (1..1000).
    threads : int, optional
        Numba threads (1..``numba.config.NUMBA_NUM_THREADS``); all cores by default.
        The result does not depend on it.
    max_interactions : int
        Cap on events per photon, scatterings and internal (Fresnel) reflections
        (>= 1); truncated weight goes to the ledger.
    progress : callable, optional
        Called with the number of photons finished after each parallel batch.
    transmission : bool
        Also hold ``T_diffuse`` and the BTDF to ``tolerance`` (for a finite stack; a
        semi-infinite one transmits nothing, and this is ignored).

    Returns
    -------
    Result
        Binned tables (1/sr) of the photons run, as :func:`simulate` returns them, with
        ``info["converged"]`` (bool), ``info["relative_error"]`` (the largest of the
        relative errors over the angles, dimensionless; ``inf`` for a single photon,
        whose standard errors, 0, estimate nothing), ``info["tolerance"]`` and
        ``info["checked"]`` (the quantities held to it).

    Raises
    ------
    ValueError
        Naming the argument and its allowed range.
    """
    if not _all_real([tolerance]):
        raise ValueError(f"tolerance must be a number in allowed range (0, 1), got {tolerance!r}")
    if not 0 < tolerance < 1:  # no float(): an int beyond the float range
        raise ValueError(f"tolerance = {tolerance!r} outside allowed range (0, 1)")
    check_int("max_photons", max_photons, 1, MAX_PHOTONS)
    cap = plan_run(
        stack, theta_i, max_photons, seed, theta_o_bins, phi_bins, max_order, max_interactions
    )
    _check_memory(cap)
    threads = check_threads(threads)
    _check_progress(progress)
    if not isinstance(transmission, (bool, np.bool_)):
        raise ValueError(f"transmission must be True or False, got {transmission!r}")
    sides = [("R_diffuse", "brdf")]
    if transmission and not stack.semi_infinite:
        sides.append(("T_diffuse", "btdf"))
    acc: dict = {}
    done = 0  # chunks per angle done
    step = 1
    start = time.perf_counter()
    while True:
        upto = min(done + step, cap.n_chunks)
        chunks = ((t, c) for t in range(cap.theta_i.size) for c in range(done, upto))
        _run_chunks(cap, chunks, acc, threads, progress)
        done = upto
        photons = min(done * kernel.CHUNK_SIZE, cap.photons)
        plan = replace(cap, photons=photons)
        res = assemble(plan, acc, time.perf_counter() - start)
        omega = omega_perp(res.theta_o_edges, res.phi_edges)
        worst = 0.0
        for total, table in sides:
            value, se = getattr(res, total), getattr(res, total + "_stderr")
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = np.where(value > 0, se / value, np.inf)
            values, errors = getattr(res, table), getattr(res, table + "_stderr")
            worst = max(worst, float(np.max(rel)), *(
                table_relative_error(values[t], errors[t], omega) for t in range(value.size)
            ))  # fmt: skip
        if photons < 2:  # one photon gives no variance (its standard errors read 0)
            worst = math.inf
        converged = worst <= tolerance
        if converged or done >= cap.n_chunks:
            res.info["converged"] = bool(converged)
            res.info["relative_error"] = worst
            res.info["tolerance"] = float(tolerance)
            res.info["checked"] = [name for side in sides for name in side]
            return res
        step = done  # double


def assemble(plan: RunPlan, group_tallies: dict, wall_time: float) -> Result:
    """Reduce group tallies in canonical order and build the :class:`Result`.

    Parameters
    ----------
    plan : RunPlan
        The run the tallies belong to.
    group_tallies : dict
        Tally dict of the run (as :func:`run_groups` or :func:`run_many` fill it, or
        merged from several jobs): every group of the plan, by ``(angle, group)`` key or
        in the angle's :class:`Reduced` prefix.
    wall_time : float
        Seconds the run took, stored as ``Result.wall_time``.

    Returns
    -------
    Result
        Tables in 1/sr with standard errors, totals and the energy ledger.

    Raises
    ------
    ValueError
        When a group of the plan is missing, or an angle has more groups than the plan.
    """
    return assemble_many([plan], [group_tallies], [wall_time])[0]


def assemble_many(
    plans: Sequence[RunPlan], group_tallies: Sequence[dict], wall_times: Sequence[float]
) -> list[Result]:
    """:func:`assemble` of several runs at once (the cases a wave of a sweep finished).

    Runs with the same angles, photons and table layout are reduced together, with one
    array operation per table for all of them; every number is that of
    :func:`assemble` (the same operations, element by element).

    Parameters
    ----------
    plans : sequence of RunPlan
        The runs.
    group_tallies : sequence of dict
        The tally dict of each run (see :func:`assemble`).
    wall_times : sequence of float
        Seconds each run took.

    Returns
    -------
    list of Result
        One result per plan, in the order of ``plans``.

    Raises
    ------
    ValueError
        When a group of a plan is missing, or an angle has more groups than its plan.
    """
    out: list[Result | None] = [None] * len(plans)
    alike: dict[tuple, list[int]] = {}
    for k, plan in enumerate(plans):
        key = (plan.theta_i.tobytes(), plan.photons, plan.theta_o_bins, plan.phi_bins,
               plan.max_order, plan.tau.size, plan.nee)  # fmt: skip
        alike.setdefault(key, []).append(k)
    for members in alike.values():
        stacked = _totals([plans[k] for k in members], [group_tallies[k] for k in members])
        results = _assemble([plans[k] for k in members], *stacked,
                            [wall_times[k] for k in members])  # fmt: skip
        for k, res in zip(members, results, strict=True):
            out[k] = res
    return out  # type: ignore[return-value]


def _totals(plans: Sequence[RunPlan], group_tallies: Sequence[dict]) -> list[np.ndarray]:
    """The tallies of runs alike summed over their groups, as ``[run, angle, ...]``
    arrays: group 0 of each angle, then the others added in group order (the same bits
    as adding every group to zeros), starting from the angle's :class:`Reduced` prefix
    where there is one (left unchanged)."""
    n_angles = plans[0].theta_i.size
    for plan, tallies in zip(plans, group_tallies, strict=True):
        over = [t for t in range(n_angles) if _reduced_count(tallies, t) > plan.n_groups]
        if over:
            raise ValueError(f"group tallies of angle {over[0]}: more groups than the plan has")
        missing = [
            (t, j)
            for t in range(n_angles)
            for j in range(_reduced_count(tallies, t), plan.n_groups)
            if (t, j) not in tallies
        ]
        if missing:
            raise ValueError(f"group tallies missing for (angle, group) {missing[:5]}")
    starts = [
        [
            (red.tally, red.count) if (red := tallies.get((REDUCED, t))) else (tallies[(t, 0)], 1)
            for t in range(n_angles)
        ]
        for tallies in group_tallies
    ]
    totals = [
        np.array([[parts[k] for parts, _ in per_angle] for per_angle in starts])
        for k in range(len(starts[0][0][0]))
    ]
    for c, (plan, tallies) in enumerate(zip(plans, group_tallies, strict=True)):
        for t in range(n_angles):
            for j in range(starts[c][t][1], plan.n_groups):
                for total, part in zip(totals, tallies[(t, j)], strict=True):
                    total[c, t] += part
    return totals


def simulate(
    stack: Stack,
    theta_i,
    photons: int,
    seed: int,
    theta_o_bins: int = 18,
    phi_bins: int = 18,
    max_order: int = 10,
    threads: int | None = None,
    *,
    max_interactions: int = DEFAULT_MAX_INTERACTIONS,
    progress: Callable[[int], None] | None = None,
    estimator: str = "binned",
) -> Result:
    """Simulate a collimated beam on a layered stack and tabulate BRDF and BTDF.

    Parameters
    ----------
    stack : Stack
        The layered medium.
    theta_i : float or sequence of float
        Incident polar angles in degrees, each in [0, 90). An angle given twice is run
        twice, with streams of its own each time: two independent estimates.
    photons : int
        Photons launched per incident angle, 1..:data:`MAX_PHOTONS` (``2**44``: each
        chunk of an angle has a random stream of its own). This and the other integer
        arguments also take a float of integral value (``1e5``).
    seed : int
        Seed of the random streams, in [0, 2**63 - 1].
    theta_o_bins : int
        Uniform polar bins over [0, 90] degrees (1..1000).
    phi_bins : int
        Uniform relative-azimuth bins over the folded [0, 180] degrees (1..1000).
    max_order : int
        Scattering orders tallied separately; the last entry collects orders
        ``>= max_order`` (1..1000).
    threads : int, optional
        Numba threads (1..``numba.config.NUMBA_NUM_THREADS``); all cores by default.
        The result does not depend on it.
    max_interactions : int
        Cap on events per photon, scatterings and internal (Fresnel) reflections
        (>= 1); truncated weight goes to the ledger.
    progress : callable, optional
        Called with the number of photons finished after each parallel batch.
    estimator : {"binned", "next-event"}
        ``"next-event"`` also scores the next-event estimator (:mod:`sss.nee`): the
        ``*_nee`` fields of the result hold the BRDF/BTDF at the bin centres, with no
        binning noise, at a cost per scattering event that grows with the table size.
        It needs ``|g| <= NEE_MAX_ABS_G`` (0.99) in every layer. A packet stopped at
        ``max_interactions`` has already scored its last event's escape (with any number
        of internal reflections): part of the ``truncated`` weight is in the ``*_nee``
        tables but not in the binned ones, which matters only for a small cap.

    Returns
    -------
    Result
        Tables in 1/sr with standard errors, totals and the energy ledger.

    Raises
    ------
    ValueError
        Naming the argument and its allowed range.

    Examples
    --------
    >>> from sss import Layer, Stack, simulate
    >>> slab = Stack([Layer(optical_depth=1.0, albedo=0.9, g=0.0, n=1.0)])
    >>> res = simulate(slab, [0.0], photons=20000, seed=1)
    >>> bool(abs(res.ledger["closure"][0]) < 1e-12)
    True
    """
    plan = plan_run(
        stack, theta_i, photons, seed, theta_o_bins, phi_bins, max_order, max_interactions,
        estimator,
    )  # fmt: skip
    _check_memory(plan)
    threads = check_threads(threads)
    _check_progress(progress)
    start = time.perf_counter()
    tallies = run_groups(plan, threads=threads, progress=progress)
    return assemble(plan, tallies, time.perf_counter() - start)


def _mean_stderr(total: np.ndarray, total_sq: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean per photon and its standard error from per-photon sums and squared sums."""
    mean = np.divide(total, n, order="C")
    if n < 2:
        return mean, np.zeros_like(mean)
    # var = (total_sq / n - mean^2) n / (n - 1), se = sqrt(max(var, 0) / n), in place
    se = np.divide(total_sq, n, order="C")
    se -= mean * mean
    se *= n / (n - 1.0)
    np.maximum(se, 0.0, out=se)
    se /= n
    return mean, np.sqrt(se, out=se)


@functools.lru_cache(maxsize=32)
def _table_grid(n_theta: int, n_phi: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bin edges (degrees) and projected solid angles of a table (read-only, cached)."""
    theta_o_edges = np.linspace(0.0, 90.0, n_theta + 1)
    phi_edges = np.linspace(0.0, 180.0, n_phi + 1)
    omega = omega_perp(theta_o_edges, phi_edges)
    for arr in (theta_o_edges, phi_edges, omega):
        arr.setflags(write=False)
    return theta_o_edges, phi_edges, omega


def _assemble(
    plans: Sequence[RunPlan], tab, order, scal, absorbed, nee_tab, nee_order, walls
) -> list[Result]:
    """Results of runs alike (angles, photons, layout) from their stacked totals (the
    run as first axis)."""
    first = plans[0]
    theta_o_edges, phi_edges, omega = _table_grid(first.theta_o_bins, first.phi_bins)
    N = first.photons
    # the four tables at once: sums at 0, 2, 4, 6 and squared sums at 1, 3, 5, 7 (of the
    # last axis, moved first: each table, and each run's table, is one block of memory,
    # which the results file copies from)
    by_kind = np.moveaxis(tab, -1, 0)
    means, errs = _mean_stderr(by_kind[0::2], by_kind[1::2], N)
    means /= omega
    errs /= omega
    brdf, btdf, rs, ts = means
    brdf_se, btdf_se, rs_se, ts_se = errs
    brdf_order, btdf_order = _per_order(order, N, omega)

    def scalar(i):
        return _mean_stderr(scal[..., i], scal[..., i + 1], N)

    R_diffuse, R_diffuse_se = scalar(kernel.S_R_DIFFUSE)
    R_direct, R_direct_se = scalar(kernel.S_R_DIRECT)
    T_direct, T_direct_se = scalar(kernel.S_T_DIRECT)
    T_diffuse, T_diffuse_se = scalar(kernel.S_T_DIFFUSE)
    abs_mean, abs_se = _mean_stderr(absorbed[:, :, 0], absorbed[:, :, 1], N)
    R_specular = np.array(
        [[_fresnel_reflectance(float(c), p.n[0], p.n[1]) for c in p.cos_i] for p in plans]
    )
    gain = scal[..., kernel.S_ROULETTE_GAIN] / N
    loss = scal[..., kernel.S_ROULETTE_LOSS] / N
    truncated = scal[..., kernel.S_TRUNCATED] / N
    closure = 1.0 - (
        R_specular
        + R_direct
        + R_diffuse
        + T_direct
        + T_diffuse
        + abs_mean.sum(axis=-1)
        + loss
        + truncated
        - gain
    )
    interactions = scal[..., kernel.S_INTERACTIONS].astype(np.int64)
    nee = _nee_fields(nee_tab, nee_order, N) if first.nee else {}
    return [
        Result(
            stack=plan.stack,
            theta_i=plan.theta_i.copy(),
            theta_o_edges=theta_o_edges.copy(),
            phi_edges=phi_edges.copy(),
            brdf=brdf[c],
            brdf_stderr=brdf_se[c],
            brdf_order=brdf_order[c],
            brdf_single_direct=rs[c],
            brdf_single_direct_stderr=rs_se[c],
            btdf=btdf[c],
            btdf_stderr=btdf_se[c],
            btdf_order=btdf_order[c],
            btdf_single_direct=ts[c],
            btdf_single_direct_stderr=ts_se[c],
            R_specular=R_specular[c],
            R_direct=R_direct[c],
            R_direct_stderr=R_direct_se[c],
            R_diffuse=R_diffuse[c],
            R_diffuse_stderr=R_diffuse_se[c],
            T_direct=T_direct[c],
            T_direct_stderr=T_direct_se[c],
            T_diffuse=T_diffuse[c],
            T_diffuse_stderr=T_diffuse_se[c],
            absorbed=abs_mean[c],
            absorbed_stderr=abs_se[c],
            ledger={
                "roulette_gain": gain[c],
                "roulette_loss": loss[c],
                "truncated": truncated[c],
                "closure": closure[c],
            },
            photons=N,
            interactions=interactions[c],
            seed=plan.seed,
            wall_time=wall,
            rng=RNG_NAME,
            chunk_size=kernel.CHUNK_SIZE,
            max_interactions=plan.max_interactions,
            estimator=plan.estimator,
            **{name: value[c] for name, value in nee.items()},
        )
        for c, (plan, wall) in enumerate(zip(plans, walls, strict=True))
    ]


def _nee_fields(nee_tab, nee_order, N) -> dict:
    """Next-event tables (values at bin centres, 1/sr) from per-photon sums."""
    out = {}
    for name, i in (
        ("brdf_nee", 0), ("btdf_nee", 2), ("brdf_nee_single_direct", 4),
        ("btdf_nee_single_direct", 6),
    ):  # fmt: skip
        mean, se = _mean_stderr(nee_tab[:, :, i], nee_tab[:, :, i + 1], N)
        out[name] = mean
        out[name + "_stderr"] = se
    out["brdf_nee_order"], out["btdf_nee_order"] = _per_order(nee_order, N)
    return out


def _per_order(order: np.ndarray, n: int, omega: np.ndarray | None = None) -> tuple:
    """The BRDF and BTDF by scattering order, ``(C, K, T, O, P)`` views, from stacked
    order tallies ``(C, T, 2, K, O, P)``: ``order / n`` (per photon), divided by the
    bins' projected solid angles ``omega`` when given (two passes over one new array)."""
    q = order / n
    if omega is not None:
        q /= omega
    return np.moveaxis(q[:, :, 0], 2, 1), np.moveaxis(q[:, :, 1], 2, 1)
