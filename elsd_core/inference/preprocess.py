"""Images -> the network's input batch on the CPU, in NumPy and OpenCV (no torch).

The CPU input path of :class:`elsd_core.inference.detector.Detector` and the whole input
path of the onnxruntime backend (:mod:`elsd_core.deploy.backends.onnx`): RGB conversion,
resizing to the network's input shape, and the input normalization, ``(rgb / 255 - MEAN)
/ STD``, where the caller's network expects it done.

>>> batch, sizes = cpu_batch([rgb_uint8_image], config, normalized=True)
>>> batch.shape          # (B, h, w, 3) float32: a channels-last (B, 3, h, w)
"""

from __future__ import annotations

import cv2
import numpy as np

from elsd_core.model.config import MEAN, STD, ModelConfig


def to_rgb_uint8(image: np.ndarray) -> np.ndarray:
    """(H, W), (H, W, 1), (H, W, 3) or (H, W, 4), uint8 or uint16 -> (H, W, 3) uint8."""
    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 3, 4):
        raise ValueError(f"expected an (H, W[, 1|3|4]) image, got shape {image.shape}")
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img[..., :3])


def normalization() -> tuple[np.ndarray, np.ndarray]:
    """The network's input normalization of 8-bit values, ``(v - shift) * scale``:
    shift = 255 MEAN, scale = 1 / (255 STD), each (3,) float64."""
    return (np.array([255.0 * m for m in MEAN]), np.array([1.0 / (255.0 * s) for s in STD]))


def normalized_batch(images: np.ndarray) -> np.ndarray:
    """The network's input normalization, ``(rgb / 255 - MEAN) / STD``, of a batch of
    images, by OpenCV (a few times faster than the same arithmetic in PyTorch on a
    channels-last tensor). (B, H, W, 3) uint8 -> (B, H, W, 3) float32."""
    out = np.asarray(images).astype(np.float32)
    shift, scale = (tuple(a.tolist()) + (0.0,) for a in normalization())
    for img in out:
        cv2.subtract(img, shift, dst=img)
        cv2.multiply(img, scale, dst=img)
    return out


def area_downscaled_batch(images: list[np.ndarray], size: tuple[int, int], normalized: bool = True) -> np.ndarray:
    """:func:`normalized_batch` of the images downscaled by pixel area to ``size`` (w, h),
    in one compiled pass (``elsd_core.inference.area_resize``: ``cv2.INTER_AREA``'s values
    bit for bit, in less time); with ``normalized=False`` the downscaled 8-bit values
    themselves, as float32 (divided by nothing). (H_i, W_i, 3) uint8 RGB, each at least
    ``size`` -> (B, h, w, 3) float32."""
    from elsd_core.inference.area_resize import resize_area_normalized

    shift, scale = normalization() if normalized else (np.zeros(3), np.ones(3))
    out = np.empty((len(images), size[1], size[0], 3), np.float32)
    for img, dst in zip(images, out):
        resize_area_normalized(img, size, shift, scale, out=dst)
    return out


def resized(images: list[np.ndarray], size: tuple[int, int]) -> list[np.ndarray]:
    """Each (H_i, W_i, 3) uint8 image resized to ``size`` (w, h) by OpenCV: pixel area
    where it shrinks along either axis, else bilinear. -> list of (h, w, 3) uint8."""
    sw, sh = size
    out = []
    for img in images:
        h, w = img.shape[:2]
        interp = cv2.INTER_AREA if max(w / sw, h / sh) > 1 else cv2.INTER_LINEAR
        out.append(cv2.resize(img, (sw, sh), interpolation=interp))
    return out


def shape_groups(images: list[np.ndarray], config: ModelConfig) -> list[list[int]]:
    """Indices of ``images`` (each (H, W[, C])) grouped by network input shape
    (``config.input_shape``), in order of first appearance: one batch per group."""
    groups: dict[tuple[int, int], list[int]] = {}
    for i, image in enumerate(images):
        h, w = np.asarray(image).shape[:2]
        groups.setdefault(config.input_shape(w, h), []).append(i)
    return list(groups.values())


def cpu_batch(
    images: list[np.ndarray], config: ModelConfig, normalized: bool
) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Images of one network input shape -> the CPU input batch and the original (w, h)
    of each.

    Args:
        images: (H_i, W_i[, C]) images (anything :func:`to_rgb_uint8` takes), all with the
            same ``config.input_shape``.
        config: the model's config (input size, aspect handling).
        normalized: normalize the batch (:func:`normalized_batch`); else RGB / 255. Either
            way images larger than the input along both axes are downscaled in one
            compiled pass (:func:`area_downscaled_batch`, OpenCV's pixel-area values),
            others by :func:`resized`.
    Returns:
        batch (B, h, w, 3) float32 (``transpose(0, 3, 1, 2)`` gives the network's
        (B, 3, h, w)), and the sizes [(w, h)] of the images.
    """
    rgb = [to_rgb_uint8(image) for image in images]
    sizes = [(img.shape[1], img.shape[0]) for img in rgb]
    sw, sh = config.input_shape(*sizes[0])  # the images share one input shape
    if all(sw <= w and sh <= h and (sw, sh) != (w, h) for w, h in sizes):
        if normalized:
            return area_downscaled_batch(rgb, (sw, sh)), sizes  # resized and normalized in one pass
        batch = area_downscaled_batch(rgb, (sw, sh), normalized=False)  # the 8-bit values, exactly
        return np.divide(batch, np.float32(255.0), out=batch), sizes
    batch = np.stack(resized(rgb, (sw, sh)))
    if normalized:
        return normalized_batch(batch), sizes
    return batch.astype(np.float32) / np.float32(255.0), sizes
