"""Detector: images -> lines, scores and descriptors in original image coordinates.

>>> from elsd_core.inference.detector import Detector
>>> det = Detector()                      # the bundled default model
>>> out = det.detect(rgb_uint8_image)     # {"lines": (N,2,2), "scores": (N,)}
"""

from __future__ import annotations

import dataclasses
import functools
import re
from pathlib import Path

import numpy as np

# torch through elsd_core.threads, before any module that imports torch itself: loaded with
# passive OpenMP waiting unless the user chose (os.environ is left as it was; docs/api.md,
# "Threads"). The import sorter must not move it.
# isort: off
from elsd_core.threads import torch

# isort: on
from elsd_core.geometry.lines import rescale_segments
from elsd_core.inference.decode import decode
from elsd_core.inference.flip import fuse_with_mirror
from elsd_core.inference.params import ParameterError
from elsd_core.inference.postprocess import image_lines
from elsd_core.inference.preprocess import area_downscaled_batch as area_downscaled_batch
from elsd_core.inference.preprocess import cpu_batch, resized, shape_groups, to_rgb_uint8
from elsd_core.inference.preprocess import normalized_batch as normalized_batch
from elsd_core.model.checkpoint import load_model, resolve_model
from elsd_core.model.config import ModelConfig, override_decoding, preset
from elsd_core.model.frozen import FrozenForward

_DEVICE = re.compile(r"(cpu|cuda(:\d+)?|mps)")


def _thread_policy() -> dict:
    """:func:`elsd_core.threads.thread_policy`, logged (debug) once per process when torch
    spin-waits because it was imported before elsd."""
    from elsd_core import threads

    policy = threads.thread_policy()
    global _POLICY_LOGGED
    if policy["source"] == "before elsd" and not _POLICY_LOGGED:
        import logging

        logging.getLogger(__name__).debug(
            "torch was imported before elsd_core: its OpenMP threads keep the wait policy "
            "they were loaded with (%s); set OMP_WAIT_POLICY=PASSIVE before importing torch "
            "on a machine whose cores other processes use",
            policy["wait_policy"] or "libgomp default",
        )
        _POLICY_LOGGED = True
    return policy


_POLICY_LOGGED = False


def pick_device(device: str = "auto") -> torch.device:
    """``auto`` -> cuda if available else cpu; otherwise the named device (cpu, cuda,
    cuda:N, mps).

    Raises:
        ParameterError: an unknown device, or cuda without a CUDA device.
    """
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not _DEVICE.fullmatch(str(device)):
        raise ParameterError("device", f"unknown device {device!r}: use auto, cpu, cuda or cuda:N")
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ParameterError(
                "device", f"{device!r} was asked for but no CUDA device is available (use cpu or auto)"
            )
        index = int(device.partition(":")[2] or 0)
        if index >= torch.cuda.device_count():
            raise ParameterError(
                "device", f"{device!r}: there are {torch.cuda.device_count()} CUDA devices (cuda:0 ...)"
            )
    return torch.device(device)


def _valid(dec: dict[str, torch.Tensor], b: int) -> tuple[np.ndarray, np.ndarray]:
    """Image ``b``'s valid decoded segments (N, 2, 2) and scores (N,), float32 NumPy."""
    valid = dec["valid"][b]
    return dec["lines"][b][valid].float().cpu().numpy(), dec["scores"][b][valid].float().cpu().numpy()


class Detector:
    """An ELSD network with its decoding, ready for images.

    Args:
        model: ``"default"`` (the bundled model), another bundled name, a checkpoint path,
            or ``"random:<preset>"`` (an untrained network, for tests and benchmarks).
        device: ``auto``, ``cpu``, ``cuda`` or ``cuda:N``.
        input_size: network input side (a multiple of 32; the longer side for models with
            ``keep_aspect``); default: the model's.
        threshold, max_lines: override the decoding config stored in the model.
        refine: turn the gradient refinement of the segments (``elsd_core.inference.refine``) on or
            off; default: as the model's decoding config says.
        flip: turn the test-time flip (``elsd_core.inference.flip``: a second pass on the
            mirrored image, fused) on or off; default: as the model's decoding config says.
        freeze: run the network as frozen TorchScript graphs (``elsd_core.model.frozen``,
            same outputs, faster); ``None`` (default): on CPU only.

    torch's OpenMP threads wait passively at barriers (they do not spin-wait for a core
    that another process holds) unless the user set ``OMP_WAIT_POLICY``,
    ``GOMP_SPINCOUNT`` or ``OMP_NUM_THREADS``, or imported torch before elsd
    (:mod:`elsd_core.threads`; ``os.environ`` is not changed). :attr:`thread_policy` says
    what is in effect.
    """

    input_normalized = False
    """Whether :meth:`_prepare` normalizes the batch (else it is RGB in [0, 1]): the
    PyTorch network is run with ``normalized=True`` (an ONNX backend's graph normalizes)."""

    def __init__(
        self,
        model: str | Path = "default",
        device: str = "auto",
        input_size: int | None = None,
        threshold: float | None = None,
        max_lines: int | None = None,
        seed: int = 0,
        freeze: bool | None = None,
        refine: bool | None = None,
        flip: bool | None = None,
    ) -> None:
        self.thread_policy = _thread_policy()
        self.device = pick_device(device)
        model_str = str(model)
        if model_str.startswith("random:"):
            from elsd_core.model.elsd import ELSD

            config = preset(model_str.split(":", 1)[1])
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                net = ELSD(config).eval().to(self.device)
            self.name = model_str
        else:
            path = resolve_model(model)
            net, config, _ = load_model(path, self.device)
            self.name = path.stem if path.parent.name == "weights" else str(path)
        decode_cfg = override_decoding(config.decode, threshold, max_lines, refine, flip)
        if input_size is not None:
            if input_size < 32 or input_size % 32:
                raise ParameterError("input_size", f"must be a positive multiple of 32, got {input_size}")
        config = dataclasses.replace(config, decode=decode_cfg, input_size=input_size or config.input_size)
        self._setup(net, config, freeze)

    def _setup(self, net, config: ModelConfig, freeze: bool | None) -> None:
        """Fuse ``net`` (in place) for inference with ``config``'s decoding."""
        self.config: ModelConfig = config
        from elsd_core.model.fuse import fuse_for_inference

        # Without NCS the centerness map is never read: leave its head out (faster).
        self.net = fuse_for_inference(net.eval(), centerness=config.decode.centerness_power != 0)
        if self.device.type == "cpu":
            self.net = self.net.to(memory_format=torch.channels_last)
        if freeze is None:
            freeze = self.device.type == "cpu"
        # _prepare normalizes the images (on the CPU faster than the network's own
        # normalization of a channels-last batch, docs/model-card.md).
        self.input_normalized = True
        # The network the forward pass runs: on the CPU a oneDNN-fused copy of self.net.
        self.forward_net = self._onednn_copy() if self.device.type == "cpu" else self.net
        self._forward = (
            FrozenForward(self.forward_net, normalized=True)
            if freeze
            else functools.partial(self.forward_net, normalized=True)
        )

    def _onednn_copy(self):
        """A copy of ``self.net`` whose convolutions run with their additions and ReLUs as
        oneDNN post-ops (``elsd_core.model.onednn``; the same maps, 14 % less time for the
        bundled network on the development CPU), for the forward pass of detection;
        ``self.net`` itself stays plain (ONNX export, descriptors, the regression at the
        midpoints). ``self.net`` where this PyTorch has no oneDNN fused convolution, or
        where the rewritten copy fails on a small input (with a warning)."""
        import copy
        import warnings

        from elsd_core.model.onednn import fuse_pointwise, onednn_available

        if not onednn_available():
            return self.net
        try:
            net = fuse_pointwise(copy.deepcopy(self.net))
            with torch.inference_mode():
                net(
                    torch.zeros(1, 3, 128, 128).to(memory_format=torch.channels_last),
                    descriptors=False,
                    normalized=True,
                )
            return net
        except Exception as err:
            warnings.warn(
                f"oneDNN's fused convolution failed ({type(err).__name__}: {err}); running the plain network",
                RuntimeWarning,
                stacklevel=3,
            )
            return self.net

    @classmethod
    def from_network(cls, net, config: ModelConfig, name: str = "network") -> Detector:
        """A Detector around a copy of an in-memory network (training's validation: the
        network itself is left as it is, in its mode and memory format), on its device,
        not frozen."""
        import copy

        self = cls.__new__(cls)
        self.device = next(net.parameters()).device
        self.name = name
        self._setup(copy.deepcopy(net), config, freeze=False)
        return self

    def forward_maps(
        self, x: torch.Tensor, descriptors: bool = False, dense_regression: bool = True
    ) -> dict[str, torch.Tensor]:
        """The network's dense maps (``ELSD.forward``) of a batch from :meth:`_prepare`
        (B, 3, H, W); ``dense_regression=False`` (only where :meth:`regression_at_peaks`)
        leaves the regression maps to :meth:`decode_maps`."""
        if dense_regression:
            return self._forward(x, descriptors=descriptors)
        return self._forward(x, descriptors=descriptors, dense_regression=False)

    def regression_at_peaks(self) -> bool:
        """Whether detection runs the network without its dense regression maps and
        computes them at the decoded midpoints only (``ELSD.regression_at``; on the 2-core
        development CPU 4-5 % of the bundled models' time per photo, docs/model-card.md):
        the PyTorch network on the CPU, with fused heads, and no line NMS (which reads the
        dense maps)."""
        return (
            self.device.type == "cpu"
            and getattr(self.net, "fused_heads", None) is not None
            and self.config.decode.line_nms <= 0
        )

    def decode_maps(self, maps: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``elsd_core.inference.decode.decode`` of :meth:`forward_maps`' output with this
        detector's decoding config, dense regression maps or not."""
        at_index = functools.partial(self.net.regression_at, maps) if "regression_features" in maps else None
        return decode(maps, self.config.decode, self.config.length_norm, at_index)

    @classmethod
    def random(cls, preset: str = "tiny", seed: int = 0, **kwargs) -> Detector:
        """An untrained network of a preset (deterministic for a seed)."""
        return cls(f"random:{preset}", seed=seed, **kwargs)

    @property
    def has_descriptors(self) -> bool:
        return self.net.pooling is not None

    def _prepare(self, images: list[np.ndarray]) -> tuple[torch.Tensor, list[tuple[int, int]]]:
        """Images of one network input shape -> batch (B, 3, H, W), normalized when
        :attr:`input_normalized` (:func:`normalized_batch`, or :func:`area_downscaled_batch`
        for photos larger than the input on the CPU; else RGB in [0, 1]), and the original
        (w, h) of each."""
        if self.device.type == "cpu":  # a (B, H, W, 3) array is a channels-last (B, 3, H, W)
            batch, sizes = cpu_batch(images, self.config, self.input_normalized)
            return torch.from_numpy(batch).permute(0, 3, 1, 2), sizes
        rgb = [to_rgb_uint8(image) for image in images]
        sizes = [(img.shape[1], img.shape[0]) for img in rgb]
        batch = resized(rgb, self.config.input_shape(*sizes[0]))  # the images share one input shape
        x = torch.from_numpy(np.stack(batch)).to(self.device).permute(0, 3, 1, 2)
        x = x.float().div_(255.0)
        if self.input_normalized:
            mean, std = self.net.mean.to(self.device), self.net.std.to(self.device)
            x = (x - mean) / std
        return x, sizes

    def _shape_groups(self, images: list[np.ndarray]) -> list[list[int]]:
        """Indices of ``images`` grouped by network input shape (one batch per group)."""
        return shape_groups(images, self.config)

    @torch.inference_mode()
    def detect_batch(self, images: list[np.ndarray], descriptors: bool = False) -> list[dict]:
        """Detect lines in several images at once.

        Args:
            images: list of (H_i, W_i, 3) uint8 RGB images (grayscale and RGBA accepted).
            descriptors: also return descriptors of the detected lines.
        Returns:
            one dict per image: ``lines`` (N, 2, 2) float32 xy in original pixels, clipped
            to the image (and refined against the image gradient if the decoding config's
            ``refine.enabled``); ``scores`` (N,) float32, descending; ``descriptors`` (N, D)
            float32 unit rows if asked.
        """
        if not images:
            return []
        if descriptors and not self.has_descriptors:
            raise ValueError("this model has no descriptor branch")
        groups = self._shape_groups(images)
        if len(groups) > 1:  # images of several input shapes: one batch per shape
            results: list[dict] = [{}] * len(images)
            for group in groups:
                for i, res in zip(group, self.detect_batch([images[i] for i in group], descriptors)):
                    results[i] = res
            return results
        x, sizes = self._prepare(images)
        maps = self.forward_maps(x, descriptors, dense_regression=not self.regression_at_peaks())
        dec = self.decode_maps(maps)
        dec_f = None
        if self.config.decode.flip:  # the mirrored batch, in the memory format of x
            x_f = x.flip(3).contiguous(memory_format=torch.channels_last) if self.device.type == "cpu" else x.flip(3)
            dec_f = self.decode_maps(self.forward_maps(x_f, False, dense_regression=not self.regression_at_peaks()))
        head = (maps["mid_logits"].shape[-1], maps["mid_logits"].shape[-2])  # (w, h)
        refine = self.config.decode.refine
        results, head_lines = [], []
        for b, (w, h) in enumerate(sizes):
            lines_h, scores = _valid(dec, b)
            if dec_f is not None:
                lines_h, scores = fuse_with_mirror(lines_h, scores, _valid(dec_f, b), head[0], self.config.decode)
            lines, scores = image_lines(lines_h, scores, head, (w, h), images[b], refine)
            if descriptors:  # pooled on the clipped segments, exactly as describe() does
                head_lines.append(torch.from_numpy(rescale_segments(lines, (w, h), head)).to(self.device))
            results.append({"lines": lines.astype(np.float32), "scores": scores.astype(np.float32)})
        if descriptors:
            for res, desc in zip(results, self.net.describe(maps["desc_map"], head_lines)):
                res["descriptors"] = desc.float().cpu().numpy()
        return results

    def detect(self, image: np.ndarray, descriptors: bool = False) -> dict:
        """``detect_batch`` for one image."""
        return self.detect_batch([image], descriptors)[0]

    @torch.inference_mode()
    def describe(self, image: np.ndarray, lines: np.ndarray) -> np.ndarray:
        """Descriptors of given segments.

        Args:
            image: (H, W, 3) uint8 RGB.
            lines: (N, 2, 2) xy in original pixels (from any detector).
        Returns:
            (N, D) float32 unit descriptors.
        """
        if not self.has_descriptors:
            raise ValueError("this model has no descriptor branch")
        x, [(w, h)] = self._prepare([image])
        maps = self.forward_maps(x, descriptors=True, dense_regression=not self.regression_at_peaks())
        head = (maps["desc_map"].shape[-1], maps["desc_map"].shape[-2])  # (w, h)
        lines_h = rescale_segments(np.asarray(lines, np.float32).reshape(-1, 2, 2), (w, h), head)
        desc = self.net.describe(maps["desc_map"], [torch.from_numpy(lines_h).to(self.device)])
        return desc[0].float().cpu().numpy()
