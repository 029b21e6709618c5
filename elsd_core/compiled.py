"""Compiled (Numba) loops: one decorator, with Numba's on-disk cache where it can be
written.

Loops are compiled on first use and cached on disk (``cache=True``: in ``__pycache__``
beside their module, in Numba's user cache directory where that is read-only, or in
``NUMBA_CACHE_DIR``), so only the first process on a machine pays the compilation (about
30 s for the refinement on the development CPU). With no writable location at all they
are compiled in every process, with a warning, and :data:`CACHE_ON_DISK` is False.
"""

from __future__ import annotations

import warnings

from numba import njit

CACHE_ON_DISK = True
"""False when Numba found no writable cache location (a read-only install and home
directory): the loops are then compiled again in every process."""


def compiled(fn=None, **options):
    """``numba.njit(nogil=True, **options)`` with the on-disk cache where one can be written,
    else without it (Numba refuses ``cache=True`` at decoration when no location is writable)."""
    global CACHE_ON_DISK
    if fn is None:
        return lambda f: compiled(f, **options)
    try:
        return njit(cache=True, nogil=True, **options)(fn)
    except RuntimeError:
        if CACHE_ON_DISK:
            warnings.warn(
                "Numba has no writable cache directory: compiled loops are compiled "
                "in every process (about 30 s); set NUMBA_CACHE_DIR to a writable "
                "folder to keep them",
                RuntimeWarning,
                stacklevel=2,
            )
        CACHE_ON_DISK = False
        return njit(nogil=True, **options)(fn)


def on_disk(loops) -> bool | None:
    """Whether Numba's on-disk cache holds code of every one of ``loops`` (compiled
    functions) for their current source; ``None`` when it cannot be told (a Numba whose
    cache internals differ from 0.68's)."""
    if not CACHE_ON_DISK:
        return False
    try:
        return all(len(k._cache._cache_file._load_index()) > 0 for k in loops)
    except Exception:
        return None
