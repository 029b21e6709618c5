"""The body shared by ``elsd detect`` and ``elsd describe``."""
from __future__ import annotations

from pathlib import Path

import typer

from elsd_cli.commands._common import (
    EXIT_INTERRUPTED, EXIT_SOME_FAILED, check_output, check_overlay_dir, load_detector,
    make_progress, out_console, say, sigterm_as_interrupt, usage_error,
)


def run_images(
    *, command: str, inputs: list[str], output: Path, recursive: bool, model: str,
    device: str, batch_size: int, workers: int, input_size, threshold, max_lines,
    descriptors: bool, overlay_dir: Path | None, overwrite: bool, lines_from: Path | None = None,
    backend: str = "torch", refine: bool | None = None,
) -> None:
    """List images, check every option, load the model, then (only then: bad usage leaves
    nothing behind) run :func:`elsd_core.inference.pipeline.run_detection`, report."""
    from elsd_core.data.images import InputError, has_subfolders, list_images
    from elsd_core.io.h5 import ResultsFileError, open_results

    try:
        items = list_images(inputs, recursive=recursive)
    except InputError as e:
        raise usage_error(str(e)) from None
    if not items:
        hint = " (use --recursive for sub-folders)" if not recursive and has_subfolders(inputs) else ""
        raise usage_error(f"no images found in {', '.join(map(repr, inputs))}{hint}")
    if lines_from is not None:
        if not Path(lines_from).is_file():
            raise usage_error(f"--lines file {str(lines_from)!r} does not exist")
        try:
            open_results(lines_from, "r").close()
        except ResultsFileError as e:
            raise usage_error(f"--lines: {e}") from None
    # Fail on an unwritable output before loading the model.
    check_output(output)
    if overlay_dir is not None:
        check_overlay_dir(overlay_dir)

    detector = load_detector(model, device, input_size, threshold, max_lines, backend, refine)
    if descriptors and not getattr(detector, "has_descriptors", True):
        raise usage_error(f"model {detector.name!r} has no descriptor branch")

    from elsd_core.inference.pipeline import run_detection

    progress = make_progress("img")
    state = {"task": None}

    def on_start(n: int) -> None:
        state["task"] = progress.add_task(command, total=n)

    def on_image(key: str, n_lines: int) -> None:
        progress.advance(state["task"])

    def on_error(key: str, reason: str) -> None:
        say(f"skipped {key!r}: {reason}")

    def on_overlay_error(key: str, reason: str) -> None:
        say(f"overlay of {key!r} not written: {reason}")

    summary = None
    try:
        with sigterm_as_interrupt(), progress:
            summary = run_detection(
                detector, items, output, batch_size=batch_size, workers=workers,
                descriptors=descriptors, lines_from=lines_from, overlay_dir=overlay_dir,
                overwrite=overwrite, created_by=f"elsd {command}",
                on_start=on_start, on_image=on_image, on_error=on_error,
                on_overlay_error=on_overlay_error,
            )
    except ResultsFileError as e:
        raise usage_error(str(e)) from None
    except KeyboardInterrupt:
        say(f"interrupted: finished images are saved in {str(output)!r}; "
            f"run the same command{' without --overwrite' if overwrite else ''} again to continue")
        raise typer.Exit(EXIT_INTERRUPTED) from None

    con = out_console()
    s = summary
    mean = s.lines / s.processed if s.processed else 0.0
    con.print(
        f"{command}: {s.processed} images processed, {s.skipped} already in the file, "
        f"{len(s.failed)} failed; {s.lines} lines ({mean:.1f}/image); "
        f"{s.seconds:.1f} s ({s.images_per_second:.1f} images/s) -> {output}"
    )
    if overlay_dir is not None:
        con.print(overlay_report(s, overlay_dir))
    if s.failed or s.overlay_failed:
        raise typer.Exit(EXIT_SOME_FAILED)


def overlay_report(s, overlay_dir: Path) -> str:
    """The summary line of a run's overlays."""
    return (f"overlays: {s.overlays} written ({s.overlays_from_file} of images already in "
            f"the file), {len(s.overlay_failed)} not written -> {overlay_dir}")
