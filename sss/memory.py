"""How much memory this process may use (for checks made before a run allocates it)."""

from __future__ import annotations

import os

__all__ = ["available_bytes"]

#: Control-group limits, cgroup v2 then v1 (the first that exists is read).
_CGROUP_LIMITS = ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes")


def available_bytes() -> int | None:
    """Bytes of memory this process may use: the machine's physical memory, or its
    control group's limit where that is lower.

    Returns
    -------
    int or None
        Bytes; None where neither can be read.
    """
    try:
        have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        have = None
    for limit_file in _CGROUP_LIMITS:
        try:  # os calls, not pathlib: this runs before every simulation (~6 us, not 30)
            fd = os.open(limit_file, os.O_RDONLY)
        except OSError:
            continue
        try:
            text = os.read(fd, 64).decode("ascii", "replace").strip()
        except OSError:
            continue
        finally:
            os.close(fd)
        if text.isdigit():
            have = int(text) if have is None else min(have, int(text))
        break
    return have
