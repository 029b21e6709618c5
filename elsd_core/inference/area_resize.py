"""Pixel-area downscaling of a photo and the network's input normalisation in one compiled
pass (the CPU path of ``Detector._prepare``), with OpenCV's values.

``cv2.resize(..., interpolation=cv2.INTER_AREA)`` with a non-integer ratio (640x480 to
512x384 or 448x320) takes its general path, single-threaded and about 4-5 ms per photo on
the 2-core development CPU, and the normalisation after it another 0.5. This module
computes the same 8-bit values the same way, split over two threads, and writes them
normalised (``(v - shift) * scale``) as float32:

- the weights are OpenCV's (``computeResizeAreaTab``: each input pixel weighs the share
  of the output cell it covers; partial taps under 1e-3 left out), :func:`area_taps`;
- each input row's horizontal sums first, in OpenCV's order (kept for the next output
  row, which usually starts on the same input row), then the output row as the
  weighted sum of those rows, then ``rint`` (OpenCV's ``saturate_cast``). In float32
  without fused multiply-adds, so the values are OpenCV's bit for bit (tested on
  YorkUrban photos and random images, tests/inference/test_area_resize.py).

Integer ratios on both axes (1280x960 to 640x480) go to OpenCV, whose integer path is
fast and rounds differently.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from elsd_core.compiled import compiled as _compiled


@functools.lru_cache(maxsize=64)
def area_taps(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's pixel-area weights of one axis downscaled from ``n_in`` to ``n_out``
    (``n_out <= n_in``): output j covers input ``[j r, (j + 1) r)``, r = n_in / n_out
    (the last cell cut at the border), and each input pixel weighs the share of that
    cell it covers; partial pixels covered less than 1e-3 are left out, as OpenCV does.
    Output j reads the K = min(ceil(r) + 1, n_in) pixels from ``first[j]`` on, all inside
    the axis (the last outputs' taps start early, with leading zero weights). Returns
    first (n_out,) int32, weight (n_out, K) float32."""
    if not 0 < n_out <= n_in:
        raise ValueError(f"area_taps: expected 0 < n_out <= n_in, got {n_out} and {n_in}")
    ratio = n_in / n_out
    k = min(int(math.ceil(ratio)) + 1, n_in)
    first = np.zeros(n_out, np.int32)
    weight = np.zeros((n_out, k), np.float32)
    for j in range(n_out):
        lo = j * ratio
        hi = lo + ratio
        cell = min(ratio, n_in - lo)
        full_hi = min(math.floor(hi), n_in - 1)
        full_lo = min(math.ceil(lo), full_hi)
        taps = [(full_lo - 1, (full_lo - lo) / cell)] if full_lo - lo > 1e-3 else []
        taps += [(i, 1.0 / cell) for i in range(full_lo, full_hi)]
        if hi - full_hi > 1e-3:
            taps.append((full_hi, min(hi - full_hi, 1.0, cell) / cell))
        first[j] = min(taps[0][0], n_in - k)
        for i, w in taps:
            weight[j, i - first[j]] = w
    for arr in (first, weight):
        arr.setflags(write=False)  # cached: shared by every caller
    return first, weight


@_compiled(inline="always")
def _row_sums(src, row, col_first, col_weight, out):
    """Horizontal pixel-area sums of one input row (3 channels interleaved) into ``out``
    (3 x output width), in OpenCV's order; ``row``: scratch float32 of the row's length."""
    for i in range(src.shape[0]):  # uint8 -> float32, vectorised
        row[i] = np.float32(src[i])
    taps = col_weight.shape[1]
    for j in range(col_first.shape[0]):
        b = 3 * col_first[j]
        if taps == 3:  # ratios up to 2, the usual case: unrolled
            w0, w1, w2 = col_weight[j, 0], col_weight[j, 1], col_weight[j, 2]
            for c in range(3):
                out[3 * j + c] = row[b + c] * w0 + row[b + 3 + c] * w1 + row[b + 6 + c] * w2
        else:
            for c in range(3):
                acc = np.float32(0.0)
                for u in range(taps):
                    acc += row[b + 3 * u + c] * col_weight[j, u]
                out[3 * j + c] = acc


@_compiled
def _area_rows(flat, row_first, row_weight, col_first, col_weight, shift, scale, out, r0, r1):
    """Output rows r0..r1-1 of :func:`resize_area_normalized` into ``out`` (h, w, 3):
    each the weighted sum of its input rows' horizontal sums (:func:`_row_sums`, the last
    one kept for the next output row), rounded, normalised. ``flat``: (H, 3 W) uint8.
    The input row is converted to float32 in one vectorised loop first, and the
    normalisation runs over the row with per-value shift and scale instead of a loop over
    the 3 channels: the same values, 28 % less time on one thread (docs/model-card.md)."""
    n = 3 * col_first.shape[0]
    acc = np.empty(n, np.float32)
    sums = np.empty((2, n), np.float32)
    row = np.empty(flat.shape[1], np.float32)
    shift_n = np.empty(n, np.float32)
    scale_n = np.empty(n, np.float32)
    for i in range(n):
        shift_n[i] = shift[i % 3]
        scale_n[i] = scale[i % 3]
    flat_out = out.reshape(out.shape[0], n)
    held, cur = -1, 0  # the input row whose sums sums[cur] holds
    for r in range(r0, r1):
        started = False
        for t in range(row_weight.shape[1]):
            beta = row_weight[r, t]
            if beta == 0:
                continue
            y = row_first[r] + t
            if y != held:
                cur = 1 - cur
                _row_sums(flat[y], row, col_first, col_weight, sums[cur])
                held = y
            if started:
                for i in range(n):
                    acc[i] += beta * sums[cur, i]
            else:
                for i in range(n):
                    acc[i] = beta * sums[cur, i]
                started = True
        for i in range(n):
            flat_out[r, i] = (np.rint(acc[i]) - shift_n[i]) * scale_n[i]


def resize_area_normalized(
    image: np.ndarray, size: tuple[int, int], shift: np.ndarray, scale: np.ndarray, out: np.ndarray | None = None
) -> np.ndarray:
    """``(cv2.resize(image, size, interpolation=cv2.INTER_AREA) - shift) * scale`` per
    channel, for a downscaling (``size`` no larger than the image on either side).

    Args:
        image: (H, W, 3) uint8.
        size: (w, h) of the output, ``w <= W`` and ``h <= H``.
        shift, scale: (3,) float32 per channel.
        out: a C-contiguous (h, w, 3) float32 array to write into (a new one if not given).
    Returns:
        (h, w, 3) float32.
    """
    from elsd_core.inference.workers import worker_pool

    w, h = size
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
    if not (0 < w <= image.shape[1] and 0 < h <= image.shape[0]):
        raise ValueError(
            f"resize_area_normalized downscales: expected 0 < {w} <= "
            f"{image.shape[1]} and 0 < {h} <= {image.shape[0]} (n_out <= n_in)"
        )
    if out is None:
        out = np.empty((h, w, 3), np.float32)
    elif out.shape != (h, w, 3) or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous ({h}, {w}, 3) float32 array, got {out.shape} {out.dtype}")
    if image.shape[1] % w == 0 and image.shape[0] % h == 0:  # OpenCV's fast integer path
        import cv2

        small = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
        np.multiply(np.subtract(small, shift, dtype=np.float32), scale, out=out)
        return out
    col_first, col_weight = area_taps(image.shape[1], w)
    row_first, row_weight = area_taps(image.shape[0], h)
    flat = np.ascontiguousarray(image).reshape(image.shape[0], -1)
    args = (
        flat,
        row_first,
        row_weight,
        col_first,
        col_weight,
        np.asarray(shift, np.float32),
        np.asarray(scale, np.float32),
        out,
    )
    pool = worker_pool() if h >= 64 else None
    if pool is None:
        _area_rows(*args, 0, h)
    else:  # the caller takes the first half
        job = pool.submit(_area_rows, *args, h // 2, h)
        _area_rows(*args, 0, h // 2)
        job.result()
    return out
