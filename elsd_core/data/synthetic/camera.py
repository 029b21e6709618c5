"""Pinhole cameras: intrinsics from a field of view, camera-to-world poses from yaw/pitch/roll,
world-to-camera coordinates.

World frame: z up, metres. Camera frame: OpenCV (x right, y down, z forward).
Pixel centres are at integer coordinates (docs/conventions.md).
"""

from __future__ import annotations

import math

import numpy as np


def intrinsics(size: tuple[int, int], hfov_deg: float) -> np.ndarray:
    """3x3 K for an image of ``size`` (W, H) with horizontal field of view ``hfov_deg``.

    Square pixels; the principal point is the image centre ``((W-1)/2, (H-1)/2)``.
    """
    w, h = size
    f = (w / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])


def scale_intrinsics(K: np.ndarray, from_size, to_size) -> np.ndarray:
    """K of the same camera at another resolution (pixel-centre convention). 3x3 -> 3x3."""
    sx, sy = to_size[0] / from_size[0], to_size[1] / from_size[1]
    K2 = K.astype(np.float64).copy()
    K2[0, 0] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K2


def pose_from_angles(position, yaw: float, pitch: float, roll: float = 0.0) -> np.ndarray:
    """4x4 camera-to-world pose.

    Args:
        position: (3,) camera centre in the world.
        yaw: heading in radians around world +z (0 looks along +x).
        pitch: tilt in radians, positive looks up.
        roll: rotation in radians around the optical axis.
    """
    fwd = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    c, s = math.cos(roll), math.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, fwd, position
    return T


def world_to_camera(points: np.ndarray, T_wc: np.ndarray) -> np.ndarray:
    """(..., 3) world points -> (..., 3) camera coordinates, given camera-to-world ``T_wc``."""
    R, t = T_wc[:3, :3], T_wc[:3, 3]
    return (points - t) @ R
