"""Tiny generated test images (simple man-made scenes drawn with OpenCV)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def scene(w: int, h: int, seed: int = 0) -> np.ndarray:
    """(h, w, 3) uint8 RGB: a few filled rectangles and lines on a flat background."""
    import cv2

    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), 40, np.uint8)
    for _ in range(4):
        x0, y0 = rng.integers(0, w // 2), rng.integers(0, h // 2)
        x1, y1 = x0 + rng.integers(w // 6, w // 2), y0 + rng.integers(h // 6, h // 2)
        cv2.rectangle(img, (int(x0), int(y0)), (int(x1), int(y1)), tuple(int(c) for c in rng.integers(80, 255, 3)), -1)
    cv2.line(img, (0, h - 1), (w - 1, 0), (255, 255, 255), max(1, w // 100))
    return img


def write_scene(path: Path, w: int, h: int, seed: int = 0) -> Path:
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(path.suffix, cv2.cvtColor(scene(w, h, seed), cv2.COLOR_RGB2BGR))
    assert ok
    path.write_bytes(buf.tobytes())
    return path
