"""Camera effects applied to a rendered linear-RGB image: exposure, white balance, gamma,
vignetting, defocus and motion blur, sensor noise and JPEG artefacts."""

from __future__ import annotations

import cv2
import numpy as np


def expose(linear: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Auto-exposure with jitter, white balance and gamma. (H, W, 3) linear -> [0, 1] float32."""
    key = np.percentile(linear[::4, ::4].mean(-1), 92) + 1e-6
    img = linear * (rng.uniform(0.65, 1.0) / key)
    img = img * rng.uniform(0.9, 1.1, 3).astype(np.float32)
    img = np.clip(img, 0, 1) ** (1.0 / rng.uniform(1.8, 2.6))
    sat = rng.uniform(0.6, 1.2)
    grey = img.mean(-1, keepdims=True)
    return np.clip(grey + (img - grey) * sat, 0, 1).astype(np.float32)


def vignette(img: np.ndarray, strength: float) -> np.ndarray:
    """Darken the corners by up to ``strength`` (radial fall-off). (H, W, 3) -> same."""
    H, W = img.shape[:2]
    y = (np.arange(H, dtype=np.float32) - (H - 1) / 2) / (H / 2)
    x = (np.arange(W, dtype=np.float32) - (W - 1) / 2) / (W / 2)
    r2 = (x[None, :] ** 2 + y[:, None] ** 2) / 2
    return img * (1 - strength * r2)[..., None]


def motion_kernel(length: float, angle: float) -> np.ndarray:
    """Normalised line kernel of ``length`` pixels at ``angle`` radians."""
    k = int(np.ceil(length)) | 1
    ker = np.zeros((k, k), np.float32)
    c = k // 2
    d = np.array([np.cos(angle), np.sin(angle)]) * (length - 1) / 2
    cv2.line(
        ker,
        (int(round(c * 16 - d[0] * 16)), int(round(c * 16 - d[1] * 16))),
        (int(round(c * 16 + d[0] * 16)), int(round(c * 16 + d[1] * 16))),
        1.0,
        1,
        lineType=cv2.LINE_AA,
        shift=4,
    )
    return ker / max(ker.sum(), 1e-6)


def camera_effects(img: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """Blur, noise, vignetting and JPEG. (H, W, 3) float32 in [0, 1] -> uint8 RGB.

    ``strength`` in [0, 1] scales the probability and amount of every degradation; 0 keeps
    only a light anti-aliasing blur.
    """
    H, W = img.shape[:2]
    scale = max(W, H) / 512.0
    sigma = 0.5 + (rng.uniform(0, 1.2) * scale if rng.random() < 0.4 * strength else 0.0)
    img = cv2.GaussianBlur(img, (0, 0), sigma)
    if rng.random() < 0.2 * strength:
        img = cv2.filter2D(img, -1, motion_kernel(rng.uniform(2, 7) * scale, rng.uniform(0, np.pi)))
    if rng.random() < 0.7 * strength:
        img = vignette(img, rng.uniform(0.1, 0.5))
    if strength > 0:
        sd = rng.uniform(0.0, 0.03) * strength
        noise = rng.standard_normal(img.shape, dtype=np.float32)
        img = img + noise * (sd * (0.3 + np.sqrt(np.clip(img, 0, 1))))
    out = np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)
    if rng.random() < 0.5 * strength:
        q = int(rng.integers(30, 95))
        _ok, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, q])
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1]
    return np.ascontiguousarray(out)
