"""Run a detector over many images into a results file (what ``elsd detect`` and
``elsd describe`` do, usable from Python).

Decoding overlaps inference (:func:`elsd_core.data.images.iter_images`), and so does
writing: results are written one batch at a time (:class:`elsd_core.io.h5.ResultsFile`) on
a writer thread (:func:`run_local`), images already in the
file are skipped (``overwrite`` starts a new file instead), overlays missing for images
already in the file are drawn from their stored lines, and a bad image is reported through
``on_error`` and skipped without stopping the run.

The steps are kept apart so that every engine shares them (as hloc's ``match_features``
keeps its work queue and writer apart from ``main``):

- :func:`open_run`: check and open the output, plan the work (skip, ``--lines``, overlays);
- :func:`work_batches`: the local work queue (decoded images -> batches);
- :func:`infer_batch`: a batch of decoded images -> one :class:`Outcome` per image (what a
  local loop or a Ray actor runs);
- :class:`ResultsWriter`: the one writer (records, counts, overlays, progress hooks);
- :func:`run_local` / :func:`run_detection`: the single-process loop;
  :func:`elsd_core.runs.ray_engine.run_detection_ray` the Ray one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from elsd_core.data.images import DEFAULT_MAX_PIXELS, ImageItem, LoadedImage, iter_images
from elsd_core.io.h5 import ResultsFile, ResultsFileError, has_image, open_results, read_features
from elsd_core.io.settings import MAX_DIFFS_SHOWN, settings_diff


@dataclass
class RunSummary:
    """What a run did.

    ``failed`` holds ``(key, one-line reason)`` of the images not written to the file;
    ``overlay_failed`` those of images in the file whose overlay could not be written.
    ``overlays`` counts the overlays written, ``overlays_from_file`` those of them drawn
    from the stored lines of images that were already in the file. ``dropped``: groups of
    the old file that ``overwrite`` dropped and this run does not write again (images not
    among its inputs).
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
    dropped: int = 0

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


def mismatch_message(output: Path, held: str, old, new: dict, unknown: str = " (not from elsd detect/describe)") -> str:
    """One line: why ``output`` (holding ``held``, e.g. ``"103 images"``, made with the
    settings ``old``) is not added to with the settings ``new``; names only the settings
    that differ (:func:`settings_diff`). ``unknown`` follows "without a record of the
    settings that made them" when ``old`` is not a dict."""
    if isinstance(old, dict):
        diffs = settings_diff(old, new)
        shown = "; ".join(diffs[:MAX_DIFFS_SHOWN]) or "settings differ"
        if len(diffs) > MAX_DIFFS_SHOWN:
            shown += f"; and {len(diffs) - MAX_DIFFS_SHOWN} more"
        what = f"made with other settings ({shown})"
    else:
        what = f"without a record of the settings that made them{unknown}"
    return (
        f"{str(output)!r} holds {held} {what}; use overwrite=True to start a new file "
        "(drops them), or another output file"
    )


def pairs_message(output: Path, n_pairs: int, created_by: str) -> str:
    """One line: why ``output``, a matches file (``n_pairs`` pair groups, from elsd match),
    is not added to by ``created_by`` (image results only): its image and pair groups
    share names ("a.png" holds the pair "a.png/b.png"), and its attributes describe the
    matching."""
    pairs = f"{n_pairs} pair{'s' if n_pairs != 1 else ''}"
    return (
        f"{str(output)!r} is a matches file ({pairs}, from elsd match); {created_by} does not write "
        "into it: use another output file, or overwrite=True to start a new file (drops them)"
    )


def _open_output(output: Path, settings: dict, overwrite: bool, created_by: str) -> ResultsFile:
    """The results file to add to, checked to hold only results of ``settings``; with
    ``overwrite`` a new file instead (what was in it is dropped). A matches file (one
    holding pairs) is refused (:func:`pairs_message`). Its attributes are set to
    ``settings``, which then describe every image group in it."""
    results = ResultsFile(output, new=overwrite)
    if results.pairs:
        raise ResultsFileError(pairs_message(output, len(results.pairs), created_by))
    old = results.attrs.get("settings")
    if results.images and old != settings:
        raise ResultsFileError(mismatch_message(output, f"{len(results.images)} images", old, settings))
    results.set_attrs(settings=settings, model=settings["model"], config=settings["config"], created_by=created_by)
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
    except Exception as e:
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
        raise GivenLinesError(
            f"{name!r} gives its image size (w, h) as {tuple(size)}, the image is {tuple(loaded.original_size)}"
        )
    return _to_decoded(lines, loaded), scores


def overlay_missing(folder: str | Path, key: str) -> bool:
    """True if ``key`` has no overlay under ``folder`` yet (overlays are written whole or not
    at all)."""
    return not (Path(folder) / overlay_name(key)).is_file()


def draw_overlay(folder: str | Path, key: str, image: np.ndarray, lines: np.ndarray, scores) -> None:
    """Write the overlay PNG of one image under ``folder`` (:func:`overlay_name`).

    Args:
        image: (h, w, 3) uint8 RGB, as decoded.
        lines: (N, 2, 2) xy in the pixels of ``image``; scores: (N,).
    """
    from elsd_core.io.viz import draw_lines, save_png

    save_png(Path(folder) / overlay_name(key), draw_lines(image, lines, scores))


class _Overlays:
    """Writes overlay PNGs under ``folder`` (:func:`overlay_name`) on one background
    thread, at most ``pending`` queued; counts them into ``summary`` and reports each
    failure through ``on_fail(key, reason)``."""

    def __init__(self, folder: Path, summary: RunSummary, on_fail: Callable[[str, str], None], pending: int = 4):
        self.folder, self.summary, self.on_fail, self.pending = folder, summary, on_fail, pending
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="elsd-overlay")
        self.jobs: list[tuple[str, bool, Future]] = []

    def submit(self, key: str, image: np.ndarray, lines: np.ndarray, scores, from_file=False) -> None:
        """Queue the overlay of one image (``lines`` in the pixels of ``image``)."""
        job = self.pool.submit(draw_overlay, self.folder, key, image, lines, scores)
        self.jobs.append((key, from_file, job))
        self.drain(self.pending)

    def drain(self, limit: int) -> None:
        """Wait for queued overlays until at most ``limit`` are left."""
        while len(self.jobs) > limit:
            key, from_file, job = self.jobs.pop(0)
            try:
                job.result()
            except Exception as e:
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


# --------------------------------------------------------------------------- the work: batch -> outcomes


@dataclass
class Outcome:
    """What became of one image of a batch (:func:`infer_batch`; a Ray worker's output row).

    ``record`` is what :meth:`ResultsFile.write_images` takes: ``key``, ``lines`` (N, 2, 2)
    xy in original pixels, ``scores`` (N,), ``image_size`` (w, h) and, with descriptors,
    ``descriptors`` (N, D); or None, with ``error`` a one-line reason. ``lines`` are the same
    (N, 2, 2) lines in the pixels of the decoded image (what its overlay is drawn from).

    ``redrawn`` marks an image already in the file, decoded only to draw its overlay.
    ``overlay_written`` / ``overlay_error``: set when the worker drew the overlay itself
    (Ray workers do; the local loop queues overlays on the writer's side instead).
    """

    key: str
    record: dict | None = None
    error: str | None = None
    lines: np.ndarray | None = None
    redrawn: bool = False
    overlay_written: bool = False
    overlay_error: str | None = None

    @property
    def n_lines(self) -> int:
        """Lines written (or drawn, for ``redrawn``); -1 for an image that failed."""
        if self.record is not None:
            return len(self.record["scores"])
        if self.redrawn and self.lines is not None:
            return len(self.lines)
        return -1


def _detect(detector, batch: list[LoadedImage], descriptors: bool) -> list[dict | str]:
    """The detector's results for each image, or a one-line reason for one that fails."""
    try:
        return list(detector.detect_batch([b.image for b in batch], descriptors=descriptors))
    except Exception:
        if len(batch) == 1:
            raise
    outs: list[dict | str] = []
    for b in batch:
        try:
            outs.append(detector.detect(b.image, descriptors=descriptors))
        except Exception as e:
            outs.append(f"detection failed: {_reason(e)}")
    return outs


def _describe(detector, batch: list[LoadedImage], lines_file, lines_name: str) -> list[dict | str]:
    """Descriptors of the given lines of each image, or a one-line reason for one that fails."""
    outs: list[dict | str] = []
    for b in batch:
        try:
            lines, scores = given_lines(lines_file, b.item.key, b, lines_name)
        except GivenLinesError as e:
            outs.append(str(e))
            continue
        try:
            desc = _numpy(detector.describe(b.image, lines))
        except Exception as e:
            outs.append(f"description failed: {_reason(e)}")
            continue
        outs.append({"lines": lines, "scores": scores, "descriptors": desc})
    return outs


def infer_batch(
    detector, batch: Sequence[LoadedImage], *, descriptors: bool = False, lines_file=None, lines_name: str = ""
) -> list[Outcome]:
    """Detect (or describe) one batch of decoded images: what a worker of any engine runs.

    Args:
        detector: a :class:`elsd_core.inference.detector.Detector` (or a backend with its
            interface).
        batch: decoded images (``image`` (h, w, 3) uint8 RGB, ``original_size`` (w, h));
            an image with ``error`` set gives a failed outcome.
        descriptors: also compute descriptors, (N, D) per image.
        lines_file: an open ``--lines`` results file: describe its lines (:func:`given_lines`)
            instead of detecting; ``lines_name`` names it in messages.
    Returns:
        one :class:`Outcome` per image, in order; a failure of the whole batch fails each
        of its images with the reason.
    """
    verb = "description" if lines_file is not None else "detection"
    good = [b for b in batch if b.error is None]
    try:
        outs = (
            _describe(detector, good, lines_file, lines_name)
            if lines_file is not None
            else _detect(detector, good, descriptors)
        )
    except Exception as e:
        outs = [f"{verb} failed: {_reason(e)}"] * len(good)
    by_key: dict[str, dict | str] = {b.item.key: res for b, res in zip(good, outs)}
    outcomes = []
    for b in batch:
        key = b.item.key
        res = b.error if b.error is not None else by_key[key]
        if isinstance(res, str):
            outcomes.append(Outcome(key, error=res))
            continue
        lines_dec = np.asarray(_numpy(res["lines"]), np.float32).reshape(-1, 2, 2)
        scores = np.asarray(_numpy(res["scores"]), np.float32).reshape(-1)
        rec = {"key": key, "lines": _to_original(lines_dec, b), "scores": scores, "image_size": b.original_size}
        if descriptors:
            rec["descriptors"] = np.asarray(_numpy(res["descriptors"]), np.float32)
        outcomes.append(Outcome(key, record=rec, lines=lines_dec))
    return outcomes


# --------------------------------------------------------------------------- the work queue


def work_batches(
    frames: Iterable[LoadedImage], redraw: set[str], batch_size: int
) -> Iterator[tuple[str, list[LoadedImage]]]:
    """The local loop's work queue: decoded images grouped into ``(kind, images)``.

    ``kind`` is ``"infer"`` (a batch of up to ``batch_size`` images to detect or describe),
    ``"redraw"`` (images in ``redraw``: already in the file, decoded to draw their missing
    overlays) or ``"unreadable"`` (one image that could not be decoded), in the order in
    which they become ready.
    """
    n = max(1, batch_size)
    batch: list[LoadedImage] = []
    again: list[LoadedImage] = []
    for loaded in frames:
        if loaded.error is not None:
            yield "unreadable", [loaded]
            continue
        (again if loaded.item.key in redraw else batch).append(loaded)
        if len(batch) >= n:
            yield "infer", batch
            batch = []
        if len(again) >= n:
            yield "redraw", again
            again = []
    if batch:
        yield "infer", batch
    if again:
        yield "redraw", again


# --------------------------------------------------------------------------- the writer


class ResultsWriter:
    """The single writer of a run, fed by the local loop and by the Ray engine alike:
    writes the records of each batch in one :meth:`ResultsFile.write_images` call (so the
    file is complete between batches), counts into ``summary``, queues overlays (local
    runs), reports through the progress hooks.

    Args:
        results: the open :class:`ResultsFile`; model: the model name stored per group.
        hooks: ``on_image(key, n_lines)``, ``on_error(key, reason)``,
            ``on_overlay_error(key, reason)`` (each optional).
    """

    def __init__(self, results: ResultsFile, summary: RunSummary, *, model: str, hooks: dict | None = None):
        self.results, self.summary, self.model = results, summary, model
        self.hooks = hooks or {}
        self.overlays: _Overlays | None = None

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
        """One image finished (``n_lines`` -1: it failed)."""
        if self.hooks.get("on_image"):
            self.hooks["on_image"](key, n_lines)

    def unreadable(self, loaded: LoadedImage, in_file: bool) -> None:
        """An image that could not be decoded (``in_file``: only its overlay was wanted)."""
        (self.fail_overlay if in_file else self.fail)(loaded.item.key, loaded.error)
        self.image_done(loaded.item.key, -1)

    def _count_overlay(self, o: Outcome) -> None:
        if o.overlay_error is not None:
            self.fail_overlay(o.key, o.overlay_error)
        elif o.overlay_written:
            self.summary.overlays += 1
            self.summary.overlays_from_file += int(o.redrawn)

    def write(self, outcomes: Sequence[Outcome], images: Sequence[LoadedImage] | None = None) -> None:
        """Write one batch of outcomes: failures reported, records written (one file open),
        then each image counted, its overlay queued (local runs: from ``images``, the
        decoded images of the outcomes, if the writer has overlays) and reported done."""
        for o in outcomes:
            if o.record is None and not o.redrawn:
                self.fail(o.key, o.error or "failed")
                self.image_done(o.key, -1)
            elif o.redrawn and o.error is not None:
                self.fail_overlay(o.key, o.error)
                self.image_done(o.key, -1)
        written = [o for o in outcomes if o.record is not None]
        self.results.write_images([o.record for o in written], model=self.model)
        decoded = {b.item.key: b for b in images or ()}
        for o in outcomes:
            if o.record is None and not (o.redrawn and o.error is None):
                continue
            if o.record is not None:
                self.summary.processed += 1
                self.summary.lines += o.n_lines
            self._count_overlay(o)
            if self.overlays is not None and o.key in decoded and o.record is not None:
                self.overlays.submit(o.key, decoded[o.key].image, o.lines, o.record["scores"])
            self.image_done(o.key, o.n_lines)

    def redraw(self, batch: list[LoadedImage]) -> None:
        """Overlays of images already in the file, from their stored lines (no network)."""
        stored = self.results.read_images([b.item.key for b in batch])
        for b in batch:
            feat = stored[b.item.key]
            lines = _to_decoded(feat["lines"], b)
            self.overlays.submit(b.item.key, b.image, lines, feat["scores"], from_file=True)
            self.image_done(b.item.key, len(lines))


# --------------------------------------------------------------------------- one run's set-up


@dataclass
class Run:
    """A run after its checks (:func:`open_run`): the output open, the work planned.

    ``todo``: the items to detect (or describe), in input order; ``redraw``: keys of items
    already in the file whose overlay is missing; ``stream``: the items to decode (``todo``
    and those of ``redraw``), in input order.
    """

    writer: ResultsWriter
    summary: RunSummary
    settings: dict
    descriptors: bool
    todo: list[ImageItem]
    redraw: set[str]
    stream: list[ImageItem]
    lines_file: object = None
    lines_name: str = ""


def run_settings(detector, descriptors: bool, lines_from: str | Path | None = None) -> dict:
    """The ``settings`` a run of ``detector`` stores (:func:`detector_settings`, plus the
    ``--lines`` file's name when describing given lines)."""
    settings = detector_settings(detector, descriptors or lines_from is not None)
    if lines_from is not None:
        settings["lines_from"] = Path(lines_from).name
    return settings


@contextlib.contextmanager
def open_run(
    detector,
    items: Sequence[ImageItem],
    output: str | Path,
    options: DetectionOptions | None = None,
    *,
    queue_overlays: bool = True,
) -> Iterator[Run]:
    """Check and open a run's output and plan its work; closes what it opened on exit.

    The steps shared by every engine: the output checked to hold only results of these
    settings (or started anew with ``options.overwrite``), images already in it skipped,
    images without lines in the ``lines_from`` file failed, overlays missing for images
    in the file planned. With ``queue_overlays`` the writer draws overlays (on a
    background thread); without, the workers draw them (Ray). Of ``options``
    (:class:`DetectionOptions`) it uses ``descriptors``, ``lines_from``, ``overlay_dir``,
    ``overwrite``, ``created_by`` and the hooks.

    Raises:
        ResultsFileError: as :func:`run_detection`.
    """
    options = options if options is not None else DetectionOptions()
    descriptors, lines_from, overlay_dir = options.descriptors, options.lines_from, options.overlay_dir
    overwrite, created_by, hooks = options.overwrite, options.created_by, options.hooks
    describe_only = lines_from is not None
    descriptors = descriptors or describe_only
    settings = run_settings(detector, descriptors, lines_from)
    output = Path(output)
    if describe_only and output.exists() and Path(lines_from).resolve() == output.resolve():
        raise ResultsFileError("the output file must differ from the lines_from file")
    lines_file = open_results(lines_from, "r") if describe_only else None
    lines_name = Path(lines_from).name if describe_only else ""
    writer = None
    try:
        results = _open_output(output, settings, overwrite, created_by)
        summary = RunSummary(total=len(items))
        summary.dropped = len(results.dropped_images - {it.key for it in items}) + len(results.dropped_pairs)
        writer = ResultsWriter(results, summary, model=str(detector.name), hooks=hooks)
        todo = [it for it in items if it.key not in results.images]
        summary.skipped = len(items) - len(todo)
        if lines_file is not None:
            keep = []
            for it in todo:
                if has_image(lines_file, it.key):
                    keep.append(it)
                else:
                    writer.fail(it.key, f"no lines for it in {lines_name!r}")
            todo = keep
        if overlay_dir is not None and queue_overlays:
            writer.overlays = _Overlays(Path(overlay_dir), summary, writer.fail_overlay)
        redraw = (
            {it.key for it in items if it.key in results.images and overlay_missing(overlay_dir, it.key)}
            if overlay_dir is not None
            else set()
        )
        wanted = {it.key for it in todo} | redraw
        stream = [it for it in items if it.key in wanted]
        yield Run(writer, summary, settings, descriptors, todo, redraw, stream, lines_file, lines_name)
    finally:
        if writer is not None and writer.overlays is not None:
            writer.overlays.close()
        if lines_file is not None:
            lines_file.close()


class _WriterThread:
    """The writer's calls (writes, counts, progress hooks), run in order on one background
    thread, at most ``pending`` of them queued: the HDF5 writes of one batch overlap the
    inference of the next (which releases the GIL in torch and in the compiled loops).

    An exception of a call is raised in the caller, at its next :meth:`submit` or at
    :meth:`close`; the calls queued after it are cancelled (one that has started is
    finished), as the single-threaded loop stopped at the first error.
    """

    def __init__(self, pending: int = 2):
        self.pending = max(1, pending)
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="elsd-write")
        self.jobs: deque[Future] = deque()

    def submit(self, fn: Callable, *args, **kwargs) -> None:
        self._wait(self.pending - 1)
        self.jobs.append(self.pool.submit(fn, *args, **kwargs))

    def _wait(self, limit: int) -> None:
        while len(self.jobs) > limit:
            job = self.jobs[0]
            try:
                job.result()
            except BaseException:
                if job.done() and not job.cancelled() and job.exception() is not None:
                    for later in self.jobs:  # the call failed: cancel those queued after it
                        later.cancel()
                    self.jobs.clear()
                raise  # else interrupted while waiting: close() still finishes the queue
            self.jobs.popleft()

    def close(self, raise_errors: bool = True) -> None:
        """Wait for every queued call (what was finished is written), then stop the thread;
        ``raise_errors=False`` (the caller is already raising): their errors are dropped."""
        try:
            self._wait(0)
        except Exception:
            if raise_errors:
                raise
        finally:
            self.pool.shutdown(wait=True, cancel_futures=True)


def run_local(detector, run: Run, frames: Iterable[LoadedImage], batch_size: int) -> None:
    """The single-process loop: decoded images from ``frames`` (those of ``run.stream``,
    decoded ahead in threads) through :func:`work_batches` and :func:`infer_batch` on this
    thread, and the run's writer on one more thread (:class:`_WriterThread`), so that
    decoding, inference and writing overlap. The writer's calls keep their order, and
    every call queued is finished before this returns or raises (an interrupted run keeps
    what it finished)."""
    writer = run.writer
    queue = _WriterThread()
    try:
        for kind, batch in work_batches(frames, run.redraw, batch_size):
            if kind == "unreadable":
                queue.submit(writer.unreadable, batch[0], in_file=batch[0].item.key in run.redraw)
            elif kind == "redraw":
                queue.submit(writer.redraw, batch)
            else:
                outcomes = infer_batch(
                    detector, batch, descriptors=run.descriptors, lines_file=run.lines_file, lines_name=run.lines_name
                )
                queue.submit(writer.write, outcomes, batch)
    except BaseException:
        queue.close(raise_errors=False)
        raise
    queue.close()


def shard(items: Sequence[ImageItem], k: int, n: int) -> list[ImageItem]:
    """Shard ``k`` of ``n`` (1 <= k <= n) of ``items``: the ``k``-th of ``n`` contiguous
    blocks of the items sorted by key, block sizes differing by at most one. Deterministic:
    the same items give the same shards on every machine, and the ``n`` shards together are
    the items, each once."""
    if not 1 <= k <= n:
        raise ValueError(f"shard {k}/{n}: need 1 <= K <= N")
    ordered = sorted(items, key=lambda it: it.key)
    return ordered[(k - 1) * len(ordered) // n : k * len(ordered) // n]


@dataclass(frozen=True)
class DetectionOptions:
    """The options of a detection run, the same for every engine
    (:func:`run_detection` here, :func:`elsd_core.runs.ray_engine.run_detection_ray` on a
    Ray cluster): they write the same file.

    Attributes:
        batch_size: images per network forward pass (Ray: per actor call and per write).
        workers: image-decoding threads (0: decode in the calling thread; Ray: per actor).
        descriptors: also compute descriptors, shape (N, D) per image.
        lines_from: describe the lines stored in this results file instead of detecting
            (descriptors for each image's ``lines``, which is all a group needs: its
            ``scores`` are copied, or 1 if it has none; see :func:`given_lines`).
        overlay_dir: write an overlay PNG per image there (:func:`overlay_name`): for each
            processed image, and for each image already in the file that has none yet
            (drawn from its stored lines, without the network).
        overwrite: start a new file instead: everything in the output is dropped first
            (only once every check has passed), and every item is computed.
        max_pixels: decode images above this many pixels at reduced resolution; lines are
            still written in original pixels.
        created_by: recorded in the file's attributes.
        on_start(n), on_image(key, n_lines), on_error(key, reason): progress hooks; ``n``
            counts the images to decode (to process, or to draw an overlay of);
            ``n_lines`` is -1 for an image that failed (not decodable, or its inference failed).
        on_overlay_error(key, reason): an overlay not written (default: ``on_error`` with
            ``"overlay not written: ..."``); such images are in ``overlay_failed``, not
            ``failed``, and a later run with ``overlay_dir`` writes them.
    """

    batch_size: int = 4
    workers: int = 2
    descriptors: bool = False
    lines_from: str | Path | None = None
    overlay_dir: str | Path | None = None
    overwrite: bool = False
    max_pixels: int | None = DEFAULT_MAX_PIXELS
    created_by: str = "elsd_core.runs.pipeline"
    on_start: Callable[[int], None] | None = None
    on_image: Callable[[str, int], None] | None = None
    on_error: Callable[[str, str], None] | None = None
    on_overlay_error: Callable[[str, str], None] | None = None

    @classmethod
    def of(cls, options: DetectionOptions | None = None, changes: dict | None = None) -> DetectionOptions:
        """``options`` (default: every default) with the fields named in ``changes``
        replaced (the keyword arguments of a run); TypeError for a name that is not a field."""
        base = options if options is not None else cls()
        if not changes:
            return base
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise TypeError(
                f"unexpected keyword argument{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}"
            )
        return dataclasses.replace(base, **changes)

    @property
    def hooks(self) -> dict:
        """The hooks of the :class:`ResultsWriter`."""
        return {"on_image": self.on_image, "on_error": self.on_error, "on_overlay_error": self.on_overlay_error}


def run_detection(
    detector,
    items: Sequence[ImageItem],
    output: str | Path,
    options: DetectionOptions | None = None,
    *,
    source: Callable[[list[ImageItem]], Iterable[LoadedImage]] | None = None,
    **kwargs,
) -> RunSummary:
    """Detect (and optionally describe) lines in ``items`` and write them to ``output``.

    The steps: :func:`open_run` (check the output, plan the work), decode
    (:func:`elsd_core.data.images.iter_images` in threads, overlapping inference), then
    :func:`run_local` (:func:`work_batches` -> :func:`infer_batch` -> :class:`ResultsWriter`).
    :func:`elsd_core.runs.ray_engine.run_detection_ray` runs the same steps on a Ray
    cluster, with the same options.

    Args:
        detector: an :class:`elsd_core.inference.detector.Detector` (anything with ``detect_batch``,
            ``detect``, ``describe``, ``name``, ``config``).
        items: images to process (:func:`elsd_core.data.images.list_images`).
        output: results ``.h5``; created, or added to (images already in it are skipped;
            it must hold results of the same settings only).
        options: a :class:`DetectionOptions` (default: its defaults); ``kwargs`` (its
            fields: ``batch_size=8, descriptors=True, overwrite=True, on_image=...``)
            replace some of them.
        source: given the items to process, yields a LoadedImage for each, in order
            (default: :func:`iter_images` decoding files; video frames come from
            :func:`elsd_core.runs.video.frame_source`).
    Returns:
        a :class:`RunSummary`.
    Raises:
        ResultsFileError: ``output`` cannot be written, or holds results of other settings
            (another model, config or descriptors choice, or none recorded) and
            ``overwrite`` is False. Nothing is created or changed then.
        TypeError: a keyword argument that is not an option.
    """
    opts = DetectionOptions.of(options, kwargs)
    t_start = time.perf_counter()
    with open_run(detector, items, output, opts) as run:
        if opts.on_start:
            opts.on_start(len(run.stream))
        frames = (
            source(run.stream)
            if source is not None
            else iter_images(run.stream, workers=opts.workers, max_pixels=opts.max_pixels)
        )
        run_local(detector, run, frames, opts.batch_size)
    summary = run.summary
    summary.seconds = time.perf_counter() - t_start
    summary.write_seconds = run.writer.results.write_seconds
    return summary
