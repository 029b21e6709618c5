"""The one ELSD network, used by training, evaluation, detection and export."""

from __future__ import annotations

import math

import torch
from torch import nn

from elsd_core.model.backbone import build_backbone
from elsd_core.model.config import MEAN, STD, ModelConfig
from elsd_core.model.heads import DescriptorHead, LocalizationHead, RegressionHead
from elsd_core.model.pooling import LinePooling
from elsd_core.model.tripoints import MAPS as TRIPOINT_MAPS
from elsd_core.model.tripoints import TriPointMaps

INPUT_MULTIPLE = 32
"""Input sides must be multiples of this (the backbone's total downsampling)."""


def check_image_batch(image: torch.Tensor) -> None:
    """Raise ``ValueError`` (one line) unless ``image`` is (B, 3, H, W) with H and W
    multiples of :data:`INPUT_MULTIPLE` (as kornia's ``KORNIA_CHECK_SHAPE`` does).

    Skipped while tracing, scripting or exporting to ONNX, where shapes are symbolic.
    """
    if torch.jit.is_tracing() or torch.jit.is_scripting() or torch.onnx.is_in_onnx_export():
        return
    shape = tuple(image.shape)
    if len(shape) != 4 or shape[1] != 3:
        raise ValueError(f"the network takes images of shape (B, 3, H, W) (RGB in [0, 1]), got {shape}")
    h, w = shape[2], shape[3]
    if h % INPUT_MULTIPLE or w % INPUT_MULTIPLE or h == 0 or w == 0:
        raise ValueError(
            f"the network's input sides must be positive multiples of {INPUT_MULTIPLE}, got {h}x{w} (H x W)"
        )


def _tripoint_maps(config: ModelConfig) -> TriPointMaps | None:
    """The tri-point maps of ``config.detector_heads == "tripoints"``, None for ELSD's
    heads; ValueError (one line) for another name or a backbone without M-LSD's maps."""
    if config.detector_heads == "elsd":
        return None
    if config.detector_heads != "tripoints":
        raise ValueError(f"detector_heads must be 'elsd' or 'tripoints', not {config.detector_heads!r}")
    if config.backbone != "mbv2" or not config.mlsd_maps or config.feature_channels != 64 + TRIPOINT_MAPS:
        raise ValueError("detector_heads='tripoints' needs the mbv2 backbone with mlsd_maps and feature_channels 80")
    return TriPointMaps(config.length_norm)


class ELSD(nn.Module):
    """Backbone -> shared feature -> detector heads and descriptor branch (paper Fig. 2).

    ``forward`` returns dense maps only; ``elsd_core.inference.decode`` turns them into segments and
    ``describe`` pools descriptors for any segments.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        c, ch = config.feature_channels, config.head_channels
        self.backbone = build_backbone(config)
        if config.angle_encoding not in ("direct", "doubled"):
            raise ValueError(f"angle_encoding must be 'direct' or 'doubled', not {config.angle_encoding!r}")
        self.doubled = config.angle_encoding == "doubled"
        self.tripoints = _tripoint_maps(config)
        if self.tripoints is None:
            self.midpoint = LocalizationHead(c, ch, config.deformable)
            self.centerness = LocalizationHead(c, ch, config.deformable)
            # angle (1 channel, or cos 2 theta and sin 2 theta), then length
            self.geometry = RegressionHead(c, ch, 3 if self.doubled else 2)
            self.offset = RegressionHead(c, ch, 2)  # dx, dy
        self.descriptor = None
        self.pooling = None
        if config.descriptor:
            self.descriptor = DescriptorHead(c, config.descriptor_map_channels)
            self.pooling = LinePooling(config.descriptor_map_channels, config.descriptor_dim, config.pooling)
        # Set by elsd_core.model.fuse.fuse_for_inference: the detector heads as one.
        self.fused_heads: nn.Module | None = None
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1), persistent=False)

    def forward(
        self, image: torch.Tensor, descriptors: bool = True, normalized: bool = False, dense_regression: bool = True
    ) -> dict[str, torch.Tensor]:
        """Dense maps of a batch of images.

        Args:
            image: (B, 3, H, W) RGB in [0, 1]; H and W multiples of 32 (square S x S
                for the preset's input size, or its aspect-kept shape).
            descriptors: compute ``desc_map`` (skipped when only lines are needed).
            normalized: ``image`` is already ``(rgb - MEAN) / STD`` (as
                :func:`elsd_core.inference.preprocess.normalized_batch`
                makes it): the network skips that step.
            dense_regression: compute the regression maps (``angle``, ``angle_vec``,
                ``length``, ``offset``) at every pixel; when false (a network fused for
                inference only), return ``regression_features`` instead, from which
                :meth:`regression_at` gives them at the pixels the decoding reads
                (a tri-point network, ``detector_heads="tripoints"``, always computes
                them, and has no ``cen_logits``).
        Returns:
            dict, with Hh = Wh = S * 2 / feature_stride (the head resolution):
            ``mid_logits`` (B, 1, Hh, Wh): midpoint logits;
            ``cen_logits`` (B, 1, Hh, Wh): line-centerness logits (absent when the network
            was fused for inference without its centerness head);
            ``angle`` (B, 1, Hh, Wh): theta / pi in [0, 1];
            ``angle_vec`` (B, 2, Hh, Wh): (cos 2 theta, sin 2 theta), only with
            ``angle_encoding="doubled"``;
            ``length`` (B, 1, Hh, Wh): rho / Wh, >= 0;
            ``offset`` (B, 2, Hh, Wh): sub-pixel midpoint offset (dx, dy) in head pixels;
            ``regression_features`` (B, C, Hh / 2, Wh / 2), instead of the four above
            when ``dense_regression`` is false;
            ``desc_map`` (B, D_map, Hh, Wh): dense descriptor map (if the branch exists and
            ``descriptors`` is true).
        Raises:
            ValueError: ``image`` is not (B, 3, H, W) with sides multiples of 32, or
                ``dense_regression`` is false for a network without fused heads.
        """
        check_image_batch(image)
        feat = self.backbone(image if normalized else (image - self.mean) / self.std)
        if self.tripoints is not None:
            out = self._tripoint_outputs(feat)
        else:
            out = self._head_outputs(feat, dense_regression)
        if self.descriptor is not None and descriptors:
            out["desc_map"] = self.descriptor(feat)
        return out

    def _tripoint_outputs(self, feat: torch.Tensor) -> dict[str, torch.Tensor]:
        """The detector maps of a tri-point network (:mod:`elsd_core.model.tripoints`)
        from the backbone's feature, whose last channels are M-LSD's maps."""
        out = self.tripoints(feat[:, -TRIPOINT_MAPS:])
        if not self.doubled:
            del out["angle_vec"]
        return out

    def _head_outputs(self, feat: torch.Tensor, dense_regression: bool) -> dict[str, torch.Tensor]:
        """The detector maps of :meth:`forward` from ELSD's heads (fused or not)."""
        if self.fused_heads is not None:
            heads = self.fused_heads(feat, dense_regression)
        elif not dense_regression:
            raise ValueError(
                "only a network fused for inference (elsd_core.model.fuse) "
                "computes its regression at the decoded midpoints"
            )
        else:
            heads = {
                "mid": self.midpoint(feat),
                "cen": self.centerness(feat),
                "geo": self.geometry(feat).contiguous(),  # vectorised element-wise ops
                "offset": self.offset(feat),
            }
        out = {"mid_logits": heads["mid"]}
        if "cen" in heads:
            out["cen_logits"] = heads["cen"]
        if dense_regression:
            out.update(self._regression_outputs(heads["geo"], heads["offset"]))
        else:
            out["regression_features"] = heads["regression_features"]
        return out

    def _regression_outputs(self, geo: torch.Tensor, offset: torch.Tensor) -> dict[str, torch.Tensor]:
        """The heads' raw geometry (B, G, *S) and offset (B, 2, *S) -> ``length``,
        ``offset``, ``angle`` (and ``angle_vec``) of :meth:`forward`, each (B, C, *S)."""
        out = {"length": nn.functional.softplus(geo[:, -1:]), "offset": offset}
        if self.doubled:
            vec = geo[:, :2]
            two_theta = torch.atan2(vec[:, 1:], vec[:, :1])  # (-pi, pi]
            out["angle"] = torch.remainder(two_theta / (2 * math.pi), 1.0)
            out["angle_vec"] = vec
        else:
            out["angle"] = torch.sigmoid(geo[:, :1])
        return out

    def regression_at(self, maps: dict[str, torch.Tensor], index: torch.Tensor) -> dict[str, torch.Tensor]:
        """The regression maps of :meth:`forward` at some pixels, from the
        ``regression_features`` of ``forward(..., dense_regression=False)`` (on the CPU).

        Args:
            maps: that call's output; index: (B, K) flat indices into the (Hh, Wh) maps.
        Returns:
            ``length``, ``offset``, ``angle`` (and ``angle_vec``), each (B, C, K): the
            dense maps' values at those pixels, up to float rounding.
        """
        if self.fused_heads is None:
            raise ValueError("only a network fused for inference computes its regression at given pixels")
        raw = self.fused_heads.regress_at(maps["regression_features"], index)
        return self._regression_outputs(raw["geo"], raw["offset"])

    def describe(self, desc_map: torch.Tensor, lines: list[torch.Tensor]) -> list[torch.Tensor]:
        """Line pooling: B tensors (N_b, 2, 2) of segments in head pixels -> B tensors
        (N_b, D) of unit descriptors."""
        if self.pooling is None:
            raise RuntimeError("this model was built without the descriptor branch")
        return self.pooling(desc_map, lines)
