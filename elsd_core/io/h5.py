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

Every write closes the group before returning and callers flush after each image, so a
killed run leaves every finished image readable.
"""
from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import h5py
import numpy as np

from elsd_core import __version__

IMAGE_MARKER = "lines"
PAIR_MARKER = "matches0"


def pair_key(name0: str, name1: str) -> str:
    """Group name of a pair (hloc's convention): ``"a-b.png/c.png"`` for ``a/b.png``, ``c.png``."""
    return "/".join((name0.replace("/", "-"), name1.replace("/", "-")))


def _visit_groups(f: h5py.File, marker: str) -> list[str]:
    names: list[str] = []

    def visit(name, obj):
        if isinstance(obj, h5py.Group) and marker in obj:
            names.append(name)

    f.visititems(visit)
    return sorted(names)


def list_images(f: h5py.File) -> list[str]:
    """Keys of all image groups in an open file."""
    return _visit_groups(f, IMAGE_MARKER)


def list_pairs(f: h5py.File) -> list[str]:
    """Keys of all pair groups in an open file."""
    return _visit_groups(f, PAIR_MARKER)


def has_image(f: h5py.File, key: str) -> bool:
    """True if ``key`` holds a complete image group."""
    return key in f and isinstance(f[key], h5py.Group) and IMAGE_MARKER in f[key]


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
    if key in f:
        if not overwrite:
            raise FileExistsError(f"{key!r} already in {f.filename}")
        del f[key]
    # Write the marker dataset last, so a group interrupted mid-write is not listed.
    g = f.create_group(key)
    g.attrs["image_size"] = np.asarray(image_size, np.int64)
    g.attrs["model"] = model
    g.attrs["elsd_version"] = __version__
    g.create_dataset("scores", data=scores)
    if descriptors is not None:
        descriptors = np.asarray(descriptors, np.float32).reshape(len(lines), -1)
        g.create_dataset("descriptors", data=descriptors)
    g.create_dataset(IMAGE_MARKER, data=lines)


def read_features(f: h5py.File, key: str) -> dict:
    """Read one image group: dict with ``lines`` (N,2,2), ``scores`` (N,), optional
    ``descriptors`` (N,D), ``image_size`` (w,h), ``model``, ``elsd_version``."""
    if not has_image(f, key):
        raise KeyError(f"no image {key!r} in {f.filename}")
    g = f[key]
    out = {
        "lines": g["lines"][()],
        "scores": g["scores"][()],
        "image_size": tuple(int(v) for v in g.attrs["image_size"]),
        "model": str(g.attrs.get("model", "")),
        "elsd_version": str(g.attrs.get("elsd_version", "")),
    }
    if "descriptors" in g:
        out["descriptors"] = g["descriptors"][()]
    return out


def write_matches(
    f: h5py.File, name0: str, name1: str, matches0: np.ndarray, scores0: np.ndarray
) -> None:
    """Write one pair: ``matches0`` (N0,) int32 with -1 = unmatched, ``matching_scores0`` (N0,)."""
    key = pair_key(name0, name1)
    if key in f:
        del f[key]
    g = f.create_group(key)
    g.attrs["name0"] = name0
    g.attrs["name1"] = name1
    g.create_dataset("matching_scores0", data=np.asarray(scores0, np.float32))
    g.create_dataset(PAIR_MARKER, data=np.asarray(matches0, np.int32))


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
        names = list(keys) if keys is not None else list_images(f)
        return {k: read_features(f, k) for k in names}
