"""Numba's on-disk cache of wm_bench, keyed on every numba source of the package.

Numba invalidates a cached function only when *its own* file changes, but our kernels inline
functions of other modules and other layers (the simulator step calls paths, control, spawn and
GAMMA; DESPOT's model inlines `sim.control.pure_pursuit`). After an edit to one of those, a cached
kernel would keep running the old code. Importing this module puts, in front of numba's own cache
locators, one subclass of each source-file locator that claims only wm_bench's files and whose
source stamp is numba's own plus a digest of every numba module of the package. Any change to any
of them therefore misses every wm_bench cache entry, numba recompiles and overwrites the index:
nothing is deleted, and stale machine code is never loaded.

Each numba module of the package imports this module before its first ``@njit`` (numba picks a
function's locator when it is decorated); `tests/test_jitcache.py` checks that they all do.
"""

from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path

from numba.core import caching

PACKAGE_DIR = Path(__file__).resolve().parent


def is_numba_source(text: str) -> bool:
    """A module whose functions numba compiles (and may inline into another module's kernel)."""
    return "@njit" in text or "numba.njit" in text


def sources_digest() -> str:
    """sha1 over the relative paths and bytes of every numba module of the package, all layers
    (read once per process: the sources a process compiles are those it started with)."""
    return _digest(PACKAGE_DIR)


@lru_cache(maxsize=4)
def _digest(folder: Path) -> str:
    h = hashlib.sha1()
    for p in sorted(folder.rglob("*.py")):
        text = p.read_bytes()
        if is_numba_source(text.decode("utf-8", "replace")):
            h.update(p.relative_to(folder).as_posix().encode())
            h.update(text)
    return h.hexdigest()


def _in_package(py_file: str) -> bool:
    try:
        Path(py_file).resolve().relative_to(PACKAGE_DIR)
    except (ValueError, OSError):
        return False
    return True


def _package_locator(base: type) -> type:
    """`base` restricted to wm_bench's files, its stamp extended with the package digest."""

    class PackageLocator(base):  # type: ignore[misc, valid-type]
        @classmethod
        def from_function(cls, py_func, py_file):  # noqa: ANN001, ANN206 (numba's signature)
            if not _in_package(py_file):
                return None  # not ours: numba's own locators decide
            return super().from_function(py_func, py_file)

        def get_source_stamp(self):  # noqa: ANN201
            return (super().get_source_stamp(), sources_digest())

    PackageLocator.__name__ = PackageLocator.__qualname__ = f"WMBench{base.__name__}"
    return PackageLocator


def install() -> None:
    """Put the package locators first (once per process)."""
    classes = caching.CacheImpl._locator_classes
    if any(getattr(c, "_wm_bench", False) for c in classes):
        return
    ours = []
    for base in classes:
        if issubclass(base, caching._SourceFileBackedLocatorMixin):
            loc = _package_locator(base)
            loc._wm_bench = True
            ours.append(loc)
    classes[:0] = ours


install()
