"""Narrower detector heads from a trained checkpoint: the start of a cheaper network.

Keeps, in every hidden layer of the midpoint, centerness, geometry and offset heads, the
``--channels`` channels that carry the most signal on a few real photos (mean activation
after the ReLU x the norm of the next layer's weights on the channel), copies their
weights, and folds each dropped channel's mean activation into the next layer's bias. The
result is a training checkpoint of the same preset with ``model.head_channels`` set to
``--channels``, to be fine-tuned with ``elsd train ... init_from=<it>`` (docs/model-card.md
has the commands). The backbone and the descriptor branch are copied unchanged.

    python scripts/prune_heads.py runs/v9-desc/last.pt runs/prune8.pt --channels 8 \
        --images ../shared/york-train --input-size 512
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

# Each head as its chain of convolutions (state-dict prefixes) and its last deconvolution.
CHAINS = {
    "midpoint": (["first", "body.1", "body.3", "body.5"], "up"),
    "centerness": (["first", "body.1", "body.3", "body.5"], "up"),
    "geometry": (["body.0", "body.2", "body.4"], "up"),
    "offset": (["body.0", "body.2", "body.4"], "up"),
}


def mean_activations(net, images: list[np.ndarray], config) -> dict[str, torch.Tensor]:
    """Mean post-ReLU activation per channel of every hidden head convolution, over the
    pixels of ``images`` (list of (H, W, 3) uint8 RGB) at the input size of ``config``
    (a ``ModelConfig``)."""
    import cv2

    sums: dict[str, torch.Tensor] = {}
    hooks = []
    for head, (convs, _) in CHAINS.items():
        for name in convs:
            module = net.get_submodule(f"{head}.{name}")
            key = f"{head}.{name}"

            def hook(_m, _i, out, key=key):
                sums[key] = sums.get(key, 0) + torch.relu(out).mean(dim=(0, 2, 3))

            hooks.append(module.register_forward_hook(hook))
    with torch.no_grad():
        for img in images:
            h, w = img.shape[:2]
            sw, sh = config.input_shape(w, h)
            x = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_AREA)
            x = torch.from_numpy(x).permute(2, 0, 1)[None].float() / 255.0
            net(x, descriptors=False)
    for hk in hooks:
        hk.remove()
    return {k: v / len(images) for k, v in sums.items()}


def _spatial_sum(weight: torch.Tensor, deconv: bool) -> torch.Tensor:
    """Per (out, in) the response of a layer to a constant input of 1: the kernel's sum,
    a quarter of it for the 4x4 stride-2 deconvolution (each output pixel sees 4 taps).
    Returns (C_out, C_in)."""
    if deconv:  # (C_in, C_out, k, k)
        return weight.sum(dim=(2, 3)).T / 4.0
    return weight.sum(dim=(2, 3))


def prune_state(state: dict, acts: dict[str, torch.Tensor], channels: int) -> dict:
    """The state dict with every head's hidden layers cut to ``channels``: in each layer
    the outputs with the largest mean activation (``acts``, from :func:`mean_activations`)
    x norm of the next layer's weights on them; each dropped channel's mean, taken as a
    constant, is folded into the next layer's bias (exact for a convolution away from the
    image border; for the last, transposed convolution, whose four output phases sum
    different taps, their average)."""
    out = dict(state)
    for head, (convs, up) in CHAINS.items():
        layers = [f"{head}.{c}" for c in convs] + [f"{head}.{up}"]
        keep_in = None  # channels kept at the input of the current layer
        for i, name in enumerate(layers):
            w, b = state[f"{name}.weight"].clone(), state[f"{name}.bias"].clone()
            deconv = i == len(layers) - 1
            if keep_in is not None:  # fold the dropped inputs' mean into the bias
                prev = layers[i - 1]
                drop = torch.ones(w.shape[0 if deconv else 1], dtype=torch.bool)
                drop[keep_in] = False
                mean = acts[prev] * drop
                b = b + _spatial_sum(w, deconv) @ mean
                w = w[keep_in] if deconv else w[:, keep_in]
            if not deconv:  # choose the kept outputs of this layer
                nxt = state[f"{layers[i + 1]}.weight"]
                out_norm = (
                    nxt.flatten(1).norm(dim=1)
                    if i + 1 == len(layers) - 1
                    else nxt.transpose(0, 1).flatten(1).norm(dim=1)
                )
                score = acts[name] * out_norm
                keep = torch.sort(torch.argsort(score, descending=True)[:channels]).values
                w, b = w[keep], b[keep]
                keep_in = keep
            out[f"{name}.weight"], out[f"{name}.bias"] = w.contiguous(), b.contiguous()
    return out


def main() -> None:
    from elsd_core.data.registry import load_dataset
    from elsd_core.model.checkpoint import load_model, save_checkpoint
    from elsd_core.model.elsd import ELSD

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("output", type=Path)
    ap.add_argument("--channels", type=int, default=8, help="hidden channels per head")
    ap.add_argument(
        "--images", type=Path, required=True, help="a YorkUrban folder whose photos measure the activations"
    )
    ap.add_argument("--count", type=int, default=16, help="photos used")
    ap.add_argument("--input-size", type=int, default=None)
    args = ap.parse_args()

    net, config, _ = load_model(args.checkpoint)
    if args.input_size:
        config = dataclasses.replace(config, input_size=args.input_size)
    if not args.channels < config.head_channels:
        raise SystemExit(f"--channels must be below the model's {config.head_channels}")
    samples = load_dataset("york", str(args.images))[: args.count]
    acts = mean_activations(net.eval().float(), [s.load_image() for s in samples], config)
    pruned_cfg = dataclasses.replace(config, head_channels=args.channels)
    student = ELSD(pruned_cfg)
    student.load_state_dict(prune_state(net.state_dict(), acts, args.channels))
    save_checkpoint(
        args.output,
        student,
        pruned_cfg,
        provenance={"pruned_from": str(args.checkpoint), "head_channels": args.channels},
    )
    print(
        f"wrote {args.output}: heads of {args.channels} channels "
        f"({sum(p.numel() for p in student.parameters())} parameters)"
    )


if __name__ == "__main__":
    main()
