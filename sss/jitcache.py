"""Keep numba's on-disk cache in step with the sources of the whole package.

numba checks a cached function against the file that defines it, and only that file:
the walk in :mod:`sss.kernel` holds compiled copies of functions of :mod:`sss.fresnel`,
:mod:`sss.phase` and :mod:`sss.rng`, so after an edit (or an update of a source checkout)
that changed only one of those, its cache would still hand out the old code. On import,
:func:`refresh` compares a digest of every source file of the package with the one stored
beside the cache (``__pycache__/sss-sources.sha256``) and, when they differ, removes the
package's cached functions (``*.nbi``, ``*.nbc``) so that they compile again from the
current sources. This reads the sources (about 2 ms), and imports nothing of numba.

It covers the cache numba keeps beside the sources (its default, wherever the package
directory is writable). A cache elsewhere (``NUMBA_CACHE_DIR``, or the per-user cache of
a read-only installation) is left alone: an installation replaces the whole package.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

#: Digest of the sources that the cached functions beside them were compiled from.
STAMP = "sss-sources.sha256"


def sources_digest(package: Path) -> str:
    """SHA-256 of the package's source files (names and contents, in name order)."""
    h = hashlib.sha256()
    for path in sorted(package.glob("*.py")):
        h.update(path.name.encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def refresh(package: Path) -> bool:
    """Remove the cached compiled functions of ``package`` if its sources changed since
    they were stored; True when it removed them (or found none to keep)."""
    cache = package / "__pycache__"
    stamp = cache / STAMP
    try:
        digest = sources_digest(package)
        if stamp.read_text() == digest:
            return False
    except FileNotFoundError:
        pass
    except OSError:  # unreadable: leave numba's own checks in charge
        return False
    try:
        for path in [*cache.glob("*.nbi"), *cache.glob("*.nbc")]:
            path.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        tmp = cache / f"{STAMP}.{os.getpid()}.tmp"
        tmp.write_text(digest)
        os.replace(tmp, stamp)
    except OSError:  # a read-only installation: numba caches elsewhere then
        return False
    return True
