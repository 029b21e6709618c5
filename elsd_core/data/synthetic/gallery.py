"""A gallery image of synthetic samples with their ground truth drawn on top."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def overlay(image: np.ndarray, lines: np.ndarray, color=(255, 40, 40)) -> np.ndarray:
    """(H, W, 3) RGB copy of ``image`` with ``lines`` (N, 2, 2) drawn anti-aliased."""
    out = image.copy()
    for seg in lines:
        p, q = np.round(seg * 16).astype(int)
        cv2.line(out, tuple(p), tuple(q), color, 1, cv2.LINE_AA, 4)
        for e in (p, q):
            cv2.circle(out, tuple(e), 24, (255, 230, 0), -1, cv2.LINE_AA, 4)
    return out


def make_gallery(path, size: int = 224, per_family: int = 4, seed: int = 0, families=None) -> np.ndarray:
    """Render ``per_family`` samples of every family, each shown raw and with its GT, and
    save the grid (one row of pairs per family) to ``path`` (PNG). Returns the grid."""
    from .dataset import generate
    from .families import FAMILIES

    rows = []
    for fam in families or FAMILIES:
        cells = []
        for k in range(per_family):
            d = generate(fam, size, seed + k)
            cells.append(np.concatenate([d["image"], overlay(d["image"], d["lines"])], 1))
            cv2.putText(
                cells[-1], f"{fam} #{k}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA
            )
        rows.append(np.concatenate(cells, 1))
    grid = np.concatenate(rows, 0)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:  # palette PNG keeps the file small
        from PIL import Image

        Image.fromarray(grid).quantize(colors=255, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(
            path, optimize=True
        )
    except ImportError:
        cv2.imwrite(str(path), grid[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return grid
