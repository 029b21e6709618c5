"""Reading a pair from a matches file in either order (as hloc's ``find_pair``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from elsd_core.io.h5 import ResultsFileError, has_image, open_results, pair_key, read_matches as _read


def read_pair(path: str | Path, name0: str, name1: str, features: str | Path | None = None):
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


def _num_lines(f, key: str):
    return int(f[key]["lines"].shape[0]) if has_image(f, key) else None


def _num_lines_in_features(path: Path, key: str, other: str, features, attrs: dict) -> int:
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
