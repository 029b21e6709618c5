"""Listing and decoding images for inference.

Listing (:func:`list_images`): inputs are files, folders (``recursive`` descends into
sub-folders) or glob patterns. Each image gets a *key*, its path relative to the input root
it was found under, with ``/`` separators: ``photos/a/x.jpg`` found under ``photos/`` is
``a/x.jpg``, a file given directly is its file name. Hidden files (``.*``, e.g. macOS
``._x.jpg``) are skipped in folders. Keys are results-file group names.

Decoding (:func:`decode_image`) always gives an (H, W, 3) uint8 RGB array:

- grayscale -> 3 channels; RGBA / gray+alpha -> alpha dropped (not composited);
- 16-bit -> scaled to 8-bit over the full range (``v * 255 / 65535``); float images are
  taken as [0, 1] and clipped;
- **EXIF orientation is ignored**: coordinates always refer to the pixel grid as stored in
  the file (as COLMAP and hloc's default reader with ``IMREAD_IGNORE_ORIENTATION`` do), so
  results never depend on metadata;
- images smaller than :data:`MIN_SIZE` pixels on a side are rejected; so are truncated
  JPEGs and PNGs and PNGs with a chunk CRC error (checked before decoding, so libpng does
  not print its own error);
- OpenCV's logging is silenced while decoding (restored afterwards): a bad image gives
  only the one-line reason of its :class:`ImageError`;
- images with more than ``max_pixels`` pixels are decoded at a reduced resolution (JPEG's
  scaled decoding, which never holds the full image, else a resize after decoding); the
  caller gets the ``original_size`` too and maps coordinates back to original pixels.

:func:`iter_images` decodes in a thread pool (OpenCV releases the GIL) with bounded
prefetch and yields results in input order, so memory stays flat for any folder size.
"""

from __future__ import annotations

import contextlib
import glob
import os
import struct
import threading
import zlib
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

IMAGE_EXTENSIONS = frozenset(
    ".jpg .jpeg .jpe .png .bmp .dib .tif .tiff .webp .pgm .ppm .pnm .pbm .jp2 .exr .hdr".split()
)
MIN_SIZE = 8
"""Smallest accepted width and height, in pixels."""
DEFAULT_MAX_PIXELS = 4096 * 4096
"""Images above this many pixels are decoded at a reduced resolution."""
HARD_MAX_PIXELS = 400_000_000
"""Non-JPEG images above this many pixels are refused (decoding would need > 1 GB)."""

_GLOB_CHARS = set("*?[")


class ImageError(Exception):
    """An image that cannot be used; ``str(e)`` is a one-line reason."""


class InputError(Exception):
    """A command-line input (path or pattern) that matches nothing."""


@dataclass(frozen=True)
class ImageItem:
    """One image to process: ``key`` (relative posix path) and ``path`` on disk."""

    key: str
    path: Path


@dataclass
class LoadedImage:
    """What :func:`iter_images` yields for each item, in order.

    ``image`` is (h, w, 3) uint8 RGB, possibly reduced (see ``original_size``), or None
    with ``error`` set to a one-line reason.
    """

    item: ImageItem
    image: np.ndarray | None = None
    original_size: tuple[int, int] | None = None  # (w, h) as stored in the file
    error: str | None = None

    @property
    def size(self) -> tuple[int, int] | None:
        """(w, h) of ``image`` as decoded."""
        return None if self.image is None else (self.image.shape[1], self.image.shape[0])


# --------------------------------------------------------------------------- listing


def is_image_file(path: str | Path) -> bool:
    """True if ``path``'s extension is one of :data:`IMAGE_EXTENSIONS` (case-insensitive)."""
    return Path(path).suffix.lower() in IMAGE_EXTENSIONS


def _walk(root: Path, recursive: bool) -> list[Path]:
    out = []
    if recursive:
        for dirpath, dirnames, filenames in os.walk(root, followlinks=True):
            dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
            out += [Path(dirpath) / f for f in filenames]
    else:
        out = [p for p in root.iterdir() if p.is_file()]
    return [p for p in out if not p.name.startswith(".") and is_image_file(p)]


def has_subfolders(inputs: Iterable[str | Path]) -> bool:
    """True if one of ``inputs`` is a folder with a (non-hidden) sub-folder: the images that
    :func:`list_images` leaves out without ``recursive``."""
    for inp in inputs:
        p = Path(inp)
        if not p.is_dir():
            continue
        try:
            if any(c.is_dir() and not c.name.startswith(".") for c in p.iterdir()):
                return True
        except OSError:
            continue
    return False


def _glob_root(pattern: str) -> Path:
    parts = Path(pattern).parts
    root_parts = []
    for part in parts:
        if _GLOB_CHARS & set(part):
            break
        root_parts.append(part)
    return Path(*root_parts) if root_parts else Path(".")


def list_images(inputs: Iterable[str | Path], recursive: bool = False) -> list[ImageItem]:
    """Images of the given inputs, sorted by key within each input.

    Args:
        inputs: files (taken whatever their extension), folders (image files by extension;
            sub-folders only with ``recursive``) or glob patterns (``**`` needs
            ``recursive``).
    Returns:
        items with unique keys.
    Raises:
        InputError: an input that does not exist or matches no file, or two inputs that
            give the same key (pass their common parent folder instead).
    """
    items: list[ImageItem] = []
    seen: dict[str, Path] = {}
    for inp in inputs:
        s = str(inp)
        p = Path(s)
        if p.is_dir():
            found = [(pp.relative_to(p).as_posix(), pp) for pp in _walk(p, recursive)]
        elif p.is_file():
            found = [(p.name, p)]
        elif _GLOB_CHARS & set(s):
            root = _glob_root(s)
            paths = [Path(m) for m in glob.glob(s, recursive=recursive)]
            paths = [m for m in paths if m.is_file() and is_image_file(m)]
            if not paths:
                raise InputError(f"no image matches {s!r}")
            found = [(m.relative_to(root).as_posix(), m) for m in paths]
        else:
            raise InputError(f"no such file or folder: {s!r}")
        for key, path in sorted(found):
            if key in seen:
                if seen[key].resolve() == path.resolve():
                    continue
                raise InputError(
                    f"two images get the key {key!r}: {str(seen[key])!r} and {str(path)!r}; "
                    "pass their common parent folder instead"
                )
            seen[key] = path
            items.append(ImageItem(key, path))
    return items


# --------------------------------------------------------------------------- decoding


def read_header_size(data: bytes) -> tuple[int, int] | None:
    """(w, h) from a PNG or JPEG header without decoding, else None."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24 and data[12:16] == b"IHDR":
        return struct.unpack(">II", data[16:24])
    if data[:2] == b"\xff\xd8":
        i, n = 2, len(data)
        while i + 9 < n:
            if data[i] != 0xFF:
                return None
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in (0x01, *range(0xD0, 0xD8)):  # stand-alone markers
                i += 2
                continue
            (length,) = struct.unpack(">H", data[i + 2 : i + 4])
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                h, w = struct.unpack(">HH", data[i + 5 : i + 9])
                return w, h
            i += 2 + length
    return None


def _is_jpeg(data: bytes) -> bool:
    return data[:3] == b"\xff\xd8\xff"


def _jpeg_truncated(data: bytes) -> bool:
    """True if the last scan of a JPEG has no end-of-image marker after it.

    Inside entropy-coded data a 0xFF byte is always followed by 0x00 or a restart marker,
    so an EOI (FFD9) after the last SOS (FFDA) is the real end; data after it is allowed.
    """
    sos = data.rfind(b"\xff\xda")
    return sos < 0 or data.find(b"\xff\xd9", sos) < 0


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_problem(data: bytes) -> str | None:
    """Why a PNG's chunk structure is broken (truncated, CRC error), else None."""
    i, n = len(_PNG_SIGNATURE), len(data)
    view = memoryview(data)
    while i + 8 <= n:
        (length,) = struct.unpack(">I", data[i : i + 4])
        kind = bytes(data[i + 4 : i + 8]).decode("latin-1")
        end = i + 8 + length + 4
        if end > n:
            return f"truncated PNG (ends inside its {kind!r} chunk)"
        (crc,) = struct.unpack(">I", data[end - 4 : end])
        # libpng refuses a CRC error in a critical chunk (upper-case first letter) and
        # skips an ancillary one
        if kind[:1].isupper() and zlib.crc32(view[i + 4 : end - 4]) != crc:
            return f"corrupt PNG (CRC error in its {kind!r} chunk)"
        if kind == "IEND":
            return None
        i = end
    return "truncated PNG (no IEND chunk)"


_quiet_lock = threading.Lock()
_quiet_depth = 0
_quiet_saved = None


@contextlib.contextmanager
def quiet_opencv():
    """Silence OpenCV's own log messages inside (thread-safe, nestable); the previous log
    level is restored when the last decoder leaves."""
    global _quiet_depth, _quiet_saved
    import cv2

    log = getattr(getattr(cv2, "utils", None), "logging", None)
    if log is None or not hasattr(log, "setLogLevel"):  # pragma: no cover - old OpenCV
        yield
        return
    with _quiet_lock:
        if _quiet_depth == 0:
            _quiet_saved = log.getLogLevel()
            log.setLogLevel(log.LOG_LEVEL_SILENT)
        _quiet_depth += 1
    try:
        yield
    finally:
        with _quiet_lock:
            _quiet_depth -= 1
            if _quiet_depth == 0:
                log.setLogLevel(_quiet_saved)


def _to_rgb8(img: np.ndarray) -> np.ndarray:
    import cv2

    if img.dtype == np.uint16:
        img = ((img.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)
    elif img.dtype in (np.float32, np.float64, np.float16):
        img = (np.clip(np.nan_to_num(img.astype(np.float32)), 0, 1) * 255 + 0.5).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ImageError(f"unsupported pixel type {img.dtype}")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    c = img.shape[2]
    if c == 1 or c == 2:
        return cv2.cvtColor(np.ascontiguousarray(img[..., 0]), cv2.COLOR_GRAY2RGB)
    if c == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if c == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    raise ImageError(f"unsupported number of channels: {c}")


def _fit(img: np.ndarray, max_pixels: int) -> np.ndarray:
    import cv2

    h, w = img.shape[:2]
    if w * h <= max_pixels:
        return img
    s = (max_pixels / (w * h)) ** 0.5
    size = (max(MIN_SIZE, int(w * s)), max(MIN_SIZE, int(h * s)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)


def image_problem(data: bytes) -> str | None:
    """Why the encoded image ``data`` is damaged (empty, a truncated JPEG or PNG, a PNG
    chunk CRC error), or None; OpenCV would decode such a file without a word (a grey
    bottom) or with libpng's own error on stderr."""
    if len(data) == 0:
        return "empty file (0 bytes)"
    if _is_jpeg(data) and _jpeg_truncated(data):
        return "truncated JPEG (no end-of-image marker)"
    if data[:8] == _PNG_SIGNATURE:
        return _png_problem(data)
    return None


def read_checked(path: str | Path, flags: int | None = None) -> np.ndarray:
    """``cv2.imread(path, flags)`` (default: colour, EXIF orientation ignored), the same
    pixels, but a damaged file (:func:`image_problem`) or one OpenCV cannot decode raises.

    Returns:
        the array OpenCV decodes (BGR for colour flags).
    Raises:
        ImageError: one-line reason.
    """
    import cv2

    data = _read_bytes(path)
    problem = image_problem(data)
    if problem is not None:
        raise ImageError(problem)
    if flags is None:
        flags = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
    try:
        with quiet_opencv():
            img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as e:
        raise ImageError(f"cannot decode: {str(e).strip().splitlines()[-1]}") from None
    if img is None:
        raise ImageError("not a readable image (unknown format or corrupt data)")
    return img


def decode_image(data: bytes, max_pixels: int | None = DEFAULT_MAX_PIXELS) -> tuple[np.ndarray, tuple[int, int]]:
    """Decode encoded image bytes.

    Args:
        data: the file's bytes.
        max_pixels: decode images with more pixels at a reduced resolution with at most
            this many pixels (None: always full resolution).
    Returns:
        ``(image, original_size)``: (h, w, 3) uint8 RGB, and (W, H) as stored in the file
        (``image`` is smaller than that when reduced).
    Raises:
        ImageError: empty, truncated, corrupt, undecodable, too small or too large.
    """
    import cv2

    problem = image_problem(data)
    if problem is not None:
        raise ImageError(problem)
    header = read_header_size(data)
    if header is not None:
        w, h = header
        if min(w, h) < MIN_SIZE:
            raise ImageError(f"image is {w}x{h}; at least {MIN_SIZE}x{MIN_SIZE} is needed")
    buf = np.frombuffer(data, np.uint8)
    flags = cv2.IMREAD_UNCHANGED
    factor = 1
    if header is not None and max_pixels is not None and w * h > max_pixels:
        if _is_jpeg(data):
            factor = next((f for f in (2, 4, 8) if w * h / f**2 <= max_pixels), 8)
            flags = {
                2: cv2.IMREAD_REDUCED_COLOR_2,
                4: cv2.IMREAD_REDUCED_COLOR_4,
                8: cv2.IMREAD_REDUCED_COLOR_8,
            }[factor] | cv2.IMREAD_IGNORE_ORIENTATION
        elif w * h > HARD_MAX_PIXELS:
            raise ImageError(f"image is {w}x{h}; more than {HARD_MAX_PIXELS} pixels")
    try:
        with quiet_opencv():
            img = cv2.imdecode(buf, flags)
    except cv2.error as e:
        raise ImageError(f"cannot decode: {str(e).strip().splitlines()[-1]}") from None
    if img is None:
        raise ImageError("not a readable image (unknown format or corrupt data)")
    if header is None:
        header = (img.shape[1] * factor, img.shape[0] * factor)
        if min(img.shape[:2]) < MIN_SIZE:
            raise ImageError(f"image is {img.shape[1]}x{img.shape[0]}; at least {MIN_SIZE}x{MIN_SIZE} is needed")
    img = _to_rgb8(img)
    if max_pixels is not None:
        img = _fit(img, max_pixels)
    return np.ascontiguousarray(img), (int(header[0]), int(header[1]))


def load_image(path: str | Path, max_pixels: int | None = None) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 RGB (full resolution unless ``max_pixels``).

    Raises:
        ImageError: unreadable file or image (see :func:`decode_image`).
    """
    return decode_image(_read_bytes(path), max_pixels)[0]


def _read_bytes(path: str | Path) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read()
    except IsADirectoryError:
        raise ImageError("is a folder, not an image") from None
    except OSError as e:
        raise ImageError(f"cannot read file: {e.strerror or e}") from None


def _load_item(item: ImageItem, max_pixels: int | None) -> LoadedImage:
    try:
        image, size = decode_image(_read_bytes(item.path), max_pixels)
        return LoadedImage(item, image, size)
    except ImageError as e:
        return LoadedImage(item, error=str(e))
    except MemoryError:
        return LoadedImage(item, error="out of memory while decoding")
    except Exception as e:
        return LoadedImage(item, error=f"cannot decode: {type(e).__name__}: {e}")


def iter_images(
    items: Sequence[ImageItem],
    workers: int = 2,
    prefetch: int | None = None,
    max_pixels: int | None = DEFAULT_MAX_PIXELS,
) -> Iterator[LoadedImage]:
    """Decode ``items`` in background threads, yielding :class:`LoadedImage` in order.

    At most ``prefetch`` (default ``2 * workers + 2``) decoded images are held ahead of
    the consumer, so memory does not grow with the number of items. ``workers=0``
    decodes in the calling thread. Never raises for a bad image: its ``error`` is set.
    """
    if workers <= 0:
        for item in items:
            yield _load_item(item, max_pixels)
        return
    prefetch = max(1, prefetch if prefetch is not None else 2 * workers + 2)
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="elsd-decode")
    pending: deque = deque()
    it = iter(items)
    try:
        for item in it:
            pending.append(pool.submit(_load_item, item, max_pixels))
            if len(pending) >= prefetch:
                break
        while pending:
            result = pending.popleft().result()
            nxt = next(it, None)
            if nxt is not None:
                pending.append(pool.submit(_load_item, nxt, max_pixels))
            yield result
    finally:
        for fut in pending:
            fut.cancel()
        pool.shutdown(wait=True, cancel_futures=True)
