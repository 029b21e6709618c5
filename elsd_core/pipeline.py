"""Run a detector over many images into a results file (what ``elsd detect`` and
``elsd describe`` do, usable from Python).

Decoding overlaps inference (:func:`elsd_core.data.images.iter_images`), results are
written one batch at a time (:class:`elsd_core.io.h5.ResultsFile`), images already in the
file are skipped unless ``overwrite``, and a bad image is reported through ``on_error``
and skipped without stopping the run.
"""
from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from elsd_core.data.images import DEFAULT_MAX_PIXELS, ImageItem, LoadedImage, iter_images
from elsd_core.io.h5 import ResultsFile, ResultsFileError, has_image, open_results, read_features


@dataclass
class RunSummary:
    """What a run did. ``failed`` holds ``(key, one-line reason)``."""

    total: int = 0
    processed: int = 0
    skipped: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)
    lines: int = 0
    seconds: float = 0.0
    write_seconds: float = 0.0

    @property
    def images_per_second(self) -> float:
        return self.processed / self.seconds if self.seconds > 0 else 0.0


def overlay_name(key: str) -> str:
    """Overlay file name of an image key: the key with its extension replaced by ``.png``."""
    p = Path(key)
    return p.with_suffix(".png").as_posix() if p.suffix else key + ".png"


def detector_settings(detector, descriptors: bool) -> dict:
    """What makes results comparable: model name, config and whether descriptors exist.

    Stored as the ``settings`` file attribute (JSON) and checked before adding to a file.
    """
    config = detector.config
    config = dataclasses.asdict(config) if dataclasses.is_dataclass(config) else dict(config or {})
    settings = {"model": str(detector.name), "config": config, "descriptors": bool(descriptors)}
    return json.loads(json.dumps(settings, sort_keys=True, default=str))


def _settings_diff(old: dict, new: dict) -> list[str]:
    diffs = []
    for k in ("model", "descriptors"):
        if old.get(k) != new.get(k):
            diffs.append(f"{k} {old.get(k)!r} -> {new.get(k)!r}")
    oc, nc = old.get("config") or {}, new.get("config") or {}
    for k in sorted(set(oc) | set(nc)):
        if oc.get(k) != nc.get(k):
            diffs.append(f"{k} {oc.get(k)!r} -> {nc.get(k)!r}")
    return diffs


def _to_original(lines: np.ndarray, loaded: LoadedImage) -> np.ndarray:
    from elsd_core.lines import rescale_segments

    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    if loaded.size != loaded.original_size:
        lines = rescale_segments(lines, loaded.size, loaded.original_size).astype(np.float32)
    return lines


def _to_decoded(lines: np.ndarray, loaded: LoadedImage) -> np.ndarray:
    from elsd_core.lines import rescale_segments

    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    if loaded.size != loaded.original_size:
        lines = rescale_segments(lines, loaded.original_size, loaded.size).astype(np.float32)
    return lines


def _numpy(x):
    if x is None:
        return None
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def run_detection(
    detector,
    items: Sequence[ImageItem],
    output: str | Path,
    *,
    batch_size: int = 4,
    workers: int = 2,
    descriptors: bool = False,
    lines_from: str | Path | None = None,
    overlay_dir: str | Path | None = None,
    overwrite: bool = False,
    max_pixels: int | None = DEFAULT_MAX_PIXELS,
    created_by: str = "elsd_core.pipeline",
    on_start: Callable[[int], None] | None = None,
    on_image: Callable[[str, int], None] | None = None,
    on_error: Callable[[str, str], None] | None = None,
    source: Callable[[list[ImageItem]], Iterable[LoadedImage]] | None = None,
) -> RunSummary:
    """Detect (and optionally describe) lines in ``items`` and write them to ``output``.

    Args:
        detector: an :class:`elsd_core.inference.Detector` (anything with ``detect_batch``,
            ``detect``, ``describe``, ``name``, ``config``).
        items: images to process (:func:`elsd_core.data.images.list_images`).
        output: results ``.h5``; created, or added to (images already in it are skipped
            unless ``overwrite``, which recomputes them; other images are kept).
        descriptors: also compute descriptors, shape (N, D) per image.
        lines_from: describe the lines stored in this results file instead of detecting
            (descriptors for each image's ``lines``; ``scores`` are copied).
        overlay_dir: write an overlay PNG per processed image there (:func:`overlay_name`).
        max_pixels: decode images above this many pixels at reduced resolution; lines are
            still written in original pixels.
        on_start(n_todo), on_image(key, n_lines), on_error(key, reason): progress hooks.
        source: given the items to process, yields a LoadedImage for each, in order
            (default: :func:`iter_images` decoding files; video frames come from
            :func:`elsd_core.video.frame_source`).
    Returns:
        a :class:`RunSummary`.
    Raises:
        ResultsFileError: ``output`` cannot be written, or holds results of other settings
            (another model, config or descriptors choice) and ``overwrite`` is False.
    """
    t_start = time.perf_counter()
    describe_only = lines_from is not None
    descriptors = descriptors or describe_only
    settings = detector_settings(detector, descriptors)
    if describe_only:
        settings["lines_from"] = Path(lines_from).name
    output = Path(output)
    if describe_only and output.exists() and Path(lines_from).resolve() == output.resolve():
        raise ResultsFileError("the output file must differ from the --lines file")
    results = ResultsFile(output)
    old = results.attrs.get("settings")
    if results.images and isinstance(old, dict) and old != settings and not overwrite:
        diff = "; ".join(_settings_diff(old, settings)) or "settings differ"
        raise ResultsFileError(
            f"{str(output)!r} holds results made with other settings ({diff}); "
            "use --overwrite to recompute, or another output file"
        )
    results.set_attrs(
        settings=settings, model=settings["model"], config=settings["config"], created_by=created_by
    )

    summary = RunSummary(total=len(items))
    todo = [it for it in items if overwrite or it.key not in results.images]
    summary.skipped = len(items) - len(todo)

    def fail(key: str, reason: str) -> None:
        summary.failed.append((key, reason))
        if on_error:
            on_error(key, reason)

    lines_file = open_results(lines_from, "r") if describe_only else None
    if lines_file is not None:
        missing = [it for it in todo if not has_image(lines_file, it.key)]
        for it in missing:
            fail(it.key, f"no lines for it in {Path(lines_from).name!r}")
        todo = [it for it in todo if has_image(lines_file, it.key)]
    if on_start:
        on_start(len(todo))

    overlay_pool = ThreadPoolExecutor(1, thread_name_prefix="elsd-overlay") if overlay_dir else None
    overlay_jobs: list[tuple[str, Future]] = []
    overlay_dir = Path(overlay_dir) if overlay_dir else None

    def drain_overlays(limit: int) -> None:
        while len(overlay_jobs) > limit:
            key, fut = overlay_jobs.pop(0)
            try:
                fut.result()
            except Exception as e:  # noqa: BLE001
                fail(key, f"overlay not written: {e}")

    def infer(batch: list[LoadedImage]) -> list[dict | None]:
        images = [b.image for b in batch]
        if describe_only:
            out = []
            for b in batch:
                given = read_features(lines_file, b.item.key)
                lines = _to_decoded(given["lines"], b)
                desc = _numpy(detector.describe(b.image, lines))
                out.append({"lines": lines, "scores": given["scores"], "descriptors": desc})
            return out
        try:
            return list(detector.detect_batch(images, descriptors=descriptors))
        except Exception:  # noqa: BLE001 - isolate the image that fails, below
            if len(batch) == 1:
                raise
        outs: list[dict | None] = []
        for b in batch:
            try:
                outs.append(detector.detect(b.image, descriptors=descriptors))
            except Exception as e:  # noqa: BLE001
                fail(b.item.key, f"detection failed: {type(e).__name__}: {e}")
                outs.append(None)
        return outs

    def process(batch: list[LoadedImage]) -> None:
        try:
            outs = infer(batch)
        except Exception as e:  # noqa: BLE001
            for b in batch:
                fail(b.item.key, f"detection failed: {type(e).__name__}: {e}")
            return
        records = []
        done = []
        for b, res in zip(batch, outs):
            if res is None:
                continue
            lines_dec = np.asarray(_numpy(res["lines"]), np.float32).reshape(-1, 2, 2)
            scores = np.asarray(_numpy(res["scores"]), np.float32).reshape(-1)
            rec = {
                "key": b.item.key,
                "lines": _to_original(lines_dec, b),
                "scores": scores,
                "image_size": b.original_size,
            }
            if descriptors:
                rec["descriptors"] = np.asarray(_numpy(res["descriptors"]), np.float32)
            records.append(rec)
            done.append((b, lines_dec, scores))
        results.write_images(records, model=str(detector.name))
        for b, lines_dec, scores in done:
            summary.processed += 1
            summary.lines += len(scores)
            if overlay_pool is not None:
                from elsd_core.viz import draw_lines, save_png

                path = overlay_dir / overlay_name(b.item.key)
                img = b.image
                overlay_jobs.append(
                    (b.item.key, overlay_pool.submit(lambda p=path, i=img, l=lines_dec, s=scores:
                                                     save_png(p, draw_lines(i, l, s))))
                )
                drain_overlays(4)
            if on_image:
                on_image(b.item.key, len(scores))

    try:
        batch: list[LoadedImage] = []
        frames = (source(todo) if source is not None
                  else iter_images(todo, workers=workers, max_pixels=max_pixels))
        for loaded in frames:
            if loaded.error is not None:
                fail(loaded.item.key, loaded.error)
                if on_image:
                    on_image(loaded.item.key, -1)
                continue
            batch.append(loaded)
            if len(batch) >= max(1, batch_size):
                process(batch)
                batch = []
        if batch:
            process(batch)
    finally:
        if overlay_pool is not None:
            drain_overlays(0)
            overlay_pool.shutdown(wait=True)
        if lines_file is not None:
            lines_file.close()
        summary.seconds = time.perf_counter() - t_start
        summary.write_seconds = results.write_seconds
    return summary
