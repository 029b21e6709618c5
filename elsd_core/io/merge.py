"""Merging results files: the parts of a sharded run (``elsd detect --shard K/N``) into one
(``elsd merge OUT.h5 PARTS.h5...``).

Every check comes first, so a refused merge writes nothing:

- the parts (and ``OUT``, if it already holds groups) must have been made with the same
  ``settings`` and ``model`` file attributes (one line naming the settings that differ);
- a key in several of them (a duplicate: overlapping shards, or a re-run) must hold the
  same data everywhere (same datasets and group attributes, values equal to float32
  rounding, :data:`ATOL`); a conflicting duplicate is refused, naming the key and files.

Then each image group (and pair group, for files of ``elsd match``) not yet in ``OUT`` is
copied, dataset by dataset with the group's completeness marker (``lines``, ``matches0``)
last, a few groups per file open as :class:`elsd_core.io.h5.ResultsFile` does: ``OUT`` is
complete and closed between chunks, a merge killed at any point leaves a valid file, and
running it again copies only what is missing. ``OUT``'s file attributes are the first
part's, so the merged file's attributes are those of an unsharded run.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from elsd_core.io.h5 import (
    IMAGE_MARKER,
    PAIR_MARKER,
    ResultsFile,
    ResultsFileError,
    _empty_group,
    _open,
    image_keys,
    list_pairs,
    open_results,
    read_file_attrs,
)
from elsd_core.io.settings import MAX_DIFFS_SHOWN, settings_diff

ATOL = 1e-5
"""Two copies of a value are the same when they differ by at most this (plus 1e-5 relative)."""

CHUNK = 64
"""Groups copied per open of the output file."""

IGNORED_GROUP_ATTRS = frozenset({"elsd_version"})
"""Group attributes that may differ between two copies of the same group."""


class MergeConflict(ResultsFileError):
    """Parts that cannot be merged (other settings, a conflicting duplicate); one line."""


@dataclass
class MergeSummary:
    """What a merge did: ``copied`` groups written to the output; ``already``: groups that
    were in the output before, identical; ``duplicates``: groups found in more than one
    part, identical (copied once)."""

    parts: int = 0
    copied: int = 0
    already: int = 0
    duplicates: int = 0
    images: int = 0
    pairs: int = 0
    seconds: float = 0.0


@dataclass
class _Part:
    path: Path
    attrs: dict  # decoded (read_file_attrs)
    raw_attrs: dict  # as stored, to copy
    groups: dict  # key -> marker


def _read_part(path: Path) -> _Part:
    with open_results(path, "r") as f:
        groups = {k: IMAGE_MARKER for k in image_keys(f)}
        groups.update({k: PAIR_MARKER for k in list_pairs(f)})
        return _Part(path, read_file_attrs(f), dict(f.attrs.items()), groups)


def _settings_line(a: _Part, b: _Part) -> str | None:
    """Why ``b`` cannot join ``a`` (other settings or model), or None."""
    sa, sb = a.attrs.get("settings"), b.attrs.get("settings")
    if isinstance(sa, dict) and isinstance(sb, dict):
        diffs = settings_diff(sa, sb)
        if diffs:
            shown = "; ".join(diffs[:MAX_DIFFS_SHOWN])
            if len(diffs) > MAX_DIFFS_SHOWN:
                shown += f"; and {len(diffs) - MAX_DIFFS_SHOWN} more"
            return f"{str(b.path)!r} was made with other settings than {str(a.path)!r} ({shown})"
    elif sa != sb:
        which, other = (b, a) if sb is None else (a, b)
        return (
            f"{str(which.path)!r} holds no record of the settings that made it, "
            f"{str(other.path)!r} does; not merging results that may differ"
        )
    ma, mb = a.attrs.get("model"), b.attrs.get("model")
    if ma != mb:
        return f"{str(b.path)!r} was made with model {mb!r}, {str(a.path)!r} with {ma!r}"
    return None


def _datasets(g: h5py.Group) -> set[str]:
    """The names of a group's datasets: its data. Its sub-groups are other groups (in a
    two-image matches file the pair "a.png/b.png" lies inside the image group "a.png"),
    compared and copied on their own."""
    return {name for name in g if g.get(name, getclass=True) is not h5py.Group}


def _same(a, b) -> bool:
    """True if two HDF5 objects (groups, by their datasets and attributes, or datasets)
    hold the same data."""
    if isinstance(a, h5py.Group) != isinstance(b, h5py.Group):
        return False
    if isinstance(a, h5py.Group):
        names = _datasets(a)
        return names == _datasets(b) and _same_attrs(a, b) and all(_same(a[k], b[k]) for k in names)
    if a.shape != b.shape or a.dtype != b.dtype or not _same_attrs(a, b):
        return False
    return same_values(a[()], b[()])


def same_values(x, y) -> bool:
    """True if two arrays have one shape and equal values (floats to within float32
    rounding: :data:`ATOL`, plus 1e-5 relative)."""
    x, y = np.asarray(x), np.asarray(y)
    if x.shape != y.shape:
        return False
    if np.issubdtype(x.dtype, np.floating) and np.issubdtype(y.dtype, np.floating):
        return bool(np.allclose(x, y, rtol=1e-5, atol=ATOL, equal_nan=True))
    return bool(np.array_equal(x, y))


def _same_attrs(a, b) -> bool:
    ka = set(a.attrs) - IGNORED_GROUP_ATTRS
    if ka != set(b.attrs) - IGNORED_GROUP_ATTRS:
        return False
    return all(np.array_equal(np.asarray(a.attrs[k]), np.asarray(b.attrs[k])) for k in ka)


def _check_duplicates(sources: list[Path], groups: list[dict]) -> None:
    """Refuse a key whose copies (in several of ``sources``) differ."""
    where: dict[str, list[int]] = {}
    for i, g in enumerate(groups):
        for key in g:
            where.setdefault(key, []).append(i)
    dup = {key: idx for key, idx in where.items() if len(idx) > 1}
    if not dup:
        return
    files = {}
    try:
        for key in sorted(dup):
            idx = dup[key]
            for i in idx:
                if i not in files:
                    files[i] = open_results(sources[i], "r")
            first = files[idx[0]][key]
            for j in idx[1:]:
                if not _same(first, files[j][key]):
                    raise MergeConflict(
                        f"{key!r} differs between {str(sources[idx[0]])!r} and {str(sources[j])!r}; "
                        "not merging: remove it from one of them (or re-run that shard into a new file)"
                    )
    finally:
        for f in files.values():
            f.close()


def _copy_group(src: h5py.Group, dst_file: h5py.File, key: str, marker: str) -> None:
    """Copy one group: attributes, its datasets, the completeness marker last (its
    sub-groups are other groups, copied on their own)."""
    g = _empty_group(dst_file, key, marker)  # may be left incomplete by a merge that was killed
    for k, v in src.attrs.items():
        g.attrs[k] = v
    data = _datasets(src)
    names = sorted(n for n in data if n != marker) + ([marker] if marker in data else [])
    for name in names:
        dst_file.copy(src[name], g, name=name)


def _check_paths(output: Path, paths: list[Path]) -> None:
    """Refuse no parts, the output among the parts, a part given twice, an output that is
    not HDF5."""
    if not paths:
        raise ResultsFileError("no parts to merge")
    seen = set()
    for p in paths:
        r = p.resolve() if p.exists() else p
        if output.exists() and r == output.resolve():
            raise ResultsFileError(f"{str(p)!r} is the output file; give the parts only")
        if r in seen:
            raise ResultsFileError(f"{str(p)!r} is given twice")
        seen.add(r)
    if output.exists() and not output.is_dir() and not h5py.is_hdf5(output):
        raise ResultsFileError(
            f"{str(output)!r} exists and is not an HDF5 file; not touching it (delete it or choose another file)"
        )


def _check_settings(loaded: list[_Part], out_part: _Part | None) -> None:
    """Refuse parts (or an output holding groups) of other settings or model than the first."""
    first = loaded[0]
    for part in loaded[1:]:
        why = _settings_line(first, part)
        if why is not None:
            raise MergeConflict(why)
    if out_part is not None and out_part.groups:
        why = _settings_line(first, out_part)
        if why is not None:
            raise MergeConflict(f"{why}; merge into another output file")


def _plan(loaded: list[_Part], have: set[str], summary: MergeSummary) -> list[tuple[_Part, list[str]]]:
    """The keys to copy from each part (each key once, from the first part holding it)."""
    count: dict[str, int] = {}
    for part in loaded:
        for key in part.groups:
            count[key] = count.get(key, 0) + 1
    summary.already = len(have & set(count))
    summary.duplicates = sum(n > 1 for n in count.values())
    plan, planned = [], set(have)
    for part in loaded:
        keys = [k for k in part.groups if k not in planned]
        planned.update(keys)
        plan.append((part, keys))
    return plan


def _copy(
    output: Path,
    first: _Part,
    plan: list[tuple[_Part, list[str]]],
    summary: MergeSummary,
    on_group: Callable[[str], None] | None,
) -> None:
    """Set ``output``'s file attributes to the first part's, then copy the planned groups,
    :data:`CHUNK` per open of ``output``."""
    results = ResultsFile(output)  # creates it (and its folder) if missing
    with _open(results.path, "a") as f:
        for k in list(f.attrs):
            if k not in first.raw_attrs:
                del f.attrs[k]
        for k, v in first.raw_attrs.items():
            f.attrs[k] = v
    for part, keys in plan:
        if not keys:
            continue
        with open_results(part.path, "r") as src:
            for i in range(0, len(keys), CHUNK):
                chunk = keys[i : i + CHUNK]
                with _open(results.path, "a") as dst:
                    for key in chunk:
                        _copy_group(src[key], dst, key, part.groups[key])
                for key in chunk:
                    summary.copied += 1
                    if on_group:
                        on_group(key)


def merge_results(
    output: str | Path,
    parts: Sequence[str | Path],
    *,
    on_start: Callable[[int], None] | None = None,
    on_group: Callable[[str], None] | None = None,
) -> MergeSummary:
    """Merge the results files ``parts`` into ``output`` (created, or added to).

    Args:
        output: the merged ``.h5``; if it exists, its groups are kept (a re-run of an
            interrupted merge copies only the missing ones).
        parts: the files to merge, e.g. the shards of one run; their file attributes
            (and so the ``settings`` check of a later ``elsd detect`` into ``output``) are
            the first part's.
        on_start(n): the number of groups to copy; on_group(key): one copied.
    Returns:
        a :class:`MergeSummary`.
    Raises:
        MergeConflict: parts (or ``output``) made with other settings or model, or a
            key whose copies differ; nothing is written then.
        ResultsFileError: a part or ``output`` cannot be read or written (one line).
    """
    t0 = time.perf_counter()
    output = Path(output)
    paths = [Path(p) for p in parts]
    _check_paths(output, paths)
    loaded = [_read_part(p) for p in paths]
    out_part = _read_part(output) if output.is_file() else None
    _check_settings(loaded, out_part)
    sources = ([output] if out_part is not None else []) + paths
    _check_duplicates(sources, ([out_part.groups] if out_part is not None else []) + [p.groups for p in loaded])

    summary = MergeSummary(parts=len(paths))
    plan = _plan(loaded, set(out_part.groups) if out_part is not None else set(), summary)
    if on_start:
        on_start(sum(len(k) for _, k in plan))
    _copy(output, loaded[0], plan, summary, on_group)
    with open_results(output, "r") as f:
        summary.images, summary.pairs = len(image_keys(f)), len(list_pairs(f))
    summary.seconds = time.perf_counter() - t0
    return summary
