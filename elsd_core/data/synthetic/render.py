"""Render a :class:`~.scene3d.Scene`: z-buffer, lighting, textures, fake ambient occlusion,
sky, camera effects, and the visible-edge ground truth."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import textures
from .effects import camera_effects, expose
from .raster import rasterize
from .scene3d import KIND_ID
from .visibility import edge_ground_truth


@dataclass
class Frame:
    """One rendered view.

    image: (H, W, 3) uint8 RGB. lines: (N, 2, 2) float32 pixels. edge_id: (N,) int32 index
    of the 3D edge each line belongs to. edge_t: (N, 2) float32 span of the line along its
    3D edge (0 = first endpoint). depth: (H, W) float32 metres (0 = sky / none).
    K: (3, 3). T_wc: (4, 4) camera-to-world.
    """

    image: np.ndarray
    lines: np.ndarray
    edge_id: np.ndarray
    edge_t: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_wc: np.ndarray


def _material_table(scene) -> np.ndarray:
    """(n_materials, 11) float32 rows for :func:`textures.albedo`."""
    return np.array(
        [
            [KIND_ID[m.kind], *m.color0, *m.color1, m.scale, m.angle, m.contrast, i]
            for i, m in enumerate(scene.materials)
        ],
        np.float32,
    )


def shade(scene, raster, K, T_wc, rng: np.random.Generator) -> np.ndarray:
    """Linear-RGB radiance (H, W, 3) float32 of the rasterised scene."""
    H, W = raster.face.shape
    R, pos = T_wc[:3, :3], T_wc[:3, 3]
    fid = raster.face.ravel()
    nf = len(scene.face_verts)
    out = np.zeros((H * W, 3), np.float32)
    table = _material_table(scene)
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    rays = np.stack([(u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1], np.ones(H * W, np.float32)], 1)
    depth = raster.depth.ravel()
    hit = np.flatnonzero(fid >= 0)
    Xw = (rays[hit] * depth[hit, None]) @ R.T.astype(np.float32) + pos.astype(np.float32)
    f = fid[hit]
    isface = f < nf
    # Normals and material per pixel.
    _V, _cnt, fn, axes, fmat = scene.face_arrays()
    n = np.zeros((len(hit), 3), np.float32)
    mat = np.zeros(len(hit), np.int64)
    s = np.zeros(len(hit), np.float32)
    t = np.zeros(len(hit), np.float32)
    fi = f[isface]
    if len(fi):
        n[isface] = fn[fi]
        mat[isface] = fmat[fi]
        rel = Xw[isface] - axes[fi, 0]
        s[isface] = np.einsum("ij,ij->i", rel, axes[fi, 1])
        t[isface] = np.einsum("ij,ij->i", rel, axes[fi, 2])
    bi = ~isface
    if bi.any():
        bidx = f[bi] - nf
        n[bi] = raster.blob_normal.reshape(-1, 3)[hit[bi]] @ R.T
        mat[bi] = np.array([b[3] for b in scene.blobs])[bidx]
        s[bi] = Xw[bi, 0] + Xw[bi, 1]
        t[bi] = Xw[bi, 2]
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    view = pos - Xw
    n *= np.where(np.einsum("ij,ij->i", n, view) < 0, -1.0, 1.0)[:, None]
    params = table[mat]
    alb = textures.albedo(params, s, t)
    # Lighting.
    light = np.full(len(hit), 0.25 if not scene.outdoor else 0.45, np.float32)
    if scene.outdoor and scene.sun is not None:
        light += 1.1 * np.clip(n @ scene.sun, 0, None)
        light += 0.15 * np.clip(n[:, 2], 0, None)
    for lp, power in scene.lights:
        L = lp - Xw
        d2 = np.einsum("ij,ij->i", L, L)
        lam = np.clip(np.einsum("ij,ij->i", n, L) / np.sqrt(d2 + 1e-9), 0, None)
        light += power * lam / (1 + d2 / 6.0)
    k = params[:, 0].astype(np.int64)
    glow = (k == KIND_ID["emissive"]) | ((k == KIND_ID["glass"]) & (not scene.outdoor))
    light = np.where(glow, 2.5, light)
    light = np.where((k == KIND_ID["glass"]) & scene.outdoor, 0.9, light)
    out[hit] = alb * light[:, None]
    # Sky.
    sky = np.flatnonzero(fid < 0)
    if len(sky):
        dw = rays[sky] @ R.T
        el = dw[:, 2] / np.linalg.norm(dw, axis=1)
        hor, zen = np.array([0.85, 0.9, 1.0]), np.array([0.35, 0.55, 0.95])
        m = np.clip(el * 2.5, 0, 1)[:, None]
        col = hor + (zen - hor) * m
        az = np.arctan2(dw[:, 1], dw[:, 0])
        cloud = np.clip(textures.noise(az * 40, el * 120) * 1.5, 0, 1)[:, None]
        out[sky] = (col + (1.0 - col) * cloud * 0.8) * 1.6
    img = out.reshape(H, W, 3)
    # Fake ambient occlusion: darken pixels farther than their neighbourhood (concave
    # corners, surfaces behind objects).
    d = raster.depth
    dd = np.where(d > 0, d, d.max() * 2 + 1).astype(np.float32)
    blur = cv2.GaussianBlur(dd, (0, 0), max(2.0, W / 80))
    ao = np.clip((dd - blur) / dd, 0, 0.25)
    img *= (1 - 2.2 * ao)[..., None]
    return img


def render(
    scene,
    K: np.ndarray,
    T_wc: np.ndarray,
    size: tuple[int, int],
    rng: np.random.Generator,
    effects: float = 1.0,
    min_length: float = 4.0,
) -> Frame:
    """Rasterise, shade and label one view of ``scene``.

    Args:
        K: (3, 3) intrinsics; T_wc: (4, 4) camera-to-world; size: (W, H).
        effects: strength of the camera degradations in [0, 1].
        min_length: visible edge pieces shorter than this (pixels) are dropped.
    Returns:
        a :class:`Frame`.
    """
    raster = rasterize(scene, K, T_wc, size)
    lines, eid, et = edge_ground_truth(scene, raster, K, T_wc, size, min_length=min_length)
    lin = shade(scene, raster, K, T_wc, rng)
    img = camera_effects(expose(lin, rng), rng, effects)
    return Frame(img, lines, eid, et, raster.depth, K.astype(np.float64), T_wc.astype(np.float64))
