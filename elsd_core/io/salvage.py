"""Recovering a results file damaged by a kill in the middle of a write.

HDF5 has no journal: :class:`elsd_core.io.h5.ResultsFile` opens, writes and closes the file
once per batch, so the file is complete between batches, but a process killed (SIGKILL,
power loss) *while* a batch is written can leave its metadata half updated. The groups
written before are still on disk. :func:`salvage` copies every group that can still be
read whole into a new file at the same path, and keeps the damaged file beside it; a re-run
then computes only what was lost.
"""
from __future__ import annotations

import logging
from pathlib import Path

import h5py

_log = logging.getLogger(__name__)

DAMAGE = (OSError, RuntimeError, KeyError, ValueError)
"""What h5py raises on damaged metadata (for example "len not positive after adjustment
for EOA")."""


def _complete_groups(f: h5py.File, strict: bool = False) -> list[str]:
    """Keys of the groups holding a completeness marker (``lines`` or ``matches0``);
    unreadable entries are skipped (``strict``: raised)."""
    from elsd_core.io.h5 import IMAGE_MARKER, PAIR_MARKER

    out: list[str] = []

    def walk(group: h5py.Group, prefix: str) -> None:
        try:
            names = list(group)
        except DAMAGE:
            if strict:
                raise
            return
        for name in names:
            try:
                if group.get(name, getclass=True) is not h5py.Group:
                    continue
                sub = group[name]
                if IMAGE_MARKER in sub or PAIR_MARKER in sub:
                    out.append(prefix + name)
                walk(sub, prefix + name + "/")
            except DAMAGE:
                if strict:
                    raise

    walk(f, "")
    return out


def _copy_group(src: h5py.File, dst: h5py.File, key: str) -> bool:
    """Copy one complete group, leaf by leaf (its marker last); False if any part of it
    cannot be read (then nothing of it is kept)."""
    from elsd_core.io.h5 import IMAGE_MARKER, PAIR_MARKER

    try:
        g = src[key]
        data = {name: g[name][()] for name in g if isinstance(g[name], h5py.Dataset)}
        attrs = dict(g.attrs)
    except DAMAGE:
        return False
    out = dst.require_group(key)
    for k, v in attrs.items():
        out.attrs[k] = v
    markers = [n for n in (IMAGE_MARKER, PAIR_MARKER) if n in data]
    for name in [n for n in data if n not in markers] + markers:
        out.create_dataset(name, data=data[name])
    return True


def _backup_path(path: Path) -> Path:
    backup = path.with_name(path.name + ".damaged")
    n = 1
    while backup.exists():
        n += 1
        backup = path.with_name(f"{path.name}.damaged{n}")
    return backup


def salvage(path: str | Path) -> tuple[int, int, Path]:
    """Replace a damaged results file by a new one with every group that can be read whole.

    The damaged file is renamed to ``<name>.damaged`` (``.damaged2``, ... if taken) and kept.

    Returns:
        ``(groups kept, groups found, path of the damaged copy)``.
    """
    from elsd_core.io.h5 import ResultsFileError

    path = Path(path)
    try:
        src = h5py.File(path, "r")
    except DAMAGE as e:
        raise ResultsFileError(f"{str(path)!r} is damaged beyond repair ({e}); delete it or choose "
                               "another file") from None
    src.close()
    backup = _backup_path(path)
    path.rename(backup)
    kept = found = 0
    with h5py.File(backup, "r") as src, h5py.File(path, "w") as dst:
        try:
            for k, v in dict(src.attrs).items():
                dst.attrs[k] = v
        except DAMAGE:
            pass
        keys = _complete_groups(src)
        found = len(keys)
        for key in keys:
            kept += _copy_group(src, dst, key)
    _log.warning("%r was damaged (a run killed while writing it?): kept %d of its %d groups in a new "
                 "file; the damaged file is at %r", str(path), kept, found, str(backup))
    return kept, found, backup
