"""Line pooling (paper Sec. 3.4): segments + dense descriptor map -> (N, D) unit vectors."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from elsd_core.geometry.lines import canonical_order
from elsd_core.model.config import LinePoolingConfig


def line_sample_grid(lines: torch.Tensor, cfg: LinePoolingConfig) -> torch.Tensor:
    """Sample positions of the rotated RoI of each segment.

    Args:
        lines: (N, 2, 2) segments in descriptor-map pixels.
    Returns:
        (N, H', W', 2) xy positions: H' along the segment (from its canonical first
        endpoint to the second), W' across it, spanning ``cfg.width`` pixels.
    """
    lines = canonical_order(lines)
    p1, p2 = lines[:, 0], lines[:, 1]
    d = p2 - p1
    u = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    normal = torch.stack([-u[:, 1], u[:, 0]], -1)
    t = torch.linspace(0, 1, cfg.samples_along, device=lines.device, dtype=lines.dtype)
    s = torch.linspace(-cfg.width / 2, cfg.width / 2, cfg.samples_across, device=lines.device, dtype=lines.dtype)
    along = p1[:, None] + t[None, :, None] * d[:, None]  # (N, H', 2)
    return along[:, :, None] + s[None, None, :, None] * normal[:, None, None]


class LinePooling(nn.Module):
    """Rotated-RoI bilinear sampling -> 1 x W' depth-wise conv -> stride-S max pool along
    the line -> fully connected -> L2 norm."""

    def __init__(self, channels: int, dim: int, cfg: LinePoolingConfig) -> None:
        super().__init__()
        if cfg.samples_along % cfg.pool_stride:
            raise ValueError("samples_along must be a multiple of pool_stride")
        self.cfg = cfg
        # No biases: a constant offset would pull every descriptor towards one direction.
        self.depthwise = nn.Conv2d(channels, channels, (1, cfg.samples_across), groups=channels, bias=False)
        self.fc = nn.Linear(channels * cfg.samples_along // cfg.pool_stride, dim, bias=False)

    def forward(self, desc_map: torch.Tensor, lines: list[torch.Tensor]) -> list[torch.Tensor]:
        """Descriptors of given segments.

        Args:
            desc_map: (B, C, H, W) dense descriptor map.
            lines: B tensors (N_b, 2, 2) of segments in desc_map pixels.
        Returns:
            B tensors (N_b, D), L2-normalised (empty (0, D) where N_b = 0).
        """
        _b, c, h, w = desc_map.shape
        cfg = self.cfg
        counts = [len(x) for x in lines]
        if sum(counts) == 0:
            return [desc_map.new_zeros(0, self.fc.out_features) for _ in lines]
        scale = desc_map.new_tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)])
        feats = []
        for i, segs in enumerate(lines):
            if len(segs) == 0:
                continue
            grid = line_sample_grid(segs.to(desc_map.dtype), cfg) * scale - 1  # (N, H', W', 2)
            n = len(segs)
            sampled = F.grid_sample(
                desc_map[i : i + 1],
                grid.reshape(1, n * cfg.samples_along, cfg.samples_across, 2),
                mode="bilinear",
                padding_mode="border",
                align_corners=True,
            )
            # (1, C, N*H', W') -> (N, C, H', W')
            feats.append(sampled.reshape(c, n, cfg.samples_along, cfg.samples_across).permute(1, 0, 2, 3))
        x = self.depthwise(torch.cat(feats))  # (N, C, H', 1)
        x = F.max_pool1d(x.squeeze(-1), cfg.pool_stride, cfg.pool_stride)  # (N, C, H'/S)
        x = F.normalize(self.fc(x.flatten(1)), dim=-1)
        return list(torch.split(x, counts))
