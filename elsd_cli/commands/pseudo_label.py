"""`elsd pseudo-label`: label unlabeled images by homographic adaptation, as a Wireframe-format
training set (library code in elsd_core.data.adaptation and elsd_core.data.pseudo_labels)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from elsd_cli.commands._common import (
    EXIT_SOME_FAILED,
    DeviceOpt,
    InputSizeOpt,
    ModelOpt,
    RecursiveOpt,
    RefineOpt,
    ThresholdOpt,
    WorkersOpt,
    check_output_folder,
    list_input_images,
    load_detector,
    make_progress,
    out_console,
    saved_on_interrupt,
    say,
    usage_error,
)


def pseudo_label(
    inputs: Annotated[
        list[str],
        typer.Argument(
            help="Image files, folders or glob patterns to label (keep test images out).", show_default=False
        ),
    ],
    output: Annotated[
        Path, typer.Option("--output", "-o", help="Dataset folder: images/, labels/, train.json, valid.json.")
    ],
    recursive: RecursiveOpt = False,
    model: ModelOpt = "default",
    device: DeviceOpt = "auto",
    input_size: InputSizeOpt = None,
    threshold: ThresholdOpt = None,
    refine: RefineOpt = None,
    workers: WorkersOpt = 2,
    homographies: Annotated[
        int, typer.Option(min=1, help="Random homographic views per image (besides the image itself).")
    ] = 20,
    tolerance: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="Pixels: views agree on a line when the root of the summed squared endpoint distances is below this.",
        ),
    ] = 10.0,
    min_support: Annotated[
        float,
        typer.Option(
            min=0.0, max=1.0, help="Keep lines found in at least this fraction of the views that contain them."
        ),
    ] = 0.4,
    agree_lsd: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=1.0,
            help="Also run OpenCV LSD on the same views and keep only lines with at least this fraction of their "
            "length on its stable lines (0: off).",
        ),
    ] = 0.0,
    min_length: Annotated[
        float, typer.Option(min=0.0, help="Pixels (after --max-side): drop shorter lines from the labels.")
    ] = 0.0,
    max_side: Annotated[
        int, typer.Option(min=32, help="Reduce larger images to this longer side (pixels) before labelling.")
    ] = 512,
    seed: Annotated[int, typer.Option(help="Seeds the homographies (with each image's name).")] = 0,
    teacher: Annotated[
        Path | None,
        typer.Option(
            help="Label with M-LSD instead of an ELSD model: its public weights, a .pth or .tflite file "
            '(TFLite needs pip install "elsd\\[mlsd]"); --model, --input-size, --threshold and --refine '
            "then do not apply.",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Pseudo-label lines of unlabeled images by homographic adaptation (SOLD2/HAWPv3 style).

    Each image is detected in itself and in --homographies random warps; every view's lines
    are mapped back and a line is kept when at least --min-support of the views containing
    it found it too. With --agree-lsd, OpenCV LSD votes on the same views and a line
    must also lie on LSD's stable lines (texture the network fires on is left out).
    With --teacher, M-LSD (a detector trained on 5,000 labelled Wireframe photos) labels
    the views instead: a training set for distilling it into ELSD (docs/training.md).
    The result is a Wireframe-format folder: train on it with
    `elsd train ... data.dataset=wireframe data.root=DIR` (mix it with synthetic scenes
    using scripts/merge_wireframe.py). Images already labelled are skipped, so an
    interrupted run is resumed by running the same command again.

    Exit codes: 0 all images labelled, 1 some failed, 2 bad usage, 130 interrupted.
    """
    from elsd_core.data.adaptation import AdaptationConfig
    from elsd_core.data.pseudo_labels import write_pseudo_labels

    items = list_input_images(inputs, recursive)
    check_output_folder(output, "the labels")
    detector = (
        _teacher(teacher, model, input_size, threshold, refine)
        if teacher is not None
        else load_detector(model, device, input_size, threshold, None, refine=refine)
    )
    cfg = AdaptationConfig(
        homographies=homographies,
        tolerance=tolerance,
        min_support=min_support,
        agree_lsd=agree_lsd,
        min_length=min_length,
    )

    progress = make_progress("img")
    state = {"task": None}

    def on_start(n: int) -> None:
        state["task"] = progress.add_task("pseudo-label", total=n)

    try:
        with saved_on_interrupt("labelled images", output), progress:
            s = write_pseudo_labels(
                detector,
                items,
                output,
                cfg,
                max_side=max_side,
                seed=seed,
                workers=workers,
                on_start=on_start,
                on_image=lambda key, n: progress.advance(state["task"]),
                on_error=lambda key, reason: say(f"skipped {key!r}: {reason}"),
            )
    except OSError as e:
        raise usage_error(f"cannot write to {str(output)!r}: {e.strerror or e}") from None
    mean = s.lines / s.labelled if s.labelled else 0.0
    out_console().print(
        f"pseudo-label: {s.labelled} images labelled, {s.skipped} already labelled, "
        f"{len(s.failed)} failed; {s.lines} lines ({mean:.1f}/image) -> {output}/train.json"
    )
    if s.failed:
        raise typer.Exit(EXIT_SOME_FAILED)


def _teacher(weights: Path, model: str, input_size, threshold, refine):
    """The M-LSD labeller of --teacher (exit 2 for options that do not apply or bad weights)."""
    if model != "default" or input_size is not None or threshold is not None or refine is not None:
        raise usage_error("--model, --input-size, --threshold and --refine apply to ELSD, not --teacher")
    from elsd_core.peers.mlsd import MLSD, PeerError

    try:
        return MLSD(weights)
    except PeerError as e:
        raise usage_error(str(e)) from None
