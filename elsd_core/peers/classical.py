"""Classical line detectors (OpenCV): evaluation baselines, and the LSD that checks the lines
of homographic adaptation (:mod:`elsd_core.data.adaptation`).

- ``lsd``: LSD (von Gioi et al.) with ``cv2.LSD_REFINE_ADV`` and OpenCV's default
  parameters; score = -log10(NFA). OpenCV's fourth output already *is* -log10(NFA)
  (``log_nfa`` in lsd.cpp; checked in OpenCV 5: positive, larger for longer and stronger
  segments; LSD keeps only segments with NFA < 1, i.e. a positive value), so it is used as
  is.
- ``fld``: FastLineDetector (``cv2.ximgproc``) with default parameters; score = length.

Both take an (H, W, 3) uint8 RGB image and return ``(lines (N, 2, 2) float32 xy in pixels,
scores (N,) float32)``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

BASELINES = ("lsd", "fld")


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    image = np.asarray(image)
    if image.ndim == 2:
        return np.ascontiguousarray(image, np.uint8)
    return cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)


def _empty() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((0, 2, 2), np.float32), np.zeros(0, np.float32)


def lsd_detector() -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """A reusable LSD: ``fn(rgb (H, W, 3) uint8) -> (lines (N, 2, 2), scores (N,))``."""
    import cv2

    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_ADV)

    def detect(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lines, _width, _prec, nfa = lsd.detect(_gray(image))
        if lines is None or len(lines) == 0:
            return _empty()
        lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
        scores = np.asarray(nfa, np.float32).reshape(-1)  # already -log10(NFA)
        return lines, scores

    return detect


def fld_detector() -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """A reusable FLD: ``fn(rgb (H, W, 3) uint8) -> (lines (N, 2, 2), scores = lengths (N,))``."""
    import cv2

    fld = cv2.ximgproc.createFastLineDetector()

    def detect(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lines = fld.detect(_gray(image))
        if lines is None or len(lines) == 0:
            return _empty()
        lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
        scores = np.sqrt(((lines[:, 1] - lines[:, 0]) ** 2).sum(-1)).astype(np.float32)
        return lines, scores

    return detect


def lsd(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV LSD on one RGB uint8 image -> (lines (N, 2, 2) float32, -log10 NFA (N,))."""
    return lsd_detector()(image)


def fld(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV FLD on one RGB uint8 image -> (lines (N, 2, 2) float32, lengths (N,))."""
    return fld_detector()(image)


def make_baseline(name: str) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """``lsd_detector()`` or ``fld_detector()`` by name."""
    if name == "lsd":
        return lsd_detector()
    if name == "fld":
        return fld_detector()
    raise ValueError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}")
