"""Export the ELSD network's dense maps to ONNX, checked against PyTorch.

Only the network (``ELSD.forward``: image -> dense maps) goes into the graph. Decoding and
line pooling (``ELSD.describe``) run on the onnxruntime outputs
(:class:`elsd_core.deploy.backends.onnx.OnnxDetector`): the decoding as the PyTorch
decoding's steps in NumPy (:mod:`elsd_core.inference.decode_numpy`, so that detection needs
no torch), the pooling in PyTorch; clipping and refinement are the PyTorch backend's own
code. docs/deployment.md gives the measurements behind this choice.

The file's ``metadata_props`` carry what the runtime needs besides the graph:

- ``elsd.format`` = ``elsd-onnx``, ``elsd.format_version``, ``elsd.elsd_version``;
- ``elsd.model`` the source model name; ``elsd.model_config`` the model config as JSON
  (decoding and pooling settings, input size);
- ``elsd.dynamic`` ``"1"`` when height and width are dynamic (else the graph takes only
  ``input_size`` x ``input_size``; the batch axis is always dynamic);
- ``elsd.outputs`` JSON list of the graph's output names, in order;
- ``elsd.pooling_state`` the line-pooling weights (the ``LinePooling`` state dict) as
  base64 of an ``.npz`` (absent without a descriptor branch);
- ``elsd.check`` JSON of the export check (max abs difference per output and input).
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
from pathlib import Path

import numpy as np

FORMAT = "elsd-onnx"
FORMAT_VERSION = 1
INPUT_NAME = "image"
MAP_NAMES = ("mid_logits", "cen_logits", "angle", "length", "offset", "desc_map")
DEFAULT_TOLERANCE = 1e-3
"""Default bound on the max abs difference between onnxruntime and PyTorch dense maps,
relative to ``max(1, max |PyTorch output|)``."""


class ExportError(RuntimeError):
    """An export that failed or did not pass its check; ``str(e)`` is one line."""


def _dense_maps_module(net, names: tuple[str, ...]):
    """``net`` wrapped to return its dense maps as a tuple in ``names`` order."""
    from torch import nn

    class DenseMaps(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net

        def forward(self, image):  # (B, 3, H, W) -> tuple of (B, C_k, Hh, Wh)
            maps = self.net(image, descriptors="desc_map" in names)
            return tuple(maps[k] for k in names)

    return DenseMaps().eval()


def encode_state(state: dict) -> str:
    """A dict of tensors/arrays -> base64 text of an ``.npz`` (for ONNX metadata)."""
    buf = io.BytesIO()
    arrays = {k: (v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)) for k, v in state.items()}
    np.savez(buf, **{k: a.astype(np.float32) for k, a in arrays.items()})
    return base64.b64encode(buf.getvalue()).decode("ascii")


def decode_state(text: str) -> dict[str, np.ndarray]:
    """Inverse of :func:`encode_state`."""
    with np.load(io.BytesIO(base64.b64decode(text)), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def check_images(size: int, seed: int = 0) -> dict[str, np.ndarray]:
    """The inputs an export is checked on, each (1, 3, size, size) float32 in [0, 1]:
    ``random`` (uniform noise) and ``synthetic`` (a rendered room scene, a real-looking
    image with edges, as the detector sees it)."""
    rng = np.random.default_rng(seed)
    out = {"random": rng.random((1, 3, size, size), dtype=np.float32)}
    try:
        from elsd_core.data.synthetic.dataset import generate

        img = generate("room", size, seed)["image"]
        out["synthetic"] = np.ascontiguousarray(img.transpose(2, 0, 1)[None].astype(np.float32) / 255.0)
    except Exception:
        pass
    return out


def compare(session, net, images: dict[str, np.ndarray], names: tuple[str, ...]) -> dict:
    """Max abs difference of every output between onnxruntime and PyTorch.

    Args:
        session: an ``onnxruntime.InferenceSession`` of the exported graph.
        net: the PyTorch ELSD network it was exported from (eval mode).
        images: name -> (B, 3, H, W) float32 inputs.
    Returns:
        ``{image name: {output name: max abs diff, "scale": max |PyTorch output|}}``.
    """
    import torch

    result = {}
    for key, x in images.items():
        got = session.run(list(names), {INPUT_NAME: x})
        with torch.inference_mode():
            ref = net(torch.from_numpy(x), descriptors="desc_map" in names)
        diffs = {n: _max_diff(n, g, ref[n].float().numpy()) for n, g in zip(names, got)}
        diffs["scale"] = max(float(ref[n].abs().max()) for n in names)
        result[key] = diffs
    return result


def _max_diff(name: str, a: np.ndarray, b: np.ndarray) -> float:
    """Max abs difference; ``angle`` (theta / pi) is periodic, so 0.9999 and 0.0001 differ
    by 0.0002 (the doubled encoding's atan2 may land on either side of the wrap)."""
    d = np.abs(a - b)
    if name == "angle":
        d = np.minimum(d % 1.0, 1.0 - d % 1.0)
    return float(d.max())


def worst_ratio(check: dict) -> float:
    """Largest ``diff / max(1, scale)`` over a :func:`compare` result."""
    worst = 0.0
    for diffs in check.values():
        scale = max(1.0, diffs["scale"])
        worst = max(worst, *(v / scale for k, v in diffs.items() if k != "scale"))
    return worst


def export_onnx(
    detector,
    path: str | Path,
    *,
    dynamic: bool = False,
    opset: int = 17,
    tolerance: float = DEFAULT_TOLERANCE,
    check_sizes: tuple[int, ...] = (),
) -> dict:
    """Export a detector's network to ONNX and check it against PyTorch.

    Args:
        detector: an :class:`elsd_core.inference.detector.Detector` (its network, BatchNorm folded,
            and its config, with the input size and decoding settings to store).
        path: the ``.onnx`` file; written only if the check passes (atomically).
        dynamic: dynamic height and width (any multiple of 32); else fixed at
            ``detector.config.input_size``. Always dynamic for ``keep_aspect`` models,
            whose input shape follows each image's. The batch axis is always dynamic.
        opset: ONNX opset.
        tolerance: bound on :func:`worst_ratio` of the check.
        check_sizes: also check random inputs of these sides (dynamic graphs only). The
            check always covers :func:`check_images` at the input size and, for dynamic
            graphs, a batch of 2 non-square random inputs.
    Returns:
        dict with ``path``, ``check`` (see :func:`compare`), ``worst`` and ``outputs``.
    Raises:
        ExportError: the export failed or its check exceeded ``tolerance`` (nothing written).
    """
    import warnings

    import onnx
    import onnxruntime as ort
    import torch

    from elsd_core import __version__
    from elsd_core.model.config import to_dict

    path = Path(path)
    config = detector.config
    dynamic = dynamic or config.keep_aspect
    net = detector.net.eval()
    if next(net.parameters()).device.type != "cpu":
        raise ExportError("export runs on the CPU: load the model with device='cpu'")
    s = config.input_size
    with torch.no_grad():  # the maps this network gives (no cen_logits if fused without NCS)
        given = net(torch.zeros(1, 3, s, s), descriptors=net.descriptor is not None)
    names = tuple(n for n in MAP_NAMES if n in given)
    module = _dense_maps_module(net, names)
    axes = {INPUT_NAME: {0: "batch"}}
    if dynamic:
        axes[INPUT_NAME].update({2: "height", 3: "width"})
    for n in names:
        axes[n] = {0: "batch", **({2: "head_height", 3: "head_width"} if dynamic else {})}
    tmp = path.with_name(path.name + ".tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                module,
                (torch.zeros(1, 3, s, s),),
                str(tmp),
                dynamo=False,
                opset_version=opset,
                input_names=[INPUT_NAME],
                output_names=list(names),
                dynamic_axes=axes,
                do_constant_folding=True,
            )
        model = onnx.load(str(tmp))
        onnx.checker.check_model(model)

        so = ort.SessionOptions()
        so.intra_op_num_threads = max(1, torch.get_num_threads())
        session = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
        images = check_images(s)
        if dynamic:
            rng = np.random.default_rng(1)
            h, w = s, s + ((s // 2) // 32) * 32
            images[f"random_{h}x{w}"] = rng.random((2, 3, h, w), dtype=np.float32)
        for extra in check_sizes if dynamic else ():
            images[f"random_{extra}"] = np.random.default_rng(extra).random((1, 3, extra, extra), dtype=np.float32)
        check = compare(session, net, images, names)
        worst = worst_ratio(check)
        if worst > tolerance:
            raise ExportError(
                f"onnxruntime differs from PyTorch by {worst:.3g} (relative max "
                f"abs difference) > tolerance {tolerance:g}; nothing written"
            )

        meta = {
            "elsd.format": FORMAT,
            "elsd.format_version": str(FORMAT_VERSION),
            "elsd.elsd_version": __version__,
            "elsd.model": str(detector.name),
            "elsd.model_config": json.dumps(to_dict(config), sort_keys=True),
            "elsd.dynamic": "1" if dynamic else "0",
            "elsd.outputs": json.dumps(list(names)),
            "elsd.check": json.dumps(check, sort_keys=True),
        }
        if net.pooling is not None:
            meta["elsd.pooling_state"] = encode_state(net.pooling.state_dict())
        del model.metadata_props[:]
        for k, v in meta.items():
            entry = model.metadata_props.add()
            entry.key, entry.value = k, v
        model.doc_string = f"ELSD dense maps ({config.name}), exported by elsd {__version__}"
        onnx.save(model, str(tmp))
        tmp.replace(path)
    except ExportError:
        raise
    except Exception as e:
        first = next((ln for ln in str(e).splitlines() if ln.strip()), type(e).__name__)
        raise ExportError(f"ONNX export failed: {type(e).__name__}: {first[:200]}") from e
    finally:
        tmp.unlink(missing_ok=True)
    return {
        "path": path,
        "check": check,
        "worst": worst,
        "outputs": list(names),
        "config": dataclasses.asdict(config),
        "dynamic": dynamic,
    }
