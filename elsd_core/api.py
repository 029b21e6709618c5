"""The public Python API, also importable from the package root (lazily)::

    from elsd_core import Detector, load_image, match
    det = Detector("default")                     # or Detector.random() for a test network
    a, b = (det.detect(load_image(p), descriptors=True) for p in ("a.jpg", "b.jpg"))
    matches0, scores0 = match(a["descriptors"], b["descriptors"])

Names: :class:`Detector`, :func:`match` (:func:`elsd_core.inference.matching.match_nn` with
the defaults of ``elsd match``),
:func:`load_image`, :func:`list_images`, :func:`detect_folder`, :func:`run_matching`,
:func:`read_features`, :func:`read_matches`, :func:`draw_lines`, :func:`draw_matches`,
:func:`save_png`.
"""

from __future__ import annotations

from pathlib import Path

from elsd_core.data.images import list_images, load_image
from elsd_core.inference.matching import DEFAULT_MATCHING, match_nn
from elsd_core.io.h5 import read_all_features
from elsd_core.io.viz import draw_lines, draw_matches, save_png
from elsd_core.runs.match_run import run_matching


def __getattr__(name: str):
    if name == "Detector":  # imports torch: only when asked for
        from elsd_core.inference.detector import Detector

        return Detector
    raise AttributeError(f"module 'elsd_core.api' has no attribute {name!r}")


def match(
    desc0,
    desc1,
    cross_check: bool = DEFAULT_MATCHING["cross_check"],
    max_distance: float | None = DEFAULT_MATCHING["max_distance"],
    ratio: float | None = DEFAULT_MATCHING["ratio"],
    min_score: float | None = DEFAULT_MATCHING["min_score"],
):
    """Match (N0, D) descriptors to (N1, D) ones as ``elsd match`` does: mutual nearest
    neighbours with a cosine similarity of at least 0.6 by default
    (``elsd_core.inference.matching.DEFAULT_MATCHING``; docs/matching.md says why).

    Returns ``(matches0 (N0,) int64, -1 unmatched; scores0 (N0,) float32 cosine
    similarity)``; numpy or torch in, the same out. Options as
    :func:`elsd_core.inference.matching.match_nn` (``min_score=None`` for plain mutual NN).
    """
    return match_nn(desc0, desc1, cross_check=cross_check, max_distance=max_distance, ratio=ratio, min_score=min_score)


def read_features(path: str | Path, keys=None) -> dict[str, dict]:
    """All (or the given) images of a results file: ``{key: {"lines": (N,2,2),
    "scores": (N,), "descriptors": (N,D) if stored, "image_size": (w,h), ...}}``
    (``scores`` and ``image_size`` are None in files of other programs that have none)."""
    return read_all_features(path, keys)


def read_matches(path: str | Path, name0: str, name1: str, features: str | Path | None = None):
    """``(matches0 (N0,) int32, matching_scores0 (N0,) float32)`` of the pair (``name0``,
    ``name1``), stored in either order: ``matches0[i]`` indexes ``name1``'s lines from line
    ``i`` of ``name0`` (-1: unmatched). See :func:`elsd_core.io.pairs.read_pair`."""
    from elsd_core.io.pairs import read_pair

    return read_pair(path, name0, name1, features)


def detect_folder(inputs, output: str | Path, detector=None, recursive: bool = False, **kwargs):
    """``elsd detect`` from Python: detect lines in files/folders/globs into ``output``.

    Args:
        inputs: a path, pattern, or a list of them.
        detector: a :class:`Detector` (default: ``Detector("default")``).
        kwargs: :func:`elsd_core.runs.pipeline.run_detection` options (``batch_size``,
            ``descriptors``, ``overlay_dir``, ``overwrite``, ...).
    Returns:
        :class:`elsd_core.runs.pipeline.RunSummary`.
    """
    from elsd_core.runs.pipeline import run_detection

    if isinstance(inputs, (str, Path)):
        inputs = [inputs]
    if detector is None:
        from elsd_core.inference.detector import Detector

        detector = Detector("default")
    return run_detection(detector, list_images(inputs, recursive=recursive), output, **kwargs)


__all__ = [
    "Detector",  # noqa: F822 (lazy)
    "detect_folder",
    "draw_lines",
    "draw_matches",
    "list_images",
    "load_image",
    "match",
    "read_features",
    "read_matches",
    "run_matching",
    "save_png",
]
