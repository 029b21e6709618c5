"""Decoded segments of one image -> its lines in image pixels (no torch): what every
backend does after decoding (:class:`elsd_core.inference.detector.Detector`,
:class:`elsd_core.deploy.backends.onnx.OnnxDetector`)."""

from __future__ import annotations

import numpy as np

from elsd_core.geometry.lines import rescale_segments
from elsd_core.inference.preprocess import to_rgb_uint8
from elsd_core.inference.refine import clip_lines, refine_detections
from elsd_core.model.config import RefineConfig


def image_lines(
    lines_h: np.ndarray,
    scores: np.ndarray,
    head: tuple[int, int],
    size: tuple[int, int],
    image: np.ndarray,
    refine: RefineConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """One image's valid decoded segments mapped from the head map to the image, clipped
    to it (segments shorter than 1 px dropped) and, when ``refine.enabled``, refined
    against its gradient (:func:`elsd_core.inference.refine.refine_detections`).

    Args:
        lines_h: (N, 2, 2) float32 xy in head-map pixels, in descending score order;
            scores: (N,) float32.
        head: (w, h) of the head map; size: (w, h) of the image.
        image: the image itself (anything ``to_rgb_uint8`` takes), read by the refinement.
        refine: the decoding config's refinement settings.
    Returns:
        lines (M, 2, 2) float32 in image pixels and their scores (M,), M <= N, in
        descending score order.
    """
    lines = rescale_segments(lines_h, head, size)
    lines, keep = clip_lines(lines, size, min_length=1.0)
    scores = scores[keep]
    if refine.enabled and len(lines):
        lines, scores = refine_detections(to_rgb_uint8(image), lines, scores, refine)
    return lines, scores
