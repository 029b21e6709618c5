"""onnxruntime backend: the dense maps of an ``elsd export`` file computed by onnxruntime,
everything else by the PyTorch code of :class:`elsd_core.inference.detector.Detector`.

    >>> from elsd_core.deploy.backends.onnx import OnnxDetector
    >>> det = OnnxDetector("model.onnx")
    >>> out = det.detect(rgb_uint8_image, descriptors=True)   # same keys as Detector

Preprocessing (resize to the input size), decoding (:func:`elsd_core.inference.decode.decode`),
clipping and mapping back to image pixels, and line pooling are *the same code* as the
PyTorch backend: :class:`OnnxDetector` is a :class:`~elsd_core.inference.detector.Detector` whose
``net`` is an :class:`OnnxNetwork` (onnxruntime for ``forward``, the model's own
:class:`~elsd_core.model.pooling.LinePooling`, rebuilt from the weights stored in the file, for
``describe``). Needs ``pip install 'elsd[onnx]'`` (onnxruntime) and torch.
"""

from __future__ import annotations

import dataclasses
import json
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from elsd_core.inference.detector import Detector, override_decoding
from elsd_core.threads import torch

INSTALL_HINT = "the onnxruntime backend needs onnxruntime: pip install 'elsd[onnx]'"


class OnnxModelError(ValueError):
    """An ``.onnx`` file that is not a usable elsd export; ``str(e)`` is one line."""


def import_onnxruntime():
    """``onnxruntime``, or ImportError with a one-line install hint."""
    try:
        import onnxruntime
    except ImportError:
        raise ImportError(INSTALL_HINT) from None
    return onnxruntime


def read_metadata(session) -> dict[str, str]:
    """The ``elsd.*`` metadata of the model an onnxruntime ``InferenceSession`` holds (see
    :mod:`elsd_core.deploy.export`)."""
    from elsd_core.deploy.export import FORMAT, FORMAT_VERSION

    meta = dict(session.get_modelmeta().custom_metadata_map)
    if meta.get("elsd.format") != FORMAT:
        raise OnnxModelError("not an elsd ONNX export (no elsd.format metadata); make one with `elsd export`")
    if int(meta.get("elsd.format_version", "0")) > FORMAT_VERSION:
        raise OnnxModelError(f"written by a newer elsd ({meta.get('elsd.elsd_version')}); upgrade elsd to read it")
    return meta


@contextmanager
def torch_threads(n: int):
    """Run the block with ``torch.set_num_threads(n)``, then restore the previous count."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class OnnxNetwork:
    """Stands in for :class:`elsd_core.model.elsd.ELSD` inside a Detector.

    Args:
        session: ``onnxruntime.InferenceSession`` of an elsd export.
        outputs: its output names (``elsd.outputs``).
        pooling: the model's LinePooling with its weights, or None (no descriptor branch).
    """

    def __init__(self, session, outputs: list[str], pooling) -> None:
        self.session = session
        self.outputs = list(outputs)
        self.pooling = pooling
        self.descriptor = "desc_map" in self.outputs or None

    def __call__(self, image: torch.Tensor, descriptors: bool = True) -> dict[str, torch.Tensor]:
        """(B, 3, H, W) RGB in [0, 1] -> the dense maps of ``ELSD.forward`` (CPU tensors)."""
        names = [n for n in self.outputs if descriptors or n != "desc_map"]
        # The NCHW copy in NumPy: a multi-threaded torch copy here would leave PyTorch's
        # OpenMP workers spinning while onnxruntime runs (see OnnxDetector.detect_batch).
        x = np.ascontiguousarray(image.detach().cpu().float().numpy())
        got = self.session.run(names, {self.session.get_inputs()[0].name: x})
        return {n: torch.from_numpy(np.asarray(a)) for n, a in zip(names, got)}

    def describe(self, desc_map: torch.Tensor, lines: list[torch.Tensor]) -> list[torch.Tensor]:
        """Line pooling, as ``ELSD.describe``: B tensors (N_b, 2, 2) in head pixels ->
        B tensors (N_b, D) unit descriptors."""
        if self.pooling is None:
            raise RuntimeError("this model was built without the descriptor branch")
        return self.pooling(desc_map, lines)


class OnnxDetector(Detector):
    """A Detector running the network of an ``elsd export`` file in onnxruntime (CPU).

    Args:
        path: the ``.onnx`` file.
        input_size: network input side; default the exported one. A fixed-size export
            accepts only its own size; a ``--dynamic`` one any multiple of 32.
        threshold, max_lines, refine: override the decoding config stored in the file.
        threads: onnxruntime intra-op threads (default: ``torch.get_num_threads()``, so
            both backends use the same number of cores).
    Raises:
        ImportError: onnxruntime is not installed (one-line hint).
        OnnxModelError: not an elsd export, or an input size it cannot take.
        FileNotFoundError: no such file.
    """

    def __init__(
        self,
        path: str | Path,
        input_size: int | None = None,
        threshold: float | None = None,
        max_lines: int | None = None,
        threads: int | None = None,
        refine: bool | None = None,
    ) -> None:
        ort = import_onnxruntime()
        from elsd_core.deploy.export import decode_state
        from elsd_core.model.config import LinePoolingConfig, ModelConfig, from_dict
        from elsd_core.model.pooling import LinePooling

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no such ONNX file: {path}")
        so = ort.SessionOptions()
        so.intra_op_num_threads = int(threads or max(1, torch.get_num_threads()))
        so.inter_op_num_threads = 1
        try:
            session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        except Exception as e:
            first = next((ln for ln in str(e).splitlines() if ln.strip()), type(e).__name__)
            raise OnnxModelError(f"onnxruntime cannot load {path}: {first[:160]}") from None
        meta = read_metadata(session)
        config: ModelConfig = from_dict(ModelConfig, json.loads(meta["elsd.model_config"]))
        self.dynamic = meta.get("elsd.dynamic") == "1"
        if input_size is not None:
            if input_size < 32 or input_size % 32:
                raise ValueError(f"input size must be a positive multiple of 32, got {input_size}")
            if not self.dynamic and input_size != config.input_size:
                raise OnnxModelError(
                    f"{path.name} was exported for input size {config.input_size} only; "
                    f"export with dynamic=True to use input_size={input_size}"
                )
        decode_cfg = override_decoding(config.decode, threshold, max_lines, refine)
        self.config = dataclasses.replace(config, decode=decode_cfg, input_size=input_size or config.input_size)
        pooling = None
        if "elsd.pooling_state" in meta:
            pcfg = (
                config.pooling
                if isinstance(config.pooling, LinePoolingConfig)
                else from_dict(LinePoolingConfig, config.pooling)
            )
            pooling = LinePooling(config.descriptor_map_channels, config.descriptor_dim, pcfg)
            state = {k: torch.from_numpy(v) for k, v in decode_state(meta["elsd.pooling_state"]).items()}
            pooling.load_state_dict(state)
            pooling.eval()
        self.net = OnnxNetwork(session, json.loads(meta["elsd.outputs"]), pooling)
        self._forward = self.net
        self.device = torch.device("cpu")
        self.path = path
        self.source_name = meta.get("elsd.model", path.stem)
        self.name = f"{self.source_name} (onnxruntime)"

    # PyTorch's OpenMP workers keep spinning for a while after each multi-threaded torch
    # operation and then compete with onnxruntime's own threads: measured, detect() took
    # 22.6 ms per image with torch on 2 threads against 13.3 ms with torch on 1 thread.
    # The torch work around the network (resize, decoding, pooling) is small, so it runs
    # on one thread here.
    def detect_batch(self, images: list[np.ndarray], descriptors: bool = False) -> list[dict]:
        with torch_threads(1):
            return super().detect_batch(images, descriptors)

    def describe(self, image: np.ndarray, lines: np.ndarray) -> np.ndarray:
        with torch_threads(1):
            return super().describe(image, lines)

    @classmethod
    def random(cls, *args, **kwargs):  # pragma: no cover - not meaningful here
        raise TypeError("OnnxDetector loads an exported file; export a random model first")
