"""Recovering a results file damaged by a kill in the middle of a write.

HDF5 has no journal: :class:`elsd_core.io.h5.ResultsFile` opens, writes and closes the file
once per batch, so the file is complete between batches, but a process killed (SIGKILL,
power loss) *while* a batch is written can leave its metadata half updated. The groups
written before are still on disk. :func:`salvage` copies every group that can still be
read whole into a new file at the same path, and keeps the damaged file beside it; a re-run
then computes only what was lost.

A file that HDF5 refuses to open at all (cut short, "truncated file: eof = ...", or with a
damaged superblock) holds no group that can be read: it is kept beside a new, empty file
in the same way, and the re-run computes everything.
"""

from __future__ import annotations

import logging
from pathlib import Path

import h5py

from elsd_core.io.errors import ResultsFileError, hdf5_reason, is_damage
from elsd_core.io.markers import IMAGE_MARKER, PAIR_MARKER

_log = logging.getLogger(__name__)

DAMAGE = (OSError, RuntimeError, KeyError, ValueError)
"""What h5py raises on damaged metadata (for example "len not positive after adjustment
for EOA")."""


def _complete_groups(f: h5py.File, strict: bool = False) -> list[str]:
    """Keys of the groups holding a completeness marker (``lines`` or ``matches0``);
    unreadable entries are skipped (``strict``: raised)."""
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


def _unopenable_reason(path: Path) -> str | None:
    """HDF5's reason for refusing to open the damaged file ``path`` at all (e.g.
    "truncated file: eof = ..."), or None if it opens.

    Raises:
        ResultsFileError: it cannot be opened for a system error (permissions, I/O), not
            for damage; nothing is moved then.
    """
    try:
        h5py.File(path, "r").close()
    except DAMAGE as e:
        if not is_damage(e):
            raise ResultsFileError(f"cannot open {str(path)!r}: {e}") from None
        return hdf5_reason(str(e))
    return None


def salvage(path: str | Path) -> tuple[int, int, Path]:
    """Replace a damaged results file by a new one with every group that can be read whole.

    The damaged file is renamed to ``<name>.damaged`` (``.damaged2``, ... if taken) and kept.
    A file HDF5 cannot open at all gives a new, empty file (``(0, 0, backup)``).

    Returns:
        ``(groups kept, groups found, path of the damaged copy)``.
    Raises:
        ResultsFileError: the file cannot be opened for a system error (one line).
    """
    path = Path(path)
    reason = _unopenable_reason(path)
    backup = _backup_path(path)
    path.rename(backup)
    if reason is not None:
        h5py.File(path, "w").close()
        _log.warning(
            "%r was damaged (%s) and HDF5 cannot open it: none of its groups could be kept; "
            "a new file is started, the damaged file is at %r",
            str(path),
            reason,
            str(backup),
        )
        return 0, 0, backup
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
    _log.warning(
        "%r was damaged (a run killed while writing it?): kept %d of its %d groups in a new "
        "file; the damaged file is at %r",
        str(path),
        kept,
        found,
        str(backup),
    )
    return kept, found, backup
