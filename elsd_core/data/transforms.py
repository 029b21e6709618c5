"""Augmentations that keep images and their line annotations consistent."""
from __future__ import annotations

import cv2
import numpy as np

from elsd_core.lines import rescale_segments


def resize_sample(image: np.ndarray, lines: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Resize an (H, W, 3) image to (size, size) and its (N, 2, 2) lines with it."""
    h, w = image.shape[:2]
    if (w, h) == (size, size):
        return image, lines
    interp = cv2.INTER_AREA if max(w, h) > size else cv2.INTER_LINEAR
    out = cv2.resize(image, (size, size), interpolation=interp)
    return out, rescale_segments(lines.astype(np.float32), (w, h), (size, size))


def flip_rotate(image: np.ndarray, lines: np.ndarray, rng: np.random.Generator,
                flips: bool = True, rotate: bool = True) -> tuple[np.ndarray, np.ndarray]:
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
