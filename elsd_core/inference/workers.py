"""The second thread that compiled loops (which release the GIL) share with the calling
thread: the refinement (:mod:`elsd_core.inference.refine`) and the input resize
(:mod:`elsd_core.inference.area_resize`) split their work over it."""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

_pool: tuple[int, ThreadPoolExecutor] | None = None  # (the process it belongs to, the pool)
_pool_lock = threading.Lock()


def refine_threads() -> int:
    """Threads the refinement splits its segments over: the cores this process may use,
    at most 2 (on the 2-core development CPU two took the refinement inside ``Detector``
    from 26.2 to 20.3 ms per photo, docs/model-card.md; more were never measured)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(2, cores))


def worker_pool() -> ThreadPoolExecutor | None:
    """The one extra thread that compiled loops (which release the GIL) share with the
    calling thread, or None when :func:`refine_threads` is 1. Made on first use, again in a
    forked child (which has no pool threads)."""
    global _pool
    if refine_threads() < 2:
        return None
    with _pool_lock:
        if _pool is None or _pool[0] != os.getpid():
            _pool = (os.getpid(), ThreadPoolExecutor(1, thread_name_prefix="elsd-refine"))
        return _pool[1]
