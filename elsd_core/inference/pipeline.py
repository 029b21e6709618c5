"""Run a detector over many images into a results file (what ``elsd detect`` and
``elsd describe`` do, usable from Python).

Decoding overlaps inference (:func:`elsd_core.data.images.iter_images`), results are
written one batch at a time (:class:`elsd_core.io.h5.ResultsFile`), images already in the
file are skipped (``overwrite`` starts a new file instead), overlays missing for images
already in the file are drawn from their stored lines, and a bad image is reported through
``on_error`` and skipped without stopping the run.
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
    """What a run did.

    ``failed`` holds ``(key, one-line reason)`` of the images not written to the file;
    ``overlay_failed`` those of images in the file whose overlay could not be written.
    ``overlays`` counts the overlays written, ``overlays_from_file`` those of them drawn
    from the stored lines of images that were already in the file.
    """

    total: int = 0
    processed: int = 0
    skipped: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)
    overlays: int = 0
    overlays_from_file: int = 0
    overlay_failed: list[tuple[str, str]] = field(default_factory=list)
    lines: int = 0
    seconds: float = 0.0
    write_seconds: float = 0.0

    @property
    def images_per_second(self) -> float:
        return self.processed / self.seconds if self.seconds > 0 else 0.0


def overlay_name(key: str) -> str:
    """Overlay file (path relative to the overlay folder) of an image key: the key with
    ``.png`` appended (``C/x.jpg`` -> ``C/x.jpg.png``, ``clip.mp4/000123`` ->
    ``clip.mp4/000123.png``), so that two keys never share an overlay."""
    return key + ".png"


def detector_settings(detector, descriptors: bool) -> dict:
    """What makes results comparable: model name, config and whether descriptors exist.

    Stored as the ``settings`` file attribute (JSON) and checked before adding to a file.
    """
    config = detector.config
    config = dataclasses.asdict(config) if dataclasses.is_dataclass(config) else dict(config or {})
    settings = {"model": str(detector.name), "config": config, "descriptors": bool(descriptors)}
    return json.loads(json.dumps(settings, sort_keys=True, default=str))


MAX_DIFFS_SHOWN = 5
"""How many differing settings an error message names (then "and N more")."""

_UNSET = object()


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _flat_settings(settings: dict) -> dict:
    """One entry per leaf setting; config entries named by their dotted path in the config."""
    config = settings.get("config")
    flat = {k: v for k, v in settings.items() if k != "config"}
    flat.update(_flatten(config) if isinstance(config, dict) else {"config": config})
    return flat


def _show(value) -> str:
    if value is _UNSET:
        return "unset"
    return repr(value) if isinstance(value, str) else str(value)


def settings_diff(old: dict, new: dict) -> list[str]:
    """The settings that differ, one ``"name old -> new"`` each, e.g.
    ``"decode.threshold 0.15 -> 0.3"`` (config entries by their dotted path)."""
    fo, fn = _flat_settings(old), _flat_settings(new)
    return [
        f"{k} {_show(fo.get(k, _UNSET))} -> {_show(fn.get(k, _UNSET))}"
        for k in sorted(set(fo) | set(fn))
        if fo.get(k, _UNSET) != fn.get(k, _UNSET)
    ]


def _mismatch_message(output: Path, n_images: int, old, new: dict) -> str:
    """One line: why ``output`` (holding ``n_images``, made with ``old``) is not added to."""
    if isinstance(old, dict):
        diffs = settings_diff(old, new)
        shown = "; ".join(diffs[:MAX_DIFFS_SHOWN]) or "settings differ"
        if len(diffs) > MAX_DIFFS_SHOWN:
            shown += f"; and {len(diffs) - MAX_DIFFS_SHOWN} more"
        what = f"made with other settings ({shown})"
    else:
        what = "without a record of the settings that made them (not from elsd detect/describe)"
    return (
        f"{str(output)!r} holds {n_images} images {what}; use --overwrite to start a new file "
        "(drops them), or another output file"
    )


def _open_output(output: Path, settings: dict, overwrite: bool, created_by: str) -> ResultsFile:
    """The results file to add to, checked to hold only results of ``settings``; with
    ``overwrite`` a new file instead (what was in it is dropped). Its attributes are set
    to ``settings``, which then describe every image group in it."""
    results = ResultsFile(output, new=overwrite)
    old = results.attrs.get("settings")
    if results.images and old != settings:
        raise ResultsFileError(_mismatch_message(output, len(results.images), old, settings))
    results.set_attrs(
        settings=settings, model=settings["model"], config=settings["config"], created_by=created_by
    )
    return results


def _to_original(lines: np.ndarray, loaded: LoadedImage) -> np.ndarray:
    from elsd_core.geometry.lines import rescale_segments

    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    if loaded.size != loaded.original_size:
        lines = rescale_segments(lines, loaded.size, loaded.original_size).astype(np.float32)
    return lines


def _to_decoded(lines: np.ndarray, loaded: LoadedImage) -> np.ndarray:
    from elsd_core.geometry.lines import rescale_segments

    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    if loaded.size != loaded.original_size:
        lines = rescale_segments(lines, loaded.original_size, loaded.size).astype(np.float32)
    return lines


def _numpy(x):
    if x is None:
        return None
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def _reason(e: BaseException) -> str:
    """One line about an exception."""
    if isinstance(e, OSError) and e.strerror:
        return f"{e.strerror}: {str(e.filename)!r}" if e.filename else e.strerror
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


class GivenLinesError(ValueError):
    """Lines in a ``--lines`` file that cannot be described; ``str(e)`` is one line."""


def given_lines(lines_file, key: str, loaded: LoadedImage, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Lines (in the pixels of ``loaded.image``) and scores of ``key`` in a ``--lines`` file.

    Only the group's ``lines`` (N, 2, 2) are required: missing ``scores`` are 1, and an
    ``image_size`` attribute, if there, must be the image's size.

    Raises:
        GivenLinesError: why the stored lines cannot be used (``name``: the file's).
    """
    try:
        given = read_features(lines_file, key)
        lines = np.asarray(given["lines"], np.float32)
        scores = given["scores"]
        scores = None if scores is None else np.asarray(scores, np.float32).reshape(-1)
    except Exception as e:  # noqa: BLE001 - any layout another program may have written
        raise GivenLinesError(f"cannot read its lines in {name!r}: {_reason(e)}") from None
    if lines.size == 0:
        lines = lines.reshape(0, 2, 2)
    if lines.ndim != 3 or lines.shape[1:] != (2, 2):
        raise GivenLinesError(f"its lines in {name!r} have shape {lines.shape}; expected (N, 2, 2)")
    if scores is None:
        scores = np.ones(len(lines), np.float32)
    if len(scores) != len(lines):
        raise GivenLinesError(f"{len(lines)} lines but {len(scores)} scores for it in {name!r}")
    size = given["image_size"]
    if size is not None and tuple(size) != tuple(loaded.original_size):
        raise GivenLinesError(f"{name!r} gives its image size (w, h) as {tuple(size)}, "
                              f"the image is {tuple(loaded.original_size)}")
    return _to_decoded(lines, loaded), scores


class _Overlays:
    """Writes overlay PNGs under ``folder`` (:func:`overlay_name`) on one background
    thread, at most ``pending`` queued; counts them into ``summary`` and reports each
    failure through ``on_fail(key, reason)``."""

    def __init__(self, folder: Path, summary: RunSummary, on_fail: Callable[[str, str], None],
                 pending: int = 4):
        self.folder, self.summary, self.on_fail, self.pending = folder, summary, on_fail, pending
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="elsd-overlay")
        self.jobs: list[tuple[str, bool, Future]] = []

    def missing(self, key: str) -> bool:
        """True if ``key`` has no overlay yet (overlays are written whole or not at all)."""
        return not (self.folder / overlay_name(key)).is_file()

    def submit(self, key: str, image: np.ndarray, lines: np.ndarray, scores, from_file=False) -> None:
        """Queue the overlay of one image (``lines`` in the pixels of ``image``)."""
        from elsd_core.io.viz import draw_lines, save_png

        path = self.folder / overlay_name(key)
        job = self.pool.submit(lambda: save_png(path, draw_lines(image, lines, scores)))
        self.jobs.append((key, from_file, job))
        self.drain(self.pending)

    def drain(self, limit: int) -> None:
        """Wait for queued overlays until at most ``limit`` are left."""
        while len(self.jobs) > limit:
            key, from_file, job = self.jobs.pop(0)
            try:
                job.result()
            except Exception as e:  # noqa: BLE001
                self.on_fail(key, _reason(e))
            else:
                self.summary.overlays += 1
                self.summary.overlays_from_file += int(from_file)

    def close(self) -> None:
        """Wait for every queued overlay, then stop the thread."""
        try:
            self.drain(0)
        finally:
            self.pool.shutdown(wait=True)


class _Runner:
    """One :func:`run_detection` call after its checks: infers batches, writes them,
    queues overlays, reports failures."""

    def __init__(self, detector, results: ResultsFile, summary: RunSummary, *,
                 descriptors: bool, lines_file, lines_name: str, hooks: dict):
        self.detector, self.results, self.summary = detector, results, summary
        self.descriptors, self.lines_file, self.lines_name = descriptors, lines_file, lines_name
        self.hooks = hooks
        self.overlays: _Overlays | None = None
        self.verb = "description" if lines_file is not None else "detection"

    def fail(self, key: str, reason: str) -> None:
        """An image not written to the file."""
        self.summary.failed.append((key, reason))
        if self.hooks.get("on_error"):
            self.hooks["on_error"](key, reason)

    def fail_overlay(self, key: str, reason: str) -> None:
        """An image in the file whose overlay was not written."""
        self.summary.overlay_failed.append((key, reason))
        if self.hooks.get("on_overlay_error"):
            self.hooks["on_overlay_error"](key, reason)
        elif self.hooks.get("on_error"):
            self.hooks["on_error"](key, f"overlay not written: {reason}")

    def image_done(self, key: str, n_lines: int) -> None:
        if self.hooks.get("on_image"):
            self.hooks["on_image"](key, n_lines)

    def with_lines(self, todo: list[ImageItem]) -> list[ImageItem]:
        """``todo`` less the images without lines in the ``--lines`` file (failed)."""
        keep = []
        for it in todo:
            if has_image(self.lines_file, it.key):
                keep.append(it)
            else:
                self.fail(it.key, f"no lines for it in {self.lines_name!r}")
        return keep

    def run(self, frames: Iterable[LoadedImage], redraw: set[str], batch_size: int) -> None:
        """Detect (or describe) the loaded images in batches; only draw the overlays of
        those in ``redraw`` (already in the file) from their stored lines."""
        n = max(1, batch_size)
        batch: list[LoadedImage] = []
        again: list[LoadedImage] = []
        for loaded in frames:
            key = loaded.item.key
            if loaded.error is not None:
                (self.fail_overlay if key in redraw else self.fail)(key, loaded.error)
                self.image_done(key, -1)
                continue
            (again if key in redraw else batch).append(loaded)
            if len(batch) >= n:
                self.process(batch)
                batch = []
            if len(again) >= n:
                self.redraw(again)
                again = []
        if batch:
            self.process(batch)
        if again:
            self.redraw(again)

    def describe(self, batch: list[LoadedImage]) -> list[dict | None]:
        """Descriptors of the given lines of each image (None for one that fails)."""
        outs: list[dict | None] = []
        for b in batch:
            try:
                lines, scores = given_lines(self.lines_file, b.item.key, b, self.lines_name)
            except GivenLinesError as e:
                self.fail(b.item.key, str(e))
                outs.append(None)
                continue
            try:
                desc = _numpy(self.detector.describe(b.image, lines))
            except Exception as e:  # noqa: BLE001
                self.fail(b.item.key, f"description failed: {_reason(e)}")
                outs.append(None)
                continue
            outs.append({"lines": lines, "scores": scores, "descriptors": desc})
        return outs

    def detect(self, batch: list[LoadedImage]) -> list[dict | None]:
        """The detector's results for each image (None for one that fails)."""
        try:
            return list(self.detector.detect_batch([b.image for b in batch], descriptors=self.descriptors))
        except Exception:  # noqa: BLE001 - isolate the image that fails, below
            if len(batch) == 1:
                raise
        outs: list[dict | None] = []
        for b in batch:
            try:
                outs.append(self.detector.detect(b.image, descriptors=self.descriptors))
            except Exception as e:  # noqa: BLE001
                self.fail(b.item.key, f"detection failed: {_reason(e)}")
                outs.append(None)
        return outs

    def process(self, batch: list[LoadedImage]) -> None:
        """Infer one batch, write its results, queue its overlays."""
        try:
            outs = self.describe(batch) if self.lines_file is not None else self.detect(batch)
        except Exception as e:  # noqa: BLE001
            for b in batch:
                self.fail(b.item.key, f"{self.verb} failed: {_reason(e)}")
            return
        records, done = [], []
        for b, res in zip(batch, outs):
            if res is None:
                continue
            lines_dec = np.asarray(_numpy(res["lines"]), np.float32).reshape(-1, 2, 2)
            scores = np.asarray(_numpy(res["scores"]), np.float32).reshape(-1)
            rec = {"key": b.item.key, "lines": _to_original(lines_dec, b), "scores": scores,
                   "image_size": b.original_size}
            if self.descriptors:
                rec["descriptors"] = np.asarray(_numpy(res["descriptors"]), np.float32)
            records.append(rec)
            done.append((b, lines_dec, scores))
        self.results.write_images(records, model=str(self.detector.name))
        for b, lines_dec, scores in done:
            self.summary.processed += 1
            self.summary.lines += len(scores)
            if self.overlays is not None:
                self.overlays.submit(b.item.key, b.image, lines_dec, scores)
            self.image_done(b.item.key, len(scores))

    def redraw(self, batch: list[LoadedImage]) -> None:
        """Overlays of images already in the file, from their stored lines (no network)."""
        stored = self.results.read_images([b.item.key for b in batch])
        for b in batch:
            feat = stored[b.item.key]
            lines = _to_decoded(feat["lines"], b)
            self.overlays.submit(b.item.key, b.image, lines, feat["scores"], from_file=True)
            self.image_done(b.item.key, len(lines))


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
    created_by: str = "elsd_core.inference.pipeline",
    on_start: Callable[[int], None] | None = None,
    on_image: Callable[[str, int], None] | None = None,
    on_error: Callable[[str, str], None] | None = None,
    on_overlay_error: Callable[[str, str], None] | None = None,
    source: Callable[[list[ImageItem]], Iterable[LoadedImage]] | None = None,
) -> RunSummary:
    """Detect (and optionally describe) lines in ``items`` and write them to ``output``.

    Args:
        detector: an :class:`elsd_core.inference.detector.Detector` (anything with ``detect_batch``,
            ``detect``, ``describe``, ``name``, ``config``).
        items: images to process (:func:`elsd_core.data.images.list_images`).
        output: results ``.h5``; created, or added to (images already in it are skipped;
            it must hold results of the same settings only).
        overwrite: start a new file instead: everything in ``output`` is dropped first
            (only once every check has passed), and every item is computed.
        descriptors: also compute descriptors, shape (N, D) per image.
        lines_from: describe the lines stored in this results file instead of detecting
            (descriptors for each image's ``lines``, which is all a group needs: its
            ``scores`` are copied, or 1 if it has none; see :func:`given_lines`).
        overlay_dir: write an overlay PNG per image there (:func:`overlay_name`): for each
            processed image, and for each image already in the file that has none yet
            (drawn from its stored lines, without the network).
        max_pixels: decode images above this many pixels at reduced resolution; lines are
            still written in original pixels.
        on_start(n), on_image(key, n_lines), on_error(key, reason): progress hooks; ``n``
            counts the images to decode (to process, or to draw an overlay of);
            ``n_lines`` is -1 for an image that cannot be decoded.
        on_overlay_error(key, reason): an overlay not written (default: ``on_error`` with
            ``"overlay not written: ..."``); such images are in ``overlay_failed``, not
            ``failed``, and a later run with ``overlay_dir`` writes them.
        source: given the items to process, yields a LoadedImage for each, in order
            (default: :func:`iter_images` decoding files; video frames come from
            :func:`elsd_core.inference.video.frame_source`).
    Returns:
        a :class:`RunSummary`.
    Raises:
        ResultsFileError: ``output`` cannot be written, or holds results of other settings
            (another model, config or descriptors choice, or none recorded) and
            ``overwrite`` is False. Nothing is created or changed then.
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
    lines_file = open_results(lines_from, "r") if describe_only else None
    overlays = None
    try:
        results = _open_output(output, settings, overwrite, created_by)
        summary = RunSummary(total=len(items))
        hooks = {"on_image": on_image, "on_error": on_error, "on_overlay_error": on_overlay_error}
        runner = _Runner(detector, results, summary, descriptors=descriptors, lines_file=lines_file,
                         lines_name=Path(lines_from).name if describe_only else "", hooks=hooks)
        todo = [it for it in items if it.key not in results.images]
        summary.skipped = len(items) - len(todo)
        if lines_file is not None:
            todo = runner.with_lines(todo)
        if overlay_dir is not None:
            overlays = runner.overlays = _Overlays(Path(overlay_dir), summary, runner.fail_overlay)
        redraw = ({it.key for it in items if it.key in results.images and overlays.missing(it.key)}
                  if overlays is not None else set())
        wanted = {it.key for it in todo} | redraw
        stream = [it for it in items if it.key in wanted]
        if on_start:
            on_start(len(stream))
        frames = (source(stream) if source is not None
                  else iter_images(stream, workers=workers, max_pixels=max_pixels))
        runner.run(frames, redraw, batch_size)
    finally:
        if overlays is not None:
            overlays.close()
        if lines_file is not None:
            lines_file.close()
    summary.seconds = time.perf_counter() - t_start
    summary.write_seconds = results.write_seconds
    return summary
