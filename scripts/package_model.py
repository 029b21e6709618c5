"""Package a training checkpoint as a shippable model: fp16 weights, the model config, and
the training provenance (train config, epoch, step, best validation sAP), without the
optimizer state.

    python scripts/package_model.py runs/default-v1/best.pt elsd_core/weights/default.pt \
        --note "CPU run, 2 cores"

A packaged model as the source (another decoding of shipped weights) keeps its
provenance, with ``repackaged_from`` added.
"""

from __future__ import annotations

import argparse


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--note", default="", help="free text stored as provenance.note")
    ap.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="default score threshold of the packaged model (its decode config)",
    )
    ap.add_argument(
        "--centerness-power",
        type=float,
        default=None,
        help="exponent of the centerness in the NCS score (0 disables NCS)",
    )
    ap.add_argument(
        "--nms-kernel", type=int, default=None, help="midpoint NMS window (1: no pixel NMS, e.g. with --line-nms)"
    )
    ap.add_argument(
        "--line-nms",
        type=float,
        default=None,
        help="line NMS: a segment is dropped when a better-scored neighbour's "
        "lies on its line within this many head-map pixels (0: off)",
    )
    ap.add_argument(
        "--line-nms-angle", type=float, default=None, help="line NMS: ... and within this many degrees of its direction"
    )
    ap.add_argument(
        "--duplicate-distance",
        type=float,
        default=None,
        help="px: refined segments this close to a better one are dropped",
    )
    ap.add_argument(
        "--refine",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="turn the gradient refinement of the lines on (or off) by default",
    )
    ap.add_argument(
        "--refine-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="another RefineConfig field, e.g. samples=12 (repeatable)",
    )
    ap.add_argument("--input-size", type=int, default=None, help="default network input side of the packaged model")
    ap.add_argument("--max-lines", type=int, default=None, help="at most this many lines per image (decode config)")
    ap.add_argument(
        "--flip",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="test-time flip: also decode the mirrored image and fuse both (elsd_core.inference.flip)",
    )
    args = ap.parse_args()

    import dataclasses

    from elsd_core.model.checkpoint import load_model, save_checkpoint

    model, config, blob = load_model(args.src)
    decode = {
        k: v
        for k, v in (
            ("threshold", args.threshold),
            ("centerness_power", args.centerness_power),
            ("nms_kernel", args.nms_kernel),
            ("line_nms", args.line_nms),
            ("line_nms_angle", args.line_nms_angle),
            ("max_lines", args.max_lines),
            ("flip", args.flip),
        )
        if v is not None
    }
    refine = {
        k: v for k, v in (("enabled", args.refine), ("duplicate_distance", args.duplicate_distance)) if v is not None
    }
    for item in args.refine_option:
        key, _, value = item.partition("=")
        if not hasattr(config.decode.refine, key) or not value:
            ap.error(f"--refine-option {item!r}: not KEY=VALUE of a RefineConfig field")
        refine[key] = type(getattr(config.decode.refine, key))(float(value))
    if refine:
        decode["refine"] = dataclasses.replace(config.decode.refine, **refine)
    config = dataclasses.replace(config, decode=dataclasses.replace(config.decode, **decode))
    if args.input_size is not None:
        config = dataclasses.replace(config, input_size=args.input_size)
    state = blob.get("state", {})
    provenance = {
        "source": str(args.src),
        "note": args.note,
        "epoch": state.get("epoch"),
        "global_step": state.get("global_step"),
        "best_val_sAP10": state.get("best_sap10"),
    }
    if "state" not in blob and blob.get("provenance"):  # a packaged model, decoded anew
        provenance = {**blob["provenance"], "repackaged_from": str(args.src)}
        provenance["note"] = args.note or provenance.get("note", "")
    path = save_checkpoint(
        args.dst,
        model,
        config,
        half=True,
        train_config=blob.get("train_config", {}),
        provenance={k: v for k, v in provenance.items() if v is not None},
    )
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB): {provenance}")


if __name__ == "__main__":
    main()
