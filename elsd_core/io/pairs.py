"""Pairs files and matches files: a list of pairs (``name0 name1`` per line, hloc style),
read and checked against the matches file they are written into (:func:`parse_pairs`,
:func:`refuse_shared_groups`, :func:`refuse_groups_of_other_pairs`), and a pair read
back from a matches file in either order (as hloc's ``find_pair``, :func:`read_pair`)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from elsd_core.io.h5 import (
    ResultsFileError,
    colliding_pairs,
    has_image,
    open_results,
    pair_key,
    stored_pair,
)
from elsd_core.io.h5 import read_matches as _read


class PairsFileError(ValueError):
    """A pairs file that cannot be read, or whose pairs cannot be written into the matches
    file asked for; ``str(e)`` is one line."""


def parse_pairs(path: str | Path, known: Iterable[str] = ()) -> list[tuple[str, str]]:
    """The pairs of a pairs file: ``[(name0, name1), ...]``, in file order, each pair once.

    One pair per line, the two image names separated by white space; empty lines and
    lines starting with ``#`` are skipped. A line with more than two words (names with
    spaces) is split where both halves are among ``known`` (the image keys of the
    features file), if exactly one such split exists.

    Raises:
        PairsFileError: the file cannot be read (or is not UTF-8), or a line is not a pair.
    """
    path = Path(path)
    known = set(known)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise PairsFileError(f"cannot read pairs file {str(path)!r}: {e}") from None
    out = []
    for i, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 2:
            # Names with spaces: find the split where both halves are known images.
            splits = [(line[:k].strip(), line[k:].strip()) for k, c in enumerate(line) if c.isspace()]
            splits = [sp for sp in splits if sp[0] in known and sp[1] in known]
            if len(splits) != 1:
                raise PairsFileError(f"{path}:{i}: expected 'name0 name1', got {line!r}")
            parts = list(splits[0])
        out.append((parts[0], parts[1]))
    return list(dict.fromkeys(out))  # a pair listed twice is matched once


_GROUP_HINT = "(pair groups replace '/' by '-' in names, as hloc's do): rename one of the images"


def refuse_shared_groups(pairs: list[tuple[str, str]], pairs_path: str | Path, output: str | Path) -> None:
    """Raise :class:`PairsFileError` when two of ``pairs`` would share one HDF5 group of
    ``output`` (``a/b.png`` and ``a-b.png`` with the same partner): the later would
    replace the earlier."""
    clashes = colliding_pairs(pairs)
    if clashes:
        (a, b), (c, d) = clashes[0]
        more = f" (and {len(clashes) - 1} more)" if len(clashes) > 1 else ""
        raise PairsFileError(
            f"{pairs_path}: pairs ({a}, {b}) and ({c}, {d}) would share the group "
            f"{pair_key(a, b)!r} of {str(output)!r}{more} {_GROUP_HINT}"
        )


def refuse_groups_of_other_pairs(pairs: list[tuple[str, str]], results, output: str | Path) -> None:
    """Raise :class:`PairsFileError` when the group of one of ``pairs`` in the existing
    matches file ``results`` (a :class:`elsd_core.io.h5.ResultsFile`, written to
    ``output``) holds another pair: it would be skipped as done."""
    held = [p for p in pairs if pair_key(*p) in results.pairs]
    if not held:
        return
    with open_results(results.path, "r") as f:
        for pair in held:
            stored = stored_pair(f, pair_key(*pair))
            if stored is not None and stored != pair:
                raise PairsFileError(
                    f"the group {pair_key(*pair)!r} of {str(output)!r} holds the pair "
                    f"({stored[0]}, {stored[1]}), not ({pair[0]}, {pair[1]}) "
                    f"{_GROUP_HINT}, or write to another file"
                )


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
        recorded = [
            str(attrs[k].decode() if isinstance(attrs[k], bytes) else attrs[k])
            for k in ("features_path", "features")
            if k in attrs
        ]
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
    raise ValueError(
        f"pair ({key!r}, {other!r}) is stored the other way round; inverting it needs the "
        f"number of lines of {key!r}, not found in {where}: pass features= (the features "
        "file it was matched from)"
    )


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
        raise ValueError(
            f"the matches point at line {int(m[i].max())} of an image with {n1} lines (another features file?)"
        )
    i = i[np.argsort(s[i], kind="stable")]  # best written last
    out_m[m[i]] = i
    out_s[m[i]] = s[i]
    return out_m, out_s
