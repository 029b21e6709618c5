"""Augmentations that keep images and their line annotations consistent."""

from __future__ import annotations

import cv2
import numpy as np

from elsd_core.geometry.lines import clip_segments, rescale_segments


def resize_sample(image: np.ndarray, lines: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Resize an (H, W, 3) image to (size, size) and its (N, 2, 2) lines with it."""
    h, w = image.shape[:2]
    if (w, h) == (size, size):
        return image, lines
    interp = cv2.INTER_AREA if max(w, h) > size else cv2.INTER_LINEAR
    out = cv2.resize(image, (size, size), interpolation=interp)
    return out, rescale_segments(lines.astype(np.float32), (w, h), (size, size))


def resize_longer_side(image: np.ndarray, lines: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Resize an (H, W, 3) image so that its longer side is ``size``, keeping the aspect
    ratio, and its (N, 2, 2) lines with it."""
    h, w = image.shape[:2]
    scale = size / max(w, h)
    nw, nh = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
    if (nw, nh) == (w, h):
        return image, lines
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    out = cv2.resize(image, (nw, nh), interpolation=interp)
    return out, rescale_segments(lines.astype(np.float32), (w, h), (nw, nh))


def random_crop(
    image: np.ndarray, lines: np.ndarray, size: int, rng: np.random.Generator | None
) -> tuple[np.ndarray, np.ndarray]:
    """A ``size`` x ``size`` window of an image (random position; centred when ``rng`` is
    None) and its lines clipped to the window; a side shorter than ``size`` is padded with
    black. (H, W, 3), (N, 2, 2) -> (size, size, 3), (M, 2, 2) with M <= N."""
    h, w = image.shape[:2]
    if h < size or w < size:
        pad = np.zeros((max(h, size), max(w, size), image.shape[2]), image.dtype)
        pad[:h, :w] = image
        image, (h, w) = pad, pad.shape[:2]

    def start(n: int) -> int:
        if n == size:
            return 0
        return int(rng.integers(n - size + 1)) if rng is not None else (n - size) // 2

    x0, y0 = start(w), start(h)
    window = np.ascontiguousarray(image[y0 : y0 + size, x0 : x0 + size])
    shifted = lines.astype(np.float32) - np.array([x0, y0], np.float32)
    kept, _ = clip_segments(shifted, (size, size), min_length=1.0)
    return window, kept.astype(np.float32)


def flip_rotate(
    image: np.ndarray, lines: np.ndarray, rng: np.random.Generator, flips: bool = True, rotate: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Random horizontal / vertical flip and 90-degree rotation of a square sample.

    Pixel centres are at integers, so a flip maps x to (W - 1 - x).
    """
    s = image.shape[1] - 1
    lines = lines.copy()
    if flips and rng.random() < 0.5:
        image = image[:, ::-1]
        lines[..., 0] = s - lines[..., 0]
    if flips and rng.random() < 0.5:
        image = image[::-1]
        lines[..., 1] = (image.shape[0] - 1) - lines[..., 1]
    if rotate:
        k = int(rng.integers(4))
        for _ in range(k):  # 90 degrees counter-clockwise: (x, y) -> (y, W - 1 - x)
            w = image.shape[1]
            image = np.rot90(image)
            lines = np.stack([lines[..., 1], (w - 1) - lines[..., 0]], -1)
    return np.ascontiguousarray(image), lines.astype(np.float32)


def photometric(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Brightness, contrast, gamma and Gaussian noise jitter of a uint8 RGB image."""
    x = image.astype(np.float32) / 255.0
    x = x * rng.uniform(0.7, 1.3) + rng.uniform(-0.1, 0.1)
    x = np.clip(x, 0, 1) ** rng.uniform(0.8, 1.25)
    if rng.random() < 0.5:
        x = x + rng.normal(0, rng.uniform(0, 0.03), x.shape).astype(np.float32)
    return (np.clip(x, 0, 1) * 255).astype(np.uint8)
