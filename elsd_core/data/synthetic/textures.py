"""Procedural textures evaluated at face coordinates (s, t) in metres.

Kinds: plain, noise, plaster, wood, tiles, stripes, brick, glass, emissive. Texture lines
(grout, mortar, stripes, grain) are deliberate distractors: they are never ground truth.
All randomness comes from one periodic noise tile built from a fixed seed, so the textures
are deterministic functions of their parameters.
"""

from __future__ import annotations

import functools

import numpy as np

from .scene3d import KIND_ID

TILE = 256


@functools.lru_cache(maxsize=1)
def noise_tile() -> np.ndarray:
    """(256, 256) float32 periodic fractal noise, roughly in [-1, 1]."""
    rng = np.random.default_rng(1234)
    f = np.fft.fftfreq(TILE)
    r2 = f[:, None] ** 2 + f[None, :] ** 2
    out = np.zeros((TILE, TILE))
    for octave, amp in ((4, 1.0), (8, 0.5), (16, 0.25), (32, 0.125), (64, 0.07)):
        white = rng.standard_normal((TILE, TILE))
        sigma = 1.0 / octave  # in cycles per texel
        spec = np.exp(-r2 / (2 * (sigma / 2) ** 2))
        layer = np.real(np.fft.ifft2(np.fft.fft2(white) * spec))
        out += amp * layer / layer.std()
    out /= np.abs(out).max()
    return out.astype(np.float32)


def noise(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of the periodic noise tile at texel coordinates (M,) -> (M,)."""
    T = noise_tile()
    xf, yf = np.floor(x), np.floor(y)
    fx, fy = (x - xf).astype(np.float32), (y - yf).astype(np.float32)
    x0, y0 = xf.astype(np.int64) & (TILE - 1), yf.astype(np.int64) & (TILE - 1)
    x1, y1 = (x0 + 1) & (TILE - 1), (y0 + 1) & (TILE - 1)
    top = T[y0, x0] * (1 - fx) + T[y0, x1] * fx
    bot = T[y1, x0] * (1 - fx) + T[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def cell_hash(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """A value in [-1, 1] per integer cell (i, j), for per-tile / per-brick jitter."""
    T = noise_tile()
    k = (i.astype(np.int64) * 73856093) ^ (j.astype(np.int64) * 19349663)
    return np.sign(T[(k >> 8) & 255, k & 255]) * np.minimum(np.abs(T[k & 255, (k >> 8) & 255]) * 3, 1.0)


def _mix(c0, c1, m):
    return c0 + (c1 - c0) * m[:, None]


def albedo(params: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per-pixel reflectance.

    Args:
        params: (M, 11) float32 per-pixel material rows: kind id, color0 (3), color1 (3),
            scale, angle, contrast, seed (seed offsets the noise so that materials differ).
        s, t: (M,) face coordinates in metres.
    Returns:
        (M, 3) float32 linear RGB.
    """
    out = np.empty((len(params), 3), np.float32)
    kind = params[:, 0].astype(np.int64)
    for k in np.unique(kind):
        m = kind == k
        P = params[m]
        C0, C1, con = P[:, 1:4], P[:, 4:7], P[:, 9]
        ca, sa = np.cos(P[:, 8]), np.sin(P[:, 8])
        ss, tt = s[m] / P[:, 7], t[m] / P[:, 7]
        uu = ss * ca + tt * sa
        vv = tt * ca - ss * sa
        ox, oy = P[:, 10] * 37.0, P[:, 10] * 91.0
        nx, ny = uu * 8 + ox, vv * 8 + oy
        if k == KIND_ID["plain"]:
            col = C0 * (1 + 0.3 * con * noise(nx * 0.5, ny * 0.5))[:, None]
        elif k == KIND_ID["noise"]:
            col = _mix(C0, C1, np.clip(0.5 + 0.5 * noise(nx, ny), 0, 1))
        elif k == KIND_ID["plaster"]:
            n = 0.6 * noise(nx * 6, ny * 6) + 0.4 * noise(nx * 0.7, ny * 0.7)
            col = C0 * (1 + con * n)[:, None]
        elif k == KIND_ID["wood"]:
            warp = 1.5 * noise(uu * 2 + ox, vv * 0.3 + oy)
            ring = np.abs(np.sin((vv * 6 + warp) * np.pi))
            streak = 0.5 + 0.5 * noise(uu * 1.0 + ox, vv * 40 + oy)
            col = _mix(C0, C1, np.clip(0.6 * ring**3 + 0.4 * streak, 0, 1))
        elif k == KIND_ID["tiles"]:
            iu, iv = np.floor(uu), np.floor(vv)
            fu, fv = uu - iu, vv - iv
            g = 0.035
            grout = (fu < g) | (fv < g)
            jit = 1 + 0.5 * con * cell_hash(iu, iv)
            col = C0 * jit[:, None] * (1 + 0.1 * noise(nx, ny))[:, None]
            col[grout] = C1[grout]
        elif k == KIND_ID["stripes"]:
            f = uu - np.floor(uu)
            w = np.clip((np.abs(f - 0.5) - 0.22) * 20, 0, 1)
            col = _mix(C0, C1, w) * (1 + 0.1 * con * noise(nx, ny))[:, None]
        elif k == KIND_ID["brick"]:
            rows = vv * 3.0
            ir = np.floor(rows)
            cols = uu + 0.5 * (ir.astype(np.int64) & 1)
            ic = np.floor(cols)
            fr, fc = rows - ir, cols - ic
            mortar = (fr < 0.12) | (fc < 0.04)
            jit = 1 + 0.8 * con * cell_hash(ic, ir)
            col = C0 * jit[:, None] * (1 + 0.15 * noise(nx * 3, ny * 3))[:, None]
            col[mortar] = C1[mortar] * (1 + 0.1 * noise(nx[mortar] * 4, ny[mortar] * 4))[:, None]
        elif k == KIND_ID["glass"]:
            n = noise(nx * 0.15, ny * 0.6)
            col = _mix(C0, C1, np.clip(0.5 + 0.8 * n, 0, 1))
        else:  # emissive
            col = C0 * (1 + 0.05 * noise(nx, ny))[:, None]
        out[m] = col
    return np.clip(out, 0.0, 4.0)
