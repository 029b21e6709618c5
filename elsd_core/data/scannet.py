"""Minimal reader of a ScanNet scene as exported by the official SensReader.

Layout: ``<scene>/color/<i>.jpg``, ``depth/<i>.png`` (uint16 millimetres, 0 = invalid),
``pose/<i>.txt`` (4x4 camera-to-world; invalid poses are rows of -inf),
``intrinsic/intrinsic_color.txt`` and ``intrinsic/intrinsic_depth.txt`` (4x4).
Colour and depth may have different resolutions (1296x968 and 640x480 in ScanNet).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


class ScanNetScene:
    """One exported ScanNet scene directory."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not (self.root / "color").is_dir() or not (self.root / "intrinsic").is_dir():
            raise FileNotFoundError(f"{self.root} is not a ScanNet scene (needs color/ and intrinsic/)")
        self.name = self.root.name
        self.all_frames = sorted(int(p.stem) for p in (self.root / "color").glob("*.jpg"))
        self.frames = [i for i in self.all_frames if np.isfinite(self.pose(i)).all()]

    def __len__(self) -> int:
        return len(self.frames)

    def _intrinsic(self, name: str) -> np.ndarray:
        return np.loadtxt(self.root / "intrinsic" / name).reshape(4, 4)[:3, :3]

    @property
    def K_color(self) -> np.ndarray:
        """3x3 intrinsics of the colour images."""
        return self._intrinsic("intrinsic_color.txt")

    @property
    def K_depth(self) -> np.ndarray:
        """3x3 intrinsics of the depth maps."""
        return self._intrinsic("intrinsic_depth.txt")

    def pose(self, i: int) -> np.ndarray:
        """4x4 camera-to-world pose of frame i (rows of -inf when invalid)."""
        return np.loadtxt(self.root / "pose" / f"{i}.txt").reshape(4, 4)

    def color(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB image of frame i.

        Raises:
            FileNotFoundError: no such frame; ImageError: the file is damaged.
        """
        import cv2

        from elsd_core.data.images import read_checked

        path = self.root / "color" / f"{i}.jpg"
        if not path.is_file():
            raise FileNotFoundError(path)
        # ImageError for a damaged file (a truncated JPEG decodes with a grey bottom)
        img = read_checked(path, cv2.IMREAD_COLOR)
        return np.ascontiguousarray(img[..., ::-1])

    def depth(self, i: int) -> np.ndarray:
        """(h, w) float32 depth of frame i in metres (0 = invalid)."""
        import cv2

        d = cv2.imread(str(self.root / "depth" / f"{i}.png"), cv2.IMREAD_UNCHANGED)
        if d is None:
            raise FileNotFoundError(self.root / "depth" / f"{i}.png")
        return d.astype(np.float32) / 1000.0
