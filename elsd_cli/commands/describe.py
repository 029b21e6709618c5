"""`elsd describe`: line descriptors (of the model's lines or of given lines)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from elsd_cli.commands._common import (
    AddressOpt,
    BackendOpt,
    BatchOpt,
    DeviceOpt,
    EngineOpt,
    FlipOpt,
    GpusPerWorkerOpt,
    InputSizeOpt,
    MaxLinesOpt,
    ModelOpt,
    NewFileOpt,
    NumWorkersOpt,
    RecursiveOpt,
    RefineOpt,
    ShardOpt,
    ThreadsPerWorkerOpt,
    ThresholdOpt,
    WorkersOpt,
    usage_error,
)


def describe(
    inputs: Annotated[
        list[str],
        typer.Argument(help="Image files, folders or glob patterns ('imgs/*.jpg').", show_default=False),
    ],
    output: Annotated[
        Path, typer.Option("--output", "-o", help="Features file (HDF5); added to if it exists (see --overwrite).")
    ] = Path("features.h5"),
    lines: Annotated[
        Path | None,
        typer.Option(
            "--lines",
            help="Describe the lines stored in this HDF5 file (from elsd detect or another "
            "detector) instead of detecting (then --threshold, --max-lines, --refine and --flip are refused).",
        ),
    ] = None,
    recursive: RecursiveOpt = False,
    model: ModelOpt = "default",
    device: DeviceOpt = "auto",
    batch_size: BatchOpt = 4,
    workers: WorkersOpt = 2,
    input_size: InputSizeOpt = None,
    threshold: ThresholdOpt = None,
    max_lines: MaxLinesOpt = None,
    refine: RefineOpt = None,
    flip: FlipOpt = None,
    overlay_dir: Annotated[
        Path | None,
        typer.Option(help="Write an overlay PNG per image here (named as with elsd detect)."),
    ] = None,
    overwrite: NewFileOpt = False,
    backend: BackendOpt = "auto",
    shard: ShardOpt = None,
    engine: EngineOpt = "local",
    address: AddressOpt = None,
    num_workers: NumWorkersOpt = None,
    threads_per_worker: ThreadsPerWorkerOpt = None,
    gpus_per_worker: GpusPerWorkerOpt = None,
) -> None:
    """Compute line descriptors and write lines, scores and descriptors to an HDF5 file.

    Without --lines the model detects its own lines (like `elsd detect --descriptors`).
    With --lines, each image's lines are read from that file (same keys: paths relative
    to the input folder) and only described. The file may come from any program: each
    image group needs only lines (N,2,2) xy in original pixels; scores (N,) are copied
    (1 where there are none). See docs/conventions.md.

    --engine ray and --shard K/N work as with elsd detect (docs/scale.md).

    Exit codes: 0 all images written, 1 some failed, 2 bad usage, 130 interrupted.
    """
    from elsd_cli.commands._run import run_images

    if lines is not None:
        given = [
            flag
            for flag, value in (
                ("--threshold", threshold),
                ("--max-lines", max_lines),
                ("--refine/--no-refine", refine),
                ("--flip/--no-flip", flip),
            )
            if value is not None
        ]
        if given:
            raise usage_error(
                f"{', '.join(given)} {'selects' if len(given) == 1 else 'select'} detected "
                f"lines; with --lines the given lines are described as they are: drop "
                f"{'it' if len(given) == 1 else 'them'}"
            )
    run_images(
        command="describe",
        inputs=inputs,
        output=output,
        recursive=recursive,
        model=model,
        device=device,
        batch_size=batch_size,
        workers=workers,
        input_size=input_size,
        threshold=threshold,
        max_lines=max_lines,
        descriptors=True,
        overlay_dir=overlay_dir,
        overwrite=overwrite,
        lines_from=lines,
        backend=backend,
        refine=refine,
        flip=flip,
        shard=shard,
        engine=engine,
        address=address,
        num_workers=num_workers,
        threads_per_worker=threads_per_worker,
        gpus_per_worker=gpus_per_worker,
    )
