"""Compiled (Numba) inner loops of the gradient refinement, one segment at a time (and the
clipping of segments to the image, :func:`clip_box`, which ``Detector`` also uses).

The refinement (:mod:`elsd_core.inference.refine`, whose module docstring describes the
algorithm) samples a few hundred gradient values per segment and pass. Vectorised over
segments in NumPy with ``cv2.remap``, the bundled model's 4 passes took 34.9 ms per York
photo inside ``Detector`` on the development CPU; these loops gave the same lines in 26.2
ms on one thread and 20.3 ms split over two (docs/model-card.md): they make no large
temporaries and stop each endpoint's walk at its first gap instead of sampling the whole
search range. Further savings with the same lines: the bilinear
sample (:func:`_gradient_at`: a conditional and a ``min`` as clamps, two-step
interpolation, instead of ``min(max(...))`` and four corner weights) took the position
search from 11.8 to 8.8 us per segment on one thread, inlining the sample into the loops
(``inline="always"``) the endpoint search from 7.7 to 6.0 us, and medians sorted in a
scratch array instead of a new one a little more (10 York photos x 7-9, interleaved;
docs/model-card.md). The inlining makes the first compilation longer (about 30 s).
The four neighbours' values are read one by one at unsigned indices (no
negative-index code per read): the passes 3.5-4.6 % faster on one thread, the same
values; and steps 4 and 5 take their shares from one sampling (:func:`support_shares`).

The gradient is given as :func:`padded_gradients` makes it: (H + 3, W + 3, 2) int16 (or
float32), the gradient of pixel (x, y) at ``[y + 1, x + 1]``, zero in the border, so that
one bilinear sample reads both components from four neighbouring cells without bounds
tests (int16 holds a 3x3 Sobel gradient of 8-bit images exactly, in half the memory of
float32; with samples scattered over the image that was faster in the one comparison
made, 6.2 against 7.2 ms per pass of a York photo). Points outside the image sample 0.

Compiled on first use and cached on disk (:mod:`elsd_core.compiled`), so only the first
refinement on a machine pays the compilation (about 30 s on the development CPU;
:func:`compiled_on_disk` tells whether it is due).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from elsd_core.compiled import compiled as _compiled
from elsd_core.compiled import on_disk


def padded_gradients(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """(H, W) d/dx and d/dy -> the kernels' layout (module docstring), (H + 3, W + 3, 2)
    of their dtype (int16 or float32)."""
    return cv2.copyMakeBorder(cv2.merge([gx, gy]), 1, 2, 1, 2, cv2.BORDER_CONSTANT, value=0)


@_compiled(inline="always")
def _gradient_at(g, x, y):
    """Bilinear sample (gx, gy) of a padded gradient at image point (x, y); (0, 0) for NaN."""
    w, h = g.shape[1] - 3.0, g.shape[0] - 3.0
    # Clamped into the zero border, which samples 0; a NaN fails the first test and lands there too.
    x = x + 1.0 if x >= -1.0 else 0.0
    y = y + 1.0 if y >= -1.0 else 0.0
    x = min(x, w + 1.0)
    y = min(y, h + 1.0)
    i, j = int(x), int(y)
    fx, fy = x - i, y - j
    # Unsigned indices (x, y >= 0 here), each value read on its own: no negative-index
    # wraparound code and no array views on the reads (3-5 % of the passes, same values).
    one, z = np.uint64(1), np.uint64(0)
    iu, ju = np.uint64(i), np.uint64(j)
    i1, j1 = iu + one, ju + one
    a0, a1, b0, b1 = g[ju, iu, z], g[ju, iu, one], g[ju, i1, z], g[ju, i1, one]
    c0, c1, d0, d1 = g[j1, iu, z], g[j1, iu, one], g[j1, i1, z], g[j1, i1, one]
    tx = a0 + fx * (b0 - a0)
    ty = a1 + fx * (b1 - a1)
    bx = c0 + fx * (d0 - c0)
    by = c1 + fx * (d1 - c1)
    return tx + fy * (bx - tx), ty + fy * (by - ty)


@_compiled(inline="always")
def _response(g, x, y, nx, ny, max_tan):
    """``|grad I . n|`` at (x, y); 0 when ``max_tan`` > 0 and the gradient's component
    along the segment exceeds ``max_tan`` x the normal one."""
    gx, gy = _gradient_at(g, x, y)
    r = abs(gx * nx + gy * ny)
    if max_tan > 0 and abs(gx * ny - gy * nx) > max_tan * r:
        return 0.0
    return r


@_compiled(inline="always")
def _band_response(g, x, y, nx, ny, max_tan, band):
    """The strongest :func:`_response` at (x, y) and ``band`` px to either side across."""
    r = _response(g, x, y, nx, ny, max_tan)
    if band > 0:
        r = max(r, _response(g, x - band * nx, y - band * ny, nx, ny, max_tan))
        r = max(r, _response(g, x + band * nx, y + band * ny, nx, ny, max_tan))
    return r


@_compiled
def normal_responses(g, x, y, nx, ny, max_tan):
    """:func:`_response` at points ``x``, ``y`` (M,) float32 with unit normals ``nx``,
    ``ny`` (M,) float32. Returns (M,) float32."""
    out = np.empty(len(x), np.float32)
    for k in range(len(x)):
        out[k] = _response(g, x[k], y[k], nx[k], ny[k], max_tan)
    return out


@_compiled
def _median(v, scratch):
    """Median of a short 1-D array (the mean of the two middle values when even), sorted in
    ``scratch`` (a float64 array of the same length): no allocation per call. An insertion
    sort: on the dozen values of a segment about 10 times faster than ``np.sort``, which
    took 1.1 us a call (a third of the position search); with a NaN, ``np.sort``'s order
    (NaNs last)."""
    m = len(scratch)
    for a in range(m):
        x = v[a]
        if x != x:
            scratch[:] = v
            scratch.sort()
            break
        b = a
        while b > 0 and scratch[b - 1] > x:
            scratch[b] = scratch[b - 1]
            b -= 1
        scratch[b] = x
    return 0.5 * (scratch[(m - 1) // 2] + scratch[m // 2])


@_compiled
def _frame(lines, i):
    """Endpoints, length, unit direction and unit normal of segment ``i``."""
    x0, y0, x1, y1 = lines[i, 0, 0], lines[i, 0, 1], lines[i, 1, 0], lines[i, 1, 1]
    length = math.hypot(x1 - x0, y1 - y0)
    inv = 1.0 / max(length, 1e-9)
    dx, dy = (x1 - x0) * inv, (y1 - y0) * inv
    return x0, y0, x1, y1, length, dx, dy, -dy, dx


@_compiled
def refine_position(lines, g, samples, offsets, max_turn_cos):
    """Step 1 of :mod:`elsd_core.inference.refine` for each segment.

    Args:
        lines: (N, 2, 2) float32; g: padded gradient (:func:`padded_gradients`);
            samples: points along each segment; offsets: (K,) float32 offsets across it
            (px, ascending, evenly spaced); max_turn_cos: cosine of the largest accepted
            turn.
    Returns:
        (N, 2, 2) float32.
    """
    out = lines.copy()
    k_n = len(offsets)
    step = offsets[1] - offsets[0] if k_n > 1 else 1.0
    resp = np.empty(k_n)
    shift, weight, scratch = np.empty(samples), np.empty(samples), np.empty(samples)
    px, py = np.empty(samples), np.empty(samples)
    min_good = max(3, samples // 3)
    for i in range(len(lines)):
        x0, y0, x1, y1, _, dx, dy, nx, ny = _frame(lines, i)
        for m in range(samples):
            t = 0.1 + 0.8 * m / (samples - 1) if samples > 1 else 0.1
            px[m], py[m] = x0 + t * (x1 - x0), y0 + t * (y1 - y0)
            for k in range(k_n):
                resp[k] = _response(g, px[m] + offsets[k] * nx, py[m] + offsets[k] * ny, nx, ny, 0.0)
            k = np.argmax(resp)
            weight[m] = resp[k]
            sub = 0.0
            if 1 <= k <= k_n - 2:  # sub-pixel peak: a parabola through k and its neighbours
                a, b, c = resp[k - 1], resp[k], resp[k + 1]
                curv = a - 2 * b + c
                if curv < -1e-6:
                    sub = min(0.5, max(-0.5, 0.5 * (a - c) / curv))
            shift[m] = offsets[k] + sub * step
        med_shift, med_weight = _median(shift, scratch), _median(weight, scratch)
        n_good, wsum, cx, cy = 0, 0.0, 0.0, 0.0
        for m in range(samples):  # the points that agree with the median offset
            if abs(shift[m] - med_shift) <= 1.0 and weight[m] > 0.3 * med_weight:
                n_good += 1
                wsum += weight[m]
                cx += weight[m] * (px[m] + shift[m] * nx)
                cy += weight[m] * (py[m] + shift[m] * ny)
            else:
                weight[m] = 0.0
        if n_good < min_good or wsum <= 0:
            continue
        cx, cy = cx / wsum, cy / wsum
        sxy = sxx = syy = 0.0
        for m in range(samples):  # weighted total least squares through them
            w = weight[m] / wsum
            rx, ry = px[m] + shift[m] * nx - cx, py[m] + shift[m] * ny - cy
            sxy += w * rx * ry
            sxx += w * rx * rx
            syy += w * ry * ry
        theta = 0.5 * math.atan2(2 * sxy, sxx - syy)
        ex, ey = math.cos(theta), math.sin(theta)  # principal axis of the weighted points
        if ex * dx + ey * dy < 0:
            ex, ey = -ex, -ey
        if ex * dx + ey * dy < max_turn_cos:
            continue
        t0 = (x0 - cx) * ex + (y0 - cy) * ey
        t1 = (x1 - cx) * ex + (y1 - cy) * ey
        out[i, 0, 0], out[i, 0, 1] = cx + t0 * ex, cy + t0 * ey
        out[i, 1, 0], out[i, 1, 1] = cx + t1 * ex, cy + t1 * ey
    return out


@_compiled
def walk_endpoint(g, ex, ey, ux, uy, nx, ny, reach, end_samples, threshold, gap, max_tan, band):
    """The signed distance (px, outwards positive) from an endpoint (ex, ey) to its new
    place, or 0 when no sample is supported.

    The samples lie at ``-reach .. +reach`` along the outward unit direction (ux, uy), in
    ``end_samples`` even steps; a sample is supported when its :func:`_band_response` (unit
    normal (nx, ny)) reaches ``threshold``. Walking outwards from the innermost supported
    sample, the result is the last supported one before ``gap`` unsupported ones in a
    row (the walk stops there)."""
    last, misses = -1, 0
    for j in range(end_samples):
        s = (-1.0 + 2.0 * j / (end_samples - 1) if end_samples > 1 else -1.0) * reach
        if _band_response(g, ex + s * ux, ey + s * uy, nx, ny, max_tan, band) >= threshold:
            last, misses = j, 0
        elif last >= 0:
            misses += 1
            if misses >= gap:
                break
    if last < 0:
        return 0.0
    return (-1.0 + 2.0 * last / (end_samples - 1) if end_samples > 1 else -1.0) * reach


@_compiled
def refine_endpoints(lines, g, end_samples, extend, min_extend, support, gap, max_tan, band):
    """Step 2 of :mod:`elsd_core.inference.refine` for each segment.

    Args:
        lines: (N, 2, 2) float32; g: padded gradient (:func:`padded_gradients`); the rest
            as the ``RefineConfig`` fields of the same names (``max_tan``: the tangent of
            ``align_deg``, 0 for any direction).
    Returns:
        (N, 2, 2) float32.
    """
    out = lines.copy()
    interior, scratch = np.empty(16), np.empty(16)
    for i in range(len(lines)):
        x0, y0, x1, y1, length, dx, dy, nx, ny = _frame(lines, i)
        for m in range(16):  # reference: the median response over the inner 60 %
            t = 0.2 + 0.6 * m / 15
            interior[m] = _band_response(g, x0 + t * (x1 - x0), y0 + t * (y1 - y0), nx, ny, 0.0, band)
        ref = _median(interior, scratch)
        if ref <= 0:
            continue  # no support anywhere: the endpoints stay
        reach = max(min_extend, extend * length)
        for e in range(2):  # the first endpoint walks backwards along the line
            sign = -1.0 if e == 0 else 1.0
            ex, ey = lines[i, e, 0], lines[i, e, 1]
            s = walk_endpoint(
                g, ex, ey, sign * dx, sign * dy, nx, ny, reach, end_samples, support * ref, gap, max_tan, band
            )
            out[i, e, 0], out[i, e, 1] = ex + s * sign * dx, ey + s * sign * dy
    return out


@_compiled
def support_shares(lines, g, samples, min_response, max_tan):
    """Steps 4 and 5 of :mod:`elsd_core.inference.refine` for each segment: for each of T
    tests t, the share of ``samples`` points evenly spread over its inner 90 % where
    :func:`_response` (with ``max_tan[t]``) exceeds ``min_response[t]``; every test reads
    the same gradient samples. (N, 2, 2) float32, (T,) float64 x 2 -> (N, T) float32 in
    [0, 1]."""
    n_tests = len(min_response)
    out = np.zeros((len(lines), n_tests), np.float32)
    hits = np.zeros(n_tests, np.int64)
    for i in range(len(lines)):
        x0, y0, x1, y1, _, _, _, nx, ny = _frame(lines, i)
        hits[:] = 0
        for m in range(samples):
            t = 0.05 + 0.9 * m / (samples - 1) if samples > 1 else 0.5
            gx, gy = _gradient_at(g, x0 + t * (x1 - x0), y0 + t * (y1 - y0))
            r = abs(gx * nx + gy * ny)
            across = abs(gx * ny - gy * nx)
            for k in range(n_tests):  # _response with max_tan[k], from the one sample
                aligned = not (max_tan[k] > 0 and across > max_tan[k] * r)
                if (r if aligned else 0.0) > min_response[k]:
                    hits[k] += 1
        for k in range(n_tests):
            out[i, k] = hits[k] / max(samples, 1)
    return out


@_compiled
def still_moving(new, old, settle, extend, min_extend, end_samples):
    """Which segments moved, from ``old`` to ``new``, by at least ``settle`` steps of
    their endpoint search (spacing ``2 max(min_extend, extend L) / (end_samples - 1)``
    for ``old``'s length L): :func:`elsd_core.inference.refine.refine_passes`' test, in
    float32 as NumPy computes it there (one pass instead of a dozen NumPy calls, about
    0.25 ms each pass on the development CPU). (N, 2, 2) float32 x 2 -> (N,) bool."""
    out = np.empty(len(old), np.bool_)
    steps = np.float32(max(end_samples - 1, 1))
    settle, extend, min_extend = np.float32(settle), np.float32(extend), np.float32(min_extend)
    for i in range(len(old)):
        length = np.hypot(old[i, 1, 0] - old[i, 0, 0], old[i, 1, 1] - old[i, 0, 1])
        step = np.float32(2.0) * max(min_extend, extend * length) / steps
        change = max(
            max(abs(new[i, 0, 0] - old[i, 0, 0]), abs(new[i, 0, 1] - old[i, 0, 1])),
            max(abs(new[i, 1, 0] - old[i, 1, 0]), abs(new[i, 1, 1] - old[i, 1, 1])),
        )
        out[i] = change >= settle * step
    return out


@_compiled
def _sq(lines, i, u, j, v):
    """Squared distance between endpoint ``u`` of segment ``i`` and endpoint ``v`` of ``j``."""
    return (lines[i, u, 0] - lines[j, v, 0]) ** 2 + (lines[i, u, 1] - lines[j, v, 1]) ** 2


@_compiled
def duplicate_mask(lines, distance):
    """Keep-mask of segments that do not duplicate a higher-ranked one (both endpoints
    within ``distance`` of the other's, in either order); see
    :func:`elsd_core.inference.refine.suppress_duplicates`. Two such segments have
    midpoints within ``distance`` too, so pairs are taken from a sweep over the
    midpoints sorted by x. ``lines``: (N, 2, 2) float64 in rank order. Returns (N,) bool."""
    n = len(lines)
    keep = np.ones(n, np.bool_)
    mx = 0.5 * (lines[:, 0, 0] + lines[:, 1, 0])
    my = 0.5 * (lines[:, 0, 1] + lines[:, 1, 1])
    order = np.argsort(mx)
    reach = distance + 1e-9
    d2 = distance * distance
    for a in range(n):
        i = order[a]
        for b in range(a + 1, n):
            j = order[b]
            if mx[j] - mx[i] > reach:
                break
            if (mx[j] - mx[i]) ** 2 + (my[j] - my[i]) ** 2 > reach * reach:
                continue
            same = max(_sq(lines, i, 0, j, 0), _sq(lines, i, 1, j, 1))
            swapped = max(_sq(lines, i, 0, j, 1), _sq(lines, i, 1, j, 0))
            if min(same, swapped) < d2:
                keep[max(i, j)] = False  # the lower-ranked of the two
    return keep


@_compiled
def clip_box(lines, width, height, min_length):
    """:func:`elsd_core.geometry.lines.clip_segments` of NumPy segments, one at a time
    (Liang-Barsky on the box [0, width - 1] x [0, height - 1]; the same tests, in float64):
    a few microseconds instead of NumPy's 0.8 ms for a photo's 900 segments. ``lines``:
    (N, 2, 2) float. Returns (the clipped segments (N, 2, 2) of the dtype of ``lines``,
    keep (N,) bool)."""
    n = len(lines)
    out = np.empty_like(lines)
    keep = np.zeros(n, np.bool_)
    hi = (width - 1.0, height - 1.0)
    for i in range(n):
        px, py = lines[i, 0, 0], lines[i, 0, 1]
        d = (lines[i, 1, 0] - px, lines[i, 1, 1] - py)
        p = (px, py)
        t0, t1 = 0.0, 1.0
        for axis in range(2):
            for sign, bound in ((-1.0, 0.0), (1.0, hi[axis])):
                num = sign * (bound - p[axis])
                den = sign * d[axis]
                if abs(den) < 1e-12:
                    if num < 0:
                        t1 = -1.0
                elif den < 0:
                    t0 = max(t0, num / den)
                else:
                    t1 = min(t1, num / den)
        ax, ay = px + t0 * d[0], py + t0 * d[1]
        bx, by = px + t1 * d[0], py + t1 * d[1]
        length = math.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
        keep[i] = t1 >= t0 and length >= min_length
        out[i, 0, 0] = min(max(ax, 0.0), hi[0])
        out[i, 0, 1] = min(max(ay, 0.0), hi[1])
        out[i, 1, 0] = min(max(bx, 0.0), hi[0])
        out[i, 1, 1] = min(max(by, 0.0), hi[1])
    return out, keep


KERNELS = (refine_position, refine_endpoints, duplicate_mask, support_shares, clip_box, still_moving)
"""The loops the refinement calls (each compiled on its first call)."""


def compiled_on_disk(network_loops: bool = True) -> bool | None:
    """Whether Numba's on-disk cache holds code of every loop of :data:`KERNELS` for this
    source, and of the input resize of CPU detection (``elsd_core.inference.area_resize``)
    and, with ``network_loops``, of the regression at the midpoints
    (``elsd_core.model.peak_regression``, which imports torch; only the PyTorch backend
    calls it), so that the first detection of a process loads them (about 1 s) instead of
    compiling them (about 30 s on the development CPU). ``None`` when it cannot be told (a
    Numba whose cache internals differ from 0.68's)."""
    from elsd_core.inference.area_resize import _area_rows

    if not network_loops:
        return on_disk(KERNELS + (_area_rows,))
    from elsd_core.model.peak_regression import _tap_products

    return on_disk(KERNELS + (_area_rows, _tap_products))
