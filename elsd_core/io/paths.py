"""Checks that an output path can be written, without leaving anything behind (so that a
run refused for bad usage leaves no empty file or folder).

``os.access`` is not enough: for root it says yes to every folder, ``/proc`` included, so
the checks create (and at once remove) a probe entry in the nearest existing folder.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def _probe(folder: Path) -> str | None:
    """Why nothing can be created in the existing folder ``folder``, or None."""
    try:
        probe = tempfile.mkdtemp(prefix=".elsd-probe-", dir=folder)
    except OSError:
        return f"{str(folder)!r} is not writable"
    try:
        os.rmdir(probe)
    except OSError:  # pragma: no cover - removed by someone else
        pass
    return None


def creatable_reason(path: str | Path) -> str | None:
    """Why the missing file or folder ``path`` (and its missing parents) could not be
    created, or None if it can; leaves nothing behind.

    Looks at the nearest existing ancestor: it must be a folder this process may write to.
    """
    anc = Path(path).parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        return f"{str(anc)!r} is not a folder"
    if not os.access(anc, os.W_OK | os.X_OK):
        return f"{str(anc)!r} is not writable"
    return _probe(anc)


def folder_reason(path: str | Path) -> str | None:
    """Why files could not be written under the folder ``path`` (existing or not), or None;
    leaves nothing behind."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            return f"{str(path)!r} is not a folder"
        if not os.access(path, os.W_OK | os.X_OK):
            return f"{str(path)!r} is not writable"
        return _probe(path)
    return creatable_reason(path)


def file_reason(path: str | Path) -> str | None:
    """Why the file ``path`` (existing or not) could not be written, or None; leaves
    nothing behind (an existing file is not changed)."""
    path = Path(path)
    if path.is_dir():
        return f"{str(path)!r} is a folder"
    if path.exists():
        try:
            with open(path, "ab"):
                pass
        except OSError as e:
            return f"{str(path)!r} is not writable ({e.strerror or type(e).__name__})"
        return None
    return creatable_reason(path)
