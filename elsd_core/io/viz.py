"""Overlays of detected and matched line segments (OpenCV drawing, no matplotlib).

- :func:`draw_lines`: segments over a dimmed grey copy of the image, coloured by score
  (``turbo`` colour map stretched over the image's score range: its lowest score blue ...
  its highest red; scores are clipped to [0, 1]), with a small colour bar labelled with
  that range in the bottom-right corner, at the resolution of the image given. The CLI
  passes the decoded image: original resolution, or reduced for images above
  ``elsd_core.data.images.DEFAULT_MAX_PIXELS`` (16.7 MP), so overlays of huge images stay
  small.
- :func:`draw_matches`: both images side by side (each capped at ``max_side``), matched
  lines joined at their midpoints, thin, coloured by match score (with a colour bar), at
  most ``max_draw`` of them (the best; the corner says "showing N of M matches");
  unmatched lines thin and grey.

All functions take and return (H, W, 3) uint8 RGB and segments (N, 2, 2) xy in the
pixels of the image passed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _background(image: np.ndarray, dim: float = 0.6) -> np.ndarray:
    import cv2

    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    return cv2.cvtColor((grey * dim).astype(np.uint8), cv2.COLOR_GRAY2RGB)


def _thickness(shape) -> int:
    return max(1, int(round(max(shape[:2]) / 700)))


def score_colors(scores: np.ndarray, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    """(N,) scores -> (N, 3) uint8 RGB colours of the ``turbo`` map: ``lo`` (and below) its
    bottom colour, ``hi`` (and above) its top one; scores are clipped to [0, 1] first.
    ``hi <= lo`` gives every score the top colour."""
    s = np.clip(np.nan_to_num(np.asarray(scores, np.float32)), 0, 1)
    t = np.ones_like(s) if hi - lo <= 1e-6 else np.clip((s - lo) / (hi - lo), 0, 1)
    return _turbo()[(t * 255).round().astype(np.int64)]


def _turbo() -> np.ndarray:
    """(256, 3) uint8 RGB of OpenCV's turbo map."""
    import cv2

    return cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0, ::-1]


def score_range(scores: np.ndarray) -> tuple[float, float]:
    """(lowest, highest) of ``scores`` clipped to [0, 1]; (1, 1) for none."""
    s = np.clip(np.nan_to_num(np.asarray(scores, np.float32)), 0, 1)
    return (float(s.min()), float(s.max())) if s.size else (1.0, 1.0)


def _draw_legend(canvas: np.ndarray, lo: float, hi: float) -> None:
    """A colour bar from ``lo`` to ``hi`` with both values, in the bottom-right corner
    (nothing on images under 64 pixels on a side)."""
    import cv2

    h, w = canvas.shape[:2]
    if min(h, w) < 64:
        return
    k = max(1.0, max(h, w) / 700)  # as the line thickness grows
    bar_w, bar_h, pad = int(min(w // 3, 100 * k)), int(6 * k), int(4 * k)
    font, scale, thick = cv2.FONT_HERSHEY_SIMPLEX, 0.35 * k, max(1, int(round(k)))
    (_tw, th), base = cv2.getTextSize("0.00", font, scale, thick)
    box_w, box_h = bar_w + 2 * pad, bar_h + th + base + 3 * pad
    x0, y0 = w - box_w - pad, h - box_h - pad
    if x0 < 0 or y0 < 0:
        return
    region = canvas[y0 : y0 + box_h, x0 : x0 + box_w]
    region[:] = (region * 0.3).astype(np.uint8)  # darken behind the legend
    bx, by = x0 + pad, y0 + pad
    ramp = _turbo()[np.linspace(0, 255, bar_w).round().astype(np.int64)]
    canvas[by : by + bar_h, bx : bx + bar_w] = ramp[None]
    ty = by + bar_h + pad + th
    white = (255, 255, 255)
    if hi - lo <= 1e-6:  # one colour: one value
        label = f"{hi:.2f}"
        lw = cv2.getTextSize(label, font, scale, thick)[0][0]
        cv2.putText(canvas, label, (bx + bar_w - lw, ty), font, scale, white, thick, cv2.LINE_AA)
        canvas[by : by + bar_h, bx : bx + bar_w] = ramp[-1]
        return
    cv2.putText(canvas, f"{lo:.2f}", (bx, ty), font, scale, white, thick, cv2.LINE_AA)
    label = f"{hi:.2f}"
    lw = cv2.getTextSize(label, font, scale, thick)[0][0]
    cv2.putText(canvas, label, (bx + bar_w - lw, ty), font, scale, white, thick, cv2.LINE_AA)


def distinct_colors(n: int) -> np.ndarray:
    """(n, 3) uint8 RGB colours with well-spread hues (golden-ratio steps)."""
    import cv2

    h = (np.arange(n) * 0.618033988749895 % 1.0 * 180).astype(np.uint8)
    hsv = np.stack([h, np.full(n, 230, np.uint8), np.full(n, 255, np.uint8)], -1)
    return cv2.cvtColor(hsv[None], cv2.COLOR_HSV2RGB)[0] if n else np.zeros((0, 3), np.uint8)


def _draw_segments(canvas, lines, colors, thickness, endpoints=True):
    import cv2

    shift = 4  # sub-pixel precision for cv2 drawing
    pts = np.round(np.nan_to_num(np.asarray(lines, np.float64)).reshape(-1, 2, 2) * 16)
    pts = np.clip(pts, -(2**28), 2**28).astype(np.int64)
    for (p, q), c in zip(pts, colors):
        color = tuple(int(v) for v in c)
        cv2.line(canvas, tuple(map(int, p)), tuple(map(int, q)), color, thickness, cv2.LINE_AA, shift)
        if endpoints:
            for e in (p, q):
                cv2.circle(canvas, tuple(map(int, e)), (thickness + 1) * 16, color, -1, cv2.LINE_AA, shift)


def draw_lines(
    image: np.ndarray, lines: np.ndarray, scores: np.ndarray | None = None, legend: bool = True
) -> np.ndarray:
    """Segments over the image, coloured by score.

    Args:
        image: (H, W, 3) uint8 RGB.
        lines: (N, 2, 2) xy in the pixels of ``image``.
        scores: (N,) in [0, 1]: the colour map spans their range, lowest blue, highest
            red; None draws all lines in the top colour (and no legend).
        legend: draw the colour bar with the score range in the bottom-right corner
            (when there are scored lines and the image is at least 64 pixels a side).
    Returns:
        (H, W, 3) uint8 RGB.
    """
    canvas = _background(image)
    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    scored = scores is not None
    scores = np.ones(len(lines), np.float32) if scores is None else np.asarray(scores)
    lo, hi = score_range(scores)
    order = np.argsort(scores, kind="stable")  # best lines drawn last, on top
    _draw_segments(canvas, lines[order], score_colors(scores[order], lo, hi), _thickness(image.shape))
    if legend and scored and len(lines):
        _draw_legend(canvas, lo, hi)
    return canvas


def _cap(image: np.ndarray, lines: np.ndarray, max_side: int | None):
    import cv2

    h, w = image.shape[:2]
    if not max_side or max(h, w) <= max_side:
        return image, lines
    s = max_side / max(h, w)
    small = cv2.resize(image, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    sx, sy = small.shape[1] / w, small.shape[0] / h
    return small, (lines + 0.5) * np.array([sx, sy], np.float32) - 0.5


def _draw_caption(canvas: np.ndarray, text: str) -> None:
    """White ``text`` on a darkened box in the top-left corner (nothing on images under
    64 pixels on a side); sized like :func:`_draw_legend`."""
    import cv2

    h, w = canvas.shape[:2]
    if min(h, w) < 64:
        return
    k = max(1.0, max(h, w) / 700)
    font, scale, thick, pad = cv2.FONT_HERSHEY_SIMPLEX, 0.4 * k, max(1, int(round(k))), int(4 * k)
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    x1, y1 = min(w, tw + 3 * pad), min(h, th + base + 3 * pad)
    canvas[pad:y1, pad:x1] = (canvas[pad:y1, pad:x1] * 0.3).astype(np.uint8)
    cv2.putText(canvas, text, (2 * pad, pad + pad + th), font, scale, (255, 255, 255), thick, cv2.LINE_AA)


def draw_matches(
    image0: np.ndarray,
    image1: np.ndarray,
    lines0: np.ndarray,
    lines1: np.ndarray,
    matches0: np.ndarray,
    scores0: np.ndarray | None = None,
    max_side: int | None = 1600,
    gap: int = 10,
    max_draw: int | None = None,
    legend: bool = True,
) -> np.ndarray:
    """Two images side by side with their matched lines, readable with hundreds of matches.

    Each drawn match is its two segments and a line joining their midpoints, all thin
    (1 px up to about 1000 px of canvas height) and in one colour: by match score (the
    ``turbo`` map stretched over the drawn scores' range, lowest blue, highest red, best
    drawn on top) with a colour bar in the bottom-right corner; without scores, in
    well-spread distinct colours. The other lines (unmatched, or matches not drawn) are
    thin grey. With more than
    ``max_draw`` matches only the ``max_draw`` best by score are drawn (without scores:
    evenly spread over the list), and the top-left corner says "showing N of M matches"
    (else "M matches"); text and legend are left out on images under 64 px a side.

    Args:
        image0, image1: (H0, W0, 3), (H1, W1, 3) uint8 RGB.
        lines0, lines1: (N0, 2, 2), (N1, 2, 2) xy in the pixels of each image.
        matches0: (N0,) index into ``lines1`` or -1.
        scores0: (N0,) match scores (cosine similarity for ELSD descriptors) or None.
        max_side: each image is shrunk to at most this many pixels on its long side.
        gap: white pixels between the two images.
        max_draw: draw at most this many matches (None or 0: all).
        legend: draw the colour bar (with scores) and the match count.
    Returns:
        (max(H0', H1'), W0' + gap + W1', 3) uint8 RGB.
    """
    lines0 = np.asarray(lines0, np.float32).reshape(-1, 2, 2)
    lines1 = np.asarray(lines1, np.float32).reshape(-1, 2, 2)
    m = np.asarray(matches0).astype(np.int64).reshape(-1)
    if len(m) != len(lines0):
        raise ValueError(f"matches0 has {len(m)} entries for {len(lines0)} lines of image 0")
    if (m >= len(lines1)).any():
        raise ValueError(f"matches0 points past the {len(lines1)} lines of image 1")
    im0, l0 = _cap(image0, lines0, max_side)
    im1, l1 = _cap(image1, lines1, max_side)
    h = max(im0.shape[0], im1.shape[0])
    w0 = im0.shape[1]
    canvas = np.full((h, w0 + gap + im1.shape[1], 3), 255, np.uint8)
    canvas[: im0.shape[0], :w0] = _background(im0)
    canvas[: im1.shape[0], w0 + gap :] = _background(im1)
    l1 = l1 + np.array([w0 + gap, 0], np.float32)
    t = _thickness((h, h))
    grey = np.full((1, 3), 150, np.uint8)
    i0 = np.flatnonzero(m >= 0)
    n_all = len(i0)
    scored = scores0 is not None
    if scored:
        s = np.asarray(scores0, np.float32).reshape(-1)
        if len(s) != len(m):
            raise ValueError(f"scores0 has {len(s)} entries, matches0 {len(m)}")
        i0 = i0[np.argsort(-s[i0], kind="stable")]  # best first
    if max_draw and n_all > max_draw:
        i0 = i0[:max_draw] if scored else i0[np.linspace(0, n_all - 1, max_draw).round().astype(np.int64)]
    if scored:
        i0 = i0[::-1]  # best drawn last, on top
        lo, hi = score_range(s[i0])
        colors = score_colors(s[i0], lo, hi)
    else:
        colors = distinct_colors(len(i0))
    j1 = m[i0]
    un0 = np.setdiff1d(np.arange(len(l0)), i0)  # unmatched, or matched but not drawn
    un1 = np.setdiff1d(np.arange(len(l1)), j1)
    _draw_segments(canvas, l0[un0], np.repeat(grey, len(un0), 0), 1, endpoints=False)
    _draw_segments(canvas, l1[un1], np.repeat(grey, len(un1), 0), 1, endpoints=False)
    for k in range(len(i0)):  # each match whole (segments + link), so the best stay on top
        sl = slice(k, k + 1)
        _draw_segments(canvas, l0[i0[sl]], colors[sl], t, endpoints=False)
        _draw_segments(canvas, l1[j1[sl]], colors[sl], t, endpoints=False)
        link = np.stack([l0[i0[sl]].mean(1), l1[j1[sl]].mean(1)], 1)
        _draw_segments(canvas, link, colors[sl], t, endpoints=False)
    if legend:
        if scored and len(i0):
            _draw_legend(canvas, lo, hi)
        _draw_caption(canvas, f"showing {len(i0)} of {n_all} matches" if len(i0) < n_all else f"{n_all} matches")
    return canvas


# The file name suffixes :func:`save_image` writes, each in its own format.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def save_png(path: str | Path, image: np.ndarray) -> None:
    """Write (H, W, 3) uint8 RGB as a PNG (parent folders created; any file name)."""
    _save(path, image, ".png")


def save_image(path: str | Path, image: np.ndarray) -> None:
    """Write (H, W, 3) uint8 RGB in the format its suffix names (one of
    :data:`IMAGE_SUFFIXES`: PNG or JPEG); parent folders created.

    Raises:
        ValueError: another suffix (the message names ``path``).
    """
    suffix = Path(path).suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise ValueError(f"path {str(path)!r}: the file name must end in .png, .jpg or .jpeg")
    _save(path, image, ".jpg" if suffix == ".jpeg" else suffix)


def _save(path: str | Path, image: np.ndarray, ext: str) -> None:
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(ext, cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"cannot encode {path}")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.tobytes())
    tmp.replace(path)  # never leave a half-written PNG behind
