"""onnxruntime backend: the dense maps of an ``elsd export`` file computed by onnxruntime,
the rest in NumPy, without torch unless descriptors are asked for.

    >>> from elsd_core.deploy.backends.onnx import OnnxDetector
    >>> det = OnnxDetector("model.onnx")
    >>> out = det.detect(rgb_uint8_image)                   # same keys as Detector
    >>> out = det.detect(rgb_uint8_image, descriptors=True)  # imports torch for line pooling

Preprocessing (:func:`elsd_core.inference.preprocess.cpu_batch`, resize to the input
shape), decoding (:func:`elsd_core.inference.decode_numpy.decode`, the PyTorch decoding's
steps in NumPy), and clipping, refinement and mapping back to image pixels
(:func:`elsd_core.inference.postprocess.image_lines`, the same code as the PyTorch
backend's) import no torch: ``elsd detect --backend onnxruntime`` runs without loading it
(docs/deployment.md). Line pooling (descriptors) is the model's own
:class:`~elsd_core.model.pooling.LinePooling` in PyTorch, rebuilt from the weights stored in
the file on the first call that needs it. Needs ``pip install 'elsd[onnx]'`` (onnxruntime).
"""

from __future__ import annotations

import dataclasses
import json
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from elsd_core.geometry.lines import rescale_segments
from elsd_core.inference.flip import fuse_with_mirror
from elsd_core.inference.postprocess import image_lines
from elsd_core.inference.preprocess import cpu_batch, shape_groups
from elsd_core.model.config import ModelConfig, override_decoding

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
    """Run the block with ``torch.set_num_threads(n)``, then restore the previous count
    (imports torch)."""
    from elsd_core.threads import import_torch

    torch = import_torch()
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class OnnxNetwork:
    """The network of an elsd export in onnxruntime, and its line pooling.

    Args:
        session: ``onnxruntime.InferenceSession`` of an elsd export.
        outputs: its output names (``elsd.outputs``).
        pooling_state: the LinePooling weights stored in the file (``elsd.pooling_state``),
            or None (no descriptor branch).
        config: the model's config (the pooling's sizes).
    """

    def __init__(self, session, outputs: list[str], pooling_state: dict | None, config: ModelConfig) -> None:
        self.session = session
        self.outputs = list(outputs)
        self.pooling_state = pooling_state
        self.config = config
        self.descriptor = "desc_map" in self.outputs or None
        self._input_name = session.get_inputs()[0].name
        self._pooling = None

    def __call__(self, image: np.ndarray, descriptors: bool = True) -> dict[str, np.ndarray]:
        """(B, 3, H, W) float32 RGB in [0, 1] -> the dense maps of ``ELSD.forward``, each
        (B, C, H_head, W_head) float32 (``desc_map`` only with ``descriptors``)."""
        names = [n for n in self.outputs if descriptors or n != "desc_map"]
        x = np.ascontiguousarray(image, np.float32)
        got = self.session.run(names, {self._input_name: x})
        return {n: np.asarray(a) for n, a in zip(names, got)}

    @property
    def pooling(self):
        """The model's :class:`~elsd_core.model.pooling.LinePooling` with its stored weights
        (built, importing torch, on first use), or None without a descriptor branch."""
        if self._pooling is None and self.pooling_state is not None:
            from elsd_core.threads import import_torch

            torch = import_torch()
            from elsd_core.model.config import LinePoolingConfig, from_dict
            from elsd_core.model.pooling import LinePooling

            cfg = self.config
            pcfg = cfg.pooling
            if not isinstance(pcfg, LinePoolingConfig):
                pcfg = from_dict(LinePoolingConfig, pcfg)
            pooling = LinePooling(cfg.descriptor_map_channels, cfg.descriptor_dim, pcfg)
            pooling.load_state_dict({k: torch.from_numpy(v) for k, v in self.pooling_state.items()})
            self._pooling = pooling.eval()
        return self._pooling

    def describe(self, desc_map: np.ndarray, lines: list[np.ndarray]) -> list[np.ndarray]:
        """Line pooling, as ``ELSD.describe``, in PyTorch on one thread (PyTorch's OpenMP
        workers would otherwise keep spinning beside onnxruntime's threads): desc_map
        (B, D_map, H_head, W_head) and B arrays (N_b, 2, 2) float32 in head pixels -> B
        arrays (N_b, D) float32 unit descriptors."""
        if self.pooling is None:
            raise RuntimeError("this model was built without the descriptor branch")
        from elsd_core.threads import import_torch

        torch = import_torch()
        with torch_threads(1), torch.inference_mode():
            out = self.pooling(torch.from_numpy(desc_map), [torch.from_numpy(np.asarray(ln)) for ln in lines])
        return [d.float().numpy() for d in out]


class OnnxDetector:
    """A detector running the network of an ``elsd export`` file in onnxruntime (CPU), with
    the interface of :class:`elsd_core.inference.detector.Detector` (``detect_batch``,
    ``detect``, ``describe``, ``name``, ``config``, ``has_descriptors``). Detection
    imports no torch; descriptors import it for line pooling.

    Args:
        path: the ``.onnx`` file.
        input_size: network input side; default the exported one. A fixed-size export
            accepts only its own size; a ``--dynamic`` one any multiple of 32.
        threshold, max_lines, refine: override the decoding config stored in the file.
        threads: onnxruntime intra-op threads (default: the count torch would use,
            :func:`elsd_core.threads.default_threads`, so both backends use the same number
            of cores). They wait passively between tasks (no spinning) unless
            ``OMP_WAIT_POLICY=ACTIVE`` is set (:func:`elsd_core.threads.spin_waiting`).
    Raises:
        ImportError: onnxruntime is not installed (one-line hint).
        OnnxModelError: not an elsd export, or an input size it cannot take.
        ValueError: an input size that is not a positive multiple of 32.
        FileNotFoundError: no such file.
    """

    input_normalized = False
    """The exported graph normalizes its input itself: it takes RGB in [0, 1]."""

    device = "cpu"

    def __init__(
        self,
        path: str | Path,
        input_size: int | None = None,
        threshold: float | None = None,
        max_lines: int | None = None,
        threads: int | None = None,
        refine: bool | None = None,
        flip: bool | None = None,
    ) -> None:
        ort = import_onnxruntime()
        from elsd_core.deploy.export import decode_state
        from elsd_core.model.config import from_dict
        from elsd_core.threads import default_threads, spin_waiting

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no such ONNX file: {path}")
        so = ort.SessionOptions()
        so.intra_op_num_threads = int(threads or default_threads())
        so.inter_op_num_threads = 1
        # Passive waiting between tasks unless OMP_WAIT_POLICY=ACTIVE (threads.spin_waiting).
        so.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin_waiting() else "0")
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
        decode_cfg = override_decoding(config.decode, threshold, max_lines, refine, flip)
        self.config = dataclasses.replace(config, decode=decode_cfg, input_size=input_size or config.input_size)
        state = decode_state(meta["elsd.pooling_state"]) if "elsd.pooling_state" in meta else None
        self.net = OnnxNetwork(session, json.loads(meta["elsd.outputs"]), state, config)
        self.path = path
        self.source_name = meta.get("elsd.model", path.stem)
        self.name = f"{self.source_name} (onnxruntime)"

    @property
    def has_descriptors(self) -> bool:
        return self.net.pooling_state is not None

    def _prepare(self, images: list[np.ndarray]) -> tuple[np.ndarray, list[tuple[int, int]]]:
        """Images of one network input shape -> batch (B, 3, H, W) float32 RGB in [0, 1]
        (:func:`elsd_core.inference.preprocess.cpu_batch`) and the original (w, h) of each."""
        batch, sizes = cpu_batch(images, self.config, normalized=False)
        return np.ascontiguousarray(batch.transpose(0, 3, 1, 2)), sizes

    def forward_maps(
        self, x: np.ndarray, descriptors: bool = False, dense_regression: bool = True
    ) -> dict[str, np.ndarray]:
        """The graph's dense maps of a batch from :meth:`_prepare` (B, 3, H, W), as
        :meth:`Detector.forward_maps <elsd_core.inference.detector.Detector.forward_maps>`
        (the exported graph always computes the dense regression maps)."""
        return self.net(x, descriptors)

    def regression_at_peaks(self) -> bool:
        """False: the exported graph computes the regression maps at every pixel."""
        return False

    def decode_maps(self, maps: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """:func:`elsd_core.inference.decode_numpy.decode` of :meth:`forward_maps`' output
        with this detector's decoding config."""
        from elsd_core.inference.decode_numpy import decode

        return decode(maps, self.config.decode, self.config.length_norm)

    def detect_batch(self, images: list[np.ndarray], descriptors: bool = False) -> list[dict]:
        """Detect lines in several images at once (:meth:`Detector.detect_batch
        <elsd_core.inference.detector.Detector.detect_batch>`).

        Args:
            images: list of (H_i, W_i, 3) uint8 RGB images (grayscale and RGBA accepted).
            descriptors: also return descriptors of the detected lines (imports torch).
        Returns:
            one dict per image: ``lines`` (N, 2, 2) float32 xy in original pixels, clipped
            to the image (and refined if the decoding config's ``refine.enabled``);
            ``scores`` (N,) float32, descending; ``descriptors`` (N, D) float32 unit rows
            if asked.
        """
        if not images:
            return []
        if descriptors and not self.has_descriptors:
            raise ValueError("this model has no descriptor branch")
        groups = shape_groups(images, self.config)
        if len(groups) > 1:  # images of several input shapes: one batch per shape
            results: list[dict] = [{}] * len(images)
            for group in groups:
                for i, res in zip(group, self.detect_batch([images[i] for i in group], descriptors)):
                    results[i] = res
            return results
        x, sizes = self._prepare(images)
        maps = self.forward_maps(x, descriptors)
        dec = self.decode_maps(maps)
        dec_f = None
        if self.config.decode.flip:  # the mirrored batch
            dec_f = self.decode_maps(self.forward_maps(np.ascontiguousarray(x[..., ::-1])))
        head = (maps["mid_logits"].shape[-1], maps["mid_logits"].shape[-2])  # (w, h)
        results, head_lines = [], []
        for b, (w, h) in enumerate(sizes):
            lines_h, scores = dec["lines"][b][dec["valid"][b]], dec["scores"][b][dec["valid"][b]]
            if dec_f is not None:
                mirrored = (dec_f["lines"][b][dec_f["valid"][b]], dec_f["scores"][b][dec_f["valid"][b]])
                lines_h, scores = fuse_with_mirror(lines_h, scores, mirrored, head[0], self.config.decode)
            lines, scores = image_lines(lines_h, scores, head, (w, h), images[b], self.config.decode.refine)
            if descriptors:  # pooled on the clipped segments, exactly as describe() does
                head_lines.append(rescale_segments(lines, (w, h), head))
            results.append({"lines": lines.astype(np.float32), "scores": scores.astype(np.float32)})
        if descriptors:
            for res, desc in zip(results, self.net.describe(maps["desc_map"], head_lines)):
                res["descriptors"] = desc
        return results

    def detect(self, image: np.ndarray, descriptors: bool = False) -> dict:
        """``detect_batch`` for one image."""
        return self.detect_batch([image], descriptors)[0]

    def describe(self, image: np.ndarray, lines: np.ndarray) -> np.ndarray:
        """Descriptors of given segments (imports torch for the line pooling).

        Args:
            image: (H, W, 3) uint8 RGB.
            lines: (N, 2, 2) xy in original pixels (from any detector).
        Returns:
            (N, D) float32 unit descriptors.
        """
        if not self.has_descriptors:
            raise ValueError("this model has no descriptor branch")
        x, [(w, h)] = self._prepare([image])
        maps = self.net(x, descriptors=True)
        head = (maps["desc_map"].shape[-1], maps["desc_map"].shape[-2])  # (w, h)
        lines_h = rescale_segments(np.asarray(lines, np.float32).reshape(-1, 2, 2), (w, h), head)
        return self.net.describe(maps["desc_map"], [lines_h])[0]

    @classmethod
    def random(cls, *args, **kwargs):  # pragma: no cover - not meaningful here
        raise TypeError("OnnxDetector loads an exported file; export a random model first")
