"""Convolutions with their residual addition and ReLU as one oneDNN call, for CPU inference.

PyTorch runs each ReLU and each residual addition after a convolution as an operation of
its own, another pass over the feature map in memory; its frozen TorchScript graphs do
the same (torch 2.13: 29 convolutions and 26 ReLUs in the bundled network's graph). oneDNN,
PyTorch's CPU convolution library, can apply both as *post-ops* of the convolution, on the
output while it is still in registers: ``torch.ops.mkldnn._convolution_pointwise`` (the
operation that ``torch.compile``'s CPU backend emits), here with each weight reordered
once into oneDNN's blocked layout (``_reorder_convolution_weight``) instead of on every
call.

- :class:`ConvAct` is ``act(conv(x) [+ other])`` in plain PyTorch operations, the form the
  inference rewrites (``elsd_core.model.fuse``) build on; :class:`OneDNNConvAct` computes
  the same in one oneDNN call.
- :func:`fuse_pointwise` rewrites a network for it, in place: ``Conv2d -> ReLU`` pairs
  inside ``nn.Sequential`` containers, the separable blocks (depth-wise + ReLU, then
  point-wise + residual + ReLU, :class:`FusedSeparableBlock`), and every :class:`ConvAct`.

With the post-ops or without them, oneDNN gave the same maps: the bundled network's bit
for bit on the development CPU (tests/model/test_onednn.py checks a ``tiny`` network to
1e-5). Measured on the 2-core development CPU (frozen, 512x384 input, 2
threads, interleaved): the bundled network 25.4 -> 22.0 ms (docs/model-card.md).

The operation is private to PyTorch and exists only in builds with oneDNN (the x86 wheels
have it): :func:`onednn_available` tells, and ``Detector`` runs a rewritten copy of its
network on the CPU only where it is and where the copy works (else the plain network,
with a warning).
"""

from __future__ import annotations

import functools
import warnings

import torch
import torch.nn.functional as F
from torch import nn

NOMINAL_SIZE = (64, 64)
"""The spatial size of the input for which each weight is reordered (oneDNN picks the
blocked layout from the problem's shape; any other input size runs with it too, and at
512x384 it was as fast as a layout chosen for each layer's own size)."""


def onednn_available() -> bool:
    """Whether this PyTorch has oneDNN's fused convolution (the operation and the weight
    reorder), so that :func:`fuse_pointwise` applies."""
    try:
        ops = torch.ops.mkldnn
        return (
            torch.backends.mkldnn.is_available()
            and hasattr(ops, "_convolution_pointwise")
            and hasattr(ops, "_reorder_convolution_weight")
        )
    except (AttributeError, RuntimeError):
        return False


class ConvAct(nn.Module):
    """``relu(conv(x) + other)``, the addition when ``other`` is given and the ReLU when
    ``relu``. (B, C_in, H, W)[, (B, C_out, H', W')] -> (B, C_out, H', W')."""

    def __init__(self, conv: nn.Conv2d, relu: bool) -> None:
        super().__init__()
        self.conv, self.relu = conv, relu

    def forward(self, x: torch.Tensor, other: torch.Tensor | None = None) -> torch.Tensor:
        y = self.conv(x)
        if other is not None:
            y = y + other
        return F.relu(y) if self.relu else y


def _convertible(conv: nn.Module) -> bool:
    """A plain 2-D convolution with zero padding given in pixels."""
    return type(conv) is nn.Conv2d and conv.padding_mode == "zeros" and not isinstance(conv.padding, str)


def _fused_conv(
    x: torch.Tensor,
    other: torch.Tensor | None,
    weight: torch.Tensor,
    bias: torch.Tensor | None,
    padding: list[int],
    stride: list[int],
    dilation: list[int],
    groups: int,
    attr: str,
) -> torch.Tensor:
    """One oneDNN convolution with the post-ops: ``+ other`` when given, then ``attr``
    ("relu" or "none"). Scripted (:func:`_scripted_fused_conv`), as tracing cannot record
    the operation's empty list of optional scalars."""
    scalars: list[int | float | complex | None] = []  # the ReLU takes none
    if other is None:
        return torch.ops.mkldnn._convolution_pointwise(
            x, weight, bias, padding, stride, dilation, groups, attr, scalars, ""
        )
    unary: str | None = None if attr == "none" else attr
    return torch.ops.mkldnn._convolution_pointwise(
        x, other, weight, bias, padding, stride, dilation, groups, "add", None, unary, scalars, ""
    )


@functools.lru_cache(maxsize=1)
def _scripted_fused_conv():
    """:func:`_fused_conv` as TorchScript, compiled on first use (once per process;
    TorchScript's deprecation warning silenced, as in ``elsd_core.model.frozen``)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return torch.jit.script(_fused_conv)


class OneDNNConvAct(nn.Module):
    """:class:`ConvAct` as one oneDNN call (module docstring), for CPU float32 inputs; the
    weight in oneDNN's layout (not a state to save or move: build it on the CPU, from a
    network in eval mode). Traceable: frozen graphs record the call."""

    def __init__(self, conv: nn.Conv2d, relu: bool) -> None:
        super().__init__()
        if not _convertible(conv):
            raise ValueError(f"not a plain zero-padded Conv2d: {conv}")
        self.padding, self.stride = list(conv.padding), list(conv.stride)
        self.dilation, self.groups = list(conv.dilation), conv.groups
        self.attr = "relu" if relu else "none"
        shape = [1, conv.in_channels, *NOMINAL_SIZE]
        with torch.no_grad():
            weight = torch.ops.mkldnn._reorder_convolution_weight(
                conv.weight.detach().float(), self.padding, self.stride, self.dilation, self.groups, shape
            )
        self.register_buffer("weight", weight, persistent=False)
        self.register_buffer("bias", None if conv.bias is None else conv.bias.detach().float(), persistent=False)

    def forward(self, x: torch.Tensor, other: torch.Tensor | None = None) -> torch.Tensor:
        return _scripted_fused_conv()(
            x, other, self.weight, self.bias, self.padding, self.stride, self.dilation, self.groups, self.attr
        )


class FusedSeparableBlock(nn.Module):
    """A :class:`~elsd_core.model.backbone.SeparableBlock` (BatchNorm folded) as two
    :class:`ConvAct`: the depth-wise convolution with its ReLU, then the point-wise one
    with the residual and the ReLU. (B, C_in, H, W) -> (B, C_out, H / s, W / s)."""

    def __init__(self, dw: nn.Module, pw: nn.Module, residual: bool) -> None:
        super().__init__()
        self.dw, self.pw, self.residual = dw, pw, residual

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pw(self.dw(x), x if self.residual else None)

    @staticmethod
    def applies(block: nn.Module) -> bool:
        """Whether ``block`` is a separable block whose BatchNorms are folded."""
        from elsd_core.model.backbone import SeparableBlock

        return (
            isinstance(block, SeparableBlock)
            and len(block.dw) == 2
            and _convertible(block.dw[0])
            and isinstance(block.dw[1], nn.ReLU)
            and len(block.pw) == 1
            and _convertible(block.pw[0])
        )


def _conv_acts(seq: nn.Sequential) -> nn.Sequential:
    """``Conv2d -> ReLU`` pairs of a Sequential as :class:`ConvAct` (the rest kept)."""
    items, layers, i = list(seq), [], 0
    while i < len(items):
        pair = i + 1 < len(items) and _convertible(items[i]) and isinstance(items[i + 1], nn.ReLU)
        layers.append(ConvAct(items[i], relu=True) if pair else items[i])
        i += 2 if pair else 1
    return nn.Sequential(*layers)


def _rewrite(module: nn.Module) -> None:
    """The separable blocks and ``Conv2d -> ReLU`` pairs below ``module`` as
    :class:`ConvAct`, in place."""
    for name, child in list(module.named_children()):
        if FusedSeparableBlock.applies(child):
            child = FusedSeparableBlock(
                ConvAct(child.dw[0], relu=True), ConvAct(child.pw[0], relu=True), child.residual
            )
        elif isinstance(child, nn.Sequential):
            child = _conv_acts(child)
        else:
            _rewrite(child)
            continue
        setattr(module, name, child)
        _rewrite(child)


def _to_onednn(module: nn.Module) -> None:
    """Every :class:`ConvAct` below ``module`` as a :class:`OneDNNConvAct`."""
    for name, child in list(module.named_children()):
        if isinstance(child, ConvAct) and _convertible(child.conv):
            setattr(module, name, OneDNNConvAct(child.conv, child.relu))
        else:
            _to_onednn(child)


def fuse_pointwise(net: nn.Module) -> nn.Module:
    """Rewrite ``net`` (on the CPU, in eval mode, BatchNorm folded: after
    ``elsd_core.model.fuse.fuse_for_inference``) so that its convolutions run with their
    residual additions and ReLUs as oneDNN post-ops (module docstring), in place. Needs
    :func:`onednn_available`. The result is for CPU inference only: it cannot be trained,
    saved or moved to another device. Returns ``net``."""
    if not onednn_available():
        raise RuntimeError("this PyTorch has no oneDNN fused convolution")
    if net.training:
        raise ValueError("fuse_pointwise needs a network in eval mode")
    if any(p.device.type != "cpu" for p in net.parameters()):
        raise ValueError("fuse_pointwise is for networks on the CPU")
    _rewrite(net)
    _to_onednn(net)
    return net
