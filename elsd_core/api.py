"""The public Python API, also importable from the package root (lazily)::

    from elsd_core import Detector, load_image, match
    det = Detector("default")                     # or Detector.random() for a test network
    a, b = (det.detect(load_image(p), descriptors=True) for p in ("a.jpg", "b.jpg"))
    matches0, scores0 = match(a["descriptors"], b["descriptors"])

Names: :class:`Detector`, :func:`match` (:func:`elsd_core.inference.matching.match_nn` with
the defaults of ``elsd match``),
:func:`load_image`, :func:`list_images`, :func:`detect_folder`, :func:`read_features`,
:func:`read_matches`, :func:`draw_lines`, :func:`draw_matches`, :func:`save_png`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from elsd_core.data.images import list_images, load_image
from elsd_core.io.h5 import read_all_features
from elsd_core.inference.matching import DEFAULT_MATCHING, match_nn
from elsd_core.io.viz import draw_lines, draw_matches, save_png


def __getattr__(name: str):
    if name == "Detector":  # imports torch: only when asked for
        from elsd_core.inference.detector import Detector

        return Detector
    raise AttributeError(f"module 'elsd_core.api' has no attribute {name!r}")


def match(desc0, desc1, cross_check: bool = DEFAULT_MATCHING["cross_check"],
          max_distance: float | None = DEFAULT_MATCHING["max_distance"],
          ratio: float | None = DEFAULT_MATCHING["ratio"],
          min_score: float | None = DEFAULT_MATCHING["min_score"]):
    """Match (N0, D) descriptors to (N1, D) ones as ``elsd match`` does: mutual nearest
    neighbours with a cosine similarity of at least 0.6 by default
    (``elsd_core.inference.matching.DEFAULT_MATCHING``; docs/matching.md says why).

    Returns ``(matches0 (N0,) int64, -1 unmatched; scores0 (N0,) float32 cosine
    similarity)``; numpy or torch in, the same out. Options as
    :func:`elsd_core.inference.matching.match_nn` (``min_score=None`` for plain mutual NN).
    """
    return match_nn(desc0, desc1, cross_check=cross_check, max_distance=max_distance, ratio=ratio,
                    min_score=min_score)


def read_features(path: str | Path, keys=None) -> dict[str, dict]:
    """All (or the given) images of a results file: ``{key: {"lines": (N,2,2),
    "scores": (N,), "descriptors": (N,D) if stored, "image_size": (w,h), ...}}``
    (``scores`` and ``image_size`` are None in files of other programs that have none)."""
    return read_all_features(path, keys)


def read_matches(path: str | Path, name0: str, name1: str, features: str | Path | None = None):
    """``(matches0 (N0,) int32, matching_scores0 (N0,) float32)`` of the pair (``name0``,
    ``name1``) in a matches file: ``matches0[i]`` is the index of the line of ``name1``
    matched to line ``i`` of ``name0`` (-1: unmatched).

    The pair may be stored in either order, as hloc's ``find_pair`` finds it. Stored as
    (``name1``, ``name0``), its ``matches0`` (N1,) indexes ``name0``'s lines from
    ``name1``'s, and is inverted here so that the result is always seen from ``name0``:
    ``matches0[stored[j]] = j`` (with its score) for every matched ``j``. Without
    cross-check several lines of ``name1`` can share one line of ``name0``: the
    best-scoring one is kept. Inverting needs N0, the number of lines of ``name0``: read
    from ``name0``'s image group in ``path`` (two-image files of ``elsd match``), else in
    ``features`` (the features file the pair was matched from; default: the one recorded
    in ``path``'s attributes by ``elsd match --pairs``, looked up beside ``path``).

    Raises:
        KeyError: no such pair, in either order.
        ValueError: stored reversed and N0 cannot be found (pass ``features``), or the
            stored indices do not fit N0 (another features file).
    """
    from elsd_core.io.h5 import open_results, pair_key, read_matches as _read

    with open_results(path, "r") as f:
        if pair_key(name0, name1) in f and "matches0" in f[pair_key(name0, name1)]:
            return _read(f, name0, name1)
        try:
            stored, stored_scores = _read(f, name1, name0)
        except KeyError:
            raise KeyError(f"no pair ({name0!r}, {name1!r}) in {f.filename}, in either order") from None
        n0 = _num_lines(f, name0)
        attrs = dict(f.attrs)
    if n0 is None:
        n0 = _num_lines_in_features(Path(path), name0, name1, features, attrs)
    return invert_matches(stored, stored_scores, n0)


def invert_matches(matches0, scores0, n1: int):
    """The same matches seen from image 1: (N0,) ``matches0`` (index into image 1's ``n1``
    lines, -1 unmatched) and (N0,) ``scores0`` -> ``(matches1 (n1,) int32, scores1 (n1,)
    float32)`` with ``matches1[matches0[i]] = i``; where several ``i`` share one line of
    image 1, the best-scoring one."""
    m = np.asarray(matches0, np.int64).reshape(-1)
    s = np.asarray(scores0, np.float32).reshape(-1)
    out_m = np.full(n1, -1, np.int32)
    out_s = np.zeros(n1, np.float32)
    i = np.flatnonzero(m >= 0)
    if len(i) and m[i].max() >= n1:
        raise ValueError(f"the matches point at line {int(m[i].max())} of an image with {n1} lines "
                         "(another features file?)")
    i = i[np.argsort(s[i], kind="stable")]  # best written last
    out_m[m[i]] = i
    out_s[m[i]] = s[i]
    return out_m, out_s


def _num_lines(f, key: str):
    from elsd_core.io.h5 import has_image

    return int(f[key]["lines"].shape[0]) if has_image(f, key) else None


def _num_lines_in_features(path: Path, key: str, other: str, features, attrs: dict) -> int:
    from elsd_core.io.h5 import ResultsFileError, open_results

    if features is not None:
        candidates = [Path(features)]
    else:
        recorded = [str(attrs[k].decode() if isinstance(attrs[k], bytes) else attrs[k])
                    for k in ("features_path", "features") if k in attrs]
        candidates = [path.parent / r for r in recorded]
    for c in candidates:
        if not c.is_file():
            continue
        try:
            with open_results(c, "r") as g:
                n = _num_lines(g, key)
        except ResultsFileError:
            continue
        if n is not None:
            return n
    where = " or ".join(repr(str(c)) for c in candidates) or f"{str(path)!r} (no features file recorded)"
    raise ValueError(f"pair ({key!r}, {other!r}) is stored the other way round; inverting it needs the "
                     f"number of lines of {key!r}, not found in {where}: pass features= (the features "
                     "file it was matched from)")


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
    "Detector", "match", "load_image", "list_images", "detect_folder", "read_features",  # noqa: F822 (lazy)
    "read_matches", "draw_lines", "draw_matches", "save_png",
]
