"""Inference-time merging of the detector heads into one wider head.

The midpoint, centerness, geometry and offset heads (``elsd_core.model.heads``) each run
a few 16-channel convolutions on the same shared feature; on a CPU such narrow layers run
far below the arithmetic peak (measured: the merged heads took the eager tiny network from
16.0 to 13.2 ms). :class:`FusedDetectorHeads` computes the same maps with fewer, wider
layers:

- the four first 3x3 convolutions become one convolution with their filters stacked
  (with its ReLU, a :class:`~elsd_core.model.onednn.ConvAct`);
- the localization bodies (midpoint + centerness) and the regression bodies (geometry +
  offset) each become one grouped convolution per layer (groups = 2);
- the centerness head can be left out (``centerness=None``) when the decoding does not use
  it (``DecodeConfig.centerness_power == 0``, as in the default model): measured on the
  default model (frozen, 256 input, 2 threads), the network went from 11.3 to 9.7 ms;
- the four 4x4 deconvolutions become one deconvolution with block-diagonal weights, padded
  to a multiple of 4 output channels (faster in oneDNN); its output is made contiguous
  so the element-wise operations on the maps run vectorised;
- with ``dense_regression=False`` only the localization maps go through a transposed
  convolution; the geometry and offset heads stop at their features, and
  :meth:`FusedDetectorHeads.regress_at` computes their last layer at the pixels the
  decoding reads (``elsd_core.model.peak_regression``).

Only for heads with plain (non-deformable) first convolutions. Outputs match the separate
heads up to float rounding (tests/model/test_fuse_heads.py).
"""

from __future__ import annotations

import torch
from torch import nn

from elsd_core.model.heads import LocalizationHead, RegressionHead
from elsd_core.model.onednn import ConvAct


def _convs(seq: nn.Sequential) -> list[nn.Conv2d]:
    return [m for m in seq if isinstance(m, nn.Conv2d)]


def _grouped(convs: list[nn.Conv2d]) -> nn.Conv2d:
    """k convolutions of the same shape -> one with groups=k: (B, kC, H, W) -> (B, kC', H, W)."""
    a, k = convs[0], len(convs)
    conv = nn.Conv2d(a.in_channels * k, a.out_channels * k, a.kernel_size, a.stride, a.padding, a.dilation, groups=k)
    with torch.no_grad():
        conv.weight.copy_(torch.cat([c.weight for c in convs]))
        conv.bias.copy_(torch.cat([c.bias for c in convs]))
    return conv


def _grouped_body(bodies: list[list[nn.Conv2d]]) -> nn.Sequential:
    """Parallel conv + ReLU stacks (one list of convolutions per head) -> one stack of
    grouped convolutions: (B, k C, H, W) -> (B, k C', H, W)."""
    layers = []
    for convs in zip(*bodies):
        layers += [_grouped(list(convs)), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def _same_shape(convs: list[nn.Conv2d]) -> bool:
    keys = {
        (c.in_channels, c.out_channels, c.kernel_size, c.stride, c.padding, c.dilation, c.groups, c.bias is not None)
        for c in convs
    }
    return len(keys) == 1


class FusedDetectorHeads(nn.Module):
    """The detector heads as one module: shared feature (B, C, h, w) -> dict with
    ``mid`` (B,1,2h,2w), ``cen`` (B,1,2h,2w; absent when built with ``centerness=None``),
    ``geo`` (B,G,2h,2w), G = 2 (direct angle) or 3 (doubled angle), and ``offset``
    (B,2,2h,2w); with ``dense_regression=False``, ``regression_features``
    (B, C_reg, h, w) instead of ``geo`` and ``offset`` (:meth:`regress_at`)."""

    def __init__(
        self,
        midpoint: LocalizationHead,
        centerness: LocalizationHead | None,
        geometry: RegressionHead,
        offset: RegressionHead,
    ) -> None:
        super().__init__()
        local = [midpoint] if centerness is None else [midpoint, centerness]
        if not all(isinstance(h.first, nn.Conv2d) for h in local):
            raise ValueError("only heads with a plain first convolution can be fused")
        loc = [[h.first, *_convs(h.body)] for h in local]
        reg = [_convs(geometry.body), _convs(offset.body)]
        firsts = [body[0] for body in loc] + [reg[0][0], reg[1][0]]
        if not _same_shape(firsts) or firsts[0].groups != 1:
            raise ValueError("the heads' first convolutions differ in shape")
        self.split = [c.out_channels for c in firsts]
        first = nn.Conv2d(
            firsts[0].in_channels,
            sum(self.split),
            firsts[0].kernel_size,
            firsts[0].stride,
            firsts[0].padding,
            firsts[0].dilation,
        )
        with torch.no_grad():
            first.weight.copy_(torch.cat([c.weight for c in firsts]))
            first.bias.copy_(torch.cat([c.bias for c in firsts]))
        self.first = ConvAct(first, relu=True)
        self.loc_body = _grouped_body([body[1:] for body in loc])
        self.reg_body = _grouped_body([body[1:] for body in reg])
        ups = [h.up for h in local] + [geometry.up, offset.up]
        self.names = ["mid", "cen"][: len(local)] + ["geo", "offset"]
        self.outs = [u.out_channels for u in ups]
        n_out = -(-sum(self.outs) // 4) * 4
        self.up = nn.ConvTranspose2d(
            sum(u.in_channels for u in ups), n_out, ups[0].kernel_size, ups[0].stride, ups[0].padding
        )
        with torch.no_grad():
            self.up.weight.zero_()  # (C_in, C_out, k, k), block-diagonal
            i = o = 0
            for u in ups:
                self.up.weight[i : i + u.in_channels, o : o + u.out_channels] = u.weight
                i, o = i + u.in_channels, o + u.out_channels
            self.up.bias.zero_()
            self.up.bias[:o] = torch.cat([u.bias for u in ups])
        self.n_loc = sum(self.split[: len(local)])
        # The localization heads' own transposed convolution, and the regression heads'
        # as the taps of elsd_core.model.peak_regression (blocks of ``up``).
        self.n_loc_out = sum(self.outs[: len(local)])
        self.loc_up = nn.ConvTranspose2d(self.n_loc, self.n_loc_out, ups[0].kernel_size, ups[0].stride, ups[0].padding)
        with torch.no_grad():
            self.loc_up.weight.copy_(self.up.weight[: self.n_loc, : self.n_loc_out])
            self.loc_up.bias.copy_(self.up.bias[: self.n_loc_out])
        self._taps = None  # regress_at's weights, made on first use

    def forward(self, feat: torch.Tensor, dense_regression: bool = True) -> dict[str, torch.Tensor]:
        x = self.first(feat)
        loc, reg = self.loc_body(x[:, : self.n_loc]), self.reg_body(x[:, self.n_loc :])
        if not dense_regression:
            maps = self.loc_up(loc).split(self.outs[:-2], dim=1)
            return {**dict(zip(self.names[:-2], maps)), "regression_features": reg}
        maps = self.up(torch.cat([loc, reg], 1)).contiguous()
        return dict(zip(self.names, maps[:, : sum(self.outs)].split(self.outs, dim=1)))

    def regress_at(self, features: torch.Tensor, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """The ``geo`` and ``offset`` maps at some pixels, from ``regression_features``
        (B, C_reg, h, w) of ``forward(..., dense_regression=False)``, on the CPU.
        ``index``: (B, K) flat indices into the (2h, 2w) maps. Returns ``geo`` (B, G, K)
        and ``offset`` (B, 2, K), equal to the dense maps there up to float rounding."""
        from elsd_core.model.peak_regression import regress_at, regression_taps

        if self._taps is None:
            outputs = slice(self.n_loc_out, sum(self.outs))
            self._taps = (
                regression_taps(self.up.weight[self.n_loc :, outputs]),
                self.up.bias[outputs].detach().float().cpu().numpy(),
            )
        values = regress_at(features, index, *self._taps)
        return dict(zip(self.names[-2:], values.split(self.outs[-2:], dim=1)))
