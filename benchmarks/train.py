"""Training throughput: samples (image pairs) per second of one training step, forward +
backward + Adam, for each model preset at its input size, with and without channels_last.

    python benchmarks/train.py [--presets tiny,lite,res34,hg] [--batch 2] [--steps 3]

Data is prepared once outside the timing (synthetic scenes with their homography pairs
and targets), so this measures the network and losses, not the data engine
(benchmarks/synth.py measures that).
"""

from __future__ import annotations

import argparse
import os
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", default="tiny,lite,res34,hg")
    ap.add_argument("--batch", type=int, default=2, help="pairs per step")
    ap.add_argument("--steps", type=int, default=3, help="timed steps (after one warm-up)")
    args = ap.parse_args()

    import torch

    from elsd_core.train.config import load_train_config
    from elsd_core.train.data import collate
    from elsd_core.train.loop import Trainer

    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {args.batch} "
        f"pairs (= {2 * args.batch} images) per step"
    )
    print(f"{'preset':8s} {'input':>6s} {'layout':>14s} {'s/step':>8s} {'pairs/s':>8s}")
    for name in args.presets.split(","):
        for channels_last in (False, True):
            cfg = load_train_config(
                "synthetic-tiny",
                [
                    f"model.preset={name}",
                    f"data.train_length={args.batch}",
                    "data.workers=0",
                    f"optim.batch_size={args.batch}",
                    f"channels_last={channels_last}",
                ],
            )
            tr = Trainer(cfg, os.path.join("/tmp", f"elsd-bench-{name}"), progress=False)
            batch = collate([tr.train_set[i] for i in range(args.batch)])
            times = []
            for step in range(args.steps + 1):
                t = time.perf_counter()
                losses = tr.step_losses(batch, 0)
                tr.optimizer.zero_grad(set_to_none=True)
                losses["total"].backward()
                tr.optimizer.step()
                if step:
                    times.append(time.perf_counter() - t)
            sec = sum(times) / len(times)
            layout = "channels_last" if channels_last else "contiguous"
            print(f"{name:8s} {cfg.model.input_size:6d} {layout:>14s} {sec:8.2f} {args.batch / sec:8.2f}")


if __name__ == "__main__":
    main()
