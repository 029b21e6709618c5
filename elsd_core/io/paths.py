"""Checks that an output path can be written, without creating anything (so that a run
refused for bad usage leaves no empty file or folder behind)."""
from __future__ import annotations

import os
from pathlib import Path


def creatable_reason(path: str | Path) -> str | None:
    """Why the missing file or folder ``path`` (and its missing parents) could not be
    created, or None if it can; creates nothing.

    Looks at the nearest existing ancestor: it must be a folder this process may write to.
    """
    anc = Path(path).parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        return f"{str(anc)!r} is not a folder"
    if not os.access(anc, os.W_OK | os.X_OK):
        return f"{str(anc)!r} is not writable"
    return None


def folder_reason(path: str | Path) -> str | None:
    """Why files could not be written under the folder ``path`` (existing or not), or None;
    creates nothing."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            return f"{str(path)!r} is not a folder"
        if not os.access(path, os.W_OK | os.X_OK):
            return f"{str(path)!r} is not writable"
        return None
    return creatable_reason(path)
