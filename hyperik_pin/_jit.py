"""``njit`` for the compiled kernels, with a disk cache that goes stale with any of their files.

numba keys a function's on-disk cache on the function's own source file, and a cached
function carries the machine code of every compiled function it calls. So when
``_kernels.py`` changed, ``_cascade.py``'s cached functions (``hqp``'s compiled cascade)
kept calling the old kernels: the same source gave other results than a fresh compile
(numba's own fix, "extend cache invalidation to include changes in other files", has
not been merged: numba/numba#8396, #9563). Here the freshness of a kernel file's cache
is that of every kernel file (:data:`KERNEL_FILES`): a change to one recompiles them all
on first use. numba's own locators still choose where the cache lives
(``NUMBA_CACHE_DIR``, ``__pycache__``, the user-wide directory). Functions of other
files, other packages' included, are cached as numba does it.

The locator list is a class attribute of numba's cache implementation (``CacheImpl``;
``_CacheImpl`` in older numba); if neither is there, the kernels are cached as numba
does it, and a debug message says so. The kernel modules import ``njit`` from here, so
the locator is in place before their first decorator.
"""

from __future__ import annotations

import logging
import os
from typing import Any

from numba import njit
from numba.core import caching

__all__ = ["KERNEL_FILES", "njit"]

logger = logging.getLogger(__name__)

_HERE = os.path.dirname(os.path.abspath(__file__))
#: The files of the compiled kernels, which call each other's functions.
KERNEL_FILES: tuple[str, ...] = tuple(os.path.join(_HERE, name)
                                      for name in ("_kernels.py", "_cascade.py"))


class _KernelFilesLocator(caching._CacheLocator):
    """The locator numba would choose for a kernel file's function (``inner``), with the
    source stamp of every kernel file instead of its own file's."""

    _numba_locators: tuple[Any, ...] = ()

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    def ensure_cache_path(self) -> None:
        self._inner.ensure_cache_path()

    def get_cache_path(self) -> str:
        return str(self._inner.get_cache_path())

    def get_disambiguator(self) -> str:
        return str(self._inner.get_disambiguator())

    def get_source_stamp(self) -> Any:
        stamps = [(st.st_mtime, st.st_size) for st in map(os.stat, KERNEL_FILES)]
        return self._inner.get_source_stamp(), tuple(stamps)

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> _KernelFilesLocator | None:
        if os.path.abspath(py_file) not in KERNEL_FILES:
            return None
        for locator_class in cls._numba_locators:
            inner = locator_class.from_function(py_func, py_file)
            if inner is not None:
                return cls(inner)
        return None


def _install() -> None:
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    locators = getattr(impl, "_locator_classes", None)
    if not isinstance(locators, list):
        logger.debug("numba's cache locators not found: the kernels' cache follows their "
                     "own files only")
        return
    if _KernelFilesLocator not in locators:
        _KernelFilesLocator._numba_locators = tuple(locators)
        locators.insert(0, _KernelFilesLocator)


_install()
