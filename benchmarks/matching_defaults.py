"""Choose the default matcher of ``elsd match``: mutual nearest neighbour, Lowe's ratio test
and a minimum cosine score, swept on real images with one detection per image.

    OMP_NUM_THREADS=1 python benchmarks/matching_defaults.py \\
        --homography ../shared/york-train --homography ../shared/photos \\
        --consecutive ../shared/photos/tum_fr1 [--model default] [--cache /tmp/md] [--json out.json]

1. Homography pairs (``elsd eval --task matching --dataset homography``: every image under
   a ``--homography`` folder, shrunk to 640 px, with its warp by a random homography of
   ``--seed``, default 0 as in the eval; ground truth from ``elsd_core.evaluation.matching_gt``): matches per pair,
   precision, recall, F and AP (percent, pooled over the pairs of each folder and over all).
2. Consecutive frames (``--consecutive``: the images of a folder sorted by name, each
   with the next one, e.g. TUM RGB-D frames 1 s apart): real motion, no ground truth;
   matches per pair, the median displacement of matched line midpoints and the share
   of matches that moved more than ``--far`` px (gross outliers: the camera moves much
   less than that in one second).

Lines and descriptors are computed once per image (kept in ``--cache`` as .npz when
given) and only the matcher is swept: ``--cross-check`` on/off x ``--ratio`` in
{none, 0.95, 0.9, 0.85, 0.8, 0.7} x minimum cosine score in {none, 0.5, 0.6, 0.7, 0.8, 0.9}
(``max_distance = sqrt(2 - 2 * score)``). The pick: best pooled F on the homography pairs,
ties to the higher precision, where a tie is an F that is not significantly lower than the
best one (the 95 % paired-bootstrap interval over pairs of the F gap contains 0).
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import os
import time
from pathlib import Path

import numpy as np

RATIOS = (None, 0.95, 0.9, 0.85, 0.8, 0.7)
MIN_SCORES = (None, 0.5, 0.6, 0.7, 0.8, 0.9)


def min_score_to_distance(min_score: float | None) -> float | None:
    """Cosine score floor -> ``match_nn``'s ``max_distance`` (unit descriptors)."""
    return None if min_score is None else math.sqrt(max(0.0, 2.0 - 2.0 * min_score))


class Features:
    """Lines and descriptors of a detector, cached in memory and optionally on disk."""

    def __init__(self, detector, cache: str | None):
        self.detector = detector
        self.cache = Path(cache) if cache else None
        if self.cache:
            self.cache.mkdir(parents=True, exist_ok=True)
        self.seconds = 0.0

    def digest(self, image: np.ndarray) -> str:
        """Key of ``image`` in the cache (content hash)."""
        return hashlib.sha1(image.tobytes() + str(image.shape).encode()).hexdigest()[:16]

    def __call__(self, image: np.ndarray) -> dict:
        """``{lines (N, 2, 2), descriptors (N, D)}`` of ``image``."""
        path = self.cache / f"{self.detector.name}-{self.digest(image)}.npz" if self.cache else None
        if path is not None and path.exists():
            z = np.load(path)
            return {"lines": z["lines"], "descriptors": z["descriptors"]}
        t = time.perf_counter()
        r = self.detector.detect(image, descriptors=True)
        self.seconds += time.perf_counter() - t
        out = {"lines": np.asarray(r["lines"], np.float32), "descriptors": np.asarray(r["descriptors"], np.float32)}
        if path is not None:
            np.savez(path, **out)
        return out


def homography_pairs(root: str, feats: Features, limit: int | None, seed: int = 0) -> list[dict]:
    """Per pair: features of both images and the ground-truth labels (cached with the
    features: the ground truth costs more than the detection)."""
    from elsd_core.evaluation.matching import homography_samples

    _, samples = homography_samples(root, limit, seed=seed)
    out = []
    for s in samples:
        f0, f1 = feats(s.image0), feats(s.image1)
        path = None
        if feats.cache:
            key = hashlib.sha1((feats.digest(s.image0) + feats.digest(s.image1)).encode()).hexdigest()[:16]
            path = feats.cache / f"{feats.detector.name}-gt-{key}.npz"
        if path is not None and path.exists():
            z = np.load(path)
            g = {"gt0": z["gt0"], "gt1": z["gt1"]}
        else:
            g = s.gt(f0["lines"], f1["lines"])
            if path is not None:
                np.savez(path, gt0=g["gt0"], gt1=g["gt1"])
        out.append({"f0": f0, "f1": f1, "gt0": g["gt0"], "gt1": g["gt1"]})
    return out


def consecutive_pairs(root: str, feats: Features) -> list[dict]:
    """Features of each image of ``root`` (sorted by name) and of the next one."""
    from elsd_core.data.images import list_images, load_image

    items = sorted(list_images([root], recursive=True), key=lambda it: it.key)
    fs = [feats(load_image(it.path)) for it in items]
    return [{"f0": a, "f1": b} for a, b in itertools.pairwise(fs)]


def configs() -> list[dict]:
    """Every matcher setting swept."""
    return [
        dict(cross_check=c, ratio=r, min_score=s) for c, r, s in itertools.product((True, False), RATIOS, MIN_SCORES)
    ]


def _match(p: dict, cfg: dict):
    from elsd_core.inference.matching import match_nn

    return match_nn(
        p["f0"]["descriptors"],
        p["f1"]["descriptors"],
        cross_check=cfg["cross_check"],
        ratio=cfg["ratio"],
        max_distance=min_score_to_distance(cfg["min_score"]),
    )


def homography_counts(pairs: list[dict], cfg: dict) -> tuple[list[dict], np.ndarray]:
    """``score_pair`` of every pair under one setting, and their (P, 3) int64
    ``n_pred, n_correct, n_gt``."""
    from elsd_core.evaluation.metrics.matching import score_pair

    scored = []
    for p in pairs:
        m, s = _match(p, cfg)
        scored.append(score_pair(m, s, p["gt0"], p["gt1"]))
    counts = np.array([[r["n_pred"], r["n_correct"], r["n_gt"]] for r in scored], np.int64).reshape(-1, 3)
    return scored, counts


def homography_row(pairs: list[dict], cfg: dict) -> tuple[dict, np.ndarray]:
    """Pooled matches per pair, precision, recall, F, AP (percent) of one setting, and the
    per-pair counts (see :func:`homography_counts`)."""
    from elsd_core.evaluation.metrics.matching import pool_pairs

    scored, counts = homography_counts(pairs, cfg)
    r = pool_pairs(scored)
    row = {
        "matches_per_pair": round(r["n_pred"] / max(1, len(pairs)), 1),
        **{k: round(100 * r[k], 1) for k in ("precision", "recall", "f_score", "ap")},
    }
    return row, counts


def pooled_f(counts: np.ndarray) -> np.ndarray:
    """F (percent) of pooled counts; ``counts`` (..., P, 3) -> (...)."""
    n_pred, n_correct, n_gt = counts[..., 0].sum(-1), counts[..., 1].sum(-1), counts[..., 2].sum(-1)
    p = n_correct / np.maximum(n_pred, 1)
    r = n_correct / np.maximum(n_gt, 1)
    return 100 * 2 * p * r / np.maximum(p + r, 1e-12)


def f_gap_interval(best: np.ndarray, other: np.ndarray, n_boot: int = 2000, seed: int = 0):
    """95 % paired-bootstrap interval (over pairs) of ``F(best) - F(other)``, both (P, 3) counts."""
    idx = np.random.default_rng(seed).integers(0, len(best), size=(n_boot, len(best)))
    gap = pooled_f(best[idx]) - pooled_f(other[idx])
    lo, hi = np.percentile(gap, [2.5, 97.5])
    return round(float(lo), 2), round(float(hi), 2)


def consecutive_row(pairs: list[dict], cfg: dict, far: float) -> dict:
    """Matches per pair, median midpoint displacement (px), share moving > ``far`` px."""
    moved = []
    for p in pairs:
        m, _ = _match(p, cfg)
        i = np.flatnonzero(m >= 0)
        mid0 = p["f0"]["lines"][i].mean(1)
        mid1 = p["f1"]["lines"][m[i]].mean(1)
        moved.append(np.linalg.norm(mid0 - mid1, axis=1))
    d = np.concatenate(moved) if moved else np.zeros(0)
    return {
        "seq_matches_per_pair": round(len(d) / max(1, len(pairs)), 1),
        "seq_median_px": round(float(np.median(d)), 1) if len(d) else 0.0,
        "seq_far_pct": round(100 * float((d > far).mean()), 1) if len(d) else 0.0,
        "seq_far": int((d > far).sum()),
    }


def label(cfg: dict) -> str:
    """E.g. ``cross-check, ratio 0.8, score >= 0.8``."""
    parts = ["cross-check" if cfg["cross_check"] else "no cross-check"]
    parts.append(f"ratio {cfg['ratio']:g}" if cfg["ratio"] is not None else "no ratio")
    if cfg["min_score"] is not None:
        parts.append(f"score >= {cfg['min_score']:g}")
    return ", ".join(parts)


def pick(rows: list[dict]) -> dict:
    """Best pooled F; among the settings whose F is not significantly lower (the 95 %
    bootstrap interval of the F gap to the best contains 0), the highest precision."""
    top = max(rows, key=lambda r: r["all"]["f_score"])
    for r in rows:
        r["f_gap"] = f_gap_interval(top["counts"], r["counts"])
    ties = [r for r in rows if r["f_gap"][0] <= 0.0]
    return max(ties, key=lambda r: (r["all"]["precision"], r["all"]["f_score"]))


def print_table(rows: list[dict], names: list[str], has_seq: bool, far: float = 100.0) -> None:
    """One line per setting: per folder and pooled matches per pair, P, R, F, AP; the
    consecutive frames; the bootstrap interval of the F gap to the best."""
    head = ["setting"] + [f"{n} m/pair P R F AP" for n in names + ["all"]]
    if has_seq:
        head.append(f"seq m/pair median_px >{far:g}px%")
    head.append("F gap to best [95%]")
    print(" | ".join(head))
    for r in rows:
        cells = [label(r["config"])]
        for n in names + ["all"]:
            h = r[n]
            cells.append(f"{h['matches_per_pair']} {h['precision']} {h['recall']} {h['f_score']} {h['ap']}")
        if has_seq:
            s = r["seq"]
            cells.append(f"{s['seq_matches_per_pair']} {s['seq_median_px']} {s['seq_far_pct']}")
        cells.append(f"[{r['f_gap'][0]}, {r['f_gap'][1]}]")
        print(" | ".join(cells))


def main() -> None:
    """Parse the options, compute (or load) the features, sweep, print, pick."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--homography", action="append", default=[], help="folder of real images; repeatable")
    ap.add_argument(
        "--consecutive",
        action="append",
        default=[],
        help="folder of consecutive video frames (sorted by name); repeatable",
    )
    ap.add_argument("--model", default="default")
    ap.add_argument("--limit", type=int, default=None, help="at most this many homography pairs per folder")
    ap.add_argument("--seed", type=int, default=0, help="seed of the homographies (the eval's default: 0)")
    ap.add_argument("--far", type=float, default=100.0, help="gross-outlier displacement, px")
    ap.add_argument("--cache", default=None, help="folder for cached lines + descriptors (.npz)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if not args.homography:
        ap.error("give at least one --homography folder")

    import torch

    from elsd_core.inference.detector import Detector

    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    det = Detector(args.model, device="cpu")
    feats = Features(det, args.cache)
    names = [Path(h).name or h for h in args.homography]
    hom = {n: homography_pairs(h, feats, args.limit, args.seed) for n, h in zip(names, args.homography)}
    seq = [p for c in args.consecutive for p in consecutive_pairs(c, feats)]
    t_feat = time.perf_counter() - t0
    everything = [p for n in names for p in hom[n]]
    rows = []
    for cfg in configs():
        row = {"config": cfg, **{n: homography_row(hom[n], cfg)[0] for n in names}}
        row["all"], row["counts"] = homography_row(everything, cfg)
        if seq:
            row["seq"] = consecutive_row(seq, cfg, args.far)
        rows.append(row)
    t_all = time.perf_counter() - t0
    print(
        f"model {det.name!r} (input {det.config.input_size}); homography seed {args.seed}, pairs: "
        + ", ".join(f"{n} {len(hom[n])}" for n in names)
        + f"; consecutive pairs: {len(seq)}; features {t_feat:.0f} s ({feats.seconds:.0f} s detecting), "
        f"total {t_all:.0f} s on {os.cpu_count()} CPUs, {args.threads} torch thread(s)"
    )
    best = pick(rows)
    print_table(rows, names, bool(seq), args.far)
    print(
        f"pick (best pooled F; ties, by bootstrap, to precision): {label(best['config'])}: "
        f"F {best['all']['f_score']} P {best['all']['precision']} R {best['all']['recall']}"
    )
    if args.json:
        rows = [{k: v for k, v in r.items() if k != "counts"} for r in rows]
        Path(args.json).write_text(
            json.dumps({"model": str(det.name), "rows": rows, "pick": best["config"]}, indent=2) + "\n"
        )


if __name__ == "__main__":
    main()
