"""`elsd detect`: line segments of images or folders into an HDF5 results file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from elsd_cli.commands._common import (
    FLAG,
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
)


def detect(
    inputs: Annotated[
        list[str],
        typer.Argument(
            help="Image files, folders or glob patterns ('imgs/*.jpg'); or video files or "
            "patterns ('clips/*.mp4'; one group per frame).",
            show_default=False,
        ),
    ],
    output: Annotated[
        Path, typer.Option("--output", "-o", help="Results file (HDF5); added to if it exists (see --overwrite).")
    ] = Path("lines.h5"),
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
    descriptors: Annotated[
        bool, typer.Option("--descriptors/--no-descriptors", metavar=FLAG, help="Also store a descriptor per line.")
    ] = False,
    overlay_dir: Annotated[
        Path | None,
        typer.Option(
            help="Write an overlay PNG per image (lines coloured by score) here, named "
            "by its key plus .png (sub/x.jpg -> sub/x.jpg.png); images already in the "
            "file get theirs drawn from their stored lines if missing."
        ),
    ] = None,
    overwrite: NewFileOpt = False,
    backend: BackendOpt = "auto",
    shard: ShardOpt = None,
    engine: EngineOpt = "local",
    address: AddressOpt = None,
    num_workers: NumWorkersOpt = None,
    threads_per_worker: ThreadsPerWorkerOpt = None,
    gpus_per_worker: GpusPerWorkerOpt = None,
    every: Annotated[int, typer.Option(min=1, help="Videos: process every N-th frame (0, N, 2N, ...).")] = 1,
    overlay_video: Annotated[
        Path | None,
        typer.Option(help="Videos: write the frames with their lines as a video (.mp4, .m4v, .mov or .avi)."),
    ] = None,
) -> None:
    """Detect line segments and write them to an HDF5 file.

    Each image becomes a group named by its path relative to the input folder, holding
    lines (N,2,2) xy in original pixels and scores (N,). Images already in the file are
    skipped, so an interrupted run is resumed by running the same command again. A file
    holds the results of one setting (model, options) only: to change one, use another
    file or --overwrite (a new file). A bad image is reported on one line and skipped.

    A video (clip.mp4) gives one group per frame, "clip.mp4/000123" (frame index);
    frames already in the file are skipped in the same way.

    --engine ray runs the detector in Ray actors (on a cluster with --address, else on a
    local Ray instance) into the same file; --shard K/N processes one part of the images
    (elsd merge combines the parts). See docs/scale.md.

    Exit codes: 0 all images written, 1 some failed, 2 bad usage, 130 interrupted.
    """
    from elsd_cli.commands._common import usage_error
    from elsd_core.runs.video import expand_video_inputs, is_video_file

    videos = [p for p in inputs if is_video_file(p)]
    if videos:
        if len(videos) != len(inputs):
            raise usage_error("give videos and images in separate runs")
        if engine != "local" or shard is not None:
            raise usage_error("--engine ray and --shard are for image inputs (run videos with the local engine)")
        try:
            videos = expand_video_inputs(videos)
        except FileNotFoundError as e:
            raise usage_error(str(e)) from None
        from elsd_cli.commands._video import run_videos

        run_videos(
            videos=videos,
            output=output,
            model=model,
            device=device,
            backend=backend,
            batch_size=batch_size,
            input_size=input_size,
            threshold=threshold,
            max_lines=max_lines,
            descriptors=descriptors,
            overlay_dir=overlay_dir,
            overlay_video=overlay_video,
            overwrite=overwrite,
            every=every,
            refine=refine,
            flip=flip,
        )
        return
    if every != 1 or overlay_video is not None:
        raise usage_error("--every and --overlay-video are for video inputs")
    from elsd_cli.commands._run import run_images

    run_images(
        command="detect",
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
        descriptors=descriptors,
        overlay_dir=overlay_dir,
        overwrite=overwrite,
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
