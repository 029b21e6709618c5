"""Deformable convolution (Dai et al. 2017) in pure torch, sampling with ``grid_sample``.

torchvision's ``deform_conv2d`` is not available beside the CPU torch wheel used here, so
this module gathers the K = k*k offset samples of every output pixel with one bilinear
``grid_sample`` call (an im2col with fractional positions) and applies the kernel as one
matrix product. With zero offsets it equals ``nn.Conv2d`` with the same weights.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class DeformConv2d(nn.Module):
    """Stride-1 deformable convolution; offsets are predicted from the input by a
    zero-initialised 3x3 convolution, so training starts from an ordinary convolution.

    Input (B, C_in, H, W) -> output (B, C_out, H, W).
    """

    def __init__(self, cin: int, cout: int, kernel_size: int = 3, dilation: int = 1, bias: bool = True) -> None:
        super().__init__()
        self.cin, self.cout, self.k, self.dilation = cin, cout, kernel_size, dilation
        self.weight = nn.Parameter(torch.empty(cout, cin, kernel_size, kernel_size))
        self.bias = nn.Parameter(torch.zeros(cout)) if bias else None
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))
        kk = kernel_size * kernel_size
        self.offset = nn.Conv2d(cin, 2 * kk, 3, padding=1)
        nn.init.zeros_(self.offset.weight)
        nn.init.zeros_(self.offset.bias)
        r = (kernel_size - 1) // 2 * dilation
        ky, kx = torch.meshgrid(torch.arange(-r, r + 1, dilation), torch.arange(-r, r + 1, dilation), indexing="ij")
        self.register_buffer("kernel_xy", torch.stack([kx, ky], -1).reshape(kk, 2).float(), persistent=False)

    def forward(self, x: torch.Tensor, offsets: torch.Tensor | None = None) -> torch.Tensor:
        """x (B, C_in, H, W); offsets (B, 2K, H, W) as (dx, dy) per kernel tap, predicted
        from x when not given. Returns (B, C_out, H, W)."""
        b, c, h, w = x.shape
        kk = self.k * self.k
        if offsets is None:
            offsets = self.offset(x)
        off = offsets.view(b, kk, 2, h, w).permute(0, 1, 3, 4, 2)  # (B, K, H, W, 2) xy
        ys, xs = torch.meshgrid(
            torch.arange(h, device=x.device, dtype=x.dtype),
            torch.arange(w, device=x.device, dtype=x.dtype),
            indexing="ij",
        )
        base = torch.stack([xs, ys], -1)  # (H, W, 2)
        pos = base[None, None] + self.kernel_xy.to(x.dtype)[None, :, None, None] + off
        # (W-1, H-1) taken from the grid itself rather than Python ints, so an ONNX export
        # with dynamic height and width does not freeze the export size into the graph.
        scale = 2.0 / torch.stack([xs[0, -1], ys[-1, 0]]).clamp_min(1.0)
        grid = (pos * scale - 1).reshape(b, kk * h, w, 2)
        cols = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
        cols = cols.reshape(b, c * kk, h * w)  # index c * K + k, as in weight.view(cout, -1)
        out = torch.matmul(self.weight.reshape(self.cout, -1), cols).view(b, self.cout, h, w)
        if self.bias is not None:
            out = out + self.bias.view(1, -1, 1, 1)
        return out
