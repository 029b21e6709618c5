"""The LBD baseline (Zhang & Koch 2013) through OpenCV's ``cv2.line_descriptor``.

* :func:`lbd_describe` computes 256-bit LBD descriptors of any segments (e.g. the ones the
  ELSD detector found) by building ``KeyLine`` objects at octave 0.
* :func:`lsd_lines` gives LBD's own lines (OpenCV's ``LSDDetector``, one octave).
* :func:`match_hamming` is nearest-neighbour Hamming matching with cross-check. It reuses
  ``elsd_core.inference.matching.match_nn``: each bit becomes +-1/16, giving unit vectors whose
  cosine similarity is ``1 - 2 * hamming / 256``, so nearest in cosine is nearest in
  Hamming distance (ties broken by the lower index, as in ``match_nn``).

Do not use ``cv2.line_descriptor.drawLineMatches`` (it crashes without ``matchesMask``);
draw with ``elsd_core.io.viz.draw_matches``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "bits_as_unit",
    "hamming_distance",
    "keylines_from_segments",
    "lbd_describe",
    "lsd_lines",
    "match_hamming",
    "to_gray",
]

N_BITS = 256


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB (or (H, W) grey) -> (H, W) uint8."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 2:
        return np.ascontiguousarray(img.astype(np.uint8))
    return cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)


def keylines_from_segments(lines: np.ndarray, image_size) -> list:
    """``cv2.line_descriptor.KeyLine`` objects (octave 0, class_id = row index).

    The fields LBD reads are set as ``LSDDetector`` sets them: endpoints (also "in octave"),
    ``angle = atan2(dy, dx)`` and ``numOfPixels`` (the 8-connected pixel count between the
    rounded endpoints); the others (length, size, response, pt) for completeness.

    Args:
        lines: (N, 2, 2) xy pixels; image_size: (W, H).
    """
    import cv2

    lines = np.asarray(lines, np.float64).reshape(-1, 2, 2)
    out = []
    for k, ((x1, y1), (x2, y2)) in enumerate(lines):
        kl = cv2.line_descriptor.KeyLine()
        kl.startPointX, kl.startPointY, kl.endPointX, kl.endPointY = x1, y1, x2, y2
        kl.sPointInOctaveX, kl.sPointInOctaveY = x1, y1
        kl.ePointInOctaveX, kl.ePointInOctaveY = x2, y2
        kl.angle = float(np.arctan2(y2 - y1, x2 - x1))
        kl.octave = 0
        kl.class_id = k
        kl.lineLength = float(np.hypot(x2 - x1, y2 - y1))
        kl.numOfPixels = int(max(abs(round(x2) - round(x1)), abs(round(y2) - round(y1)))) + 1
        kl.size = float((x2 - x1) * (y2 - y1))
        kl.response = kl.lineLength / max(image_size)
        kl.pt = (float((x1 + x2) / 2), float((y1 + y2) / 2))
        out.append(kl)
    return out


def lbd_describe(image: np.ndarray, lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """LBD descriptors of given segments.

    Args:
        image: (H, W, 3) uint8 RGB or (H, W) grey; lines: (N, 2, 2) xy pixels.
    Returns:
        ``(descriptors, keep)``: (M, 32) uint8 for the M lines OpenCV described, in input
        order, and (N,) bool telling which ones (normally all).
    """
    import cv2

    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    keep = np.zeros(len(lines), bool)
    if len(lines) == 0:
        return np.zeros((0, N_BITS // 8), np.uint8), keep
    gray = to_gray(image)
    bd = cv2.line_descriptor.BinaryDescriptor.createBinaryDescriptor()
    kls, desc = bd.compute(gray, keylines_from_segments(lines, gray.shape[::-1]))
    if desc is None or len(kls) == 0:
        return np.zeros((0, N_BITS // 8), np.uint8), keep
    ids = np.array([k.class_id for k in kls], np.int64)
    full = np.zeros((len(lines), desc.shape[1]), np.uint8)
    full[ids] = desc
    keep[ids] = True
    return full[keep], keep


def lsd_lines(image: np.ndarray, min_length: float = 0.0) -> np.ndarray:
    """Lines of OpenCV's ``line_descriptor.LSDDetector`` on one octave.

    Returns (N, 2, 2) float32 xy pixels, sorted by decreasing length.
    """
    import cv2

    gray = to_gray(image)
    kls = cv2.line_descriptor.LSDDetector.createLSDDetector().detect(gray, 2, 1)
    if not kls:
        return np.zeros((0, 2, 2), np.float32)
    seg = np.array([[k.startPointX, k.startPointY, k.endPointX, k.endPointY] for k in kls], np.float32).reshape(
        -1, 2, 2
    )
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    seg = seg[length >= min_length]
    return seg[np.argsort(-length[length >= min_length], kind="stable")]


def bits_as_unit(desc: np.ndarray) -> np.ndarray:
    """(N, 32) uint8 binary descriptors -> (N, 256) float32 rows of +-1/16 (unit norm)."""
    d = np.asarray(desc, np.uint8)
    d = d.reshape(len(d), -1) if d.size else d.reshape(0, N_BITS // 8)
    bits = np.unpackbits(d, axis=1).astype(np.float32)
    return (2.0 * bits - 1.0) / np.sqrt(bits.shape[1], dtype=np.float32)


def hamming_distance(desc0: np.ndarray, desc1: np.ndarray) -> np.ndarray:
    """(N0, 32), (N1, 32) uint8 -> (N0, N1) int64 Hamming distances."""
    b0 = np.unpackbits(np.asarray(desc0, np.uint8), axis=1).astype(np.int64)
    b1 = np.unpackbits(np.asarray(desc1, np.uint8), axis=1).astype(np.int64)
    return b0 @ (1 - b1).T + (1 - b0) @ b1.T


def match_hamming(desc0: np.ndarray, desc1: np.ndarray, cross_check: bool = True):
    """Nearest neighbour in Hamming distance, optionally mutual.

    Returns ``(matches0, scores0)`` as ``match_nn``: (N0,) int64 (-1 unmatched) and
    (N0,) float32 score ``1 - 2 * hamming / 256`` (0 when unmatched).
    """
    from elsd_core.inference.matching import match_nn

    d0 = np.asarray(desc0, np.uint8).reshape(-1, N_BITS // 8)
    d1 = np.asarray(desc1, np.uint8).reshape(-1, N_BITS // 8)
    return match_nn(bits_as_unit(d0), bits_as_unit(d1), cross_check=cross_check)
