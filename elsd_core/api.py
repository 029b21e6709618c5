"""The public Python API, also importable from the package root (lazily)::

    from elsd_core import Detector, load_image, match
    det = Detector("default")                     # or Detector.random() for a test network
    a, b = (det.detect(load_image(p), descriptors=True) for p in ("a.jpg", "b.jpg"))
    matches0, scores0 = match(a["descriptors"], b["descriptors"])

Names: :class:`Detector`, :func:`match` (= :func:`elsd_core.inference.matching.match_nn`),
:func:`load_image`, :func:`list_images`, :func:`detect_folder`, :func:`read_features`,
:func:`read_matches`, :func:`draw_lines`, :func:`draw_matches`, :func:`save_png`.
"""
from __future__ import annotations

from pathlib import Path

from elsd_core.data.images import list_images, load_image
from elsd_core.io.h5 import read_all_features
from elsd_core.inference.matching import match_nn as match
from elsd_core.io.viz import draw_lines, draw_matches, save_png


def __getattr__(name: str):
    if name == "Detector":  # imports torch: only when asked for
        from elsd_core.inference.detector import Detector

        return Detector
    raise AttributeError(f"module 'elsd_core.api' has no attribute {name!r}")


def read_features(path: str | Path, keys=None) -> dict[str, dict]:
    """All (or the given) images of a results file: ``{key: {"lines": (N,2,2),
    "scores": (N,), "descriptors": (N,D) if stored, "image_size": (w,h), ...}}``
    (``scores`` and ``image_size`` are None in files of other programs that have none)."""
    return read_all_features(path, keys)


def read_matches(path: str | Path, name0: str, name1: str):
    """``(matches0 (N0,) int32, matching_scores0 (N0,) float32)`` of a pair in a matches file."""
    from elsd_core.io.h5 import open_results, read_matches as _read

    with open_results(path, "r") as f:
        return _read(f, name0, name1)


def detect_folder(
    inputs, output: str | Path, detector=None, recursive: bool = False, **kwargs
):
    """``elsd detect`` from Python: detect lines in files/folders/globs into ``output``.

    Args:
        inputs: a path, pattern, or a list of them.
        detector: a :class:`Detector` (default: ``Detector("default")``).
        kwargs: :func:`elsd_core.inference.pipeline.run_detection` options (``batch_size``,
            ``descriptors``, ``overlay_dir``, ``overwrite``, ...).
    Returns:
        :class:`elsd_core.inference.pipeline.RunSummary`.
    """
    from elsd_core.inference.pipeline import run_detection

    if isinstance(inputs, (str, Path)):
        inputs = [inputs]
    if detector is None:
        from elsd_core.inference.detector import Detector

        detector = Detector("default")
    return run_detection(detector, list_images(inputs, recursive=recursive), output, **kwargs)


__all__ = [
    "Detector", "match", "load_image", "list_images", "detect_folder", "read_features",
    "read_matches", "draw_lines", "draw_matches", "save_png",
]
