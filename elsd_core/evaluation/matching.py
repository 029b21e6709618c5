"""Line matching evaluation: datasets of image pairs with ground truth, methods, and the
scoring loop behind ``elsd eval --task matching`` (protocol in docs/matching.md).

Datasets yield :class:`PairSample` objects (two RGB images and a function giving the
ground-truth labels for any two sets of lines):

* :func:`scannet_samples`: RGB-D pairs of ScanNet-format scenes (pair list or selection by
  ``elsd_core.data.scannet_pairs``); GT from depth and poses.
* :func:`homography_samples`: any images (found recursively), each warped by a random
  homography of a fixed seed; GT from the homography.

Methods (:func:`make_matching_method`): ``elsd`` (ELSD lines + ELSD descriptors, cosine
NN), ``lbd`` (ELSD lines + OpenCV LBD, Hamming NN), ``lbd-lsd`` (OpenCV LSD lines + LBD).
Every method matches with mutual nearest neighbours (``elsd_core.inference.matching.match_nn``,
``cross_check=True``, no ratio, score or distance threshold: the paper's protocol; ``elsd
match`` also drops matches below cosine 0.6 by default, docs/matching.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "HOMOGRAPHY_MAX_SIDE",
    "HOMOGRAPHY_PARAMS",
    "METHODS",
    "MatchingEvalError",
    "MatchingResult",
    "PairSample",
    "draw_pair",
    "evaluate_matching",
    "homography_samples",
    "make_matching_method",
    "predict_pairs",
    "scannet_samples",
    "score_pairs",
]

HOMOGRAPHY_MAX_SIDE = 640
HOMOGRAPHY_PARAMS = dict(patch=0.8, perspective=0.2, scale=0.25, rotation=math.pi / 6)


class MatchingEvalError(Exception):
    """Bad data or settings; ``str(e)`` is a one-line reason."""


@dataclass
class PairSample:
    """One evaluation pair.

    image0, image1: (H, W, 3) uint8 RGB. ``gt(lines0, lines1)`` -> dict with ``gt0`` (N0,)
    and ``gt1`` (N1,) labels (see ``elsd_core.evaluation.matching_gt``).
    """

    name0: str
    name1: str
    image0: np.ndarray
    image1: np.ndarray
    gt: Callable[[np.ndarray, np.ndarray], dict]
    info: dict = field(default_factory=dict)
    index: int = -1  # the pair's number in its list (-1: its place in the samples)


# ----------------------------------------------------------------------------- datasets


def scannet_samples(
    root: str | Path, pairs: list, n_samples: int = 50, on_skip: Callable[[str, str], None] | None = None
) -> Iterator[PairSample]:
    """Lazily load the pairs (``scannet_pairs.PairSpec``) of a ScanNet-format root.

    Each pair's K0, K1 and T_0to1 come from the pair list; the depth intrinsics from the
    scene's ``intrinsic/intrinsic_depth.txt``. Raises MatchingEvalError for a missing file.
    A damaged image (corrupt, truncated): with ``on_skip``, ``on_skip(name, reason)`` and
    the pair is left out; without, MatchingEvalError.
    """
    from elsd_core.data.images import ImageError
    from elsd_core.data.scannet import ScanNetScene
    from elsd_core.data.scannet_pairs import scene_and_frame
    from elsd_core.evaluation.matching_gt import gt_from_depth

    root = Path(root)
    scenes: dict[Path, ScanNetScene] = {}
    for index, p in enumerate(pairs):
        if p.rot0 or p.rot1:
            raise MatchingEvalError(f"pair {p.name0} {p.name1}: rotated images (rot0/rot1 != 0) are not supported")
        loaded = []
        for name in (p.name0, p.name1):
            sdir, frame = scene_and_frame(root, name)
            try:
                if sdir not in scenes:
                    scenes[sdir] = ScanNetScene(sdir)
                sc = scenes[sdir]
                loaded.append((sc.color(frame), sc.depth(frame), sc.K_depth))
            except ImageError as e:
                if on_skip is None:
                    raise MatchingEvalError(f"{name!r}: {e}") from None
                on_skip(name, str(e))
                break
            except (FileNotFoundError, OSError, ValueError) as e:
                raise MatchingEvalError(f"cannot read {name!r} under {root}: {e}") from None
        if len(loaded) < 2:
            continue
        (im0, d0, Kd0), (im1, d1, Kd1) = loaded
        K0, K1, T = p.K0, p.K1, p.T_0to1

        def gt(l0, l1, d0=d0, d1=d1, K0=K0, K1=K1, Kd0=Kd0, Kd1=Kd1, T=T):
            return gt_from_depth(l0, l1, d0, d1, K0, K1, Kd0, Kd1, T, n_samples=n_samples)

        yield PairSample(p.name0, p.name1, im0, im1, gt, dict(p.info), index)


def _fit_side(image: np.ndarray, max_side: int) -> np.ndarray:
    import cv2

    h, w = image.shape[:2]
    s = max_side / max(h, w)
    if s >= 1:
        return image
    return cv2.resize(image, (max(8, round(w * s)), max(8, round(h * s))), interpolation=cv2.INTER_AREA)


def homography_samples(
    root: str | Path,
    n_pairs: int | None = None,
    seed: int = 0,
    max_side: int = HOMOGRAPHY_MAX_SIDE,
    n_samples: int = 50,
    on_skip: Callable[[str, str], None] | None = None,
) -> tuple[int, Iterator[PairSample]]:
    """Pairs (image, image warped by a random homography) from the images under ``root``.

    Images are found recursively and sorted by path; pair k uses image ``k % n_images``
    (shrunk to at most ``max_side`` pixels on its long side) and the homography
    ``sample_homography(size, default_rng([seed, k]), **HOMOGRAPHY_PARAMS)``.
    Returns ``(number of pairs, iterator)``; default one pair per image, at most 1000.
    An unreadable image: with ``on_skip``, ``on_skip(key, reason)`` and its pair is left
    out (the others keep their numbers and homographies); without, MatchingEvalError.
    """
    import cv2

    from elsd_core.data.images import ImageError, InputError, list_images, load_image
    from elsd_core.data.synthetic.pairs import sample_homography
    from elsd_core.evaluation.matching_gt import gt_from_homography

    try:
        items = list_images([root], recursive=True)
    except InputError as e:
        raise MatchingEvalError(str(e)) from None
    if not items:
        raise MatchingEvalError(f"no images found under {root}")
    n = min(len(items), 1000) if n_pairs is None else n_pairs

    def gen():
        for k in range(n):
            item = items[k % len(items)]
            try:
                img = _fit_side(load_image(item.path), max_side)
            except ImageError as e:
                if on_skip is None:
                    raise MatchingEvalError(f"{item.key}: {e}") from None
                on_skip(item.key, str(e))
                continue
            h, w = img.shape[:2]
            Hm = sample_homography((w, h), np.random.default_rng([seed, k]), **HOMOGRAPHY_PARAMS)
            warped = cv2.warpPerspective(img, Hm, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

            def gt(l0, l1, Hm=Hm, size=(w, h)):
                return gt_from_homography(l0, l1, Hm, size, size, n_samples=n_samples)

            yield PairSample(item.key, f"{item.key}#H{k}", img, warped, gt, {"H": Hm.tolist()}, k)

    return n, gen()


# ------------------------------------------------------------------------------ methods


class _ElsdMethod:
    """ELSD lines and descriptors; cosine NN with cross-check."""

    def __init__(self, detector):
        self.detector = detector

    def features(self, image: np.ndarray) -> dict:
        r = self.detector.detect(image, descriptors=True)
        return {"lines": r["lines"], "descriptors": r["descriptors"]}

    def match(self, f0: dict, f1: dict):
        from elsd_core.inference.matching import match_nn

        return match_nn(f0["descriptors"], f1["descriptors"], cross_check=True)


class _LbdMethod:
    """LBD on the ELSD detector's lines (``detector``) or on OpenCV LSD lines (None)."""

    def __init__(self, detector=None):
        self.detector = detector

    def features(self, image: np.ndarray) -> dict:
        from elsd_core.evaluation.lbd import lbd_describe, lsd_lines

        if self.detector is not None:
            lines = self.detector.detect(image, descriptors=False)["lines"]
        else:
            lines = lsd_lines(image)
        desc, keep = lbd_describe(image, lines)
        return {"lines": np.asarray(lines, np.float32).reshape(-1, 2, 2)[keep], "descriptors": desc}

    def match(self, f0: dict, f1: dict):
        from elsd_core.evaluation.lbd import match_hamming

        return match_hamming(f0["descriptors"], f1["descriptors"], cross_check=True)


def _load_detector(model, input_size, device, refine):
    from elsd_core.inference.detector import Detector, ParameterError

    try:
        return Detector(model or "default", device=device, input_size=input_size, refine=refine)
    except ParameterError:
        raise  # names the parameter (device, input_size), not the model
    except (ValueError, FileNotFoundError, KeyError, OSError, RuntimeError) as e:
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise MatchingEvalError(f"cannot load model {model or 'default'!r}: {reason}") from None


def _elsd(model, input_size, device, refine):
    det = _load_detector(model, input_size, device, refine)
    if not det.has_descriptors:
        raise MatchingEvalError(f"model {det.name!r} has no descriptor branch")
    m = _ElsdMethod(det)
    m.description = f"ELSD {det.name} (input {det.config.input_size}) lines + descriptors (cosine NN, cross-check)"
    m.model_name, m.input_size = str(det.name), int(det.config.input_size)
    return m


def _lbd_on_elsd(model, input_size, device, refine):
    det = _load_detector(model, input_size, device, refine)
    m = _LbdMethod(det)
    m.description = f"ELSD {det.name} (input {det.config.input_size}) lines + LBD (Hamming NN, cross-check)"
    m.model_name, m.input_size = str(det.name), int(det.config.input_size)
    return m


def _lbd_on_lsd(model, input_size, device, refine):
    m = _LbdMethod(None)
    m.description = "OpenCV LSD lines + LBD (Hamming NN, cross-check)"
    return m


METHODS = {"elsd": _elsd, "lbd": _lbd_on_elsd, "lbd-lsd": _lbd_on_lsd}
"""Method name -> builder ``(model, input_size, device, refine)``."""


def make_matching_method(
    name: str, model: str | None = None, input_size: int | None = None, device: str = "cpu", refine: bool | None = None
):
    """A method object (from :data:`METHODS`) with ``features(image) -> {lines (N,2,2),
    descriptors (N,D)}`` and ``match(f0, f1) -> (matches0, scores0)``; ``.description``
    says what it is."""
    if name not in METHODS:
        raise MatchingEvalError(f"unknown method {name!r} (choose from {', '.join(METHODS)})")
    return METHODS[name](model, input_size, device, refine)


# ------------------------------------------------------------------------------ scoring


@dataclass
class MatchingResult:
    """Pooled metrics (fractions) and per-pair rows."""

    method: str
    dataset: str
    metrics: dict
    per_pair: list[dict]
    description: str = ""

    def summary(self) -> dict:
        """JSON-ready: precision, recall, f_score, ap in percent, counts, per-pair rows."""
        pct = {k: round(100.0 * self.metrics[k], 2) for k in ("precision", "recall", "f_score", "ap")}
        return {
            **pct,
            "n_pairs": self.metrics["n_pairs"],
            "method": self.method,
            "dataset": self.dataset,
            "description": self.description,
            "n_pred": self.metrics["n_pred"],
            "n_correct": self.metrics["n_correct"],
            "n_gt": self.metrics["n_gt"],
            "pairs": self.per_pair,
        }


def draw_pair(
    sample: PairSample, f0: dict, f1: dict, matches0: np.ndarray, gt0: np.ndarray, gt1: np.ndarray
) -> np.ndarray:
    """Side-by-side overlay: true matches green, false red, matches on IGNORE lines grey.

    Returns (H, W0 + gap + W1, 3) uint8 RGB (drawn by ``elsd_core.io.viz.draw_matches`` with
    the other lines in grey, then the scored matches on top).
    """
    import cv2

    from elsd_core.io.viz import draw_matches

    m = np.asarray(matches0, np.int64)
    canvas = draw_matches(
        sample.image0, sample.image1, f0["lines"], f1["lines"], np.full(len(m), -1), max_side=None, legend=False
    )
    off = np.array([sample.image0.shape[1] + 10, 0], np.float64)
    t = max(1, round(max(canvas.shape[:2]) / 500))
    for i in np.flatnonzero(m >= 0):
        j = m[i]
        if gt0[i] == -2 or gt1[j] == -2:
            color = (150, 150, 150)
        else:
            color = (0, 200, 0) if gt0[i] == j else (230, 0, 0)
        a, b = f0["lines"][i].astype(np.float64), f1["lines"][j].astype(np.float64) + off
        for seg in (a, b):
            cv2.line(
                canvas,
                tuple(np.round(seg[0]).astype(int)),
                tuple(np.round(seg[1]).astype(int)),
                color,
                t + 1,
                cv2.LINE_AA,
            )
        cv2.line(
            canvas,
            tuple(np.round(a.mean(0)).astype(int)),
            tuple(np.round(b.mean(0)).astype(int)),
            color,
            t,
            cv2.LINE_AA,
        )
    return canvas


def _read_prediction(g) -> tuple[dict, dict, np.ndarray, np.ndarray]:
    f0 = {"lines": g["lines0"][()], "descriptors": g["descriptors0"][()]}
    f1 = {"lines": g["lines1"][()], "descriptors": g["descriptors1"][()]}
    return f0, f1, g["matches0"][()], g["scores0"][()]


def _write_prediction(f, key: str, s: PairSample, f0: dict, f1: dict, m, sc) -> None:
    if key in f:
        del f[key]
    g = f.create_group(key)
    g.attrs["name0"], g.attrs["name1"] = s.name0, s.name1
    for i, feat in enumerate((f0, f1)):
        g.create_dataset(f"lines{i}", data=np.asarray(feat["lines"], np.float32).reshape(-1, 2, 2))
        g.create_dataset(f"descriptors{i}", data=np.asarray(feat["descriptors"]))
    g.create_dataset("scores0", data=np.asarray(sc, np.float32))
    g.create_dataset("matches0", data=np.asarray(m, np.int64))  # written last: the group is complete


def predict_pairs(samples, method, cache: str | Path | None = None):
    """Step 1: features of both images and their matches, for each pair, written to
    ``cache`` (HDF5, one group per pair index with ``lines0/1``, ``descriptors0/1``,
    ``scores0`` and ``matches0``, the last written last) as they come; pairs already
    there are read back instead of run.

    Yields:
        ``(sample, f0, f1, matches0 (N0,), scores0 (N0,))`` with ``f = {"lines" (N, 2, 2),
        "descriptors" (N, D)}``.
    """
    import h5py

    f = h5py.File(cache, "a") if cache is not None else None
    try:
        for k, s in enumerate(samples):
            key = f"{s.index if s.index >= 0 else k:05d}"
            g = f.get(key) if f is not None else None
            if g is not None and "matches0" in g and g.attrs.get("name1") == s.name1:
                f0, f1, m, sc = _read_prediction(g)
            else:
                f0, f1 = method.features(s.image0), method.features(s.image1)
                m, sc = (np.asarray(x) for x in method.match(f0, f1))
                if f is not None:
                    _write_prediction(f, key, s, f0, f1, m, sc)
                    f.flush()
            yield s, f0, f1, m, sc
    finally:
        if f is not None:
            f.close()


def _row(s: PairSample, f0: dict, f1: dict, r: dict) -> dict:
    from elsd_core.evaluation.metrics.matching import f_score

    p = r["n_correct"] / r["n_pred"] if r["n_pred"] else 0.0
    rec = r["n_correct"] / r["n_gt"] if r["n_gt"] else 0.0
    return {
        "name0": s.name0,
        "name1": s.name1,
        "n_lines0": int(len(f0["lines"])),
        "n_lines1": int(len(f1["lines"])),
        "n_gt": r["n_gt"],
        "n_pred": r["n_pred"],
        "n_correct": r["n_correct"],
        "n_ignored": r["n_ignored"],
        "precision": round(100 * p, 2),
        "recall": round(100 * rec, 2),
        "f_score": round(100 * f_score(p, rec), 2),
        **{k2: v for k2, v in s.info.items() if k2 != "H"},
    }


def score_pairs(predictions, plot_dir=None, n_plots: int = 5, on_pair=None) -> tuple[dict, list[dict]]:
    """Step 2: pooled metrics and per-pair rows of predictions (:func:`predict_pairs`)
    against each pair's ground truth; overlays of the first ``n_plots`` in ``plot_dir``."""
    from elsd_core.evaluation.metrics.matching import pool_pairs, score_pair

    scored, rows = [], []
    for k, (s, f0, f1, m, sc) in enumerate(predictions):
        g = s.gt(f0["lines"], f1["lines"])
        r = score_pair(m, sc, g["gt0"], g["gt1"])
        scored.append(r)
        rows.append(_row(s, f0, f1, r))
        if plot_dir is not None and k < n_plots:
            from elsd_core.io.viz import save_png

            def safe(n: str) -> str:
                return n.replace("/", "-").replace("#", "-")

            save_png(
                Path(plot_dir) / f"{k:03d}_{safe(s.name0)}__{safe(s.name1)}.png",
                draw_pair(s, f0, f1, m, g["gt0"], g["gt1"]),
            )
        if on_pair is not None:
            on_pair()
    return pool_pairs(scored), rows


def evaluate_matching(
    samples,
    method,
    method_name: str,
    dataset: str,
    plot_dir=None,
    n_plots: int = 5,
    on_pair=None,
    cache: str | Path | None = None,
) -> MatchingResult:
    """:func:`predict_pairs` then :func:`score_pairs`: detect, describe, match and score
    every pair.

    Args:
        samples: iterable of PairSample; method: from :func:`make_matching_method`.
        plot_dir: write overlays of the first ``n_plots`` pairs there (PNG).
        on_pair: called after each pair (for a progress bar).
        cache: HDF5 predictions file (``elsd eval --output-dir``): pairs in it are scored
            without running the method.
    """
    metrics, rows = score_pairs(predict_pairs(samples, method, cache), plot_dir, n_plots, on_pair)
    return MatchingResult(method_name, dataset, metrics, rows, getattr(method, "description", method_name))
