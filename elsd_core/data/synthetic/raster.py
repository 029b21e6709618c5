"""Exact-occlusion rasterisation of a :class:`~.scene3d.Scene` into a z-buffer.

Each convex face is clipped to the near plane, filled with OpenCV (sub-pixel vertices) to
find its pixels, and its inverse depth, which is affine in the pixel coordinates for a
planar face, decides the z-test per pixel (vectorised numpy over the face's bounding box).
Blobs are rasterised as ellipsoid caps with a per-pixel depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import world_to_camera

SHIFT = 4


@dataclass
class Raster:
    """Output of :func:`rasterize` for an image of size (W, H).

    invz: (H, W) float32 inverse z-depth, 0 where nothing was drawn (sky).
    face: (H, W) int32 face id, ``n_faces + b`` for blob b, -1 for nothing.
    blob_normal: (H, W, 3) float32 camera-frame normals on blob pixels (zeros elsewhere).
    """

    invz: np.ndarray
    face: np.ndarray
    blob_normal: np.ndarray

    @property
    def depth(self) -> np.ndarray:
        """(H, W) float32 z-depth in metres, 0 where invalid."""
        with np.errstate(divide="ignore"):
            return np.where(self.invz > 0, 1.0 / np.maximum(self.invz, 1e-12), 0.0).astype(np.float32)


def clip_near(P: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a polygon (k, 3) in camera coordinates to z >= near."""
    out = []
    k = len(P)
    for i in range(k):
        a, b = P[i], P[(i + 1) % k]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def rasterize(
    scene, K: np.ndarray, T_wc: np.ndarray, size: tuple[int, int], near: float = 0.05, blobs: bool = True
) -> Raster:
    """Z-buffer the scene's faces (and blobs) seen by camera K (3x3), pose T_wc (4x4).

    Args:
        size: (W, H) of the image.
    Returns:
        a :class:`Raster`.
    """
    W, H = size
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    invz = np.zeros((H, W), np.float32)
    face = np.full((H, W), -1, np.int32)
    bnormal = np.zeros((H, W, 3), np.float32)
    us = np.arange(W, dtype=np.float32)
    vs = np.arange(H, dtype=np.float32)
    V, cnt, normals, _axes, _mat = scene.face_arrays()
    F = len(V)
    if F:
        R, t = T_wc[:3, :3], T_wc[:3, 3]
        P = (V - t) @ R  # (F, 8, 3) camera coordinates
        z = P[..., 2]
        front = z.min(1) >= near
        cand = np.flatnonzero(z.max(1) >= near)
        zc = np.maximum(z, near)
        uv = P[..., :2] / zc[..., None] * (fx, fy) + (cx, cy)
        lo, hi = uv.min(1), uv.max(1)
        onscreen = ~front | ((hi[:, 0] >= -1) & (lo[:, 0] <= W) & (hi[:, 1] >= -1) & (lo[:, 1] <= H))
        nc = normals @ R  # camera-frame normals
        cc = (nc * P[:, 0]).sum(1)
        for fid in cand[onscreen[cand]]:
            if front[fid]:
                puv = uv[fid, : cnt[fid]]
            else:
                Q = clip_near(P[fid, : cnt[fid]], near)
                if len(Q) < 3:
                    continue
                puv = Q[:, :2] / Q[:, 2:3] * (fx, fy) + (cx, cy)
            x0 = max(int(np.floor(puv[:, 0].min())), 0)
            x1 = min(int(np.ceil(puv[:, 0].max())) + 1, W)
            y0 = max(int(np.floor(puv[:, 1].min())), 0)
            y1 = min(int(np.ceil(puv[:, 1].max())) + 1, H)
            if x1 <= x0 or y1 <= y0:
                continue
            c = cc[fid]
            if abs(c) < 1e-6:  # plane through the camera centre: seen edge-on
                continue
            n = nc[fid]
            a, b = n[0] / (fx * c), n[1] / (fy * c)
            e = (n[2] - n[0] * cx / fx - n[1] * cy / fy) / c
            mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
            pts = np.round((puv - (x0, y0)) * (1 << SHIFT)).astype(np.int32)
            cv2.fillConvexPoly(mask, pts, 1, lineType=cv2.LINE_8, shift=SHIFT)
            iz = (a * us[x0:x1])[None, :] + (b * vs[y0:y1] + e)[:, None]
            sub = invz[y0:y1, x0:x1]
            win = (mask > 0) & (iz > sub)
            sub[win] = iz[win]
            face[y0:y1, x0:x1][win] = fid
    if blobs:
        nf = len(scene.face_verts)
        for bi, (center, r, aspect, _mat) in enumerate(scene.blobs):
            C = world_to_camera(center, T_wc)
            if C[2] - r < near:
                continue
            uc, vc = C[0] / C[2] * fx + cx, C[1] / C[2] * fy + cy
            R = fx * r / C[2]
            Rv = R * aspect
            x0, x1 = max(int(uc - R) - 1, 0), min(int(uc + R) + 2, W)
            y0, y1 = max(int(vc - Rv) - 1, 0), min(int(vc + Rv) + 2, H)
            if x1 <= x0 or y1 <= y0:
                continue
            du = (us[x0:x1] - uc)[None, :] / R
            dv = (vs[y0:y1] - vc)[:, None] / Rv
            rho2 = du * du + dv * dv
            inside = rho2 < 1.0
            h = np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0))
            iz = 1.0 / (C[2] - r * h)
            sub = invz[y0:y1, x0:x1]
            win = inside & (iz > sub)
            sub[win] = iz[win]
            face[y0:y1, x0:x1][win] = nf + bi
            nrm = np.stack(np.broadcast_arrays(du, dv, -h), -1)
            bnormal[y0:y1, x0:x1][win] = nrm[win]
    return Raster(invz, face, bnormal)
