"""The body shared by ``elsd detect`` and ``elsd describe``."""

from __future__ import annotations

from pathlib import Path

import typer

from elsd_cli.commands._common import (
    EXIT_SOME_FAILED,
    check_output,
    check_overlay_dir,
    dropped_report,
    list_input_images,
    load_detector,
    make_progress,
    note_first_compilation,
    out_console,
    parse_shard,
    resolve_backend,
    saved_on_interrupt,
    say,
    usage_error,
)
from elsd_cli.errors import fail

ENGINES = ("local", "ray")


def check_engine(engine: str, address, num_workers, threads_per_worker, gpus_per_worker) -> None:
    """A usage error (exit 2) for an unknown engine, Ray options without ``--engine ray``,
    or ``--engine ray`` without Ray installed (saying what to install)."""
    if engine not in ENGINES:
        raise usage_error(f"unknown engine {engine!r}; choose local or ray")
    given = [
        name
        for name, v in (
            ("--address", address),
            ("--num-workers", num_workers),
            ("--threads-per-worker", threads_per_worker),
            ("--gpus-per-worker", gpus_per_worker),
        )
        if v is not None
    ]
    if engine != "ray":
        if given:
            raise usage_error(f"{', '.join(given)} {'is' if len(given) == 1 else 'are'} for --engine ray")
        return
    from elsd_core.runs.ray_engine import import_ray

    try:
        import_ray()
    except ImportError as e:
        raise usage_error(str(e)) from None


def list_items(inputs: list[str], recursive: bool, shard: tuple[int, int] | None):
    """The images of ``inputs`` (only shard K of N with ``shard=(K, N)``), or a usage error."""
    items = list_input_images(inputs, recursive)
    if shard is not None:
        from elsd_core.runs.pipeline import shard as take_shard

        items = take_shard(items, *shard)
    return items


def check_lines_file(lines_from: Path | None) -> None:
    """A usage error unless the ``--lines`` file (if any) is a readable results file."""
    from elsd_core.io.h5 import ResultsFileError, open_results

    if lines_from is None:
        return
    if not Path(lines_from).is_file():
        raise usage_error(f"--lines file {str(lines_from)!r} does not exist")
    try:
        open_results(lines_from, "r").close()
    except ResultsFileError as e:
        raise usage_error(f"--lines: {e}") from None


def engine_runner(
    engine: str,
    *,
    model,
    backend,
    device,
    input_size,
    threshold,
    max_lines,
    refine,
    address,
    flip=None,
    num_workers,
    threads_per_worker,
    gpus_per_worker,
):
    """``(run, errors)``: the engine's ``run_detection(detector, items, output, options,
    **engine_options)`` (``options``: a :class:`elsd_core.runs.pipeline.DetectionOptions`,
    the same for every engine) and the exceptions it reports on one line (exit 2)."""
    from elsd_core.io.h5 import ResultsFileError

    if engine != "ray":
        from elsd_core.runs.pipeline import run_detection

        return run_detection, (ResultsFileError,)
    from elsd_core.runs.ray_engine import DetectorSpec, RayEngineError, run_detection_ray

    threads = threads_per_worker or 1
    spec = DetectorSpec(
        model=str(model),
        backend=resolve_backend(model, backend),
        device=device,
        input_size=input_size,
        threshold=threshold,
        max_lines=max_lines,
        refine=refine,
        threads=threads,
        flip=flip,
    )

    def run(detector, items, output, options, **kwargs):
        return run_detection_ray(
            spec,
            items,
            output,
            options,
            detector=detector,
            address=address,
            num_workers=num_workers,
            threads_per_worker=threads,
            gpus_per_worker=gpus_per_worker,
            **kwargs,
        )

    return run, (ResultsFileError, RayEngineError)


class _ImagesProgress:
    """The progress line of a run over images: its total once known, what the first
    seconds are (``--engine ray``: Ray starting, the actors loading the model), one step
    per image."""

    def __init__(self, command: str) -> None:
        self.command = command
        self.progress = make_progress("img")
        self.task = None

    def on_start(self, n: int) -> None:
        if self.task is None:
            self.task = self.progress.add_task(self.command, total=n)
        else:
            self.progress.update(self.task, total=n)

    def on_phase(self, text: str | None) -> None:
        description = self.command if text is None else f"{self.command} ({text})"
        if self.task is None:
            self.task = self.progress.add_task(description, total=None)
        else:
            self.progress.update(self.task, description=description)

    def on_image(self, key: str, n_lines: int) -> None:
        self.progress.advance(self.task)


def run_images(
    *,
    command: str,
    inputs: list[str],
    output: Path,
    recursive: bool,
    model: str,
    device: str,
    batch_size: int,
    workers: int,
    input_size,
    threshold,
    max_lines,
    descriptors: bool,
    overlay_dir: Path | None,
    overwrite: bool,
    lines_from: Path | None = None,
    backend: str = "torch",
    refine: bool | None = None,
    flip: bool | None = None,
    shard: str | None = None,
    engine: str = "local",
    address: str | None = None,
    num_workers: int | None = None,
    threads_per_worker: int | None = None,
    gpus_per_worker: float | None = None,
) -> None:
    """List images, check every option, load the model, then (only then: bad usage leaves
    nothing behind) run :func:`elsd_core.runs.pipeline.run_detection` (or, with
    ``engine="ray"``, :func:`elsd_core.runs.ray_engine.run_detection_ray`), report."""
    part = parse_shard(shard)
    check_engine(engine, address, num_workers, threads_per_worker, gpus_per_worker)
    items = list_items(inputs, recursive, part)
    check_lines_file(lines_from)
    # Fail on an unwritable output before loading the model.
    check_output(output)
    if overlay_dir is not None:
        check_overlay_dir(overlay_dir)

    run_detection, engine_errors = engine_runner(
        engine,
        model=model,
        backend=backend,
        device=device,
        input_size=input_size,
        threshold=threshold,
        max_lines=max_lines,
        refine=refine,
        flip=flip,
        address=address,
        num_workers=num_workers,
        threads_per_worker=threads_per_worker,
        gpus_per_worker=gpus_per_worker,
    )
    load = dict(
        model=model,
        device=device,
        input_size=input_size,
        threshold=threshold,
        max_lines=max_lines,
        backend=backend,
        refine=refine,
        flip=flip,
    )
    detector = None
    if engine != "ray":
        detector = load_detector(**load)
        check_descriptors(detector, descriptors)

    bar = _ImagesProgress(command)
    progress, on_start, on_phase, on_image = bar.progress, bar.on_start, bar.on_phase, bar.on_image

    def on_error(key: str, reason: str) -> None:
        say(f"skipped {key!r}: {reason}")

    def on_overlay_error(key: str, reason: str) -> None:
        say(f"overlay of {key!r} not written: {reason}")

    from elsd_core.runs.pipeline import DetectionOptions

    started = False
    try:
        with saved_on_interrupt("finished images", output, overwrite), progress:
            if detector is None:  # --engine ray
                detector, started = load_while_ray_starts(
                    load,
                    items=items,
                    output=output,
                    overwrite=overwrite,
                    overlay_dir=overlay_dir,
                    address=address,
                    on_phase=on_phase,
                )
                check_descriptors(detector, descriptors)
            options = DetectionOptions(
                batch_size=batch_size,
                workers=workers,
                descriptors=descriptors,
                lines_from=lines_from,
                overlay_dir=overlay_dir,
                overwrite=overwrite,
                created_by=f"elsd {command}",
                on_start=on_start,
                on_image=on_image,
                on_error=on_error,
                on_overlay_error=on_overlay_error,
            )
            summary = run_detection(
                detector, items, output, options, **({"on_phase": on_phase} if engine == "ray" else {})
            )
    except engine_errors as e:
        raise usage_error(str(e)) from None
    finally:
        if started:
            import ray

            ray.shutdown()
    report(command, summary, output, overlay_dir)


def check_descriptors(detector, descriptors: bool) -> None:
    if descriptors and not getattr(detector, "has_descriptors", True):
        raise usage_error(f"model {detector.name!r} has no descriptor branch")


def check_model_name(model: str, backend: str) -> None:
    """A usage error, before Ray starts, for a bundled-model name or checkpoint path that
    does not exist (what loading the model would say, without importing torch)."""
    if (
        resolve_backend(model, backend) != "torch"
        or str(model).startswith("random:")
        or str(model).lower().endswith(".onnx")
    ):
        return  # loading says what is wrong
    from elsd_core.model.checkpoint import resolve_model

    try:
        resolve_model(model)
    except (ValueError, OSError) as e:
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise usage_error(f"cannot load model {model!r}: {reason}") from None


def load_while_ray_starts(load: dict, *, items, output, overwrite, overlay_dir, address, on_phase):
    """--engine ray: the driver's copy of the model loaded on a thread while Ray starts (or
    is reached) here (:func:`elsd_core.runs.ray_engine.start_ray_while`);
    ``(detector, started)``. The driver's copy only checks the model and gives the run's
    settings: on the CPU (the driver needs no GPU; the actors use --device)."""
    from elsd_cli.errors import DeferredExit
    from elsd_core.runs.ray_engine import RayEngineError, start_ray_while

    def load_model():
        return load_detector(**{**load, "device": "cpu"}, note=False)

    check_model_name(load["model"], load["backend"])
    try:
        detector, started = start_ray_while(
            load_model,
            items=items,
            output=output,
            overwrite=overwrite,
            overlay_dir=overlay_dir,
            address=address,
            on_phase=on_phase,
        )
    except DeferredExit as e:  # a bad model, found on the loading thread: said here
        raise fail(e.message, e.exit_code) from None
    except RayEngineError as e:
        raise usage_error(str(e)) from None
    if detector.config.decode.refine.enabled:
        note_first_compilation(network_loops=resolve_backend(load["model"], load["backend"]) != "onnxruntime")
    return detector, started


def report(command: str, s, output: Path, overlay_dir: Path | None) -> None:
    """Print a run's summary lines; exit 1 if some images (or overlays) failed."""
    con = out_console()
    mean = s.lines / s.processed if s.processed else 0.0
    con.print(
        f"{command}: {s.processed} images processed, {s.skipped} already in the file, "
        f"{len(s.failed)} failed; {s.lines} lines ({mean:.1f}/image); "
        f"{s.seconds:.1f} s ({s.images_per_second:.1f} images/s) -> {output}"
    )
    if s.dropped:
        con.print(dropped_report(s.dropped))
    if overlay_dir is not None:
        con.print(overlay_report(s, overlay_dir))
    if s.failed or s.overlay_failed:
        raise typer.Exit(EXIT_SOME_FAILED)


def overlay_report(s, overlay_dir: Path) -> str:
    """The summary line of a run's overlays."""
    return (
        f"overlays: {s.overlays} written ({s.overlays_from_file} of images already in "
        f"the file), {len(s.overlay_failed)} not written -> {overlay_dir}"
    )
