"""Forward + decode time per 512x512 image for each model preset at its input size, and
OpenCV LSD on the same images, in one run.

Run on an otherwise idle machine: python benchmarks/forward.py [--n 10] [--threads 2]

Times are medians over ``--n`` images, batch 1, images already decoded. "network" is the
forward pass alone, as ``Detector.detect`` runs it (on the CPU without the dense regression
maps, which the decoding computes at its midpoints, ``Detector.regression_at_peaks``);
"detect" is what ``Detector.detect`` does on a decoded 512x512 image: resize to the input
size, forward, decoding (NCS, NMS, top-K, offsets, endpoints) and the mapping back to image
coordinates. Untrained weights: speed does not depend on them, except through the number of
lines above threshold, so decoding runs with threshold 0 and the full top-K (the slowest
case).
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import median_ms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=10, help="images per measurement")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
    ap.add_argument("--presets", default="tiny,lite,res34,hg")
    args = ap.parse_args()

    import cv2
    import torch

    from elsd_core.data.synthetic.dataset import generate
    from elsd_core.inference.detector import Detector
    from elsd_core.model.config import preset

    if args.threads:
        torch.set_num_threads(args.threads)
    images = [
        generate(f, 512, seed)["image"] for seed, f in enumerate(["room", "corridor", "facade", "street", "stairs"] * 4)
    ][: max(args.n, 1)]
    grays = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in images]
    it = iter(range(10**9))

    def pick(seq):
        return seq[next(it) % len(seq)]

    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, cv2 {cv2.__version__} "
        f"({cv2.getNumThreads()} threads), batch 1, 512x512 synthetic images"
    )
    print(f"{'method':10s} {'input':>6s} {'heads':>6s} {'network ms':>11s} {'detect ms':>10s}")
    for name in args.presets.split(","):
        cfg = preset(name)
        det = Detector.random(name, device="cpu", threshold=0.0)
        s = cfg.input_size
        x = torch.rand(1, 3, s, s).contiguous(memory_format=torch.channels_last)
        n = args.n if name == "tiny" else max(3, args.n // 3)
        with torch.inference_mode():
            net_ms = median_ms(
                lambda: det.forward_maps(x, descriptors=False, dense_regression=not det.regression_at_peaks()), n
            )
        det_ms = median_ms(lambda: det.detect(pick(images)), n)
        print(f"{name:10s} {s:6d} {cfg.head_size:6d} {net_ms:11.1f} {det_ms:10.1f}")
    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_ADV)
    lsd_ms = median_ms(lambda: lsd.detect(pick(grays)), args.n)
    print(f"{'lsd':10s} {512:6d} {'-':>6s} {'-':>11s} {lsd_ms:10.1f}")
    fld = cv2.ximgproc.createFastLineDetector()
    fld_ms = median_ms(lambda: fld.detect(pick(grays)), args.n)
    print(f"{'fld':10s} {512:6d} {'-':>6s} {'-':>11s} {fld_ms:10.1f}")


if __name__ == "__main__":
    main()
