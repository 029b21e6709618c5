"""M-LSD (Gu et al., AAAI 2022) with its public pretrained weights: a peer baseline for
evaluation and a teacher whose lines label real photos for training.

Two weight formats, chosen by the file's extension:

- ``.pth``: the PyTorch tiny model retrained by lhwcv/mlsd_pytorch
  (:class:`elsd_core.model.mlsd.MLSDNet`): RGB resized to 512 x 512 (bilinear), ImageNet
  normalisation; centres are decoded here from its centre map (3x3 max-pool NMS, the top
  ``top_k``).
- ``.tflite``: the official tiny / large models of navervision/mlsd, run with the optional
  ``ai-edge-litert`` package (``pip install "elsd[mlsd]"``): RGB resized to 512 x 512
  (area), values 0-255 as they are, and a fourth channel of ones (the graph normalises
  its input itself: scaled by ``x / 127.5 - 1`` beforehand, every centre scores under
  0.1); the graph returns its own top-200 centres after a 3x3 NMS, with their scores.

Either way a centre becomes a segment from its displacement map, kept when its score is
above ``threshold`` and its length above ``min_length`` (both in the 256 x 256 output
map's pixels), and the endpoints are scaled to the image's pixels. The weights are not
part of this package (Apache-2.0, their authors'; see their README for provenance).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


class PeerError(Exception):
    """A peer detector cannot be built (missing file or package, wrong weights); one line."""


@dataclass(frozen=True)
class MLSDConfig:
    """M-LSD's decoding, as its authors evaluate it for sAP."""

    threshold: float = 0.05  # minimum centre score
    min_length: float = 5.0  # output-map pixels (the map is half the 512 input)
    top_k: int = 500  # centres kept after NMS (.pth; the .tflite graph keeps its own 200)
    input_size: int = 512


def decode_centers(
    centers_yx: np.ndarray, scores: np.ndarray, displacement: np.ndarray, config: MLSDConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Segments from centres and the displacement map, in output-map pixels.

    Args:
        centers_yx: (K, 2) int (row, column) of the centres in the output map.
        scores: (K,) their scores.
        displacement: (h, w, 4) (dx1, dy1, dx2, dy2) from a centre to its endpoints.
    Returns:
        lines (N, 2, 2) float32 (x, y) and scores (N,) float32 of the centres above
        ``threshold`` whose segment is longer than ``min_length``, by descending score.
    """
    centers_yx = np.asarray(centers_yx, np.int64).reshape(-1, 2)
    scores = np.asarray(scores, np.float32).reshape(-1)
    y, x = centers_yx[:, 0], centers_yx[:, 1]
    d = displacement[y, x].astype(np.float32).reshape(-1, 2, 2)
    centre = np.stack([x, y], -1).astype(np.float32)[:, None, :]
    lines = centre + d
    length = np.linalg.norm(lines[:, 1] - lines[:, 0], axis=-1)
    keep = (scores > config.threshold) & (length > config.min_length)
    order = np.argsort(-scores[keep], kind="stable")
    return lines[keep][order], scores[keep][order]


def nms_centers(center_logits: np.ndarray, top_k: int) -> tuple[np.ndarray, np.ndarray]:
    """(h, w) centre logits -> the ``top_k`` local maxima (3x3) of their sigmoid:
    (K, 2) (row, column) and (K,) scores, by descending score."""
    heat = 1.0 / (1.0 + np.exp(-center_logits.astype(np.float32)))
    peak = cv2.dilate(heat, np.ones((3, 3), np.uint8))
    heat = np.where(heat == peak, heat, 0.0).reshape(-1)
    k = min(top_k, heat.size)
    idx = np.argpartition(-heat, k - 1)[:k]
    idx = idx[np.argsort(-heat[idx], kind="stable")]
    w = center_logits.shape[1]
    return np.stack([idx // w, idx % w], -1), heat[idx]


class _TorchModel:
    """The ``.pth`` model: RGB (512, 512, 3) uint8 -> (centres, scores, displacement)."""

    def __init__(self, path: Path, config: MLSDConfig) -> None:
        import torch

        from elsd_core.model.mlsd import IMAGENET_MEAN, IMAGENET_STD, load_mlsd_net

        self.torch, self.config = torch, config
        self.net = load_mlsd_net(path)
        self.mean = np.asarray(IMAGENET_MEAN, np.float32) * 255.0
        self.std = np.asarray(IMAGENET_STD, np.float32) * 255.0

    def resize(self, rgb: np.ndarray) -> np.ndarray:
        s = self.config.input_size
        return cv2.resize(rgb, (s, s), interpolation=cv2.INTER_LINEAR)

    def __call__(self, rgb: np.ndarray):
        x = (self.resize(rgb).astype(np.float32) - self.mean) / self.std
        with self.torch.inference_mode():
            out = self.net(self.torch.from_numpy(x.transpose(2, 0, 1)[None].copy()))[0].numpy()
        from elsd_core.model.mlsd import CENTER_MAP

        centers, scores = nms_centers(out[CENTER_MAP], self.config.top_k)
        return centers, scores, out[CENTER_MAP + 1 : CENTER_MAP + 5].transpose(1, 2, 0)


class _TFLiteModel:
    """The ``.tflite`` models: RGB (H, W, 3) uint8 -> (centres, scores, displacement)."""

    def __init__(self, path: Path, config: MLSDConfig, threads: int) -> None:
        try:
            from ai_edge_litert.interpreter import Interpreter
        except ImportError:
            raise PeerError(
                "TFLite M-LSD weights need the ai-edge-litert package: "
                'pip install "elsd[mlsd]" (or use the .pth weights)'
            ) from None
        try:
            self.interp = Interpreter(model_path=str(path), num_threads=threads)
            self.interp.allocate_tensors()
        except (ValueError, RuntimeError) as e:
            raise PeerError(f"{path}: not a TFLite model ({e})") from None
        self.config = config
        self.input = self.interp.get_input_details()[0]
        self.outputs = [d["index"] for d in self.interp.get_output_details()]
        if len(self.outputs) != 3 or tuple(self.input["shape"][1:]) != (512, 512, 4):
            raise PeerError(f"{path}: not an M-LSD 512 TFLite model")

    def __call__(self, rgb: np.ndarray):
        s = self.config.input_size
        x = np.concatenate(
            [cv2.resize(rgb, (s, s), interpolation=cv2.INTER_AREA).astype(np.float32), np.ones((s, s, 1), np.float32)],
            -1,
        )
        self.interp.set_tensor(self.input["index"], x[None])
        self.interp.invoke()
        centers, scores, disp = (self.interp.get_tensor(i)[0] for i in self.outputs)
        return centers, scores, disp


class MLSD:
    """M-LSD with public weights: ``detect(rgb (H, W, 3) uint8) -> (lines (N, 2, 2) float32
    in image pixels, scores (N,) float32)``; ``detect_batch`` as a ``Detector`` has it.

    Raises:
        PeerError: the file is missing, of an unknown kind, or not M-LSD weights.
    """

    def __init__(self, weights: str | Path, config: MLSDConfig = MLSDConfig(), threads: int = 2) -> None:
        path = Path(weights)
        if not path.is_file():
            raise PeerError(f"no M-LSD weights file {str(path)!r}")
        self.path, self.config = path, config
        if path.suffix == ".tflite":
            self.model = _TFLiteModel(path, config, threads)
        elif path.suffix in (".pth", ".pt"):
            try:
                self.model = _TorchModel(path, config)
            except (ValueError, RuntimeError, OSError) as e:
                raise PeerError(str(e).splitlines()[0]) from None
        else:
            raise PeerError(f"{path.name}: M-LSD weights are a .pth (PyTorch) or .tflite file")
        self.name = f"mlsd:{path.name}"

    def detect(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rgb = np.ascontiguousarray(rgb[..., :3], np.uint8)
        h, w = rgb.shape[:2]
        centers, scores, disp = self.model(rgb)
        lines, scores = decode_centers(centers, scores, disp, self.config)
        # output-map pixels -> input pixels (x2) -> image pixels
        scale = np.array([w, h], np.float32) * 2.0 / self.config.input_size
        return (lines * scale).astype(np.float32), scores

    __call__ = detect

    def detect_batch(self, images: list[np.ndarray]) -> list[dict]:
        """Each image's ``{"lines", "scores"}`` (the interface homographic adaptation uses)."""
        return [dict(zip(("lines", "scores"), self.detect(im))) for im in images]
