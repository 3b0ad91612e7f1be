"""HDF5 results files: a batch of cases (a sweep) that survives SIGKILL at any moment.

File layout
-----------
One HDF5 file (netCDF-4 compatible, ``xarray.open_dataset(path, engine="h5netcdf")``
opens it with named dimensions) holds ``n_cases`` cases that share ``theta_i``, the
``theta_o`` and ``phi`` bins, ``max_order`` and the number of layers.

Dimensions are HDF5 dimension scales with coordinate values:

``case`` (0..n-1), ``theta_i`` (deg), ``theta_o`` and ``phi`` (bin centres, deg; the edges
are in the CF bounds variables ``theta_o_bounds`` and ``phi_bounds`` of shape ``(bin, nv=2)``
named by the coordinate's ``bounds`` attribute), ``order`` (1..K), ``layer`` (0..L-1),
``interface`` (0..L, between the media ``[n_above, n_0, ..., n_{L-1}, n_below]``) and
``nv`` (0, 1).

Every variable has ``case`` as its first dimension, a ``units`` and a ``long_name``
attribute. ``case_done[case] = 1`` marks a finished case; unfinished cases hold NaN in
float variables, 0 in integer variables and ``""`` in string variables. The variables are
listed by :func:`variable_specs`; swept parameters get one variable per config path (dots
replaced by ``__``, attribute ``path``) and the exact per-case ``{path: value}`` mapping as
JSON in ``params_json``.

Durability
----------
:class:`ResultWriter` appends every finished case to the journal ``<path>.journal``: one
append-only file of self-delimiting records (magic, first case index, length and CRC-32
of the header and of the payload), each written with a single ``write`` call. A record
holds one or several cases (:meth:`ResultWriter.commit_many` stores the cases a wave of a
sweep finished as one record, one column of all of them per variable). Once a commit
returns, the record is in the operating system's page cache, so a kill of the process
(SIGKILL included) cannot lose it; a record cut short by a kill fails its length or
checksum test and is ignored (all of its cases), and truncated on the next commit. With
``durable=True`` each record is also ``fsync``'ed, which protects committed cases against
a power loss or kernel crash as well. The first record of the journal holds the config
(and its sha256), so a journal from another config is refused like the main file.

The next main file is built beside it in ``<path>.stage``, kept open: every commit writes
its cases into it from memory (one slice per variable for each run of consecutive cases)
and fsyncs it, while the caller goes on. At most every ``commit_interval_s`` seconds, and
always at the first commit, the writer copies it to ``<path>.tmp`` and ``os.replace``'s
that onto ``path``; :meth:`ResultWriter.close` finishes the staging file, fsyncs it and
renames it onto ``path``. ``path`` is therefore always absent, the previous complete
snapshot or the new one. Snapshots are fsync'ed before the replace when ``durable=True``,
and the final file always; only then is the journal removed. The journal is read back
only to start the staging file of a resumed run, and to build the snapshots instead when
the staging file cannot be written (a warning says so).

A writer opened on an existing file with the same config resumes: the finished cases of
the main file and of the journal are :meth:`ResultWriter.done_cases`, and writing the
remaining ones gives the same arrays as an uninterrupted run. :func:`load` adds the cases
that are only in the journal (in memory, changing nothing on disk).
"""

from __future__ import annotations

import concurrent.futures
import datetime as _dt
import errno
import functools
import hashlib
import importlib.metadata
import io
import itertools
import json
import math
import os
import platform
import re
import shutil
import socket
import struct
import time
import uuid
import warnings
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import h5py
import numpy as np

from . import diskspace
from .fresnel import critical_angle, reflectance
from .kernel import KERNEL_REVISION
from .result import NEE_ORDER_FIELDS, NEE_TABLE_FIELDS, TABLE_FIELDS, TOTAL_FIELDS, Result
from .stack import Layer, Stack

try:  # POSIX; elsewhere a writer takes no lock
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None  # type: ignore[assignment]

if TYPE_CHECKING:
    import xarray

__all__ = [
    "FORMAT_VERSION",
    "PHI_FOLDING",
    "ResultFileConflict",
    "ResultWriter",
    "Results",
    "load",
    "variable_specs",
]

#: Version of the file layout, stored as the file attribute ``format_version``. Version 2
#: added ``R_direct_stderr``; files of version 1 still load (that variable then reads as
#: NaN), but a run does not resume or extend them.
FORMAT_VERSION = "2"
#: Variables that files of an earlier format version may lack, read as NaN of the shape
#: of the variable named beside them.
_ADDED_LATER = {"R_direct_stderr": "R_direct"}

#: The file attribute ``phi_folding``.
PHI_FOLDING = "phi folded onto [0, 180] deg; 0 = light side, 180 = mirror side"

_STR = h5py.string_dtype("utf-8")
_TABLE = ("theta_i", "theta_o", "phi")
_ORDER = ("order", *_TABLE)
_LEDGER_KEYS = ("roulette_gain", "roulette_loss", "truncated", "closure")
_RUN_SCALARS = ("photons", "seed", "chunk_size", "max_interactions", "rng", "method")
_NOT_PER_CASE = frozenset(
    ("case", "theta_i", "theta_o", "phi", "order", "layer", "interface", "nv")
    + ("theta_o_bounds", "phi_bounds")
)
#: A rebuild of the main file waits at least this many times its own duration.
_REBUILD_WAIT_FACTOR = 39.0
#: Most bytes of cases from several journal records joined in memory to be written to
#: the main file at once (one slice per variable); the cases of one record are written
#: together whatever their size.
_RUN_BYTES = 8 << 20
#: Per-case size (bytes) from which a variable is stored compressed (gzip level 1, one
#: case per chunk). Deflate costs ~5 ns a byte (0.1-0.3 ms for a 26 KiB table of 10
#: orders x 18 x 18 bins), several per cent of a small, fast case, while files of such
#: tables stay small (50 MB for 1000 cases); large tables are compressed, in threads.
_COMPRESS_BYTES = 256 << 10
#: Largest chunk of an uncompressed variable (several cases a chunk; within HDF5's
#: chunk cache, 1 MiB a dataset in HDF5 1.x, 8 MiB in 2.x).
_CHUNK_BYTES = 512 << 10
#: Bytes an HDF5 global-heap object takes beyond its data (header and alignment, with
#: room to spare), and the smallest heap collection (:func:`_text_bytes`).
_HEAP_ITEM = 32
_HEAP_COLLECTION = 4096
#: Bytes of a string element in a dataset: its reference to the global heap.
_STR_REF = 16
#: Most buffers of one ``os.writev`` here (0: no writev; the parts are joined first).
try:
    _IOV_MAX = int(os.sysconf("SC_IOV_MAX")) if hasattr(os, "writev") else 0
except (AttributeError, ValueError, OSError):
    _IOV_MAX = 16 if hasattr(os, "writev") else 0
#: Threads compressing the chunks of large tables.
_DEFLATE_THREADS = max(1, min(16, os.cpu_count() or 1))
_FR = "f_r = dL_o/(L_i cos theta_i dw_i), specular excluded, bin average"
_FT = "f_t = dL_t/(L_i cos theta_i dw_i) below the stack, unscattered beam excluded, bin average"


class ResultFileConflict(ValueError):  # noqa: N818 (public API name)
    """An existing results file (or journal) cannot be resumed with the given config."""


@dataclass(frozen=True)
class _Spec:
    """A per-case variable: dims after ``case``, storage kind, units and long_name."""

    dims: tuple[str, ...]
    kind: str  # "f8", "i8", "u8", "i1" or "str"
    units: str
    long_name: str


def variable_specs(length_unit: str = "mm") -> dict[str, _Spec]:
    """The fixed per-case variables of a results file.

    Parameters
    ----------
    length_unit : str
        Length unit of the config (thickness in it, coefficients in ``1/length_unit``).

    Returns
    -------
    dict
        Variable name -> spec with ``dims`` (after ``case``), ``kind``, ``units`` and
        ``long_name``. Ledger terms beyond the standard four and swept parameters are
        added per file.
    """
    u = length_unit
    s: dict[str, _Spec] = {
        "case_done": _Spec((), "i1", "1", "1 where the case is finished and stored, else 0"),
        "brdf": _Spec(_TABLE, "f8", "1/sr", f"diffuse BRDF {_FR}"),
        "brdf_stderr": _Spec(_TABLE, "f8", "1/sr", "standard error of brdf"),
        "brdf_order": _Spec(
            _ORDER, "f8", "1/sr", f"BRDF by scattering order (last collects >= K), {_FR}"
        ),
        "brdf_single_direct": _Spec(
            _TABLE,
            "f8",
            "1/sr",
            f"BRDF of paths with one scattering event and no internal reflection, {_FR}",
        ),
        "brdf_single_direct_stderr": _Spec(
            _TABLE, "f8", "1/sr", "standard error of brdf_single_direct"
        ),
        "brdf_single_analytic": _Spec(
            _TABLE,
            "f8",
            "1/sr",
            "analytic single-scattering BRDF averaged over each bin (weight cos theta dw), "
            f"supplied by the caller; {_FR}",
        ),
        "btdf": _Spec(_TABLE, "f8", "1/sr", f"diffuse BTDF {_FT}"),
        "btdf_stderr": _Spec(_TABLE, "f8", "1/sr", "standard error of btdf"),
        "btdf_order": _Spec(
            _ORDER, "f8", "1/sr", f"BTDF by scattering order (last collects >= K), {_FT}"
        ),
        "btdf_single_direct": _Spec(
            _TABLE,
            "f8",
            "1/sr",
            f"BTDF of paths with one scattering event and no internal reflection, {_FT}",
        ),
        "btdf_single_direct_stderr": _Spec(
            _TABLE, "f8", "1/sr", "standard error of btdf_single_direct"
        ),
        "btdf_single_analytic": _Spec(
            _TABLE,
            "f8",
            "1/sr",
            "analytic single-scattering BTDF averaged over each bin (weight cos theta dw), "
            f"supplied by the caller; {_FT}",
        ),
        "R_specular": _Spec(
            ("theta_i",),
            "f8",
            "1",
            "specular reflectance (Fresnel, top interface), fraction of incident power",
        ),
        "R_direct": _Spec(
            ("theta_i",),
            "f8",
            "1",
            "unscattered light leaving the top after internal reflections, fraction",
        ),
        "R_direct_stderr": _Spec(("theta_i",), "f8", "1", "standard error of R_direct"),
        "R_diffuse": _Spec(("theta_i",), "f8", "1", "scattered light leaving the top, fraction"),
        "R_diffuse_stderr": _Spec(("theta_i",), "f8", "1", "standard error of R_diffuse"),
        "T_direct": _Spec(
            ("theta_i",), "f8", "1", "unscattered light leaving the bottom, fraction"
        ),
        "T_direct_stderr": _Spec(("theta_i",), "f8", "1", "standard error of T_direct"),
        "T_diffuse": _Spec(("theta_i",), "f8", "1", "scattered light leaving the bottom, fraction"),
        "T_diffuse_stderr": _Spec(("theta_i",), "f8", "1", "standard error of T_diffuse"),
        "absorbed": _Spec(
            ("theta_i", "layer"), "f8", "1", "weight absorbed in each layer, fraction"
        ),
        "absorbed_stderr": _Spec(("theta_i", "layer"), "f8", "1", "standard error of absorbed"),
        "interactions": _Spec(
            ("theta_i",),
            "i8",
            "count",
            "scattering events (each absorbing 1 - albedo of the weight) of all photons of "
            "the incident angle",
        ),
        "wall_time": _Spec((), "f8", "s", "wall-clock time spent simulating the case"),
        "photons": _Spec((), "i8", "count", "photons launched per incident angle"),
        "seed": _Spec((), "u8", "1", "seed of the random streams"),
        "chunk_size": _Spec((), "i8", "count", "photons per independent random stream"),
        "max_interactions": _Spec(
            (),
            "i8",
            "count",
            "cap on events per photon: scatterings and internal (Fresnel) reflections",
        ),
        "rng": _Spec((), "str", "1", "name of the random generator"),
        "method": _Spec((), "str", "1", "method that produced the tables"),
        "info": _Spec((), "str", "1", "free-form notes of the case, JSON"),
        "channel": _Spec((), "str", "1", "channel (e.g. colour) of the case, empty if none"),
        "params_json": _Spec(
            (), "str", "1", "swept parameters of the case, JSON {config path: value}"
        ),
        "layer_name": _Spec(("layer",), "str", "1", "name of the layer"),
        "thickness": _Spec(
            ("layer",),
            "f8",
            u,
            "geometric layer thickness; NaN where the layer was given optically "
            "(optical_depth, albedo)",
        ),
        "mu_a": _Spec(
            ("layer",),
            "f8",
            f"1/{u}",
            "absorption coefficient; NaN where the layer was given optically",
        ),
        "mu_s": _Spec(
            ("layer",),
            "f8",
            f"1/{u}",
            "scattering coefficient; NaN where the layer was given optically",
        ),
        "optical_depth": _Spec(("layer",), "f8", "1", "optical depth (mu_a + mu_s) thickness"),
        "albedo": _Spec(("layer",), "f8", "1", "single-scattering albedo mu_s/(mu_a + mu_s)"),
        "g": _Spec(("layer",), "f8", "1", "Henyey-Greenstein asymmetry parameter"),
        "n": _Spec(("layer",), "f8", "1", "refractive index of the layer"),
        "n_above": _Spec((), "f8", "1", "refractive index of the ambient medium above"),
        "n_below": _Spec((), "f8", "1", "refractive index of the medium below the stack"),
        "fresnel_R_top_theta_i": _Spec(
            ("theta_i",),
            "f8",
            "1",
            "Fresnel reflectance of the top interface at theta_i, going in from n_above",
        ),
        "fresnel_T_top_theta_i": _Spec(
            ("theta_i",),
            "f8",
            "1",
            "Fresnel transmittance of the top interface at theta_i, going in from n_above",
        ),
        "fresnel_R_top_theta_o": _Spec(
            ("theta_o",),
            "f8",
            "1",
            "Fresnel reflectance of the top interface at the theta_o bin centre, "
            "going in from n_above",
        ),
        "fresnel_T_top_theta_o": _Spec(
            ("theta_o",),
            "f8",
            "1",
            "Fresnel transmittance of the top interface at the theta_o bin centre, "
            "going in from n_above",
        ),
        "critical_angle": _Spec(
            ("interface",),
            "f8",
            "deg",
            "critical angle of interface j between media j and j+1 of "
            "[n_above, n_0, ..., n_{L-1}, n_below], for light going from the denser side "
            "(90 where the indices match)",
        ),
    }
    for key in _LEDGER_KEYS:
        s[f"ledger_{key}"] = _ledger_spec(key)
    return s


#: Next-event tables (values at bin centres), stored only for runs that scored them.
_NEE_TABLES = NEE_TABLE_FIELDS
_NEE_ORDERS = NEE_ORDER_FIELDS


def _nee_spec(name: str) -> _Spec | None:
    if name not in _NEE_TABLES and name not in _NEE_ORDERS:
        return None
    base = name.replace("_nee", "")
    what = "stderr of the " if name.endswith("_stderr") else ""
    dims = _ORDER if name in _NEE_ORDERS else _TABLE
    return _Spec(
        dims, "f8", "1/sr",
        f"{what}next-event estimate of {base.replace('_stderr', '')} at the bin centres "
        "(not a bin average); present when the run used estimator = next-event",
    )  # fmt: skip


def _ledger_spec(key: str) -> _Spec:
    text = {
        "roulette_gain": "weight created by packets surviving roulette",
        "roulette_loss": "weight of packets terminated by roulette",
        "truncated": "weight of packets stopped at the interaction cap",
        "closure": "1 - (outgoing + absorbed + truncated + roulette terms), rounding only",
    }.get(key, f"ledger term {key}")
    return _Spec(("theta_i",), "f8", "1", f"energy ledger: {text}, fraction of incident power")


# ---------------------------------------------------------------------------------------
# small helpers


def _flat(value: Any, prefix: str, out: dict[str, Any]) -> dict[str, Any]:
    """Dotted key -> value of nested TOML tables and arrays of tables."""
    if isinstance(value, dict):
        for key, val in value.items():
            _flat(val, f"{prefix}.{key}" if prefix else str(key), out)
    elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        for k, val in enumerate(value):
            _flat(val, f"{prefix}.{k}", out)
    else:
        out[prefix] = value
    return out


def _config_diff(old: str, new: str, limit: int = 5) -> str:
    """The keys whose values differ between two resolved configs (TOML texts), e.g.
    ``"simulation.seed: 5 in the file, 99 now"``, at most ``limit`` of them."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib

    try:
        a, b = _flat(tomllib.loads(old), "", {}), _flat(tomllib.loads(new), "", {})
    except tomllib.TOMLDecodeError:
        return "config_toml differs"
    missing = object()
    keys = [k for k in dict.fromkeys([*a, *b]) if a.get(k, missing) != b.get(k, missing)]
    if not keys:
        return "config_toml differs (only in its text)"

    def show(v: Any) -> str:
        return "absent" if v is missing else json.dumps(v, default=str)

    parts = [f"{k}: {show(a.get(k, missing))} in the file, {show(b.get(k, missing))} now"
             for k in keys[:limit]]  # fmt: skip
    more = f"; and {len(keys) - limit} more key(s)" if len(keys) > limit else ""
    return "; ".join(parts) + more


def _damaged_header(n_cases: int) -> str:
    return (
        f"its header record is damaged, but it holds {n_cases} intact finished case(s) "
        "that cannot be checked against this config"
    )


def _revision_conflict(what: str, revision: int) -> str:
    return (
        f"{what} was computed by revision {revision} of the photon walk, this sss runs "
        f"revision {KERNEL_REVISION} (sss.kernel.KERNEL_REVISION): the cases still to do "
        "would not match an uninterrupted run; use --overwrite to recompute it, or another "
        "--out"
    )


def _discard_h5(f: h5py.File, path: Path, handles: dict | None = None) -> None:
    """Close an HDF5 file being written, whatever state a failed write left it in, and
    remove it (a staging file or a snapshot image: the journal has its cases).

    Its bytes are freed first (truncated to 0 through its descriptor), so that closing it
    and its open datasets (``handles``, emptied here: releasing a dataset writes it),
    which writes metadata, does not fail again on a full disk; a close that fails all the
    same is left to the operating system, not to the garbage collector of dangling HDF5
    objects at exit.
    """
    try:
        os.ftruncate(f.id.get_vfd_handle(), 0)
    except Exception:  # noqa: BLE001 (already closed, or no descriptor)
        pass
    if handles is not None:
        handles.clear()
    try:
        f.close()
    except Exception:  # noqa: BLE001
        pass
    try:
        path.unlink()
    except OSError:
        pass


def _disk_fd(f: h5py.File) -> int | None:
    """The descriptor of an HDF5 file on disk (None for one in memory)."""
    return f.id.get_vfd_handle() if f.driver == "sec2" else None


#: ``byte_offset`` of a chunk that has no disk space yet, in h5py versions that do not
#: give None for it (HDF5's ``HADDR_UNDEF``).
_HADDR_UNDEF = 2**64 - 1


def _deflate_bound(nbytes: int) -> int:
    """Most bytes a chunk of ``nbytes`` takes compressed: zlib's ``compressBound`` (HDF5
    stores a chunk that its deflate filter cannot shrink as it is, in fewer bytes)."""
    return nbytes + (nbytes >> 12) + (nbytes >> 14) + (nbytes >> 25) + 13


def _chunk_ids(per: int, rows: Iterable[tuple[int, int]]) -> set[int]:
    """Indices of the chunks of ``per`` cases that rows ``(first, n)`` fall in."""
    ids: set[int] = set()
    for first, n in rows:
        ids.update(range(first // per, (first + n - 1) // per + 1))
    return ids


def _chunk_need(ds: h5py.Dataset, rows: Iterable[tuple[int, int]]) -> int:
    """Most bytes that writing rows ``(first, n)`` of ``ds`` (chunked along case) can add
    to its file, its chunk cache flushed: the size of each chunk they fall in that has no
    disk blocks yet; nothing for one that has, which is rewritten in place, unless ``ds``
    is compressed: its chunks are rewritten with another size (HDF5 moves one that grew
    to the end of the file), so each counts its deflated size at most. A chunk that
    several spans fall in counts once. Strings count as their heap references (16 bytes
    an element; the text is counted apart, :func:`_text_bytes`)."""
    item = _STR_REF if ds.dtype.kind == "O" else ds.dtype.itemsize
    chunks = ds.chunks
    if chunks is None:  # contiguous: one block, given its disk space at the first write
        return math.prod(ds.shape) * item if ds.id.get_offset() is None else 0
    size = math.prod(chunks) * item
    per = chunks[0]
    ids = _chunk_ids(per, rows)
    # shuffle and checksums keep a chunk's size: only these filters change it
    if ds.compression is not None or ds.scaleoffset is not None:
        return len(ids) * _deflate_bound(size)
    info = getattr(ds.id, "get_chunk_info_by_coord", None)  # HDF5 >= 1.10.5
    if info is None or (len(ids) > 4 and ds.id.get_num_chunks() == 0):
        return len(ids) * size
    zeros = (0,) * (len(chunks) - 1)
    new = 0
    for c in ids:
        offset = info((c * per, *zeros)).byte_offset
        if offset is None or offset == _HADDR_UNDEF:
            new += 1
    return new * size


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def _sss_version() -> str:
    import sss

    v = getattr(sss, "__version__", None)
    if v:
        return str(v)
    try:
        return importlib.metadata.version("sss")
    except importlib.metadata.PackageNotFoundError:
        return "0+unknown"


def _var_name(path: str, taken: set[str]) -> str:
    """Variable name of a swept config path: dots become ``__``."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", path.replace(".", "__"))
    if not name or name in taken or not (name[0].isalpha() or name[0] == "_"):
        name = f"param__{name}"
    return name


def _param_units(path: str, length_unit: str) -> str:
    last = path.rsplit(".", 1)[-1]
    return {
        "thickness": length_unit,
        "mu_a": f"1/{length_unit}",
        "mu_s": f"1/{length_unit}",
        "theta_i": "deg",
    }.get(last, "1")


def _plain(value: Any) -> Any:
    """Numpy scalars and arrays as plain Python values (for JSON)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _param_kind(value: Any) -> str:
    """``bool``, ``int``, ``float``, ``str`` or ``json`` (anything else, stored as JSON)."""
    if isinstance(value, (bool, np.bool_)):
        return "bool"
    if isinstance(value, (int, np.integer)):
        return "int"
    if isinstance(value, (float, np.floating)):
        return "float"
    if isinstance(value, str):
        return "str"
    return "json"


def _numeric(kind: str) -> bool:
    return kind in ("bool", "int", "float")


def _merge_kind(old: str | None, new: str) -> str:
    if old is None or old == new:
        return new
    if _numeric(old) and _numeric(new):
        order = ("bool", "int", "float")
        return order[max(order.index(old), order.index(new))]
    if not _numeric(old) and not _numeric(new):
        return "json" if "json" in (old, new) else "str"
    raise ValueError(f"mixed numeric and text values ({old}, {new})")


def _chunking(n_cases: int, shape: tuple[int, ...], itemsize: int) -> tuple[tuple, bool]:
    """Chunk along case: variables of >= :data:`_COMPRESS_BYTES` a case are compressed
    (gzip 1), one case per chunk; the others are stored in chunks of several cases, up to
    :data:`_CHUNK_BYTES` (fewer chunks to index and write: one case per chunk made writing
    the 26 KiB order tables of small cases twice as slow)."""
    size = int(np.prod(shape, dtype=np.int64)) * itemsize
    if size >= _COMPRESS_BYTES:
        return (1, *shape), True
    per = max(1, min(n_cases, _CHUNK_BYTES // max(size, 1)))
    return (per, *shape), False


# ---------------------------------------------------------------------------------------
# one case as a flat record


@functools.lru_cache(maxsize=256)
def _boundary_terms(
    media: tuple[float, ...], theta_i: bytes, theta_o_edges: bytes
) -> tuple[np.ndarray, ...]:
    """Fresnel terms of the top interface and the critical angles (read-only arrays).

    ``media`` is ``(n_above, n_0, ..., n_{L-1}, n_below)``; the angles are float64 bytes.
    One :func:`sss.fresnel.reflectance` call serves both angle sets (it is elementwise,
    so the values equal separate calls bit for bit); ``T = 1 - R`` as in
    :func:`sss.fresnel.transmittance`.
    """
    ti = np.frombuffer(theta_i, dtype=np.float64)
    edges = np.frombuffer(theta_o_edges, dtype=np.float64)
    cos_i = np.clip(np.cos(np.radians(ti)), 0.0, 1.0)
    centres = 0.5 * (edges[1:] + edges[:-1])
    cos_o = np.clip(np.cos(np.radians(centres)), 0.0, 1.0)
    r = np.atleast_1d(reflectance(np.concatenate([cos_i, cos_o]), media[0], media[1]))
    r_i, r_o = r[: ti.size].copy(), r[ti.size :].copy()
    crit = np.array(
        [critical_angle(max(a, b), min(a, b)) for a, b in zip(media[:-1], media[1:], strict=True)]
    )
    out = (r_i, 1.0 - r_i, r_o, 1.0 - r_o, crit)
    for arr in out:
        arr.setflags(write=False)
    return out


@dataclass
class _Batch:
    """Finished cases as columns: one array per variable with the case as first axis.

    ``cases`` are the case indices (in the order of the rows), ``strs`` and ``objs`` the
    per-case strings and object arrays (``[shape, items]``), ``params`` the swept
    parameters of each case, and ``grid`` the angles and bin edges all of them share.
    """

    cases: list[int]
    cols: dict[str, np.ndarray]
    strs: dict[str, list[str]]
    objs: dict[str, list[list]]
    params: list[dict[str, Any]]
    grid: dict[str, np.ndarray]

    @functools.cached_property
    def row_bytes(self) -> int:
        """Bytes of the arrays of one case."""
        return sum(a[:1].nbytes for a in self.cols.values())

    @functools.cached_property
    def heap_bytes(self) -> int:
        """Most bytes the strings of all rows (``strs``, ``objs``, text parameters) take
        in an HDF5 file's global heap: their UTF-8 text and a heap object each."""
        text = json.dumps([self.strs, self.objs, self.params], default=str).encode("utf-8")
        items = sum(len(v) for v in self.strs.values())
        items += sum(1 + len(o[1]) for v in self.objs.values() for o in v)
        items += sum(len(p) for p in self.params)
        return len(text) + _HEAP_ITEM * items

    @functools.cached_property
    def text_variables(self) -> frozenset[str]:
        """The string variables and parameters of the rows."""
        return frozenset((*self.strs, *self.objs, *(k for p in self.params for k in p)))

    @functools.cached_property
    def layout(self) -> tuple:
        """What rows of several batches must share to be written as one slice."""
        return (
            tuple((name, a.dtype.str, a.shape[1:]) for name, a in self.cols.items()),
            tuple(self.strs),
            tuple(self.objs),
        )


def _text_bytes(batches: Iterable[_Batch]) -> int:
    """Most bytes the strings of the rows of ``batches`` take in an HDF5 file, written
    together: their :attr:`_Batch.heap_bytes`, and a heap collection per string variable
    (the unused end of the last collection a variable's strings go to)."""
    heap, names = 0, set()
    for b in batches:
        heap += b.heap_bytes
        names |= b.text_variables
    return heap + _HEAP_COLLECTION * len(names)


def _layout_of(result: Result) -> tuple:
    """The variables a case stores beyond the fixed ones (ledger terms, next-event)."""
    return tuple(result.ledger), getattr(result, "brdf_nee", None) is not None


_GRID = ("theta_i", "theta_o_edges", "phi_edges")


def _grid_of(result: Result) -> dict[str, np.ndarray]:
    """The incident angles and bin edges of a result (degrees, float64)."""
    return {key: np.asarray(getattr(result, key), dtype=np.float64) for key in _GRID}


def _check_grid(index: int, grid: Mapping[str, np.ndarray], ref: Mapping[str, np.ndarray]) -> None:
    """Refuse case ``index`` when its angles or bin edges differ from ``ref``."""
    for key in _GRID:
        a, b = grid[key], ref[key]
        if a.shape != b.shape or (a.tobytes() != b.tobytes() and not np.array_equal(a, b)):
            raise ValueError(
                f"case {index}: {key} differs from the other cases of the file "
                "(a results file shares theta_i, theta_o and phi bins)"
            )


def _batch_record(
    indices: Sequence[int],
    results: Sequence[Result],
    params: Sequence[Mapping[str, Any] | None],
    channels: Sequence[str | None],
    single_brdf: Sequence[np.ndarray | None],
    single_btdf: Sequence[np.ndarray | None],
) -> _Batch:
    """Flatten :class:`Result` objects of one layout (:func:`_layout_of`) and one grid
    (:func:`_check_grid`) into columns."""
    first = results[0]
    grid = _grid_of(first)
    t, o, p = grid["theta_i"].size, grid["theta_o_edges"].size - 1, grid["phi_edges"].size - 1
    k = int(np.shape(first.brdf_order)[0])
    n_layers = len(first.stack)
    expect = {"theta_i": t, "theta_o": o, "phi": p, "order": k, "layer": n_layers}
    c = len(results)
    cols: dict[str, np.ndarray] = {}

    def put(name: str, values: list, dims: tuple[str, ...], dtype: Any = np.float64) -> None:
        shape = tuple(expect[d] for d in dims)
        try:
            arr = np.asarray(values, dtype=dtype)
        except ValueError:  # cases of different shapes
            arr = None
        if arr is None or arr.shape != (c, *shape):
            for idx, val in zip(indices, values, strict=True):
                if np.shape(val) != shape:
                    raise ValueError(
                        f"case {idx}: {name}: shape {np.shape(val)} does not match "
                        f"{dict(zip(dims, shape, strict=True))}"
                    )
            raise ValueError(f"{name}: values of shape {shape} expected")
        cols[name] = arr

    def field(name: str) -> list:
        return [getattr(r, name) for r in results]

    for name in TABLE_FIELDS:
        put(name, field(name), _TABLE)
    put("brdf_order", field("brdf_order"), _ORDER)
    put("btdf_order", field("btdf_order"), _ORDER)
    nan_table = np.full((t, o, p), np.nan)
    put("brdf_single_analytic", [nan_table if a is None else a for a in single_brdf], _TABLE)
    put("btdf_single_analytic", [nan_table if a is None else a for a in single_btdf], _TABLE)
    for name in TOTAL_FIELDS:
        put(name, field(name), ("theta_i",))
    put("absorbed", field("absorbed"), ("theta_i", "layer"))
    put("absorbed_stderr", field("absorbed_stderr"), ("theta_i", "layer"))
    if getattr(first, "brdf_nee", None) is not None:
        for name in _NEE_TABLES:
            put(name, field(name), _TABLE)
        for name in _NEE_ORDERS:
            put(name, field(name), _ORDER)
    put("interactions", field("interactions"), ("theta_i",), np.int64)
    for key in first.ledger:
        if not re.fullmatch(r"[A-Za-z0-9_]+", str(key)):
            raise ValueError(f"ledger key {key!r}: use letters, digits and _ only")
        put(f"ledger_{key}", [r.ledger[key] for r in results], ("theta_i",))
    cols["wall_time"] = np.array([float(r.wall_time) for r in results], dtype=np.float64)
    cols["photons"] = np.array([int(r.photons) for r in results], dtype=np.int64)
    seeds = [int(r.seed) for r in results]
    for idx, seed in zip(indices, seeds, strict=True):
        if not 0 <= seed < 2**64:
            raise ValueError(f"case {idx}: seed = {seed} outside the storable range [0, 2**64)")
    cols["seed"] = np.array(seeds, dtype=np.uint64)
    cols["chunk_size"] = np.array([int(r.chunk_size) for r in results], dtype=np.int64)
    cols["max_interactions"] = np.array([int(r.max_interactions) for r in results], dtype=np.int64)
    plain_params = [{str(key): _plain(v) for key, v in (pm or {}).items()} for pm in params]
    strs = {
        "rng": [str(r.rng) for r in results],
        "method": [str(r.method) for r in results],
        "info": [json.dumps(_plain(r.info), default=repr) for r in results],
        "channel": ["" if ch is None else str(ch) for ch in channels],
        "params_json": [json.dumps(pm) for pm in plain_params],
    }
    # layers: NaN for the parameterization that was not given
    nan = math.nan
    layers = [r.stack.layers for r in results]
    objs = {"layer_name": [[[n_layers], [lay.name for lay in lays]] for lays in layers]}

    def per_layer(name: str) -> list:
        return [[nan if getattr(lay, name) is None else float(getattr(lay, name)) for lay in lays]
                for lays in layers]  # fmt: skip

    for name in ("thickness", "mu_a", "mu_s", "optical_depth", "albedo", "g", "n"):
        put(name, per_layer(name), ("layer",))
    cols["n_above"] = np.array([float(r.stack.n_above) for r in results])
    cols["n_below"] = np.array([float(r.stack.n_below) for r in results])
    # Fresnel boundary terms (sss.fresnel), external angles going in from n_above; the same
    # for every case of a sweep over anything but the indices, hence cached
    ti, te = grid["theta_i"].tobytes(), grid["theta_o_edges"].tobytes()
    terms = [
        _boundary_terms(
            (
                float(r.stack.n_above),
                *(float(lay.n) for lay in r.stack.layers),
                float(r.stack.n_below),
            ),
            ti,
            te,
        )  # fmt: skip
        for r in results
    ]
    for j, name in enumerate(
        ("fresnel_R_top_theta_i", "fresnel_T_top_theta_i", "fresnel_R_top_theta_o",
         "fresnel_T_top_theta_o", "critical_angle")
    ):  # fmt: skip
        cols[name] = np.array([term[j] for term in terms])
    return _Batch([int(i) for i in indices], cols, strs, objs, plain_params, grid)


# ---------------------------------------------------------------------------------------
# the journal: one append-only file of self-delimiting, checksummed records
#
# record  = head (32 bytes) + payload
# head    = magic b"SSSJ", u32 journal version, i64 case (-1: the journal header; else the
#           first case of the record), u64 payload length, u32 crc32(payload),
#           u32 crc32(the 28 bytes before it)
# The first record (case -1) holds JSON metadata: config_sha256, config_toml, run_id,
# created, format_version, n_cases, length_unit. A record of finished cases (one or
# several, committed together) is
#   u32 m, m bytes of JSON {"cases", "params", "str", "obj"} (the case indices and, per
#   case, its parameters, strings and object arrays),
#   u32 s, s bytes of JSON {"arr": [[name, dtype, shape, offset], ...], "size"} (the
#   arrays: a column of all the record's cases per variable, then the shared grid),
#   zero padding to a multiple of 8, then the ``size`` bytes of the arrays.
# A record cut short by a kill, or damaged, fails its length or checksum test and is
# skipped; reading goes on at the next intact record (its magic and both checksums), so a
# damaged record costs only its own cases. Bytes after the last intact record are
# truncated at the next commit.

_JMAGIC = b"SSSJ"
_JVERSION = 2
_JHEAD = struct.Struct("<4sIqQII")
_JHEAD_CRC = struct.Struct("<4sIqQI")  # the part covered by the head checksum
_JHEADER_CASE = -1
_U32 = struct.Struct("<I")


def _keep_aside(path: Path, suffix: str) -> Path:
    """Move ``path`` to ``<path><suffix>``, or to ``<path><suffix>.2``, ``.3``, ... when
    that name is taken (a file kept aside earlier is not replaced; the writer's lock keeps
    other sss writers out); returns the new name."""
    for k in itertools.count(1):
        aside = path.with_name(path.name + suffix + (f".{k}" if k > 1 else ""))
        if not (aside.exists() or aside.is_symlink()):
            os.replace(path, aside)
            return aside
    raise AssertionError("unreachable")


def _journal_head(case: int, payload_len: int, payload_crc: int) -> bytes:
    first = _JHEAD_CRC.pack(_JMAGIC, _JVERSION, case, payload_len, payload_crc)
    return first + _U32.pack(zlib.crc32(first))


@dataclass(frozen=True)
class _Schema:
    """Where each array of a record lies in its array block."""

    encoded: bytes  # u32 length + JSON, as stored in the payload
    fields: tuple[tuple[str, str, tuple[int, ...], int], ...]
    size: int  # bytes of the array block


def _make_schema(fields: tuple) -> _Schema:
    size = 0
    if fields:
        _, dt, shape, off = fields[-1]
        size = off + np.dtype(dt).itemsize * math.prod(shape)
        size += -size % 8
    js = json.dumps({"arr": [list(f) for f in fields], "size": size}, separators=(",", ":"))
    raw = js.encode("utf-8")
    return _Schema(_U32.pack(len(raw)) + raw, fields, size)


@functools.lru_cache(maxsize=64)
def _schema_of(key: tuple) -> _Schema:
    """The schema of arrays ``key = ((name, dtype, shape), ...)``, in order."""
    fields = []
    offset = 0
    for name, dt, shape in key:
        dt = np.dtype(dt)
        fields.append((name, dt.str, tuple(shape), offset))
        offset += dt.itemsize * math.prod(shape)
        offset += -offset % 8
    return _make_schema(tuple(fields))


@functools.lru_cache(maxsize=64)
def _schema_from_json(raw: bytes) -> _Schema:
    d = json.loads(raw.decode("utf-8"))
    fields = tuple(
        (str(n), str(dt), tuple(int(x) for x in sh), int(off)) for n, dt, sh, off in d["arr"]
    )
    schema = _make_schema(fields)
    if schema.size != int(d["size"]):
        raise ValueError("journal schema: inconsistent size")
    return schema


def _encode_batch(batch: _Batch) -> list:
    """The payload of a record as a list of bytes-like parts (arrays not copied)."""
    arrays: list[np.ndarray] = []
    key: list = []
    for name, val in batch.cols.items():
        val = np.ascontiguousarray(val)
        arrays.append(val)
        key.append((name, val.dtype.str, val.shape))
    for name, val in batch.grid.items():
        val = np.ascontiguousarray(val)
        arrays.append(val)
        key.append((f"grid/{name}", val.dtype.str, val.shape))
    schema = _schema_of(tuple(key))
    meta = json.dumps(
        {"cases": batch.cases, "params": batch.params, "str": batch.strs, "obj": batch.objs},
        separators=(",", ":"),
    )
    raw = meta.encode("utf-8")
    head = b"".join([_U32.pack(len(raw)), raw, schema.encoded])
    parts: list = [head]
    if len(head) % 8:
        parts.append(bytes(-len(head) % 8))
    pos = 0
    for (_name, _dtype, _shape, off), val in zip(schema.fields, arrays, strict=True):
        if off != pos:
            parts.append(bytes(off - pos))
        parts.append(val)
        pos = off + val.nbytes
    if schema.size != pos:
        parts.append(bytes(schema.size - pos))
    return parts


def _record_meta(payload: bytes | memoryview) -> tuple[dict[str, Any], int]:
    """The JSON part of a record and where its schema starts."""
    view = memoryview(payload)
    (m,) = _U32.unpack_from(view, 0)
    return json.loads(bytes(view[4 : 4 + m]).decode("utf-8")), 4 + m


def _decode_batch(payload: bytes | memoryview) -> _Batch:
    """Split a record payload (inverse of :func:`_encode_batch`; arrays are read-only
    views of ``payload``)."""
    view = memoryview(payload)
    meta, at = _record_meta(view)
    (s,) = _U32.unpack_from(view, at)
    schema = _schema_from_json(bytes(view[at + 4 : at + 4 + s]))
    base = at + 4 + s
    base += -base % 8
    block = view[base : base + schema.size]
    if len(block) != schema.size:
        raise ValueError("journal record: array block truncated")
    cols: dict[str, np.ndarray] = {}
    grid: dict[str, np.ndarray] = {}
    cases = [int(i) for i in meta["cases"]]
    for name, dt, shape, off in schema.fields:
        arr = np.frombuffer(block, dtype=dt, count=math.prod(shape), offset=off).reshape(shape)
        if name.startswith("grid/"):
            grid[name[5:]] = arr
        else:
            if arr.shape[:1] != (len(cases),):
                raise ValueError(f"journal record: {name} does not hold a row per case")
            cols[name] = arr
    return _Batch(cases, cols, meta["str"], meta["obj"], meta["params"], grid)


def _pread(fd: int, n: int, offset: int) -> bytes:
    """Up to ``n`` bytes at ``offset`` (fewer only at the end of the file)."""
    if hasattr(os, "pread"):
        data = os.pread(fd, n, offset)
        if len(data) == n or not data:
            return data
        chunks = [data]
        got = len(data)
        while got < n:  # reads are capped near 2 GiB
            chunk = os.pread(fd, n - got, offset + got)
            if not chunk:
                break
            chunks.append(chunk)
            got += len(chunk)
        return b"".join(chunks)
    os.lseek(fd, offset, os.SEEK_SET)  # e.g. Windows
    chunks = []
    while n > 0:
        chunk = os.read(fd, n)
        if not chunk:
            break
        chunks.append(chunk)
        n -= len(chunk)
    return b"".join(chunks)


class _OldJournalError(ValueError):
    """A journal written in another journal format (another sss version)."""

    def __init__(self, version: int) -> None:
        super().__init__(f"journal format {version}, this sss reads format {_JVERSION}")
        self.version = version


class _JournalScan(NamedTuple):
    """What :func:`_scan_journal` found in a journal file."""

    meta: dict[str, Any] | None  # the header's metadata; None when it is missing or damaged
    records: dict[int, tuple[int, int]]  # case -> (offset, length) of its record's payload
    end: int  # the byte offset after the last intact record
    size: int  # the file's size
    skipped: int  # bytes of damaged records between intact ones (before ``end``)


def _record_at(fd: int, pos: int, size: int) -> tuple[int, int, bytes] | None:
    """``(case, version, payload)`` of an intact record at ``pos``, or None."""
    head = _pread(fd, _JHEAD.size, pos) if pos + _JHEAD.size <= size else b""
    if len(head) < _JHEAD.size:
        return None
    magic, version, case, length, crc, head_crc = _JHEAD.unpack(head)
    if magic != _JMAGIC or zlib.crc32(head[: _JHEAD_CRC.size]) != head_crc:
        return None
    if length > size - pos - _JHEAD.size:
        return None
    payload = _pread(fd, length, pos + _JHEAD.size)
    if len(payload) < length or zlib.crc32(payload) != crc:
        return None
    return case, version, payload


def _next_magic(fd: int, start: int, size: int, window: int = 1 << 20) -> int | None:
    """Offset of the next record magic at or after ``start``, or None."""
    pos = start
    while pos < size:
        chunk = _pread(fd, min(window, size - pos), pos)
        k = chunk.find(_JMAGIC)
        if k >= 0:
            return pos + k
        if len(chunk) < len(_JMAGIC):
            return None
        pos += len(chunk) - len(_JMAGIC) + 1
    return None


def _scan_journal(path: Path) -> _JournalScan:
    """Read a journal: its header, the records of its intact cases, where they end.

    A record that is incomplete or fails a checksum is skipped, and reading goes on at
    the next intact record (found by its magic and checksums): a damaged record costs
    only its own cases. Bytes after the last intact record (a write cut short by a
    kill) are reported through ``end < size``, damaged bytes between intact records
    through ``skipped``.

    Raises
    ------
    _OldJournalError
        When the header is intact but of another journal format (its cases cannot be
        read here, and must not be overwritten).
    """
    meta: dict[str, Any] | None = None
    records: dict[int, tuple[int, int]] = {}
    end = 0
    skipped = 0
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_BINARY", 0))
    try:
        size = os.fstat(fd).st_size
        pos = 0
        while pos + _JHEAD.size <= size:
            rec = _record_at(fd, pos, size)
            if rec is not None and pos == 0 and rec[1] != _JVERSION:
                raise _OldJournalError(rec[1])
            good = rec is not None and rec[1] == _JVERSION
            if good and pos == 0:  # the header
                try:
                    meta = json.loads(rec[2].decode("utf-8")) if rec[0] == _JHEADER_CASE else None
                except ValueError:
                    meta = None
                if not isinstance(meta, dict):
                    meta = None
            elif good and rec[0] >= 0:
                try:
                    cases = [int(i) for i in _record_meta(rec[2])[0]["cases"]]
                except (ValueError, KeyError, TypeError, struct.error):
                    good = False
                else:
                    for i in cases:
                        records[i] = (pos + _JHEAD.size, len(rec[2]))
            if not good:
                nxt = _next_magic(fd, pos + 1, size)
                if nxt is None:
                    break
                pos = nxt
                continue
            skipped += pos - end
            pos += _JHEAD.size + len(rec[2])
            end = pos
    finally:
        os.close(fd)
    return _JournalScan(meta, records, end, size, skipped)


def _read_records(path: Path, spans: Sequence[tuple[int, int]]):
    """Yield the payload of each record ``(offset, length)`` of ``spans`` in turn.

    Records that lie back to back in the file are read with one call per
    ~:data:`_RUN_BYTES`; the payloads are views into that buffer.
    """
    if not spans:
        return
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_BINARY", 0))
    try:
        k = 0
        while k < len(spans):
            start, length = spans[k]
            end = start + length
            group = k + 1
            while group < len(spans) and end - start < _RUN_BYTES:
                offset, length = spans[group]
                if offset != end + _JHEAD.size:
                    break
                end = offset + length
                group += 1
            data = memoryview(_pread(fd, end - start, start))
            if len(data) != end - start:
                raise OSError(f"{path}: the journal record at byte {start} is truncated")
            for offset, length in spans[k:group]:
                yield data[offset - start : offset - start + length]
            k = group
    finally:
        os.close(fd)


def _deflatable(ds: h5py.Dataset) -> tuple[int, bool] | None:
    """``(level, shuffle)`` when chunks of ``ds`` may be compressed here, one case each."""
    if ds.compression != "gzip" or ds.chunks != (1, *ds.shape[1:]):
        return None
    if ds.fletcher32 or ds.scaleoffset is not None or ds.dtype.kind not in "fiu":
        return None
    if not ds.dtype.isnative:
        return None
    return int(ds.compression_opts), bool(ds.shuffle)


def _deflate(row: np.ndarray, level: int, shuffle: bool) -> bytes:
    """One chunk through HDF5's filters: shuffle (bytes grouped by significance), deflate."""
    if shuffle:
        data = row.reshape(-1).view(np.uint8).reshape(-1, row.itemsize).T.tobytes()
        return zlib.compress(data, level)
    return zlib.compress(row, level)


def _write_rows(ds: h5py.Dataset, first: int, rows: np.ndarray) -> None:
    """``ds[first : first + len(rows)] = rows``; compressed one-case chunks are deflated
    in parallel threads (zlib releases the GIL) and stored with direct chunk writes."""
    opts = _deflatable(ds)
    if opts is None or rows.shape[1:] != ds.shape[1:]:
        ds[first : first + rows.shape[0]] = rows
        return
    rows = np.ascontiguousarray(rows, dtype=ds.dtype)
    level, shuffle = opts
    workers = min(rows.shape[0], _DEFLATE_THREADS)
    if workers > 1:
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            chunks = list(pool.map(lambda r: _deflate(r, level, shuffle), rows))
    else:
        chunks = [_deflate(r, level, shuffle) for r in rows]
    zeros = (0,) * (rows.ndim - 1)
    for j, chunk in enumerate(chunks):
        ds.id.write_direct_chunk((first + j, *zeros), chunk)


# ---------------------------------------------------------------------------------------
# the main file


def _create_layout(
    f: h5py.File, n_cases: int, grid: Mapping[str, np.ndarray], k: int, n_layers: int
) -> None:
    """Dimension scales, bounds and the fixed variables of a new main file."""
    theta_o_edges = grid["theta_o_edges"]
    phi_edges = grid["phi_edges"]
    coords = {
        "case": (np.arange(n_cases, dtype=np.int64), "1", "case index within the batch"),
        "theta_i": (grid["theta_i"], "deg", "incident polar angle"),
        "theta_o": (
            0.5 * (theta_o_edges[1:] + theta_o_edges[:-1]),
            "deg",
            "outgoing polar angle, bin centre",
        ),
        "phi": (
            0.5 * (phi_edges[1:] + phi_edges[:-1]),
            "deg",
            "relative azimuth phi_o - phi_i, bin centre; " + PHI_FOLDING,
        ),
        "order": (np.arange(1, k + 1, dtype=np.int64), "1", "scattering order (last >= K)"),
        "layer": (np.arange(n_layers, dtype=np.int64), "1", "layer index, 0 = top"),
        "interface": (
            np.arange(n_layers + 1, dtype=np.int64),
            "1",
            "interface index, j between media j and j+1 of [n_above, n_0.., n_below]",
        ),
        "nv": (np.arange(2, dtype=np.int64), "1", "bound index (0 = lower, 1 = upper)"),
    }
    for name, (data, units, long_name) in coords.items():
        ds = f.create_dataset(name, data=data)
        ds.make_scale(name)
        ds.attrs["units"] = units
        ds.attrs["long_name"] = long_name
    for name, edges in (("theta_o", theta_o_edges), ("phi", phi_edges)):
        bounds = f.create_dataset(f"{name}_bounds", data=np.stack([edges[:-1], edges[1:]], 1))
        bounds.attrs["units"] = "deg"
        bounds.attrs["long_name"] = f"{name} bin edges"
        bounds.dims[0].attach_scale(f[name])
        bounds.dims[1].attach_scale(f["nv"])
        f[name].attrs["bounds"] = f"{name}_bounds"
    f["theta_i"].attrs["standard_name"] = "incidence_angle"  # informative only


def _ensure_variable(
    f: h5py.File,
    name: str,
    spec: _Spec,
    n_cases: int,
    dims: Mapping[str, h5py.Dataset] | None = None,
) -> h5py.Dataset:
    """The variable ``name`` of ``f``, created if absent; ``dims``: the dimension scales
    by name, when the caller has them at hand."""
    if dims is None:
        if name in f:
            return f[name]
        dims = f
    shape = tuple(dims[d].shape[0] for d in spec.dims)
    if spec.kind == "str":
        dtype, fill, itemsize = _STR, None, 16
    else:
        dtype = np.dtype(spec.kind)
        fill = np.nan if dtype.kind == "f" else 0
        itemsize = dtype.itemsize
    chunks, compress = _chunking(n_cases, shape, itemsize)
    kwargs: dict[str, Any] = {"chunks": chunks}
    if fill is not None:
        kwargs["fillvalue"] = fill
    if compress:
        kwargs.update(compression="gzip", compression_opts=1)
    ds = f.create_dataset(name, shape=(n_cases, *shape), dtype=dtype, **kwargs)
    for axis, dim in enumerate(("case", *spec.dims)):
        ds.dims[axis].attach_scale(dims[dim])
    ds.attrs["units"] = spec.units
    ds.attrs["long_name"] = spec.long_name
    return ds


def _main_info(f: h5py.File) -> dict[str, Any]:
    """What a writer needs from an existing main file."""
    done = np.flatnonzero(f["case_done"][()] == 1)
    grid = {
        "theta_i": f["theta_i"][()],
        "theta_o_edges": _edges(f["theta_o_bounds"][()]),
        "phi_edges": _edges(f["phi_bounds"][()]),
    }
    kinds = {}
    for ds in f.values():
        if "path" in ds.attrs and "value_type" in ds.attrs:
            kinds[str(ds.attrs["path"])] = str(ds.attrs["value_type"])
    return {
        "done": {int(i) for i in done},
        "grid": grid,
        "k": f["order"].shape[0],
        "n_layers": f["layer"].shape[0],
        "kinds": kinds,
    }


def _edges(bounds: np.ndarray) -> np.ndarray:
    return np.append(bounds[:, 0], bounds[-1, 1])


def _check_sss_file(path: Path) -> dict[str, Any]:
    """File attributes of an sss results file; raise ResultFileConflict otherwise."""
    try:
        if not h5py.is_hdf5(path):
            raise OSError("not HDF5")
        with h5py.File(path, "r") as f:
            attrs = {key: f.attrs[key] for key in f.attrs}
            if "format_version" not in attrs or "config_toml" not in attrs:
                raise OSError("no sss attributes")
            attrs["_info"] = _main_info(f)
    except (OSError, KeyError) as exc:
        err = ResultFileConflict(
            f"{path} exists and is not an sss results file ({exc}); "
            "use --overwrite to replace it or choose another --out"
        )
        err.reason = str(exc)  # type: ignore[attr-defined]
        raise err from None
    return attrs


# ---------------------------------------------------------------------------------------
# writer


class ResultWriter:
    """Write a batch of cases to an HDF5 results file, with resume after a kill.

    Parameters
    ----------
    path : str or os.PathLike
        The results file (``.h5``). Next to it live the journal ``<path>.journal`` (the
        finished cases, until :meth:`close`), the staging file ``<path>.stage`` (the next
        main file, from the first commit to :meth:`close`), the lock ``<path>.lock`` (held
        from the start to :meth:`close`: a second writer of ``path`` is refused) and,
        briefly, ``<path>.tmp``. A damaged main file beside an intact journal of the same
        batch is moved to ``<path>.damaged`` (``.damaged.2``, ... when that is taken) and its
        cases are taken from the journal.
    config_toml : str
        Resolved config text; stored as the file attribute ``config_toml`` and used to
        decide whether an existing file may be resumed.
    n_cases : int
        Number of cases of the batch (size of the ``case`` dimension, >= 1).
    overwrite : bool
        If False and ``path`` (or a journal) exists: resume it when its ``config_toml``
        equals ``config_toml``, else raise :class:`ResultFileConflict`. If True, start a
        fresh file; the old file stays in place until the first :meth:`commit`, which
        replaces it atomically.
    length_unit : str
        Length unit of the config (default ``"mm"``): units of ``thickness``, and
        ``1/length_unit`` of ``mu_a`` and ``mu_s``.
    commit_interval_s : float
        Seconds between rebuilds of the main file (s; default 10). The journal holds
        every case at once (and :func:`load` reads it), so the snapshots only keep the
        main file itself recent for other readers. It is rebuilt at most this often,
        and never more often than :data:`_REBUILD_WAIT_FACTOR` (39) times its last
        rebuild time, so rebuilding costs at most ~2.5 % of the run.
    durable : bool
        False (default): a committed case survives the process being killed (SIGKILL,
        the OOM killer, Ctrl-C, a crash of Python): its journal record is in the
        operating system's page cache when :meth:`commit` returns, and the kernel writes
        it out even if the process dies. True: also ``fsync`` every journal record and
        every snapshot of the main file, so that committed cases survive a power loss or
        kernel crash too, at the price of one disk flush per case (from ~0.1 ms on an
        SSD to ~10 ms on a disk). Either way :meth:`close` fsyncs the final main file
        before it removes the journal.

    Raises
    ------
    ResultFileConflict
        When ``path`` exists and is not an sss file, or was made from a different config
        (or for a different ``n_cases`` or ``length_unit``), and ``overwrite`` is False.

    Notes
    -----
    One writer per file, enforced with an advisory ``flock`` on ``<path>.lock`` where the
    file system supports it (released by the operating system however the process ends).
    HDF5 files are written only while the space they need plus :data:`sss.diskspace.SPACE_MARGIN` is
    free, and into disk blocks reserved for them first (:func:`sss.diskspace.reserve`,
    where the file system can: a quota, or another process filling the disk, then fails
    the reservation, not HDF5); otherwise the staging file is given up (with a warning)
    and a snapshot that cannot be written raises ``OSError`` naming the journal, which
    keeps the cases.

    Examples
    --------
    >>> with ResultWriter("out.h5", config_text, n_cases=len(cases)) as w:  # doctest: +SKIP
    ...     for i, case in enumerate(cases):
    ...         if i not in w.done_cases():
    ...             w.commit(i, run(case), params=case.params)
    """

    def __init__(
        self,
        path: str | os.PathLike,
        config_toml: str,
        n_cases: int,
        overwrite: bool = False,
        length_unit: str = "mm",
        commit_interval_s: float = 10.0,
        durable: bool = False,
        *,
        _read_only: bool = False,
    ) -> None:
        self._jfd: int | None = None  # the journal, open for appending (first commit on)
        if int(n_cases) < 1:
            raise ValueError(f"n_cases = {n_cases}: a results file needs at least one case")
        self.path = Path(path)
        self.journal_path = self.path.with_name(self.path.name + ".journal")
        self.tmp_path = self.path.with_name(self.path.name + ".tmp")
        self.stage_path = self.path.with_name(self.path.name + ".stage")
        self.config_toml = str(config_toml)
        self.n_cases = int(n_cases)
        self.length_unit = str(length_unit)
        self.commit_interval_s = float(commit_interval_s)
        self.durable = bool(durable)
        self._read_only = bool(_read_only)
        self._config_sha = _sha256(self.config_toml)
        self._specs = variable_specs(self.length_unit)
        self._run_id = uuid.uuid4().hex
        self._created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        self._in_main: set[int] = set()  # cases in the current main file
        self._pending: set[int] = set()  # in the journal, not yet in the main file
        self._grid: dict[str, np.ndarray] | None = None
        self._k: int | None = None
        self._n_layers: int | None = None
        self._kinds: dict[str, str] = {}
        self._main_ours = False  # the main file at path is a snapshot of this batch
        self._other_revision: int | None = None  # a complete file of another walk, kept
        self._fresh = bool(overwrite)  # old journal to clear and old file to replace
        self._journal_ok = False  # the journal file holds this batch's header: append to it
        self._jspans: dict[int, tuple[int, int]] = {}  # case -> (offset, length) in journal
        self._jend = 0  # end of the last good journal record
        self._by_path: dict[str, str] | None = None  # swept-parameter variables of the main
        self._next_rebuild = -math.inf
        self._closed = False
        # the staging file: the next main file, open, with every finished case (the
        # commits write their cases into it from memory; snapshots copy it, and close
        # renames it), or None (then snapshots are built from the journal)
        self._stage: h5py.File | None = None
        self._stage_handles: dict[str, h5py.Dataset] = {}
        self._stage_by_path: dict[str, str] = {}
        self._stage_failed = False  # once it failed, the journal serves to the end
        self._lock_fd: int | None = None
        self.lock_path = self.path.with_name(self.path.name + ".lock")
        if not self._read_only:
            self._lock()
            try:
                self._cleanup_strays()
                if not overwrite:
                    self._resume()
            except BaseException:
                self._unlock()
                raise
        elif not overwrite:
            self._resume()

    # -- setup ----------------------------------------------------------------------

    def _lock(self) -> None:
        """Take the exclusive lock ``<path>.lock`` for this writer's lifetime (until
        :meth:`close`), so that a second run writing the same file is refused up front.

        An advisory ``flock``: released by the operating system when the process dies,
        however it dies, so a killed run never leaves a stale lock. Where the file system
        does not support it, the writer goes on without a lock.
        """
        if fcntl is None:
            return
        while True:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise ResultFileConflict(
                    f"{self.path} is being written by another run (it holds {self.lock_path}); "
                    "wait for that run to finish, or choose another --out"
                ) from None
            except OSError:  # no flock on this file system
                os.close(fd)
                return
            try:  # a writer that closed meanwhile removed the file it locked: lock anew
                if os.fstat(fd).st_ino == os.stat(self.lock_path).st_ino:
                    self._lock_fd = fd
                    return
            except FileNotFoundError:
                pass
            os.close(fd)

    def _unlock(self) -> None:
        fd, self._lock_fd = self._lock_fd, None
        if fd is None:
            return
        try:
            self.lock_path.unlink()  # before the lock is released: see _lock
        except OSError:
            pass
        os.close(fd)

    def _cleanup_strays(self) -> None:
        for stray in (self.tmp_path, self.stage_path):  # left by a kill before a replace
            if stray.exists():
                stray.unlink()

    def _conflict(self, what: str, detail: str) -> ResultFileConflict:
        return ResultFileConflict(
            f"{what} was made from a different config ({detail}); "
            "use --overwrite to replace it or choose another --out"
        )

    def _journal_matches(self) -> bool:
        """Whether the journal has an intact header of this batch."""
        try:
            meta = _scan_journal(self.journal_path).meta if self.journal_path.is_file() else None
        except (OSError, _OldJournalError):
            return False
        return meta is not None and self._journal_mismatch(meta) is None

    def _resume(self) -> None:
        if self.path.exists():
            try:
                attrs = _check_sss_file(self.path)
            except ResultFileConflict as exc:
                if self.path.is_dir() or not self._journal_matches():
                    raise
                # a damaged snapshot of this batch, beside its journal: the cases the
                # journal holds are taken from it, the others computed again
                reason = getattr(exc, "reason", str(exc))
                where = "it is left in place"
                if not self._read_only:
                    damaged = _keep_aside(self.path, ".damaged")
                    where = f"it is kept as {damaged}"
                warnings.warn(
                    f"{self.path} is damaged ({reason}; {where}): the finished cases of its "
                    f"journal {self.journal_path} are taken from there",
                    stacklevel=3,
                )
                attrs = None
        else:
            attrs = None
        if attrs is not None:
            if str(attrs["format_version"]) != FORMAT_VERSION:
                raise ResultFileConflict(
                    f"{self.path} has format_version {attrs['format_version']!r}, this sss "
                    f"writes {FORMAT_VERSION!r}; use --overwrite or another --out"
                )
            revision = int(attrs.get("kernel_revision", 1))  # files before it: revision 1
            if str(attrs["config_toml"]) != self.config_toml:
                raise self._conflict(
                    f"the existing file {self.path}",
                    _config_diff(str(attrs["config_toml"]), self.config_toml),
                )
            if int(attrs["n_cases"]) != self.n_cases:
                raise self._conflict(
                    f"the existing file {self.path}",
                    f"{attrs['n_cases']} cases, not {self.n_cases}",
                )
            if str(attrs["length_unit"]) != self.length_unit:
                raise self._conflict(
                    f"the existing file {self.path}",
                    f"length_unit {attrs['length_unit']!r}, not {self.length_unit!r}",
                )
            info = attrs["_info"]
            if revision != KERNEL_REVISION and not self._read_only:  # reading is fine
                if len(info["done"]) < self.n_cases or self.journal_path.exists():
                    raise ResultFileConflict(
                        _revision_conflict(f"the existing file {self.path}", revision)
                    )
                # complete: nothing to compute, so nothing to mix; it is kept as it is
                self._other_revision = revision
            self._run_id = str(attrs["run_id"])
            self._created = str(attrs["created"])
            self._in_main = set(info["done"])
            self._grid, self._k, self._n_layers = info["grid"], info["k"], info["n_layers"]
            self._kinds = dict(info["kinds"])
            self._main_ours = True
        self._resume_journal()

    def _journal_mismatch(self, meta: Mapping[str, Any]) -> str | None:
        """Why a journal header does not belong to this batch, or None."""
        if str(meta.get("format_version")) != FORMAT_VERSION:
            return f"format_version {meta.get('format_version')!r}, not {FORMAT_VERSION!r}"
        if str(meta.get("config_sha256")) != self._config_sha:
            old = meta.get("config_toml")
            if old is None:
                return "config_toml differs"
            return _config_diff(str(old), self.config_toml)
        if meta.get("n_cases") != self.n_cases:
            return f"{meta.get('n_cases')} cases, not {self.n_cases}"
        if str(meta.get("length_unit")) != self.length_unit:
            return f"length_unit {meta.get('length_unit')!r}, not {self.length_unit!r}"
        return None

    def _resume_journal(self) -> None:
        jp = self.journal_path
        if jp.is_dir():
            raise ResultFileConflict(
                f"{jp} is a journal directory of an older sss version (one HDF5 file per "
                "case); finish that run with the older version, or use --overwrite"
            )
        if not jp.exists():
            return
        try:
            meta, spans, end, size, skipped = _scan_journal(jp)
        except _OldJournalError as exc:
            raise ResultFileConflict(
                f"{jp} is the journal of a run by another sss version ({exc}); finish that "
                "run with that version, or use --overwrite to start again"
            ) from None
        if meta is None:
            if not spans:  # empty, or killed while writing its header: nothing committed
                return
            # intact records behind a damaged header: they cannot be checked against this
            # batch, and starting again would overwrite them
            what = f"{jp}: {_damaged_header(len(spans))}"
            if self._read_only:
                raise ValueError(what)
            raise ResultFileConflict(
                f"{what}; move it away (e.g. to {jp.name}.damaged) to start again without "
                "them, or use --overwrite"
            )
        mismatch = self._journal_mismatch(meta)
        revision = int(meta.get("kernel_revision", 1))
        if not spans and not self._main_ours and (mismatch or revision != KERNEL_REVISION):
            return  # a header alone (killed before the first case): nothing to keep or mix
        if (
            not self._main_ours
            and mismatch is None
            and revision != KERNEL_REVISION
            and not self._read_only
        ):
            raise ResultFileConflict(_revision_conflict(f"the journal {jp}", revision))
        if self._main_ours:
            if mismatch is not None or str(meta.get("run_id")) != self._run_id:
                return  # left over from another run: the main file is authoritative
        elif mismatch is not None:
            raise self._conflict(f"the journal {jp}", mismatch)
        else:
            self._run_id = str(meta.get("run_id", self._run_id))
            self._created = str(meta.get("created", self._created))
        if skipped:
            warnings.warn(
                f"{jp}: skipping {skipped} bytes of damaged records between intact ones "
                "(their cases are computed again)",
                stacklevel=4,
            )
        if end < size and not self._read_only:
            warnings.warn(
                f"{jp}: ignoring {size - end} bytes after the last intact record (a write "
                "cut short by a kill, or damage); they are truncated on the next commit",
                stacklevel=4,
            )
        self._journal_ok = True
        self._jend = end
        self._jspans = {i: span for i, span in spans.items() if 0 <= i < self.n_cases}
        new = sorted(i for i in self._jspans if i not in self._in_main)
        spans = list(dict.fromkeys(self._jspans[i] for i in new))
        for payload in _read_records(jp, spans):
            batch = _decode_batch(payload)
            self._check_shape(batch)
            self._learn(batch)
        self._pending.update(new)

    def _check_shape(self, batch: _Batch, kinds: dict[str, str] | None = None) -> None:
        """Refuse cases whose angles, bins, orders, layers or parameter kinds do not fit
        the file (the cases of one commit are checked against each other before).

        ``kinds``: the parameter kinds the earlier records of the same commit add to the
        file's, updated here with this record's (default: the file's alone)."""
        k = batch.cols["brdf_order"].shape[1]
        n_layers = batch.cols["n"].shape[1]
        index = batch.cases[0]
        if self._grid is not None:
            _check_grid(index, batch.grid, self._grid)
            if k != self._k or n_layers != self._n_layers:
                raise ValueError(
                    f"case {index}: max_order {k} and {n_layers} layers differ from the "
                    f"file's {self._k} and {self._n_layers}"
                )
        if kinds is None:
            kinds = dict(self._kinds)
        for index, params in zip(batch.cases, batch.params, strict=True):
            for path, val in params.items():
                try:
                    kinds[path] = _merge_kind(kinds.get(path), _param_kind(val))
                except ValueError as exc:
                    raise ValueError(f"case {index}: swept parameter {path!r}: {exc}") from None

    def _learn(self, batch: _Batch) -> None:
        if self._grid is None:
            self._grid = {key: np.array(val) for key, val in batch.grid.items()}
            self._k = batch.cols["brdf_order"].shape[1]
            self._n_layers = batch.cols["n"].shape[1]
        for params in batch.params:
            for path, val in params.items():
                self._kinds[path] = _merge_kind(self._kinds.get(path), _param_kind(val))

    # -- journal --------------------------------------------------------------------

    def _open_journal(self) -> None:
        """Open the journal for appending; start a new one unless it holds this batch."""
        flags = os.O_RDWR | os.O_APPEND | getattr(os, "O_BINARY", 0)
        jp = self.journal_path
        if self._journal_ok:
            fd = os.open(jp, flags)
            try:
                if os.fstat(fd).st_size != self._jend:  # drop a torn last record
                    os.ftruncate(fd, self._jend)
            except BaseException:
                os.close(fd)
                raise
            self._jfd = fd
            return
        if jp.is_dir():  # only with overwrite (a resume refuses it)
            shutil.rmtree(jp)
        fd = os.open(jp, flags | os.O_CREAT | os.O_TRUNC, 0o644)
        self._jfd = fd
        self._jend = 0
        self._jspans = {}
        meta = {
            "config_sha256": self._config_sha,
            "run_id": self._run_id,
            "created": self._created,
            "format_version": FORMAT_VERSION,
            "kernel_revision": KERNEL_REVISION,
            "n_cases": self.n_cases,
            "length_unit": self.length_unit,
            "config_toml": self.config_toml,
        }
        try:
            self._append(_JHEADER_CASE, [json.dumps(meta).encode("utf-8")])
        except BaseException:  # no header: the next commit starts the journal again
            self._close_journal()
            raise
        if self.durable:
            _fsync_dir(jp.parent)
        self._journal_ok = True

    def _append(self, cases: int | list[int], parts: list) -> None:
        """Append one record (the header, or of ``cases``) with a single write; undo a
        partial write on error."""
        crc = 0
        length = 0
        for part in parts:
            crc = zlib.crc32(part, crc)
            length += part.nbytes if isinstance(part, (np.ndarray, np.generic)) else len(part)
        case = cases if isinstance(cases, int) else cases[0]
        head = _journal_head(case, length, crc)
        total = len(head) + length
        fd = self._jfd
        assert fd is not None
        try:
            # one gathering write of the parts, without joining them first
            done = os.writev(fd, [head, *parts]) if len(parts) < _IOV_MAX else 0
            if done < total:  # a short write (rare: a signal, a full disk), or no writev
                data = memoryview(b"".join([head, *parts]))
                while done < total:
                    done += os.write(fd, data[done:])
            if self.durable:
                os.fsync(fd)
        except BaseException:
            try:
                os.ftruncate(fd, self._jend)
            except OSError:
                pass
            raise
        if case >= 0:
            span = (self._jend + _JHEAD.size, length)
            for i in cases:
                self._jspans[i] = span
        self._jend += total

    def _close_journal(self) -> None:
        fd, self._jfd = self._jfd, None
        if fd is not None:
            os.close(fd)

    def __del__(self) -> None:
        try:
            self._close_journal()
            self._drop_stage()
            self._unlock()
        except Exception:  # noqa: BLE001 (interpreter shutdown)
            pass

    # -- the staging file -------------------------------------------------------------

    def _stage_add(self, batches: list[_Batch]) -> None:
        """Put newly committed cases into the staging file (starting it if needed).

        The cases are already safe in the journal: when the staging file cannot be
        written, it is dropped with a warning and the main file is built from the
        journal instead, to the end of this writer.
        """
        if self._stage_failed:
            return
        try:
            diskspace.ensure_free(
                self.path.parent, sum(b.row_bytes * len(b.cases) for b in batches)
            )
            if self._stage is None:
                self._stage_open()
            else:
                items = [(i, b, row) for b in batches for row, i in enumerate(b.cases)]
                self._write_items(self._stage, items, self._stage_handles, self._stage_by_path)
            # the data on disk now (out of HDF5's cache, into the blocks reserved for them),
            # while the kernel runs: the final fsync has less to do
            self._stage.flush()
            os.fsync(self._stage.id.get_vfd_handle())
        except Exception as exc:  # noqa: BLE001 (an optimization; the journal has the data)
            self._stage_broke(exc)
        except BaseException:
            self._drop_stage()
            raise

    def _stage_broke(self, exc: Exception) -> None:
        """Give up the staging file after ``exc`` (e.g. a full disk), with a warning: the
        main file is built from the journal instead, to the end of this writer."""
        self._drop_stage()
        self._stage_failed = True
        warnings.warn(
            f"{self.stage_path}: {exc}; the results file is built from the journal",
            stacklevel=4,
        )

    def _stage_open(self) -> None:
        """Start the staging file: the main file's image with every finished case."""
        if self.stage_path.exists():
            self.stage_path.unlink()
        new = self._prepare_image(self.stage_path)
        f = h5py.File(self.stage_path, "w" if new else "r+")
        self._stage = f
        diskspace.reserve(f.id.get_vfd_handle(), 0, self.stage_path)  # the layout
        self._stage_handles, self._stage_by_path = self._handles(f, new)
        self._fill_pending(f, self._stage_handles, self._stage_by_path)

    def _drop_stage(self) -> None:
        f, self._stage = self._stage, None
        handles, self._stage_handles, self._stage_by_path = self._stage_handles, {}, {}
        if f is not None:
            _discard_h5(f, self.stage_path, handles)

    def _prepare_image(self, target: Path) -> bool:
        """Make way for a new image of the main file at ``target``: True when it starts
        empty (every finished case then comes from the journal), False when ``target``
        is now a copy of the main file (the pending cases are to be added)."""
        if target.exists():
            target.unlink()
        new = not (self._main_ours and self.path.exists())
        if new:
            self._pending |= self._in_main
            self._in_main = set()
            self._by_path = None
            missing = sorted(self._pending - set(self._jspans))
            if missing:
                raise FileNotFoundError(
                    f"{self.path} vanished and the journal lacks cases {missing}"
                )
        else:
            shutil.copyfile(self.path, target)
        return new

    # -- public API -----------------------------------------------------------------

    def done_cases(self) -> set[int]:
        """Indices of the finished cases (in the main file or in the journal)."""
        return self._in_main | self._pending

    @property
    def kept_revision(self) -> int | None:
        """The walk revision of a complete existing file that another revision of sss
        computed (it is kept as it is, and commits to it are refused); None otherwise,
        i.e. when the file is of this revision (:data:`sss.kernel.KERNEL_REVISION`),
        new, or written over (``overwrite``)."""
        return self._other_revision

    def commit(
        self,
        case_index: int,
        result: Result,
        params: Mapping[str, Any] | None = None,
        channel: str | None = "",
        single_analytic_brdf: np.ndarray | None = None,
        single_analytic_btdf: np.ndarray | None = None,
    ) -> None:
        """Store a finished case; it survives a kill of the process once this returns.

        The case is appended to the journal with one ``write`` (plus an ``fsync`` when
        the writer is ``durable``); the main file is rebuilt when ``commit_interval_s``
        has passed and always at the first commit. :meth:`commit_many` stores several.

        Parameters
        ----------
        case_index : int
            Index of the case in the batch, ``0 <= case_index < n_cases``.
        result : Result
            The case's tables and totals.
        params : mapping, optional
            Swept parameters of the case, config path (e.g. ``"layers.0.mu_s"``) -> value
            (number, string, or anything JSON can hold).
        channel : str, optional
            Channel name (e.g. ``"R"``); empty if none.
        single_analytic_brdf, single_analytic_btdf : numpy.ndarray, optional
            Analytic single-scattering BRDF/BTDF averaged over each bin, 1/sr, shape
            ``(T, O, P)``; NaN when not given.

        Raises
        ------
        ValueError
            For an index out of range or already finished, or a case whose angles, bins,
            ``max_order`` or layer count differ from the file's.
        """
        self.commit_many(
            [case_index], [result], [params], [channel], [single_analytic_brdf],
            [single_analytic_btdf],
        )  # fmt: skip

    def commit_many(
        self,
        case_indices: Sequence[int],
        results: Sequence[Result],
        params: Sequence[Mapping[str, Any] | None] | None = None,
        channels: Sequence[str | None] | None = None,
        single_analytic_brdf: Sequence[np.ndarray | None] | None = None,
        single_analytic_btdf: Sequence[np.ndarray | None] | None = None,
    ) -> None:
        """Store several finished cases at once (e.g. those a wave of a sweep finished).

        Each case is stored as by :meth:`commit`: the cases are appended to the journal
        as one record with one ``write`` per run of cases with the same ledger terms and
        estimator (usually all of them), and a kill keeps all or none of a record's cases;
        every record written before a kill or an error stays committed. Per case, this
        costs a fraction of a :meth:`commit`.

        Parameters
        ----------
        case_indices : sequence of int
            Indices of the cases, distinct, each in ``[0, n_cases)``.
        results : sequence of Result
            Their tables and totals, one per index.
        params, channels, single_analytic_brdf, single_analytic_btdf : sequence, optional
            One entry per case, as the arguments of :meth:`commit` (None: not given).

        Raises
        ------
        ValueError
            As :meth:`commit`, naming the case; also for sequences of unequal length.
            Nothing is stored then.
        """
        if self._closed or self._read_only:
            raise ValueError("commit on a closed ResultWriter")
        if self._other_revision is not None:
            raise ResultFileConflict(
                _revision_conflict(f"the existing file {self.path}", self._other_revision)
            )
        indices = [int(i) for i in case_indices]
        c = len(indices)
        extra = [params, channels, single_analytic_brdf, single_analytic_btdf]
        extra = [[None] * c if x is None else list(x) for x in extra]
        if len(results) != c or any(len(x) != c for x in extra):
            raise ValueError("commit_many: case_indices, results and the optional sequences "
                             "must have one entry per case")  # fmt: skip
        if not c:
            return
        for index, given in zip(indices, case_indices, strict=True):
            if not 0 <= index < self.n_cases:
                raise ValueError(f"case_index = {given} outside [0, {self.n_cases})")
            if index in self._in_main or index in self._pending:
                raise ValueError(f"case {index} is already stored in {self.path}")
        if len(set(indices)) != c:
            raise ValueError(f"commit_many: case indices repeat in {indices}")
        grid = _grid_of(results[0])
        for index, res in zip(indices[1:], results[1:], strict=True):
            _check_grid(index, _grid_of(res), grid)
        # runs of cases that store the same variables, one record each
        batches = []
        kinds = dict(self._kinds)  # of the file and the records before: checked across them
        k0 = 0
        layouts = [_layout_of(r) for r in results]
        while k0 < c:
            k1 = k0 + 1
            while k1 < c and layouts[k1] == layouts[k0]:
                k1 += 1
            sl = slice(k0, k1)
            batch = _batch_record(indices[sl], results[sl], *(x[sl] for x in extra))
            self._check_shape(batch, kinds)
            batches.append(batch)
            k0 = k1
        parts = [_encode_batch(b) for b in batches]
        if self._jfd is None:
            self._open_journal()
        jend = self._jend
        try:
            for batch, part in zip(batches, parts, strict=True):
                self._append(batch.cases, part)
                self._learn(batch)
                self._pending.update(batch.cases)
        except BaseException:
            if self._jend != jend:  # some records written (Ctrl-C or a full disk at a later
                # one): their cases are committed, but not in the staging file, which close
                # would make the main file; so it is dropped (the next one is built anew)
                for batch in batches:
                    if batch.cases[0] in self._jspans and batch.cases[0] not in self._pending:
                        self._learn(batch)
                        self._pending.update(batch.cases)
                self._drop_stage()
            raise
        self._stage_add(batches)
        if self._fresh or time.monotonic() >= self._next_rebuild:
            self.flush()

    def flush(self) -> None:
        """Rebuild the main file now from all finished cases (atomic replace)."""
        self._rebuild(self.durable)

    def _rebuild(self, sync: bool) -> None:
        """Rebuild the main file; ``sync``: fsync it before the replace (power loss)."""
        if self._read_only:
            raise ValueError("flush on a read-only view")
        if not self._pending and (self._main_ours or self._grid is None):
            if sync and self._main_ours and self.path.exists():
                _fsync_file(self.path)
            return
        start = time.monotonic()
        try:
            by_path = self._write_image()
            if sync:
                _fsync_file(self.tmp_path)
            os.replace(self.tmp_path, self.path)
        except BaseException as exc:
            if self.tmp_path.exists():
                self.tmp_path.unlink()
            if isinstance(exc, OSError):
                raise OSError(
                    exc.errno,
                    f"cannot write the results file {self.path} ({exc.strerror or exc}); "
                    f"its finished cases are safe in the journal {self.journal_path}, which "
                    "sss.io.load reads; once the problem is fixed, rerunning the same command "
                    "writes the file",
                ) from exc
            raise
        if sync:
            _fsync_dir(self.path.parent)
        self._replaced(by_path)
        took = time.monotonic() - start
        self._next_rebuild = time.monotonic() + max(
            self.commit_interval_s, _REBUILD_WAIT_FACTOR * took
        )

    def _write_image(self) -> dict[str, str]:
        """Write the next main file at ``tmp_path``: a copy of the staging file, which has
        every case, or (without one, or when it fails) an image built from the journal.
        Returns its swept-parameter variables (config path -> name)."""
        if self._stage is not None:
            try:
                self._finish(self._stage, self._stage_handles, self._stage_by_path)
                self._stage.flush()  # all of it on disk: the copy's size is known
                diskspace.ensure_free(self.path.parent, os.path.getsize(self.stage_path))
                if self.tmp_path.exists():
                    self.tmp_path.unlink()
                shutil.copyfile(self.stage_path, self.tmp_path)
                return dict(self._stage_by_path)
            except Exception as exc:  # noqa: BLE001 (an optimization; the journal has the data)
                self._stage_broke(exc)
        main = os.path.getsize(self.path) if self._main_ours and self.path.exists() else 0
        diskspace.ensure_free(self.path.parent, main + self._jend)
        new = self._prepare_image(self.tmp_path)
        f = h5py.File(self.tmp_path, "w" if new else "r+")
        try:
            diskspace.reserve(f.id.get_vfd_handle(), 0, self.tmp_path)  # the layout
            by_path = self._fill(f, new)
            f.flush()  # a failed write raises here (in close, HDF5's errors are dropped)
            f.close()
            diskspace.release(self.tmp_path)
        except BaseException:
            _discard_h5(f, self.tmp_path)
            raise
        return by_path

    def _replaced(self, by_path: dict[str, str]) -> None:
        """Bookkeeping after the main file was replaced by an image with every case."""
        self._by_path = by_path
        self._in_main |= self._pending
        self._pending = set()
        self._main_ours = True
        self._fresh = False

    def close(self) -> None:
        """Write the final main file (fsync'ed), then remove the journal and the lock.

        When writing fails (e.g. a full disk: ``OSError``), the writer keeps its lock and
        its cases (in the journal): it can be closed again once the cause is gone, and no
        second writer of the file starts meanwhile. The lock goes when the writer is
        dropped or the process ends.
        """
        if self._closed:
            return
        if self._read_only:
            self._closed = True
            return
        self._close_files()
        self._unlock()

    def _close_files(self) -> None:
        done = False
        if self._stage is not None:  # the staging file becomes the main file
            try:
                f = self._stage
                self._finish(f, self._stage_handles, self._stage_by_path)
                by_path = dict(self._stage_by_path)
                f.flush()  # a failed write raises here (in close, HDF5's errors are dropped)
                f.close()
                self._stage = None
                diskspace.release(self.stage_path)
                _fsync_file(self.stage_path)
                os.replace(self.stage_path, self.path)
                done = True
            except Exception as exc:  # noqa: BLE001 (then the file is built from the journal)
                self._stage_broke(exc)
                try:  # closed already (its fsync or rename failed): not left beside the file
                    self.stage_path.unlink()
                except OSError:
                    pass
            if done:
                _fsync_dir(self.path.parent)
                self._replaced(by_path)
        if not done:
            self._rebuild(sync=True)
        self._close_journal()
        if self._main_ours and self.path.exists() and self.journal_path.exists():
            if self.journal_path.is_dir():
                shutil.rmtree(self.journal_path)
            else:
                self.journal_path.unlink()
            _fsync_dir(self.path.parent)
        self._closed = True

    def __enter__(self) -> ResultWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- main-file writing ----------------------------------------------------------

    def _fill(self, f: h5py.File, new: bool) -> dict[str, str]:
        """Add the pending cases (from the journal) to the open main file ``f`` and
        write its attributes.

        Returns the swept-parameter variables of ``f``, config path -> variable name.
        """
        handles, by_path = self._handles(f, new)
        self._fill_pending(f, handles, by_path)
        self._finish(f, handles, by_path)
        return by_path

    def _handles(self, f: h5py.File, new: bool) -> tuple[dict, dict[str, str]]:
        """The datasets of ``f`` by name (the layout created first if ``new``) and its
        swept-parameter variables by config path."""
        handles: dict[str, h5py.Dataset]
        if new:
            assert self._grid is not None and self._k is not None
            assert self._n_layers is not None
            _create_layout(f, self.n_cases, self._grid, self._k, self._n_layers)
            handles = {name: f[name] for name in _NOT_PER_CASE}
            for name, spec in self._specs.items():
                handles[name] = _ensure_variable(f, name, spec, self.n_cases, handles)
        else:
            handles = {name: ds for name, ds in f.items() if isinstance(ds, h5py.Dataset)}
        if new:
            by_path: dict[str, str] = {}
        elif self._by_path is not None:  # f is a copy of this writer's last snapshot
            by_path = dict(self._by_path)
        else:
            by_path = {
                str(ds.attrs["path"]): name for name, ds in handles.items() if "path" in ds.attrs
            }
        return handles, by_path

    def _fill_pending(self, f: h5py.File, handles: dict, by_path: dict) -> None:
        """Write the pending cases into ``f``, read back from the journal."""
        spans = list(dict.fromkeys(self._jspans[i] for i in sorted(self._pending)))
        items = []
        pending = self._pending
        for payload in _read_records(self.journal_path, spans):
            batch = _decode_batch(payload)
            items += [(i, batch, row) for row, i in enumerate(batch.cases) if i in pending]
        self._write_items(f, items, handles, by_path)

    def _write_items(
        self, f: h5py.File, items: list[tuple[int, _Batch, int]], handles: dict, by_path: dict
    ) -> None:
        """Write cases ``(index, record, row)`` into ``f``: runs of consecutive cases of one
        layout, one slice per variable, into disk blocks reserved for all of them first."""
        items.sort(key=lambda item: item[0])
        runs: list[tuple[int, list[tuple[_Batch, int, int]]]] = []  # (first case, segments)
        segments: list[tuple[_Batch, int, int]] = []  # (record, first row, end row)
        first = n_run = run_bytes = 0
        for index, batch, row in items:
            if segments:
                last = segments[-1][0]
                if index != first + n_run or (
                    last is not batch and (run_bytes > _RUN_BYTES or last.layout != batch.layout)
                ):  # a run that spans records is joined in memory: at most ~_RUN_BYTES
                    runs.append((first, segments))
                    segments = []
            if not segments:
                first, n_run, run_bytes = index, 0, 0
            if segments and segments[-1][0] is batch and segments[-1][2] == row:
                segments[-1] = (batch, segments[-1][1], row + 1)
            else:
                segments.append((batch, row, row + 1))
            n_run += 1
            run_bytes += batch.row_bytes
        if segments:
            runs.append((first, segments))
        if not runs:
            return
        fd = _disk_fd(f)
        if fd is not None:
            self._reserve_runs(f, fd, runs, handles, by_path)
        for first, segments in runs:
            self._put_run(f, first, segments, handles, by_path)

    def _reserve_runs(
        self,
        f: h5py.File,
        fd: int,
        runs: list[tuple[int, list[tuple[_Batch, int, int]]]],
        handles: dict,
        by_path: dict,
    ) -> None:
        """Reserve the disk blocks that writing ``runs`` (see :meth:`_put_run`) into ``f``
        can add, in one call: the chunks they fall in that have no disk space yet (and
        the compressed ones they rewrite; :func:`_chunk_need`), those of the swept
        parameters' variables still to be made, and the strings' heap objects.

        HDF5 keeps written chunks in its cache (8 MiB a dataset) and gives them disk blocks
        only when it writes them out: flushed first, every earlier write lies in the
        reservation made for it, the chunks that have disk space are known, and the
        reservation starts at the file's true end. A chunk that several runs share is
        counted once: the first gives it its blocks, the others write into them.
        """
        spans: dict[str, list[tuple[int, int]]] = {}  # variable -> rows (first, n)
        new_spans: dict[str, list[tuple[int, int]]] = {}  # parameter of a variable to make
        batches: dict[int, _Batch] = {}
        for first, segments in runs:
            n = sum(r1 - r0 for _, r0, r1 in segments)
            batch0 = segments[0][0]
            for name in (*batch0.cols, *batch0.strs, *batch0.objs, "case_done"):
                self._variable(f, name, handles)  # made now if new
                spans.setdefault(name, []).append((first, n))
            for b, r0, r1 in segments:
                batches[id(b)] = b
                for path in {path for pm in b.params[r0:r1] for path in pm}:
                    name = by_path.get(path)
                    if name is None:
                        new_spans.setdefault(path, []).append((first, n))
                    else:
                        spans.setdefault(name, []).append((first, n))
        f.flush()
        need = 0
        for name, rows in spans.items():
            need += _chunk_need(handles[name], rows)
        for path, rows in new_spans.items():  # as _ensure_variable will make them
            itemsize = _STR_REF if self._param_spec(path).kind == "str" else 8
            (per,), _ = _chunking(self.n_cases, (), itemsize)
            need += len(_chunk_ids(per, rows)) * per * itemsize + (2 << 10)
        need += _text_bytes(batches.values())
        diskspace.reserve(fd, need, f.filename)

    def _finish(self, f: h5py.File, handles: dict, by_path: dict) -> None:
        """The value types of the swept parameters and the file attributes (their disk
        blocks reserved first: the config text can be megabytes)."""
        fd = _disk_fd(f)
        if fd is not None:
            f.flush()
            diskspace.reserve(fd, 2 * len(self.config_toml.encode("utf-8")) + (64 << 10),
                              f.filename)  # fmt: skip
        for path, name in by_path.items():
            kind = self._kinds.get(path)
            if kind is not None and handles[name].attrs.get("value_type") != kind:
                handles[name].attrs["value_type"] = kind
        self._write_attrs(f)

    def _variable(self, f: h5py.File, name: str, handles: dict) -> h5py.Dataset:
        ds = handles.get(name)
        if ds is None:
            spec = self._specs.get(name)
            if spec is None and name.startswith("ledger_"):
                spec = _ledger_spec(name[len("ledger_") :])
            if spec is None:
                spec = _nee_spec(name)
            if spec is None:
                raise ValueError(f"unknown variable {name}")
            ds = handles[name] = _ensure_variable(f, name, spec, self.n_cases, handles)
        return ds

    def _param_spec(self, path: str) -> _Spec:
        """The spec of the variable of the swept parameter ``path``."""
        return _Spec(
            (),
            "f8" if _numeric(self._kinds[path]) else "str",
            _param_units(path, self.length_unit),
            f"swept parameter {path} (as given in the config)",
        )

    def _put_run(
        self,
        f: h5py.File,
        first: int,
        segments: list[tuple[_Batch, int, int]],
        handles: dict,
        by_path: dict,
    ) -> None:
        """Write cases ``first, first + 1, ...`` (rows of records of one layout): one
        slice per variable."""
        n = sum(r1 - r0 for _, r0, r1 in segments)
        sl = slice(first, first + n)
        batch0 = segments[0][0]

        def joined(get) -> list:
            return [x for b, r0, r1 in segments for x in get(b)[r0:r1]]

        targets = [self._variable(f, name, handles) for name in batch0.cols]
        for name, ds in zip(batch0.cols, targets, strict=True):
            if len(segments) == 1:
                _, r0, r1 = segments[0]
                rows = batch0.cols[name][r0:r1]
            else:
                rows = np.concatenate([b.cols[name][r0:r1] for b, r0, r1 in segments])
            _write_rows(ds, first, rows)
        for name in batch0.strs:
            ds = self._variable(f, name, handles)
            ds[sl] = np.array(joined(lambda b, name=name: b.strs[name]), dtype=object)
        for name in batch0.objs:
            ds = self._variable(f, name, handles)
            vals = [np.array(v[1], dtype=object) for v in joined(lambda b, name=name: b.objs[name])]
            ds[sl] = np.array(vals, dtype=object).reshape((n, *ds.shape[1:]))
        missing = object()
        params = joined(lambda b: b.params)
        paths = dict.fromkeys(path for pm in params for path in pm)
        for path in paths:
            kind = self._kinds[path]
            name = by_path.get(path)
            if name is None:
                name = _var_name(path, set(handles))
                spec = self._param_spec(path)
                ds = handles[name] = _ensure_variable(f, name, spec, self.n_cases, handles)
                ds.attrs["path"] = path
                ds.attrs["value_type"] = kind
                by_path[path] = name
            ds = handles[name]
            vals = [pm.get(path, missing) for pm in params]
            if _numeric(kind):  # absent -> NaN, the fill value
                ds[sl] = np.array(
                    [np.nan if v is None or v is missing else float(v) for v in vals],
                    dtype=np.float64,
                )
                continue
            text = [v if isinstance(v, str) else json.dumps(v) for v in vals if v is not missing]
            if len(text) == n:
                ds[sl] = np.array(text, dtype=object)
                continue
            for j, v in enumerate(vals):
                if v is not missing:
                    ds[first + j] = v if isinstance(v, str) else json.dumps(v)
        handles["case_done"][sl] = np.ones(n, dtype=np.int8)

    def _write_attrs(self, f: h5py.File) -> None:
        done = f["case_done"][()] == 1
        first = int(np.flatnonzero(done)[0]) if done.any() else None
        a = f.attrs
        a["Conventions"] = "CF-1.8"
        a["title"] = "sss subsurface-scattering results"
        a["format_version"] = FORMAT_VERSION
        a["kernel_revision"] = np.int64(KERNEL_REVISION)
        a["sss_version"] = _sss_version()
        a["config_toml"] = self.config_toml
        a["run_id"] = self._run_id
        a["n_cases"] = np.int64(self.n_cases)
        a["n_done"] = np.int64(done.sum())
        a["length_unit"] = self.length_unit
        a["phi_folding"] = PHI_FOLDING
        a["python_version"] = platform.python_version()
        a["numpy_version"] = np.__version__
        a["numba_version"] = _version("numba")
        a["scipy_version"] = _version("scipy")
        a["h5py_version"] = h5py.__version__
        a["hdf5_version"] = h5py.version.hdf5_version
        a["host"] = socket.gethostname()
        a["created"] = self._created
        a["updated"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        a["total_wall_time"] = np.float64(np.sum(f["wall_time"][()][done]))
        for name in _RUN_SCALARS:
            if first is None:
                a[name] = "none finished"
                continue
            ds = f[name]
            vals = ds.asstr()[()][done] if ds.dtype.kind == "O" else ds[()][done]
            if np.all(vals == vals[0]):
                a[name] = vals[0]
            else:
                a[name] = f"varies per case; see variable {name}"


# ---------------------------------------------------------------------------------------
# reading


class Results:
    """The arrays of a results file in memory.

    Usually made by :func:`load`, which also takes the finished cases of a journal.

    Parameters
    ----------
    path : str or os.PathLike
        The results file written by :class:`ResultWriter`.
    _image : bytes, optional
        Private: the bytes of an HDF5 file to read instead of ``path`` (the file with
        the journal's cases added, made by :func:`load`); ``path`` then only names it.
    variables : sequence of str, optional
        Read only these variables (and ``case``, ``case_done``); all by default.

    Attributes
    ----------
    path : pathlib.Path
        The file read (its cases only in the journal, if any, added in memory by
        :func:`load`; then :meth:`to_xarray` shows them too).
    attrs : dict
        File attributes (``config_toml``, ``seed``, ``phi_folding``, ...).
    variables : dict of numpy.ndarray
        Every variable and coordinate by name; per-case variables have ``case`` first.
        Strings are object arrays of ``str``. Also reachable as attributes
        (``res.brdf``).
    var_attrs : dict of dict
        ``units``, ``long_name`` (and ``path`` for swept parameters) per variable.
    cases : int
        Number of cases in the batch (finished or not).
    done : numpy.ndarray
        Boolean, ``(cases,)``: finished cases.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        _image: bytes | None = None,
        variables: Sequence[str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.variables: dict[str, np.ndarray] = {}
        self.var_attrs: dict[str, dict[str, Any]] = {}
        self._image = _image  # the file with the journal's cases added, in memory
        source: Any = self.path if _image is None else io.BytesIO(_image)
        wanted = None if variables is None else {*_variable_names(variables), "case", "case_done"}
        with _open_results(self.path, source) as f:
            _check_layout(f, self.path, wanted)
            self.attrs = {key: _attr(f.attrs[key]) for key in f.attrs}
            for name, ds in f.items():
                if not isinstance(ds, h5py.Dataset) or (wanted is not None and name not in wanted):
                    continue
                self.variables[name] = (
                    np.array(ds.asstr()[()], dtype=object) if ds.dtype.kind == "O" else ds[()]
                )
                self.var_attrs[name] = {
                    key: _attr(val)
                    for key, val in ds.attrs.items()
                    if key not in ("DIMENSION_LIST", "REFERENCE_LIST", "CLASS", "NAME")
                }
        self.cases = int(self.variables["case"].size)
        self.done = self.variables["case_done"] == 1

    def __getattr__(self, name: str) -> np.ndarray:
        try:
            return self.__dict__["variables"][name]
        except KeyError:
            raise AttributeError(name) from None

    def __repr__(self) -> str:
        return f"Results({str(self.path)!r}, cases={self.cases}, done={int(self.done.sum())})"

    @property
    def theta_o_edges(self) -> np.ndarray:
        """Polar bin edges, degrees, ``(O + 1,)``."""
        return _edges(self.variables["theta_o_bounds"])

    @property
    def phi_edges(self) -> np.ndarray:
        """Azimuth bin edges, degrees (folded onto 0..180), ``(P + 1,)``."""
        return _edges(self.variables["phi_bounds"])

    def _check(self, i: int) -> int:
        i = int(i)
        if not 0 <= i < self.cases:
            raise IndexError(f"case {i} outside [0, {self.cases})")
        if not self.done[i]:
            raise ValueError(f"case {i} of {self.path} is not finished")
        return i

    def _json(self, name: str, i: int) -> Any:
        try:
            return json.loads(self.variables[name][i])
        except ValueError as exc:
            raise ValueError(f"{self.path}: {name} of case {i} is not valid JSON ({exc})") from None

    def params(self, i: int) -> dict[str, Any]:
        """Swept parameters of case ``i``, config path -> value, exactly as committed."""
        return self._json("params_json", self._check(i))

    def stack(self, i: int) -> Stack:
        """The :class:`sss.stack.Stack` of case ``i``."""
        i = self._check(i)
        v = self.variables
        layers = []
        for j in range(v["layer"].size):
            common = {"g": float(v["g"][i, j]), "n": float(v["n"][i, j])}
            name = str(v["layer_name"][i, j])
            if np.isnan(v["thickness"][i, j]):
                lay = Layer(
                    optical_depth=float(v["optical_depth"][i, j]),
                    albedo=float(v["albedo"][i, j]),
                    name=name,
                    stored=True,
                    **common,
                )
            else:
                lay = Layer(
                    thickness=float(v["thickness"][i, j]),
                    mu_a=float(v["mu_a"][i, j]),
                    mu_s=float(v["mu_s"][i, j]),
                    name=name,
                    stored=True,
                    **common,
                )
            layers.append(lay)
        return Stack(
            layers, n_above=float(v["n_above"][i]), n_below=float(v["n_below"][i]), stored=True
        )

    def case(self, i: int) -> Result:
        """Case ``i`` as a :class:`sss.result.Result` (bit-exact copy of what was committed).

        Raises
        ------
        ValueError
            When case ``i`` is not finished.
        """
        i = self._check(i)
        v = self.variables
        arrays = {
            name: v[name][i].copy()
            for name in (
                *TABLE_FIELDS,
                "brdf_order",
                "btdf_order",
                *TOTAL_FIELDS,
                "absorbed",
                "absorbed_stderr",
                "interactions",
            )
            if name in v or name not in _ADDED_LATER
        }
        for name, like in _ADDED_LATER.items():
            if name not in arrays:  # absent from a file of an earlier format version
                arrays[name] = np.full_like(v[like][i], np.nan)
        ledger = {
            name[len("ledger_") :]: v[name][i].copy()
            for name in v
            if name.startswith("ledger_") and not np.all(np.isnan(v[name][i]))
        }
        if "brdf_nee" in v and not np.all(np.isnan(v["brdf_nee"][i])):
            arrays.update({name: v[name][i].copy() for name in _NEE_TABLES + _NEE_ORDERS})
            arrays["estimator"] = "next-event"
        return Result(
            stack=self.stack(i),
            theta_i=v["theta_i"].copy(),
            theta_o_edges=self.theta_o_edges,
            phi_edges=self.phi_edges,
            ledger=ledger,
            photons=int(v["photons"][i]),
            seed=int(v["seed"][i]),
            wall_time=float(v["wall_time"][i]),
            rng=str(v["rng"][i]),
            chunk_size=int(v["chunk_size"][i]),
            max_interactions=int(v["max_interactions"][i]),
            method=str(v["method"][i]),
            info=self._json("info", i),
            **arrays,
        )

    def case_dict(self, i: int) -> dict[str, Any]:
        """Every per-case variable of case ``i`` (``case`` index removed), plus ``params``."""
        i = self._check(i)
        out = {name: val[i] for name, val in self.variables.items() if name not in _NOT_PER_CASE}
        out["params"] = self.params(i)
        return out

    def to_xarray(self) -> xarray.Dataset:
        """The file as an ``xarray.Dataset`` loaded into memory (engine ``h5netcdf``)."""
        import xarray as xr

        source: Any = self.path if self._image is None else io.BytesIO(self._image)
        with xr.open_dataset(source, engine="h5netcdf") as ds:
            return ds.load()


def _variable_names(variables: Any) -> list[str]:
    """The ``variables`` argument of :func:`load` as a list of names (TypeError if not)."""
    if isinstance(variables, (str, bytes)):
        raise TypeError(
            f"variables = {variables!r}: give a sequence of variable names, e.g. [{variables!r}]"
        )
    try:
        names = list(variables)
    except TypeError:
        raise TypeError(
            f"variables = {variables!r}: give a sequence of variable names (str)"
        ) from None
    for name in names:
        if not isinstance(name, str):
            raise TypeError(f"variables: {name!r} is not a variable name (str)")
    return names


def _open_results(path: Path, source: Any) -> h5py.File:
    """``source`` opened for reading; OSError naming ``path`` if it is no HDF5 file."""
    try:
        return h5py.File(source, "r")
    except OSError as exc:
        if isinstance(source, Path) and source.is_file() and not h5py.is_hdf5(source):
            why = "not an HDF5 file (empty, cut short at its start, or another format)"
        else:
            why = f"a damaged or unreadable HDF5 file ({exc})"
        raise OSError(f"cannot read {path} as an sss results file: {why}") from None


#: dtype kinds that each storage kind of :class:`_Spec` is read with.
_KINDS = {"f8": "f", "i8": "i", "u8": "u", "i1": "i", "str": "O"}


def _check_layout(f: h5py.File, path: Path, wanted: set[str] | None) -> None:
    """Raise ValueError naming ``path`` unless ``f`` has the layout of an sss results
    file: its attributes, dimensions and (those in ``wanted``, default all) variables,
    each with the shape its dimensions give; KeyError-free reading follows."""

    def bad(why: str) -> ValueError:
        return ValueError(f"{path} is not a readable sss results file: {why}")

    for key in ("format_version", "config_toml"):
        if key not in f.attrs:
            raise bad(f"it has no file attribute {key!r} (not written by sss)")
    version = str(_attr(f.attrs["format_version"]))
    if not version.isdigit() or int(version) > int(FORMAT_VERSION):
        raise bad(
            f"format_version {version!r}; this sss reads versions 1 to {FORMAT_VERSION} "
            "(a newer sss wrote it?)"
        )
    sizes = {}
    for name in ("case", "theta_i", "theta_o", "phi", "order", "layer", "interface", "nv"):
        ds = f.get(name)
        if not isinstance(ds, h5py.Dataset) or ds.ndim != 1:
            raise bad(f"its dimension {name!r} is missing or not one-dimensional")
        sizes[name] = ds.shape[0]
    expect = {f"{d}_bounds": (sizes[d], 2) for d in ("theta_o", "phi")}
    expect["nv"] = (2,)
    specs = variable_specs()
    for name, ds in f.items():
        if name in specs or name in _NOT_PER_CASE or not isinstance(ds, h5py.Dataset):
            continue
        spec = _nee_spec(name) or (_ledger_spec("") if name.startswith("ledger_") else None)
        if spec is not None:
            specs[name] = spec
        elif wanted is None or name in wanted:  # a swept parameter, one value per case
            if ds.shape[:1] != (sizes["case"],):
                raise bad(f"variable {name!r} has shape {ds.shape}, not ({sizes['case']},)")
    for name, spec in specs.items():
        if wanted is not None and name not in wanted:
            continue
        ds = f.get(name)
        if ds is None and name in _ADDED_LATER and int(version) < int(FORMAT_VERSION):
            continue  # read as NaN
        if not isinstance(ds, h5py.Dataset):
            raise bad(f"variable {name!r} is missing")
        if ds.dtype.kind != _KINDS[spec.kind]:
            raise bad(f"variable {name!r} has dtype {ds.dtype}, not {spec.kind}")
        expect[name] = (sizes["case"], *(sizes[d] for d in spec.dims))
    for name, shape in expect.items():
        ds = f.get(name)
        if not isinstance(ds, h5py.Dataset):
            raise bad(f"variable {name!r} is missing")
        if ds.shape != shape:
            raise bad(f"variable {name!r} has shape {ds.shape}, not {shape}")
    if wanted is not None:
        unknown = sorted(wanted - set(f))
        if unknown:
            raise ValueError(
                f"variables: {', '.join(map(repr, unknown))} not in {path} (it has "
                f"{', '.join(sorted(set(f) - _NOT_PER_CASE))})"
            )
    done = f["case_done"][()]
    if not np.isin(done, (0, 1)).all():
        raise bad("case_done holds values other than 0 and 1")


def _attr(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.generic):
        return value.item()
    return value


def load(
    path: str | os.PathLike, journal: bool = True, variables: Sequence[str] | None = None
) -> Results:
    """Read a results file into memory.

    Parameters
    ----------
    path : str or os.PathLike
        The main file written by :class:`ResultWriter`.
    journal : bool
        If True (default) and ``<path>.journal`` exists (a run still going, or killed),
        also take the finished cases that are only in the journal, so the result is
        what a resume would write; nothing on disk is changed. If False, read the main
        file alone (the last snapshot).
    variables : sequence of str, optional
        Read only these variables (and ``case``, ``case_done``), e.g. a few columns of a
        large sweep; the per-case accessors (:meth:`Results.case`, ...) need them all.

    Returns
    -------
    Results
        The arrays, attributes and per-case accessors.

    Raises
    ------
    FileNotFoundError
        When neither the file nor a journal with finished cases exists.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path = {path!r}: the name of a results file (str or os.PathLike)")
    path = Path(path)
    jp = path.with_name(path.name + ".journal")
    empty_journal = False  # read, and without a finished case
    if journal and jp.is_file():
        try:
            image = _recovered_image(path, jp)
            empty_journal = image is None
        except (OSError, KeyError, ValueError) as exc:
            warnings.warn(f"ignoring the journal {jp}: {exc}", stacklevel=2)
            image = None
        if image is not None:
            return Results(path, _image=image, variables=variables)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, f"{path} is a directory, not an sss results file")
    if not path.is_file():
        held = " (its journal holds no finished case)" if empty_journal else ""
        raise FileNotFoundError(errno.ENOENT, f"no sss results file {path}{held}")
    return Results(path, variables=variables)


def _recovered_image(path: Path, journal: Path) -> bytes | None:
    """The main file with the journal's extra cases, built in memory; None if none."""
    try:
        attrs = _check_sss_file(path) if path.exists() else None
    except ResultFileConflict:  # a damaged snapshot: its journal may have every case
        attrs = None
    if attrs is not None:
        config, n_cases, unit = attrs["config_toml"], attrs["n_cases"], attrs["length_unit"]
    else:
        scan = _scan_journal(journal)
        meta = scan.meta
        if meta is None and scan.records:
            raise ValueError(_damaged_header(len(scan.records)))
        if meta is None or "config_toml" not in meta:
            return None
        config, n_cases, unit = meta["config_toml"], meta["n_cases"], meta["length_unit"]
    view = ResultWriter(path, str(config), int(n_cases), length_unit=str(unit), _read_only=True)
    if not view._pending:
        return None
    buf = io.BytesIO(path.read_bytes() if view._main_ours else b"")
    new = not view._main_ours
    with h5py.File(buf, "w" if new else "r+") as f:
        view._fill(f, new)
    return buf.getvalue()
