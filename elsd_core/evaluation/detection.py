"""Detection evaluation: stream a dataset through a method, cache its predictions, score them.

Metrics (docs/evaluation.md): sAP^5/10/15, msAP, sF^10 (:mod:`elsd_core.evaluation.metrics.sap`),
AP^H / F^H (:mod:`elsd_core.evaluation.metrics.heatmap`), mid-point AP
(:mod:`elsd_core.evaluation.metrics.midpoint`) and FPS: batch 1, images decoded beforehand, the time of
the method call alone (network + decoding for ELSD), after one untimed warm-up call.

Predictions go to an optional HDF5 cache in the project's results layout
(:mod:`elsd_core.io.h5`); images already in it are scored without running the method. The
file attribute ``eval_method`` records what made it, and a cache made by another method,
model or input size is refused.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from elsd_core.data.wireframe import Sample
from elsd_core.evaluation.metrics.heatmap import HeatmapAccumulator
from elsd_core.evaluation.metrics.midpoint import MidpointAPAccumulator
from elsd_core.evaluation.metrics.sap import SAPAccumulator

SUMMARY_KEYS = ("sAP5", "sAP10", "sAP15", "msAP", "sF10", "APH", "FH", "fps", "n_images", "method", "dataset")
CACHE_ATTR = "eval_method"


class EvalError(Exception):
    """A user-facing evaluation problem; ``str(e)`` is one line."""


@dataclass
class Method:
    """A detector under evaluation.

    Attributes:
        name: ``elsd``, ``lsd`` or ``fld``.
        tag: what made the predictions (recorded in and checked against the cache).
        fn: ``fn(rgb (H, W, 3) uint8) -> (lines (N, 2, 2) float32, scores (N,))``.
        device, threads, input_size, descriptors: reported with the FPS (``threads``: the
            threads of the library doing the work, torch for ELSD, OpenCV for LSD/FLD).
    """

    name: str
    tag: str
    fn: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    device: str = "cpu"
    threads: int = 1
    input_size: int | None = None
    descriptors: bool = False


def _torch_threads() -> int:
    import torch

    return int(torch.get_num_threads())


def _no_elsd_options(name: str, model, input_size, refine, flip=None) -> None:
    if model is not None or input_size is not None or refine is not None or flip is not None:
        raise EvalError(f"the model, input size, refinement and flip options apply to the elsd method, not {name}")


def _baseline_method(name: str, model, input_size, device, detector, refine, weights, flip=None) -> Method:
    """OpenCV's LSD or FLD (no model options)."""
    _no_elsd_options(name, model, input_size, refine, flip)
    if weights is not None:
        raise EvalError(f"weights apply to the mlsd method, not {name}")
    import cv2

    from elsd_core.peers.classical import make_baseline

    return Method(name, name, make_baseline(name), "cpu", int(cv2.getNumThreads()))


def _mlsd_method(name: str, model, input_size, device, detector, refine, weights, flip=None) -> Method:
    """M-LSD with public weights (:mod:`elsd_core.peers.mlsd`; ``weights``: a .pth or .tflite file)."""
    _no_elsd_options(name, model, input_size, refine, flip)
    if not weights:
        raise EvalError("the mlsd method needs its weights file (a .pth or .tflite M-LSD model)")
    from elsd_core.peers.mlsd import MLSD, PeerError

    try:
        peer = detector if detector is not None else MLSD(weights, threads=_torch_threads())
    except PeerError as e:
        raise EvalError(str(e)) from None
    cfg = peer.config
    tag = f"{peer.name}@{cfg.input_size}:threshold={cfg.threshold:g},min_length={cfg.min_length:g}"
    return Method("mlsd", tag, peer.detect, "cpu", _torch_threads(), cfg.input_size)


def _elsd_method(name: str, model, input_size, device, detector, refine, weights, flip=None) -> Method:
    """The ELSD detector (a model by name or path, or an already built ``detector``)."""
    if weights is not None:
        raise EvalError("weights apply to the mlsd method; give an ELSD model as the model")
    if detector is None:
        from elsd_core.inference.detector import Detector, ParameterError

        try:
            detector = Detector(model or "default", device=device, input_size=input_size, refine=refine, flip=flip)
        except ParameterError:
            raise  # names the parameter (device, input_size), not the model
        except (FileNotFoundError, ValueError, KeyError) as e:
            raise EvalError(f"cannot load model {model or 'default'!r}: {e}") from None

    def run(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out = detector.detect(image, descriptors=False)
        return out["lines"], out["scores"]

    size = int(detector.config.input_size)
    dec = detector.config.decode
    tag = f"elsd:{detector.name}@{size}:threshold={dec.threshold:g}"
    if dec.refine.enabled:
        tag += "+refine"
    if dec.flip:
        tag += "+flip"
    return Method("elsd", tag, run, str(detector.device), _torch_threads(), size)


METHODS = {"elsd": _elsd_method, "lsd": _baseline_method, "fld": _baseline_method, "mlsd": _mlsd_method}
"""Method name -> builder ``(name, model, input_size, device, detector, refine, weights, flip) -> Method``."""


def make_method(
    name: str,
    model: str | None = None,
    input_size: int | None = None,
    device: str = "cpu",
    detector=None,
    refine: bool | None = None,
    weights: str | None = None,
    flip: bool | None = None,
) -> Method:
    """Build a :class:`Method` from :data:`METHODS`.

    Args:
        name: ``elsd``, ``lsd``, ``fld`` or ``mlsd``.
        model: ELSD model name or checkpoint path (default: the bundled ``default``).
        input_size: ELSD network input side; default: the model's.
        device: ELSD device.
        detector: an already built ``elsd_core.inference.detector.Detector`` (for tests).
        refine: ELSD gradient refinement on/off; default: the model's setting.
        flip: ELSD test-time flip on/off (``elsd_core.inference.flip``); default: the model's.
        weights: the M-LSD weights file (``mlsd`` only; ``detector`` may be a built
            :class:`elsd_core.peers.mlsd.MLSD` instead).
    """
    try:
        builder = METHODS[name]
    except KeyError:
        raise EvalError(f"unknown method {name!r}; choose from {', '.join(METHODS)}") from None
    return builder(name, model, input_size, device, detector, refine, weights, flip)


@dataclass
class EvalResult:
    """Scores of one evaluation. ``metrics`` holds sAP5/10/15, msAP, sF5/10/15, APH, FH,
    mAPmid and APmid0.5/1/2 (x100); ``sap_curves`` ``{t: (recall, precision)}`` and
    ``heatmap_curve`` ``(thresholds, recall, precision)``."""

    method: str
    dataset: str
    metrics: dict
    fps: float | None
    n_images: int
    n_skipped: int = 0
    n_timed: int = 0
    device: str = "cpu"
    threads: int = 1
    input_size: int | None = None
    descriptors: bool = False
    sap_curves: dict = field(default_factory=dict)
    heatmap_curve: tuple = ()

    def summary(self) -> dict:
        """The JSON record: exactly :data:`SUMMARY_KEYS` (metrics not computed are None)."""
        out = {k: None if self.metrics[k] != self.metrics[k] else float(self.metrics[k]) for k in SUMMARY_KEYS[:7]}
        out.update(
            fps=None if self.fps is None else float(self.fps),
            n_images=self.n_images,
            method=self.method,
            dataset=self.dataset,
        )
        return out


def _open_cache(path: Path, tag: str):
    import h5py

    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        f = h5py.File(path, "a")
    except OSError as e:
        raise EvalError(f"cannot open cache {path}: {e}") from None
    made_by = f.attrs.get(CACHE_ATTR)
    if made_by is None:
        from elsd_core.io.h5 import image_keys

        if image_keys(f):
            f.close()
            raise EvalError(f"cache {path} holds results of unknown origin; use another file")
        f.attrs[CACHE_ATTR] = tag
    elif str(made_by) != tag:
        f.close()
        raise EvalError(
            f"cache {path} was made by {made_by!s}, not {tag}; use another cache file or the same method/model"
        )
    return f


def _progress(console, enabled: bool = True):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=True,
        disable=not enabled,
    )


@dataclass
class PredictionStats:
    """What :func:`predict` did: images run (and their total method time), unreadable
    images skipped."""

    n_timed: int = 0
    seconds: float = 0.0
    n_skipped: int = 0
    skipped: list = field(default_factory=list)  # their keys

    @property
    def fps(self) -> float | None:
        return self.n_timed / self.seconds if self.n_timed and self.seconds > 0 else None


def predict(
    samples: list[Sample],
    method: Method,
    cache: str | Path | None = None,
    warn: Callable[[str], None] = print,
    stats: PredictionStats | None = None,
    on_image: Callable[[], None] | None = None,
):
    """Step 1: the method's predictions for each sample, written to ``cache`` as they come
    (images already there are read back instead of run).

    Args:
        samples: from :func:`elsd_core.data.registry.load_dataset`; method: from :func:`make_method`.
        cache: HDF5 predictions file in the results layout (created if missing; refused
            if another method made it).
        warn: one-line warning sink: an unreadable or damaged image (a truncated JPEG
            too) is reported as ``skipped 'KEY': reason`` and skipped, as ``elsd detect``
            does.
        stats: filled in as the images go (timing: batch 1, method call only, after one
            untimed warm-up call).
        on_image: called once per sample (progress).
    Yields:
        ``(sample, lines (N, 2, 2) float32, scores (N,), (width, height))``.
    """
    from elsd_core.data.images import ImageError
    from elsd_core.io.h5 import has_image, read_features, write_features

    stats = stats if stats is not None else PredictionStats()
    f = _open_cache(Path(cache), method.tag) if cache is not None else None
    warmed = False
    try:
        for s in samples:
            if f is not None and has_image(f, s.key):
                pred = read_features(f, s.key)
                yield s, pred["lines"], pred["scores"], pred["image_size"]
            else:
                try:
                    image, reason = s.read(), None
                except ImageError as e:
                    image, reason = None, str(e)
                if image is None:
                    warn(f"skipped {s.key!r}: {reason}")
                    stats.n_skipped += 1
                    stats.skipped.append(s.key)
                else:
                    if not warmed:
                        method.fn(image)  # untimed warm-up (lazy init, allocator)
                        warmed = True
                    t0 = time.perf_counter()
                    lines, scores = method.fn(image)
                    stats.seconds += time.perf_counter() - t0
                    stats.n_timed += 1
                    size = (image.shape[1], image.shape[0])
                    if f is not None:
                        write_features(f, s.key, lines, scores, size, model=method.tag)
                        f.flush()
                    yield s, lines, scores, size
            if on_image is not None:
                on_image()
    finally:
        if f is not None:
            f.close()


def score(predictions, heatmap: bool = True, on_heatmap=None) -> tuple[dict, dict, tuple, int]:
    """Step 2: metrics of predictions against each sample's ground truth.

    Args:
        predictions: ``(sample, lines, scores, size)`` items, as :func:`predict` yields.
        heatmap: also AP^H / F^H (the pixel matching); ``False`` leaves them NaN.
        on_heatmap: ``on_heatmap(n)`` before the pixel matching of ``n`` images, returning
            a callable advanced once per image (progress), or None.
    Returns:
        ``(metrics, sap_curves, heatmap_curve, n_images)`` as in :class:`EvalResult`.
    """
    sap, heat, mid = SAPAccumulator(), HeatmapAccumulator(), MidpointAPAccumulator()
    accs = (sap, heat, mid) if heatmap else (sap, mid)
    for s, lines, scores, size in predictions:
        for acc in accs:
            acc.add(lines, scores, s.lines, size)
    if heatmap:
        tick = on_heatmap(len(heat)) if on_heatmap is not None else None
        hm = heat.compute(progress=tick)
    else:
        hm = {"APH": float("nan"), "FH": float("nan"), "curve": ()}
    s_out = sap.compute()
    metrics = {k: v for k, v in s_out.items() if k != "curves"}
    metrics.update(APH=hm["APH"], FH=hm["FH"])
    metrics.update(mid.compute())
    return metrics, s_out["curves"], hm["curve"], sap.n_images


def evaluate(
    samples: list[Sample],
    method: Method,
    dataset: str = "",
    cache: str | Path | None = None,
    console=None,
    progress: bool = True,
    warn: Callable[[str], None] | None = None,
    heatmap: bool = True,
) -> EvalResult:
    """:func:`predict` then :func:`score`: run ``method`` on every sample (or read it from
    ``cache``) and score it.

    Args:
        samples: from :func:`elsd_core.data.registry.load_dataset`.
        method: from :func:`make_method`.
        dataset: name recorded in the result.
        cache: HDF5 predictions file (created if missing).
        console: rich console for the progress bar and warnings (default: stderr).
        warn: one-line warning sink (default: print on ``console``).
        heatmap: compute AP^H / F^H (the slow pixel matching); ``False`` leaves them NaN
            (``--sap-only``: seconds instead of minutes, for validation loops).
    Returns:
        :class:`EvalResult`. Unreadable images are reported through ``warn`` and skipped
        (neither their predictions nor their GT count).
    """
    from rich.console import Console

    console = console or Console(stderr=True)
    warn = warn or (lambda msg: console.print(f"[yellow]warning:[/] {msg}", highlight=False))
    stats = PredictionStats()
    with _progress(console, progress) as bar:
        task = bar.add_task(f"{method.name} on {dataset or 'data'}", total=len(samples))

        def on_heatmap(n: int):
            hm_task = bar.add_task("AP^H pixel matching", total=n)
            return lambda: bar.advance(hm_task)

        preds = predict(samples, method, cache, warn, stats, on_image=lambda: bar.advance(task))
        metrics, curves, hm_curve, n_images = score(preds, heatmap, on_heatmap)
    return EvalResult(
        method.name,
        dataset,
        metrics,
        stats.fps,
        n_images,
        stats.n_skipped,
        stats.n_timed,
        method.device,
        method.threads,
        method.input_size,
        method.descriptors,
        curves,
        hm_curve,
    )


def plot_curves(result: EvalResult, out_dir: str | Path) -> list[Path]:
    """PR-curve PNGs: ``sap_pr.png`` (sAP^5/10/15) and ``heatmap_pr.png`` (AP^H, when it
    was computed).

    Returns the written paths.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    title = f"{result.method} on {result.dataset} ({result.n_images} images)"
    paths = []

    fig, ax = plt.subplots(figsize=(5, 5))
    for t, (r, p) in result.sap_curves.items():
        ax.plot(r, p, label=f"sAP{t:g} = {result.metrics[f'sAP{t:g}']:.1f}")
    _finish(ax, title, "structural PR")
    paths.append(out_dir / "sap_pr.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    if len(result.heatmap_curve) != 3:  # AP^H not computed (--sap-only)
        return paths
    fig, ax = plt.subplots(figsize=(5, 5))
    _, r, p = result.heatmap_curve
    ax.plot(r, p, marker=".", label=f"APH = {result.metrics['APH']:.1f}, FH = {result.metrics['FH']:.1f}")
    _finish(ax, title, "heatmap PR")
    paths.append(out_dir / "heatmap_pr.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    return paths


def _finish(ax, title: str, kind: str) -> None:

    for f in np.arange(0.2, 1.0, 0.1):  # iso-F curves
        r = np.linspace(f / (2 - f) + 1e-6, 1, 100)
        ax.plot(r, f * r / (2 * r - f), color="0.85", lw=0.7, zorder=0)
    ax.set(xlim=(0, 1), ylim=(0, 1), xlabel="recall", ylabel="precision", title=f"{kind}: {title}")
    ax.title.set_fontsize(9)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    ax.figure.tight_layout()
