"""The body of ``elsd detect`` for video inputs (one results group per frame)."""

from __future__ import annotations

from pathlib import Path

import typer

from elsd_cli.commands._common import (
    EXIT_SOME_FAILED,
    check_output,
    check_output_file,
    check_overlay_dir,
    load_detector,
    make_progress,
    out_console,
    saved_on_interrupt,
    say,
    usage_error,
)


def _check_outputs(output: Path, overlay_dir: Path | None, overlay_video: Path | None) -> None:
    """A usage error (exit 2) unless every output path can be written."""
    from elsd_core.runs.video import VIDEO_SUFFIXES

    check_output(output)
    if overlay_dir is not None:
        check_overlay_dir(overlay_dir)
    if overlay_video is not None:
        check_output_file(overlay_video, "--overlay-video", VIDEO_SUFFIXES)


def run_videos(
    *,
    videos: list[str],
    output: Path,
    model: str,
    device: str,
    backend: str,
    batch_size: int,
    input_size,
    threshold,
    max_lines,
    descriptors: bool,
    overlay_dir: Path | None,
    overlay_video: Path | None,
    overwrite: bool,
    every: int,
    refine: bool | None = None,
    flip: bool | None = None,
) -> None:
    """Check the videos, load the model, run :func:`elsd_core.runs.video.run_video` on each,
    write the overlay video, report."""
    from elsd_core.io.h5 import ResultsFileError
    from elsd_core.runs.video import VideoError, run_video, video_info, write_overlay_video

    keys = [Path(v).name for v in videos]
    if len(set(keys)) != len(keys):
        raise usage_error("two videos have the same file name (their key); run them separately")
    if overlay_video is not None and len(videos) != 1:
        raise usage_error("--overlay-video takes one video input")
    infos = []
    for v in videos:
        try:
            infos.append(video_info(v))
        except VideoError as e:
            raise usage_error(str(e)) from None
    _check_outputs(output, overlay_dir, overlay_video)
    detector = load_detector(model, device, input_size, threshold, max_lines, backend, refine, flip=flip)
    if descriptors and not getattr(detector, "has_descriptors", True):
        raise usage_error(f"model {detector.name!r} has no descriptor branch")

    progress = make_progress("frame")
    totals = {
        "processed": 0,
        "skipped": 0,
        "failed": 0,
        "lines": 0,
        "seconds": 0.0,
        "overlays": 0,
        "overlays_from_file": 0,
        "overlay_failed": 0,
    }
    try:
        with saved_on_interrupt("finished frames", output, overwrite), progress:
            for i, (path, key, info) in enumerate(zip(videos, keys, infos)):
                task = progress.add_task(key, total=None)
                summary = run_video(
                    detector,
                    path,
                    output,
                    key=key,
                    every=every,
                    info=info,
                    batch_size=batch_size,
                    workers=0,
                    descriptors=descriptors,
                    # --overwrite starts one new file for all the videos of the run
                    overlay_dir=overlay_dir,
                    overwrite=overwrite and i == 0,
                    created_by="elsd detect",
                    on_start=lambda n, t=task: progress.update(t, total=n),
                    on_image=lambda k, n, t=task: progress.advance(t),
                    on_error=lambda k, reason: say(f"skipped {k!r}: {reason}"),
                    on_overlay_error=lambda k, reason: say(f"overlay of {k!r} not written: {reason}"),
                )
                for k in ("processed", "skipped", "lines", "seconds", "overlays", "overlays_from_file"):
                    totals[k] += getattr(summary, k)
                totals["failed"] += len(summary.failed)
                totals["overlay_failed"] += len(summary.overlay_failed)
    except ResultsFileError as e:
        raise usage_error(str(e)) from None

    con = out_console()
    t = totals
    rate = t["processed"] / t["seconds"] if t["seconds"] > 0 else 0.0
    con.print(
        f"detect: {len(videos)} video(s), {t['processed']} frames processed, {t['skipped']} "
        f"already in the file, {t['failed']} failed; {t['lines']} lines; {t['seconds']:.1f} s "
        f"({rate:.1f} frames/s) -> {output}"
    )
    if overlay_dir is not None:
        con.print(
            f"overlays: {t['overlays']} written ({t['overlays_from_file']} of frames "
            f"already in the file), {t['overlay_failed']} not written -> {overlay_dir}"
        )
    if overlay_video is not None:
        try:
            n = write_overlay_video(videos[0], output, overlay_video, key=keys[0])
        except VideoError as e:
            say(f"overlay video not written: {e}")
            raise typer.Exit(EXIT_SOME_FAILED) from None
        con.print(f"overlay video: {n} frames -> {overlay_video}")
    if t["failed"] or t["overlay_failed"]:
        raise typer.Exit(EXIT_SOME_FAILED)
