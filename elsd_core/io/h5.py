"""HDF5 results files, in the style of hloc.

Layout (documented in docs/conventions.md):

- one group per image, keyed by the image path relative to its input root (a key with
  ``/`` becomes nested groups, as in hloc), holding
  ``lines`` (N, 2, 2) float32 xy in original pixels, ``scores`` (N,) float32 and optionally
  ``descriptors`` (N, D) float32; attributes ``image_size`` (w, h), ``model``,
  ``elsd_version``;
- one group per image pair, keyed ``pair_key(name0, name1)``, holding ``matches0`` (N0,)
  int32 (-1 = unmatched) and ``matching_scores0`` (N0,) float32;
- file attributes describe what made the file (e.g. the model config as JSON).
- files of other programs are read too: an image group needs only ``lines``
  (:func:`read_features` gives None for a missing ``scores`` or ``image_size``).

Crash safety: :class:`ResultsFile` opens the file, writes one batch and closes it again,
so between batches the file on disk is always complete and closed, and a run killed (even
with SIGKILL) between two writes leaves it readable by any HDF5 reader. HDF5 has no
journal: a kill *during* a write can leave the file's metadata half updated. Opening such a
file with :class:`ResultsFile` (what a re-run does) recovers every complete group into a
new file and keeps the damaged one beside it (:mod:`elsd_core.io.salvage`). Files use the
default (oldest compatible) format, so that older h5py/HDF5 builds and
other tools read them, and their superblock has no "file open" flag that a kill would leave
set.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from elsd_core import __version__
from elsd_core.io.errors import DamagedFileError, ResultsFileError, hdf5_reason, is_damage
from elsd_core.io.markers import IMAGE_MARKER, PAIR_MARKER
from elsd_core.io.paths import creatable_reason
from elsd_core.io.salvage import salvage

_log = logging.getLogger(__name__)


def pair_key(name0: str, name1: str) -> str:
    """Group name of a pair (hloc's convention): ``"a-b.png/c.png"`` for ``a/b.png``, ``c.png``."""
    return "/".join((name0.replace("/", "-"), name1.replace("/", "-")))


def colliding_pairs(pairs: Iterable[tuple[str, str]]) -> list[tuple[tuple[str, str], tuple[str, str]]]:
    """Distinct pairs that :func:`pair_key` gives the same group (``a/b.png`` and
    ``a-b.png`` with the same partner): written to one file, the later would replace the
    earlier. Returns ``(first, second)`` for each such clash, in the order of ``pairs``."""
    first: dict[str, tuple[str, str]] = {}
    clashes = []
    for pair in pairs:
        pair = (pair[0], pair[1])
        seen = first.setdefault(pair_key(*pair), pair)
        if seen != pair:
            clashes.append((seen, pair))
    return clashes


def _visit_groups(f: h5py.File, marker: str) -> list[str]:
    # A manual walk over groups only: several times faster than visititems, which also
    # visits every dataset (matters for files with thousands of images).
    names: list[str] = []

    def walk(group: h5py.Group, prefix: str) -> None:
        for name in group:
            if group.get(name, getclass=True) is not h5py.Group:
                continue
            sub = group[name]
            if marker in sub:
                names.append(prefix + name)
            walk(sub, prefix + name + "/")

    walk(f, "")
    return sorted(names)


def image_keys(f: h5py.File) -> list[str]:
    """Keys of all (complete) image groups in an open file, sorted (not image files on
    disk: :func:`elsd_core.data.images.list_images` lists those)."""
    return _visit_groups(f, IMAGE_MARKER)


def list_pairs(f: h5py.File) -> list[str]:
    """Keys of all pair groups in an open file."""
    return _visit_groups(f, PAIR_MARKER)


def has_image(f: h5py.File, key: str) -> bool:
    """True if ``key`` holds a complete image group."""
    return key in f and isinstance(f[key], h5py.Group) and IMAGE_MARKER in f[key]


def _empty_group(f: h5py.File, key: str, marker: str) -> h5py.Group:
    """The group ``key``, created if missing, else emptied of its datasets (``marker``
    first, so that a kill leaves it unlisted) and attributes. Its sub-groups are other
    groups and are kept: in a two-image matches file the pair ``a.png/b.png`` lies inside
    the image group ``a.png``, so rewriting ``a.png`` must not drop it."""
    if key not in f:
        return f.create_group(key)
    if f.get(key, getclass=True) is not h5py.Group:
        del f[key]
        return f.create_group(key)
    g = f[key]
    names = [n for n in g if g.get(n, getclass=True) is not h5py.Group]
    for name in sorted(names, key=lambda n: n != marker):
        del g[name]
    for name in list(g.attrs):
        del g.attrs[name]
    return g


def write_features(
    f: h5py.File,
    key: str,
    lines: np.ndarray,
    scores: np.ndarray,
    image_size: tuple[int, int],
    descriptors: np.ndarray | None = None,
    model: str = "",
    overwrite: bool = True,
) -> None:
    """Write one image's results.

    Args:
        f: file open for writing.
        key: image name (relative path).
        lines: (N, 2, 2) xy in original pixels; scores: (N,);
        descriptors: optional (N, D); image_size: (w, h).
    """
    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    scores = np.asarray(scores, np.float32).reshape(-1)
    if len(lines) != len(scores):
        raise ValueError(f"{len(lines)} lines but {len(scores)} scores for {key!r}")
    if has_image(f, key) and not overwrite:
        raise FileExistsError(f"{key!r} already in {f.filename}")
    g = _empty_group(f, key, IMAGE_MARKER)
    # Write the marker dataset last, so a group interrupted mid-write is not listed.
    g.attrs["image_size"] = np.asarray(image_size, np.int64)
    g.attrs["model"] = model
    g.attrs["elsd_version"] = __version__
    g.create_dataset("scores", data=scores)
    if descriptors is not None:
        descriptors = np.asarray(descriptors, np.float32)
        # (0, D) stays (0, D): numpy cannot infer -1 from zero elements.
        descriptors = descriptors.reshape(len(lines), descriptors.shape[-1] if descriptors.ndim == 2 else -1)
        g.create_dataset("descriptors", data=descriptors)
    g.create_dataset(IMAGE_MARKER, data=lines)


def read_features(f: h5py.File, key: str) -> dict:
    """Read one image group: dict with ``lines`` (as stored: (N,2,2) in elsd's files),
    ``scores`` (N,), optional ``descriptors`` (N,D), ``image_size`` (w,h), ``model``,
    ``elsd_version``.

    Only ``lines`` is required, so that files of other programs can be read (see
    docs/conventions.md): ``scores`` and ``image_size`` are None when the group has none,
    ``model`` and ``elsd_version`` are then "".
    """
    if not has_image(f, key):
        raise KeyError(f"no image {key!r} in {f.filename}")
    g = f[key]
    size = g.attrs.get("image_size")
    out = {
        "lines": g["lines"][()],
        "scores": g["scores"][()] if "scores" in g else None,
        "image_size": tuple(int(v) for v in np.ravel(size)) if size is not None else None,
        "model": str(g.attrs.get("model", "")),
        "elsd_version": str(g.attrs.get("elsd_version", "")),
    }
    if "descriptors" in g:
        out["descriptors"] = g["descriptors"][()]
    return out


def write_matches(
    f: h5py.File,
    name0: str,
    name1: str,
    matches0: np.ndarray,
    scores0: np.ndarray,
    attrs: dict | None = None,
) -> None:
    """Write one pair: ``matches0`` (N0,) int32 with -1 = unmatched, ``matching_scores0`` (N0,),
    and ``attrs`` as group attributes (e.g. the match quality of ``elsd match``)."""
    key = pair_key(name0, name1)
    g = _empty_group(f, key, PAIR_MARKER)
    g.attrs["name0"] = name0
    g.attrs["name1"] = name1
    for k, v in (attrs or {}).items():
        g.attrs[k] = v
    g.create_dataset("matching_scores0", data=np.asarray(scores0, np.float32))
    g.create_dataset(PAIR_MARKER, data=np.asarray(matches0, np.int32))


def stored_pair(f: h5py.File, key: str) -> tuple[str, str] | None:
    """The ``(name0, name1)`` that the pair group ``key`` records (:func:`write_matches`),
    or None when it records none (files of older versions)."""
    attrs = f[key].attrs
    if "name0" not in attrs or "name1" not in attrs:
        return None
    return tuple(v.decode() if isinstance(v, bytes) else str(v) for v in (attrs["name0"], attrs["name1"]))


def read_matches(f: h5py.File, name0: str, name1: str) -> tuple[np.ndarray, np.ndarray]:
    """``(matches0 (N0,), matching_scores0 (N0,))`` of a pair."""
    key = pair_key(name0, name1)
    if key not in f or PAIR_MARKER not in f[key]:
        raise KeyError(f"no pair ({name0!r}, {name1!r}) in {f.filename}")
    g = f[key]
    return g["matches0"][()], g["matching_scores0"][()]


def read_all_features(path: str | Path, keys: Iterable[str] | None = None) -> dict[str, dict]:
    """Every (or the given) image group of a file, as ``{key: read_features(...)}``."""
    with h5py.File(path, "r") as f:
        names = list(keys) if keys is not None else image_keys(f)
        return {k: read_features(f, k) for k in names}


def write_file_attrs(f: h5py.File, **attrs: Any) -> None:
    """Set file attributes; dicts and lists are stored as JSON strings, None is skipped.

    Always also sets ``elsd_version``.
    """
    f.attrs["elsd_version"] = __version__
    for k, v in attrs.items():
        if v is None:
            continue
        f.attrs[k] = json.dumps(v, sort_keys=True, default=str) if isinstance(v, (dict, list)) else v


def read_file_attrs(f: h5py.File) -> dict[str, Any]:
    """File attributes; values that are JSON objects (e.g. ``config``) are decoded."""
    out: dict[str, Any] = {}
    for k, v in f.attrs.items():
        if isinstance(v, bytes):
            v = v.decode()
        if isinstance(v, str) and v[:1] in "{[":
            try:
                v = json.loads(v)
            except ValueError:
                pass
        elif isinstance(v, np.generic):
            v = v.item()
        out[k] = v
    return out


LOCK_WAIT_SECONDS = 30.0
"""How long a write waits for another process (e.g. a notebook reading the file) to let go."""


def _open(path: Path, mode: str) -> h5py.File:
    """Open ``path``; a write waits up to :data:`LOCK_WAIT_SECONDS` for another program
    holding the file, saying at once (a logged warning) that it waits and why."""
    wait = LOCK_WAIT_SECONDS if mode != "r" else 0.0
    deadline = time.monotonic() + wait
    warned = False
    while True:
        try:
            return _open_once(path, mode)
        except ResultsFileError as e:
            if "open in another program" not in str(e) or wait <= 0:
                raise
            if time.monotonic() > deadline:
                raise ResultsFileError(
                    f"{str(path)!r} is open in another program and was not released within "
                    f"{wait:g} s (close it there, or use another file)"
                ) from None
            if not warned:
                _log.warning(
                    "%r is open in another program (it holds the HDF5 file lock); "
                    "waiting up to %g s for it to be closed",
                    str(path),
                    wait,
                )
                warned = True
            time.sleep(0.05)


def _open_once(path: Path, mode: str) -> h5py.File:
    try:
        return h5py.File(path, mode)
    except FileNotFoundError:
        if mode != "r":  # e.g. a folder such as /proc that refuses new files
            raise ResultsFileError(f"cannot create {str(path)!r}: the folder does not accept new files") from None
        raise ResultsFileError(f"{str(path)!r} does not exist") from None
    except (OSError, ValueError) as e:
        msg = str(e)
        if "already open" in msg.lower():
            raise ResultsFileError(f"{str(path)!r} is already open in this program; close it first") from None
        if _is_lock_error(e):
            raise ResultsFileError(
                f"{str(path)!r} is open in another program (close it there, or use another file)"
            ) from None
        if path.exists() and not h5py.is_hdf5(path):
            if mode == "r":
                raise ResultsFileError(f"{str(path)!r} is not an HDF5 results file") from None
            raise _not_hdf5(path) from None
        if path.exists() and is_damage(e):
            raise DamagedFileError(f"{str(path)!r} is damaged ({hdf5_reason(msg)})") from None
        if path.exists():
            raise ResultsFileError(f"cannot open {str(path)!r}: {msg}") from None
        raise ResultsFileError(f"cannot create {str(path)!r}: {msg}") from None


def _is_lock_error(e: Exception) -> bool:
    """True if HDF5 could not take the file lock (another program holds the file): it
    says "unable to lock file, errno = 11" (EAGAIN), which h5py raises as
    BlockingIOError. Other messages that merely contain "lock" are not lock errors: a
    truncated file's names the superblock, "sblock->base_addr"."""
    return isinstance(e, BlockingIOError) or "unable to lock file" in str(e).lower()


def open_results(path: str | Path, mode: str = "r") -> h5py.File:
    """``h5py.File(path, mode)`` with one-line :class:`ResultsFileError` messages."""
    return _open(Path(path), mode)


def _not_hdf5(path: Path) -> ResultsFileError:
    return ResultsFileError(
        f"{str(path)!r} exists and is not an HDF5 file; not touching it (delete it or choose another file)"
    )


def check_output(path: str | Path) -> None:
    """Check that ``path`` can be written as a results file, creating nothing.

    Raises:
        ResultsFileError: (one line) ``path`` is a folder, an existing file that is not
            HDF5 or cannot be opened for writing, or cannot be created.
    """
    path = Path(path)
    if path.is_dir():
        raise ResultsFileError(f"{str(path)!r} is a folder; give a .h5 file path")
    if path.exists():
        if not h5py.is_hdf5(path):
            raise _not_hdf5(path)
        try:
            with _open(path, "a"):
                return
        except DamagedFileError:
            pass  # recovered when opened (ResultsFile): a new file beside the damaged one
    reason = creatable_reason(path)
    if reason is not None:
        raise ResultsFileError(f"cannot create {str(path)!r}: {reason}")


class ResultsFile:
    """Append-only writer of a results file that survives being killed.

    Each :meth:`write_images` / :meth:`write_pairs` call opens the file, writes and closes
    it, so the file is complete and closed between calls.

    Args:
        path: the ``.h5`` file; created (with its parent folders) if missing.
        new: start a new file: an existing HDF5 file at ``path`` is emptied (its groups
            and attributes dropped: their keys are kept in ``dropped_images`` and
            ``dropped_pairs``); any other existing file is never touched.
        attrs: file attributes to set (see :func:`write_file_attrs`).
    Raises:
        ResultsFileError: the path cannot be created or is not an HDF5 file.
    """

    def __init__(self, path: str | Path, *, new: bool = False, **attrs: Any):
        self.path = Path(path)
        if self.path.is_dir():
            raise ResultsFileError(f"{str(self.path)!r} is a folder; give a .h5 file path")
        if new and self.path.exists() and not h5py.is_hdf5(self.path):
            raise _not_hdf5(self.path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, NotADirectoryError):
            raise ResultsFileError(
                f"cannot create {str(self.path)!r}: {str(self.path.parent)!r} is not a folder"
            ) from None
        except OSError as e:
            raise ResultsFileError(f"cannot create {str(self.path)!r}: {e.strerror}") from None
        self.dropped_images: set[str] = set()
        self.dropped_pairs: set[str] = set()
        if new and self.path.is_file():
            self._note_dropped()
        try:
            self._read_contents(new, attrs)
        except (DamagedFileError, RuntimeError, KeyError, ValueError):  # damaged by a kill during a write
            salvage(self.path)
            self._read_contents(new, attrs)
        self.write_seconds = 0.0

    def _note_dropped(self) -> None:
        """``dropped_images`` / ``dropped_pairs``: the groups of the file that ``new``
        drops (none known if it cannot be read)."""
        try:
            with _open(self.path, "r") as f:
                self.dropped_images = set(image_keys(f))
                self.dropped_pairs = set(list_pairs(f))
        except (DamagedFileError, ResultsFileError, OSError, RuntimeError, KeyError, ValueError):
            pass

    def _read_contents(self, new: bool, attrs: dict) -> None:
        with _open(self.path, "w" if new else "a") as f:
            self.images = set(image_keys(f))
            self.pairs = set(list_pairs(f))
            self.attrs = read_file_attrs(f)
            if attrs:
                write_file_attrs(f, **attrs)

    def set_attrs(self, **attrs: Any) -> None:
        """Set file attributes (see :func:`write_file_attrs`)."""
        with _open(self.path, "a") as f:
            write_file_attrs(f, **attrs)
        self.attrs = {**self.attrs, **attrs}

    def read_images(self, keys: Iterable[str]) -> dict[str, dict]:
        """``{key: read_features(...)}`` of image groups in the file (opened for this call)."""
        with _open(self.path, "r") as f:
            return {k: read_features(f, k) for k in keys}

    def write_images(self, records: Iterable[dict], model: str = "") -> None:
        """Write image groups; each record has ``key``, ``lines``, ``scores``,
        ``image_size`` and optionally ``descriptors`` (see :func:`write_features`)."""
        records = list(records)
        if not records:
            return
        t = time.perf_counter()
        with _open(self.path, "a") as f:
            for r in records:
                write_features(
                    f,
                    r["key"],
                    r["lines"],
                    r["scores"],
                    r["image_size"],
                    descriptors=r.get("descriptors"),
                    model=model,
                )
                self.images.add(r["key"])
        self.write_seconds += time.perf_counter() - t

    def write_pairs(self, records: Iterable[tuple]) -> None:
        """Write pair groups from ``(name0, name1, matches0, scores0)`` tuples, or
        ``(name0, name1, matches0, scores0, attrs)`` (group attributes)."""
        records = list(records)
        if not records:
            return
        t = time.perf_counter()
        with _open(self.path, "a") as f:
            for name0, name1, m, s, *attrs in records:
                write_matches(f, name0, name1, m, s, attrs[0] if attrs else None)
                self.pairs.add(pair_key(name0, name1))
        self.write_seconds += time.perf_counter() - t
