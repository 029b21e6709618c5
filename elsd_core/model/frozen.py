"""``ELSD.forward`` as frozen TorchScript graphs, for inference.

``torch.jit.trace`` + ``torch.jit.freeze`` fold the weights into the graph as constants and
run it without the eager network's Python overhead per layer. (With torch 2.13 the frozen
graph of the bundled model still runs each ReLU and addition as its own operation after
its convolution: 29 convolutions, 26 ReLUs. On the CPU ``Detector``
therefore freezes a copy rewritten by :mod:`elsd_core.model.onednn`, whose convolutions
take them as oneDNN post-ops.) On the 2-core development
CPU this runs the ``tiny`` network in about three quarters of the eager time
(docs/model-card.md). The outputs are those of the eager network up to float rounding
(tests/model/test_frozen.py).

A graph is traced for each input shape, dtype, device and pair of ``descriptors`` and
``dense_regression`` flags on its second use (:data:`TRACE_AFTER`) and kept; the first
call runs the eager network. Tracing the ``tiny`` network takes about 1.5 s on the
development CPU, so a shape seen once (the last, partial batch of a folder, or a photo of
a rare aspect ratio) is not worth a graph: traced on first use, those cost 3 of the 8 s of
`elsd detect` over 51 YorkUrban photos.

TorchScript is deprecated in recent PyTorch releases (in favour of ``torch.compile``, which
needs a C++ compiler and tens of seconds of compilation, too slow for a command-line run).
Its deprecation warnings are silenced here, and if tracing or freezing fails (a PyTorch
that no longer has them) the eager network is used, with one warning.
"""

from __future__ import annotations

import warnings

import torch
from torch import nn

from elsd_core.model.elsd import ELSD


class _TupleForward(nn.Module):
    """``ELSD.forward`` with fixed ``descriptors`` and ``dense_regression`` flags and a tuple
    output (traceable)."""

    def __init__(
        self,
        net: ELSD,
        descriptors: bool,
        names: tuple[str, ...],
        normalized: bool = False,
        dense_regression: bool = True,
    ) -> None:
        super().__init__()
        self.net, self.descriptors, self.names = net, descriptors, names
        self.normalized, self.dense_regression = normalized, dense_regression

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        maps = self.net(
            image, descriptors=self.descriptors, normalized=self.normalized, dense_regression=self.dense_regression
        )
        return tuple(maps[n] for n in self.names)


TRACE_AFTER = 2
"""Calls with one input key before its graph is traced (the first ones run eagerly)."""


class FrozenForward:
    """Callable like ``ELSD.forward``: ``(image (B, 3, S, S), descriptors, dense_regression)
    -> dict of maps``.

    Args:
        net: an ELSD network in eval mode; it must not change afterwards (its weights are
            copied into the graphs).
        normalized: the images come normalized (``ELSD.forward``'s ``normalized``).
    """

    def __init__(self, net: ELSD, normalized: bool = False) -> None:
        if net.training:
            raise ValueError("FrozenForward needs a network in eval mode")
        self.net = net
        self.normalized = normalized
        self._graphs: dict[tuple, tuple[torch.jit.ScriptModule, tuple[str, ...]]] = {}
        self._seen: dict[tuple, int] = {}

    def __call__(
        self, image: torch.Tensor, descriptors: bool = True, dense_regression: bool = True
    ) -> dict[str, torch.Tensor]:
        flags = (bool(descriptors), bool(dense_regression))
        key = (
            tuple(image.shape),
            image.dtype,
            image.device,
            flags,
            image.is_contiguous(memory_format=torch.channels_last),
        )
        if key not in self._graphs:
            self._seen[key] = self._seen.get(key, 0) + 1
            if self._seen[key] < TRACE_AFTER:
                return self._eager(image, *flags)
            self._graphs[key] = self._trace(image, *flags)
        graph, names = self._graphs[key]
        if graph is None:  # tracing failed: eager
            return self._eager(image, *flags)
        return dict(zip(names, graph(image)))

    def _eager(self, image: torch.Tensor, descriptors: bool, dense_regression: bool):
        return self.net(image, descriptors=descriptors, normalized=self.normalized, dense_regression=dense_regression)

    def _trace(self, image: torch.Tensor, descriptors: bool, dense_regression: bool):
        # Traced outside inference mode on a normal tensor: freezing needs ordinary tensors.
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            example = image.clone()
            names = tuple(self._eager(example, descriptors, dense_regression))
            wrapper = _TupleForward(self.net, descriptors, names, self.normalized, dense_regression).eval()
            try:
                graph = torch.jit.freeze(torch.jit.trace(wrapper, example, check_trace=False))
            except Exception as e:
                warnings.warn(
                    f"TorchScript tracing failed ({type(e).__name__}: {e}); running the eager network",
                    RuntimeWarning,
                    stacklevel=3,
                )
                graph = None
        return graph, names
