"""numba's cache is dropped when any source of the package changed (sss.jitcache)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sss import jitcache


@pytest.fixture
def isolated(tmp_path, monkeypatch):
    """No ``NUMBA_CACHE_DIR``, and numba's per-user cache under ``tmp_path``."""
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("LOCALAPPDATA", str(tmp_path / "appdata"))
    return tmp_path


def _package(tmp_path: Path) -> Path:
    pkg = tmp_path / "pkg"
    (pkg / "__pycache__").mkdir(parents=True)
    (pkg / "kernel.py").write_text("from .fresnel import f\n")
    (pkg / "fresnel.py").write_text("def f():\n    return 1.0\n")
    return pkg


def _cached(cache: Path) -> list[Path]:
    """Fake numba cache files of the kernel's walk in ``cache``."""
    cached = [cache / "kernel.walk-10.py311.nbi", cache / "kernel.walk-10.py311.1.nbc"]
    cache.mkdir(parents=True, exist_ok=True)
    for path in cached:
        path.write_bytes(b"compiled")
    return cached


def _subpath(source_dir: Path) -> str:
    """numba's own name for the cache subdirectory of the functions in ``source_dir``."""
    from numba.core import caching

    return caching._CacheLocator.get_suitable_cache_subpath(str(source_dir / "kernel.py"))


def test_a_change_to_another_module_drops_the_cache(isolated):
    """numba would check kernel.py only; an edit of fresnel.py alone must drop the
    kernel's cached code too, and only then (pyc files and other files stay)."""
    pkg = _package(isolated)
    pyc = pkg / "__pycache__" / "kernel.cpython-311.pyc"
    pyc.write_bytes(b"pyc")
    assert jitcache.refresh(pkg)  # first sight: no stamp, nothing to trust
    cached = _cached(pkg / "__pycache__")
    assert not jitcache.refresh(pkg)  # same sources: kept
    assert all(p.exists() for p in cached)
    (pkg / "fresnel.py").write_text("def f():\n    return 2.0\n")
    assert jitcache.refresh(pkg)
    assert not any(p.exists() for p in cached) and pyc.exists()
    assert (pkg / "__pycache__" / jitcache.STAMP).read_text() == jitcache.sources_digest(pkg)
    cached = _cached(pkg / "__pycache__")
    (pkg / "new.py").write_text("")  # a file added counts as a change
    assert jitcache.refresh(pkg) and not any(p.exists() for p in cached)


def test_a_read_only_cache_is_left_alone(isolated, monkeypatch):
    """Where the stamp cannot be written (a read-only installation) nothing fails."""
    pkg = _package(isolated)

    def refuse(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "write_text", refuse)
    assert not jitcache.refresh(pkg)


def test_a_garbled_stamp_counts_as_a_change(isolated):
    """A stamp that is not text (a torn write, say) drops the cache; it does not fail."""
    pkg = _package(isolated)
    (pkg / "__pycache__" / jitcache.STAMP).write_bytes(b"\xff\xfe\x00")
    cached = _cached(pkg / "__pycache__")
    assert jitcache.refresh(pkg) and not any(p.exists() for p in cached)


def _numba_cache_path(pkg: Path, monkeypatch, cache_dir: str) -> Path | None:
    """The directory numba's own locators pick for a function defined in ``pkg``."""
    from numba.core import caching, config

    monkeypatch.setattr(config, "CACHE_DIR", cache_dir)  # numba read its environment once
    namespace: dict = {}
    exec(compile("def f():\n    return 1.0\n", str(pkg / "fresnel.py"), "exec"), namespace)
    try:
        return Path(caching.FunctionCache(namespace["f"]).cache_path)
    except RuntimeError:  # "no locator available": numba cannot cache it anywhere
        return None


@pytest.mark.skipif(sys.platform == "win32", reason="numba asks the Windows shell")
@pytest.mark.parametrize(
    "case", ["default", "cache dir", "unusable cache dir", "read-only", "none"]
)
def test_the_cache_directory_is_the_one_numba_picks(isolated, monkeypatch, case):
    """jitcache derives the directory without importing numba; it must be the one
    numba's locators choose: ``NUMBA_CACHE_DIR`` (made if missing) when it can be
    written, else ``__pycache__`` beside the sources, else the per-user cache."""
    pkg = _package(isolated)
    blocker = isolated / "a-file"
    blocker.write_text("")  # nothing can be made under a file, not even by root
    cache_dir = ""
    if case == "cache dir":
        cache_dir = str(isolated / "numba-cache" / "not-made-yet")
    if case in ("unusable cache dir", "none"):
        cache_dir = str(blocker / "cache")
    if case in ("read-only", "none"):
        (pkg / "__pycache__").rmdir()
        (pkg / "__pycache__").write_text("")
    if case == "none":
        monkeypatch.setenv("XDG_CACHE_HOME", str(blocker / "xdg"))
        monkeypatch.setenv("HOME", str(blocker / "home"))
    if cache_dir:
        monkeypatch.setenv("NUMBA_CACHE_DIR", cache_dir)
    expected = {
        "default": pkg / "__pycache__",
        "cache dir": Path(cache_dir, _subpath(pkg)),
        "unusable cache dir": pkg / "__pycache__",
        "read-only": isolated / "xdg" / "numba" / _subpath(pkg),
        "none": None,
    }[case]
    if sys.platform == "darwin" and case == "read-only":
        expected = isolated / "home" / "Library" / "Caches" / "numba" / _subpath(pkg)
    assert jitcache.cache_dir(pkg) == expected
    assert _numba_cache_path(pkg, monkeypatch, cache_dir) == expected
    assert jitcache.refresh(pkg) == (expected is not None)  # never raises
    if expected is not None:
        assert (expected / jitcache.STAMP).read_text() == jitcache.sources_digest(pkg)


def test_two_checkouts_share_one_numba_cache_dir(isolated, monkeypatch):
    """Each checkout keeps its stamp in its own subdirectory of ``NUMBA_CACHE_DIR``:
    refreshing one neither drops nor re-stamps the other's cache, an edit drops only
    the edited checkout's files, and the ``__pycache__`` numba does not use is left."""
    shared = isolated / "shared"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(shared))
    a, b = _package(isolated / "a"), _package(isolated / "b")  # both named "pkg"
    assert jitcache.refresh(a) and jitcache.refresh(b)
    assert _subpath(a) != _subpath(b)
    in_a, in_b = _cached(shared / _subpath(a)), _cached(shared / _subpath(b))
    beside_a = _cached(a / "__pycache__")
    for _ in range(2):
        assert not jitcache.refresh(a) and not jitcache.refresh(b)
    (a / "fresnel.py").write_text("def f():\n    return 2.0\n")
    assert jitcache.refresh(a) and not jitcache.refresh(b)
    assert not any(p.exists() for p in in_a)
    assert all(p.exists() for p in in_b + beside_a)


def test_a_read_only_installation_refreshes_the_per_user_cache(isolated, monkeypatch):
    """numba caches in the per-user directory where ``__pycache__`` cannot be written
    (it may still hold a stamp that matches, written by whoever installed the package):
    an upgrade must drop the stale files there too."""
    pkg = _package(isolated)
    user_wide = isolated / "xdg" / "numba" / _subpath(pkg)
    if sys.platform == "darwin":
        user_wide = isolated / "home" / "Library" / "Caches" / "numba" / _subpath(pkg)
    real_access = os.access
    beside = str(pkg / "__pycache__")

    def read_only(path, mode, **kwargs):
        return os.fspath(path) != beside and real_access(path, mode, **kwargs)

    monkeypatch.setattr(os, "access", read_only)  # the user's view
    assert jitcache.refresh(pkg) and (user_wide / jitcache.STAMP).exists()
    cached = _cached(user_wide)
    monkeypatch.setattr(os, "access", real_access)  # the installer's view
    (pkg / "fresnel.py").write_text("def f():\n    return 2.0\n")  # the upgrade
    assert jitcache.refresh(pkg)  # the installer imports it: __pycache__ up to date
    assert all(p.exists() for p in cached)
    monkeypatch.setattr(os, "access", read_only)
    assert jitcache.refresh(pkg) and not any(p.exists() for p in cached)
    assert not jitcache.refresh(pkg)


@pytest.mark.skipif(sys.platform == "win32", reason="numba asks the Windows shell")
def test_import_refreshes_the_numba_cache_dir(tmp_path):
    """``import sss`` with ``NUMBA_CACHE_DIR`` set drops stale files of sss where numba
    keeps them (the directory numba itself reports), and only those: another package's
    files, another checkout's, and files that are not numba's stay."""
    import sss

    source_dir = Path(sss.__file__).parent
    shared = tmp_path / "numba-cache"
    ours = shared / _subpath(source_dir)
    ours.mkdir(parents=True)
    (ours / jitcache.STAMP).write_text("0" * 64)  # compiled from other sources
    stale = _cached(ours)
    notes = ours / "notes.txt"
    notes.write_text("not numba's")
    kept = []
    for other in ("otherpkg_" + "1" * 40, "sss_" + "2" * 40):  # another package, checkout
        (shared / other).mkdir()
        (shared / other / jitcache.STAMP).write_text("0" * 64)
        kept += [*_cached(shared / other), shared / other / jitcache.STAMP]
    env = {**os.environ, "NUMBA_CACHE_DIR": str(shared)}
    env["PYTHONPATH"] = os.pathsep.join(
        [str(source_dir.parent), *filter(None, [os.environ.get("PYTHONPATH")])]
    )
    script = (
        "import sss\n"
        "from numba.core.caching import FunctionCache\n"
        "from sss import jitcache\n"
        "print(FunctionCache(jitcache.sources_digest).cache_path)\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True
    )
    assert Path(run.stdout.strip()) == ours  # where numba looks for sss's functions
    assert not any(p.exists() for p in stale) and notes.exists()
    assert (ours / jitcache.STAMP).read_text() == jitcache.sources_digest(source_dir)
    assert all(p.exists() for p in kept)


def test_the_package_stamp_matches_its_sources():
    """Importing sss refreshed its own cache: the stamp is the digest of the sources."""
    import sss

    pkg = Path(sss.__file__).parent
    cache = jitcache.cache_dir(pkg)
    if cache is not None:  # None only where numba cannot cache anywhere
        assert (cache / jitcache.STAMP).read_text() == jitcache.sources_digest(pkg)
