"""Errors of results files, and how h5py's messages are read to raise them (shared by
:mod:`elsd_core.io.h5` and :mod:`elsd_core.io.salvage`)."""

from __future__ import annotations


class ResultsFileError(Exception):
    """A results file that cannot be opened or written; ``str(e)`` is one line."""


class DamagedFileError(ResultsFileError):
    """An HDF5 file that HDF5 cannot open because its contents are damaged (for example
    truncated by a kill during a write); :class:`elsd_core.io.h5.ResultsFile` recovers what
    it can (:func:`elsd_core.io.salvage.salvage`)."""


def is_damage(e: Exception) -> bool:
    """True if HDF5 refused the (existing, HDF5) file for what it holds, not for a system
    error: those carry an errno (permissions, a read-only disk, I/O errors, locks)."""
    return getattr(e, "errno", None) is None and "errno =" not in str(e)


def hdf5_reason(msg: str) -> str:
    """HDF5's reason in an h5py message: "truncated file: eof = ..." of
    "Unable to synchronously open file (truncated file: eof = ...)"."""
    head, sep, rest = msg.partition("(")
    if sep and rest.endswith(")") and "open file" in head:
        return rest[:-1]
    return msg


class MissingDescriptorsError(ResultsFileError):
    """A features file (or some of its images) without the descriptors that matching or
    tracking needs; ``str(e)`` is one line."""
