"""Numba's on-disk cache of the dpm kernels, dropped whenever any dpm source changes.

Numba keys each cached function on its own source file alone, so a kernel that inlines another
module's functions (the MPPIC update pass inlines dpm/kernels.py) kept running the old inlined
code after only that other file was edited (it broke a bit-identical resume here once). A digest
of every dpm source is kept beside the cache; when it differs, the cached kernels are removed
before any is loaded, and each is compiled afresh on first use. With ``NUMBA_CACHE_DIR`` set the
cache lives elsewhere and is left alone."""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

_STAMP = "numba-sources.sha256"


def sources_digest(package: Path) -> str:
    """SHA-256 over the relative path and contents of every ``*.py`` under ``package``."""
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def drop_stale_kernels(package: Path) -> bool:
    """Remove the cached kernels (``__pycache__/*.nbi``, ``*.nbc``) under ``package`` unless they
    were cached from its present sources; returns whether they were removed. A package that
    cannot be written to (an installed copy, whose sources do not change) is left as it is."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return False
    stamp = package / "__pycache__" / _STAMP
    digest = sources_digest(package)
    try:
        if stamp.is_file() and stamp.read_text() == digest:
            return False
        for cached in package.rglob("__pycache__/*.nb[ic]"):
            cached.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        partial = stamp.with_name(f"{_STAMP}.{os.getpid()}")
        partial.write_text(digest)
        os.replace(partial, stamp)
    except OSError:
        return False
    return True


#: the dpm modules holding Numba kernels that every scene runs; a collision model adds its own
KERNEL_MODULES = ("kernels", "walls", "coupling")


def needs_compile(model: str) -> bool:
    """Whether a scene with collision model ``model`` finds some of its kernel modules with no
    kernel in Numba's cache, i.e. compiles on its first step. Always false with
    ``NUMBA_CACHE_DIR`` set (the cache is elsewhere and not looked at)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return False
    package = Path(__file__).resolve().parent
    for module in KERNEL_MODULES + (() if model == "none" else (f"collisions/{model}",)):
        source = package / f"{module}.py"
        if not any((source.parent / "__pycache__").glob(f"{source.stem}.*.nbi")):
            return True
    return False
