"""numba's cache is dropped when any source of the package changed (sss.jitcache)."""

from __future__ import annotations

from pathlib import Path

from sss import jitcache


def _package(tmp_path: Path) -> Path:
    pkg = tmp_path / "pkg"
    (pkg / "__pycache__").mkdir(parents=True)
    (pkg / "kernel.py").write_text("from .fresnel import f\n")
    (pkg / "fresnel.py").write_text("def f():\n    return 1.0\n")
    return pkg


def _cached(pkg: Path) -> list[Path]:
    cached = [pkg / "__pycache__" / "kernel.walk-10.py311.nbi",
              pkg / "__pycache__" / "kernel.walk-10.py311.1.nbc"]  # fmt: skip
    for path in cached:
        path.write_bytes(b"compiled")
    return cached


def test_a_change_to_another_module_drops_the_cache(tmp_path):
    """numba would check kernel.py only; an edit of fresnel.py alone must drop the
    kernel's cached code too, and only then (pyc files and other files stay)."""
    pkg = _package(tmp_path)
    pyc = pkg / "__pycache__" / "kernel.cpython-311.pyc"
    pyc.write_bytes(b"pyc")
    assert jitcache.refresh(pkg)  # first sight: no stamp, nothing to trust
    cached = _cached(pkg)
    assert not jitcache.refresh(pkg)  # same sources: kept
    assert all(p.exists() for p in cached)
    (pkg / "fresnel.py").write_text("def f():\n    return 2.0\n")
    assert jitcache.refresh(pkg)
    assert not any(p.exists() for p in cached) and pyc.exists()
    assert (pkg / "__pycache__" / jitcache.STAMP).read_text() == jitcache.sources_digest(pkg)
    cached = _cached(pkg)
    (pkg / "new.py").write_text("")  # a file added counts as a change
    assert jitcache.refresh(pkg) and not any(p.exists() for p in cached)


def test_a_read_only_cache_is_left_alone(tmp_path, monkeypatch):
    """Where the stamp cannot be written (a read-only installation) nothing fails."""
    pkg = _package(tmp_path)

    def refuse(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "write_text", refuse)
    assert not jitcache.refresh(pkg)


def test_the_package_stamp_matches_its_sources():
    """Importing sss refreshed its own cache: the stamp is the digest of the sources."""
    import sss

    pkg = Path(sss.__file__).parent
    stamp = pkg / "__pycache__" / jitcache.STAMP
    if stamp.exists():  # absent only where the package directory is read-only
        assert stamp.read_text() == jitcache.sources_digest(pkg)
