"""Timing helper shared by the benchmark scripts."""

from __future__ import annotations

import statistics
import time


def median_ms(fn, n: int, warmup: int = 2) -> float:
    """Median wall time of ``fn()`` in milliseconds over ``n`` calls, after ``warmup``."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1000)
    return statistics.median(times)
