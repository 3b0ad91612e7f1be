"""Keep numba's on-disk cache in step with the sources of the whole package.

numba checks a cached function against the file that defines it, and only that file:
the walk in :mod:`sss.kernel` holds compiled copies of functions of :mod:`sss.fresnel`,
:mod:`sss.phase` and :mod:`sss.rng`, so after an edit (or an update of a source checkout,
or an upgrade of an installation) that changed only one of those, its cache would still
hand out the old code. On import, :func:`refresh` compares a digest of every source file
of the package with the one stored in the directory numba caches the package's functions
in (file ``sss-sources.sha256``) and, when they differ, removes the package's cached
functions there (``*.nbi``, ``*.nbc``) so that they compile again from the current
sources.

The directory is the one numba's own locators pick, in their order (:func:`locations`):

1. ``$NUMBA_CACHE_DIR/<name>_<hash>``, when ``NUMBA_CACHE_DIR`` is set: ``<name>`` is the
   name of the package directory (``sss``), ``<hash>`` the SHA-1 of its absolute path
   (unresolved, as numba takes it);
2. ``__pycache__`` beside the sources (numba's default);
3. ``<user cache>/<name>_<hash>``, numba's per-user cache, which it falls back to for a
   read-only installation: ``<user cache>`` is ``$XDG_CACHE_HOME/numba`` (or
   ``~/.cache/numba``) on Linux, ``~/Library/Caches/numba`` on macOS and
   ``%LOCALAPPDATA%\\numba\\Cache`` on Windows;

each taken only when it can be made and written (numba tests the same). The directories of
the first and third kind hold one source directory's functions each, so the stamp there
belongs to this checkout alone: two checkouts sharing one ``NUMBA_CACHE_DIR`` keep two
stamps, and clearing one leaves the other's files (and those of any other package) alone.

The layout is derived here rather than asked of ``numba.core.caching``, whose import
(all of numba, some 300 ms) ``import sss`` avoids; the tests hold it to numba's locators.
This reads the sources and tests a directory or two (about 2 ms in all). A cache
directory named only in a ``.numba_config.yaml`` file, and a list of locators set with
``NUMBA_CACHE_LOCATOR_CLASSES``, are not followed; nor is ``NUMBA_CACHE_DIR`` changed
after ``import sss``.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

#: Digest of the sources that the cached functions beside it were compiled from.
STAMP = "sss-sources.sha256"


def sources_digest(package: Path) -> str:
    """Digest the package's source files.

    Parameters
    ----------
    package : Path
        The package directory.

    Returns
    -------
    str
        SHA-256 (hex) of the names and contents of its ``*.py`` files, in name order.
    """
    h = hashlib.sha256()
    for path in sorted(package.glob("*.py")):
        h.update(path.name.encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def _user_cache_dir() -> str | None:
    """Name numba's per-user cache directory.

    Returns
    -------
    str or None
        What numba's ``AppDirs(appname="numba", appauthor=False).user_cache_dir`` gives,
        or None on Windows without ``LOCALAPPDATA``.
    """
    if sys.platform == "win32":
        base = os.environ.get("LOCALAPPDATA")  # what numba asks the shell for
        return os.path.join(os.path.normpath(base), "numba", "Cache") if base else None
    if sys.platform == "darwin":
        return os.path.join(os.path.expanduser("~/Library/Caches"), "numba")
    return os.path.join(os.getenv("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "numba")


def locations(package: Path) -> list[Path]:
    """List the directories numba may cache the package's functions in.

    Parameters
    ----------
    package : Path
        The package directory (the directory of the source files).

    Returns
    -------
    list of Path
        In the order numba's locators try them: the subdirectory of ``NUMBA_CACHE_DIR``
        for this source directory (when that variable is set and not empty), the
        ``__pycache__`` beside the sources, and the subdirectory of numba's per-user
        cache. numba takes the first it can make and write (:func:`usable`).
    """
    found = []
    source_dir = os.path.abspath(package)
    try:  # numba's _CacheLocator.get_suitable_cache_subpath
        subpath = "_".join(
            [os.path.basename(source_dir), hashlib.sha1(source_dir.encode()).hexdigest()]
        )
    except ValueError:  # a path not in UTF-8 (numba cannot use these either)
        subpath = None
    user_dir = os.environ.get("NUMBA_CACHE_DIR", "")
    if user_dir and subpath:
        found.append(Path(user_dir, subpath))
    found.append(Path(package, "__pycache__"))
    user_wide = _user_cache_dir()
    if user_wide and subpath:
        found.append(Path(user_wide, subpath))
    return found


def usable(cache: Path) -> bool:
    """Make a cache directory, as numba does, and tell whether it can be written.

    Parameters
    ----------
    cache : Path
        One of :func:`locations`.

    Returns
    -------
    bool
        True when the directory exists (made here if need be, parents too) and this
        process may make files in it. numba writes a temporary file to know; a test of
        the permissions (``os.access``) answers the same without the cost of
        :mod:`tempfile`'s import.
    """
    try:
        os.makedirs(cache, exist_ok=True)
    except (OSError, ValueError):
        return False
    return os.access(cache, os.W_OK | os.X_OK)


def cache_dir(package: Path) -> Path | None:
    """Find the directory numba will cache the package's functions in.

    Parameters
    ----------
    package : Path
        The package directory.

    Returns
    -------
    Path or None
        The first of :func:`locations` that is :func:`usable` (made if it was missing),
        or None where none is (numba then cannot cache them either).
    """
    return next((cache for cache in locations(package) if usable(cache)), None)


def refresh(package: Path) -> bool:
    """Remove the package's cached compiled functions if its sources changed.

    Looks in the directory numba will use (:func:`cache_dir`) only: each of the others
    keeps its own stamp and is refreshed when numba next uses it. Never raises for a
    missing, unreadable or unwritable directory; it then leaves numba's own checks in
    charge.

    Parameters
    ----------
    package : Path
        The package directory.

    Returns
    -------
    bool
        True when it removed them (or found none to keep: no stamp, or a stamp of
        other sources) and stored the digest of the current sources; False when the
        stamp matched, or nothing could be read or written.
    """
    try:
        digest = sources_digest(package)
    except OSError:  # unreadable sources: nothing to compare
        return False
    cache = cache_dir(package)
    if cache is None:
        return False
    stamp = cache / STAMP
    try:
        if stamp.read_bytes() == digest.encode():
            return False
    except FileNotFoundError:
        pass
    except OSError:  # unreadable: leave numba's own checks in charge
        return False
    try:
        for path in [*cache.glob("*.nbi"), *cache.glob("*.nbc")]:
            path.unlink(missing_ok=True)
        tmp = cache / f"{STAMP}.{os.getpid()}.tmp"
        tmp.write_text(digest)
        os.replace(tmp, stamp)
    except OSError:  # written by another user, say: numba's own checks stay in charge
        return False
    return True
