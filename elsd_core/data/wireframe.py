"""Wireframe (Huang et al. 2018) annotations, in both forms in common use.

- L-CNN "raw": ``train.json`` / ``valid.json``, each a list of
  ``{"filename", "lines": [[x1, y1, x2, y2], ...]}``; images in ``images/``.
- HAWP: ``train.json`` with ``filename, height, width, junctions [[x, y]],
  edges_positive [[i, j]], edges_negative``; ``test.json`` with
  ``filename, height, width, lines [[x1, y1, x2, y2]], junc``; images in ``images/``.

The form is told apart by the keys of the entries. Coordinates are original-image pixels
and are kept as they are. :class:`Sample` is shared with the YorkUrban loader.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

LCNN_KEYS = frozenset({"filename", "lines"})
HAWP_TRAIN_KEYS = frozenset({"filename", "height", "width", "junctions", "edges_positive"})
HAWP_TEST_KEYS = frozenset({"filename", "height", "width", "lines"})

# split -> annotation files tried in order (L-CNN raw name first, then HAWP's)
SPLIT_FILES = {"test": ("valid.json", "test.json"), "valid": ("valid.json", "test.json"), "train": ("train.json",)}


class DatasetError(Exception):
    """A data root or annotation file that cannot be used; ``str(e)`` is one line."""


@dataclass
class Sample:
    """One annotated image.

    Attributes:
        key: image path relative to the data root, ``/``-separated (the results-file key).
        image: path of the image file.
        lines: (N, 2, 2) float32 GT segments, xy in original pixels.
        image_size: (w, h); from the annotation when it has one, else read from the image
            file's header on first access.
    """

    key: str
    image: Path
    lines: np.ndarray
    _size: tuple[int, int] | None = field(default=None, repr=False)

    @property
    def image_size(self) -> tuple[int, int]:
        if self._size is None:
            self._size = image_file_size(self.image)
        return self._size

    def load_image(self) -> np.ndarray | None:
        """(H, W, 3) uint8 RGB, or None if the file cannot be decoded."""
        return read_image(self.image)

    def read(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB, the pixels of :meth:`load_image`.

        Raises:
            ImageError: the file cannot be read, or is damaged (a truncated JPEG or PNG,
                which OpenCV decodes without a word): a one-line reason.
        """
        import cv2

        from elsd_core.data.images import read_checked

        return cv2.cvtColor(read_checked(self.image), cv2.COLOR_BGR2RGB)


def read_image(path: str | Path) -> np.ndarray | None:
    """Decode an image with OpenCV (EXIF orientation ignored) -> (H, W, 3) uint8 RGB or None."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        return None
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def image_file_size(path: str | Path) -> tuple[int, int]:
    """(w, h) of an image file from its header (falls back to decoding)."""
    try:
        from PIL import Image

        with Image.open(path) as im:
            return tuple(int(v) for v in im.size)
    except Exception:
        img = read_image(path)
        if img is None:
            raise DatasetError(f"cannot read image {path}") from None
        return img.shape[1], img.shape[0]


def _as_lines(values, what: str) -> np.ndarray:
    arr = np.asarray(values, np.float32)
    if arr.size == 0:
        return np.zeros((0, 2, 2), np.float32)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise DatasetError(f"{what}: expected [[x1, y1, x2, y2], ...], got shape {arr.shape}")
    return arr.reshape(-1, 2, 2)


def annotation_form(entry: dict) -> str:
    """``"lcnn"``, ``"hawp_train"`` or ``"hawp_test"`` from an entry's keys."""
    keys = set(entry) if isinstance(entry, dict) else set()
    if HAWP_TRAIN_KEYS <= keys:
        return "hawp_train"
    if HAWP_TEST_KEYS <= keys:
        return "hawp_test"
    if LCNN_KEYS <= keys:
        return "lcnn"
    raise DatasetError(
        f"unknown annotation form with keys {sorted(keys)}: expected L-CNN raw "
        f"{sorted(LCNN_KEYS)}, HAWP train {sorted(HAWP_TRAIN_KEYS)} or HAWP test "
        f"{sorted(HAWP_TEST_KEYS)}"
    )


def entry_lines(entry: dict, form: str) -> np.ndarray:
    """(N, 2, 2) float32 GT segments of one entry."""
    name = entry.get("filename", "?")
    if form == "hawp_train":
        junctions = np.asarray(entry["junctions"], np.float32).reshape(-1, 2)
        edges = np.asarray(entry["edges_positive"], np.int64).reshape(-1, 2)
        if len(edges) and (edges.min() < 0 or edges.max() >= len(junctions)):
            raise DatasetError(f"{name}: edges_positive index outside junctions")
        return junctions[edges].reshape(-1, 2, 2)
    return _as_lines(entry["lines"], name)


def parse_annotations(entries: list, root: Path, images_dir: Path) -> list[Sample]:
    """Samples of a list of annotation entries (any supported form, one form per file)."""
    if not isinstance(entries, list):
        raise DatasetError(f"expected a JSON list of entries, got {type(entries).__name__}")
    samples = []
    form = annotation_form(entries[0]) if entries else "lcnn"
    for e in entries:
        image = images_dir / e["filename"]
        size = (int(e["width"]), int(e["height"])) if form.startswith("hawp") else None
        try:
            key = image.relative_to(root).as_posix()
        except ValueError:
            key = Path(e["filename"]).as_posix()
        samples.append(Sample(key, image, entry_lines(e, form), size))
    return samples


def annotation_file(root: Path, split: str) -> Path:
    """The annotation file of a split under ``root`` (or ``root`` itself if it is a file)."""
    if root.is_file():
        return root
    if split not in SPLIT_FILES:
        raise DatasetError(f"unknown split {split!r}; choose from {', '.join(SPLIT_FILES)}")
    for name in SPLIT_FILES[split]:
        if (root / name).is_file():
            return root / name
    expected = " or ".join(SPLIT_FILES[split])
    raise DatasetError(
        f"no Wireframe {split} annotations in {root}: expected {expected} "
        f"(L-CNN raw or HAWP form) beside an images/ folder"
    )


def load_wireframe(root: str | Path, split: str = "test") -> list[Sample]:
    """Samples of one split of a Wireframe-format dataset.

    Args:
        root: folder holding the annotation JSON and ``images/`` (or the JSON file itself).
        split: ``test`` (= ``valid``: ``valid.json``, else ``test.json``) or ``train``.
    Returns:
        list of :class:`Sample` in file order.
    Raises:
        DatasetError: one-line message naming the files that were expected.
    """
    root = Path(root)
    if not root.exists():
        raise DatasetError(f"data root {root} does not exist")
    path = annotation_file(root, split)
    base = path.parent
    images_dir = base / "images"
    if not images_dir.is_dir():
        raise DatasetError(f"no images/ folder beside {path} (expected {images_dir})")
    try:
        entries = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"cannot read {path}: {e}") from None
    try:
        return parse_annotations(entries, base, images_dir)
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{path}: malformed entry ({type(e).__name__}: {e})") from None
