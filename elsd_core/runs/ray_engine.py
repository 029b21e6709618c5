"""``elsd detect`` / ``elsd describe`` on a Ray cluster (``--engine ray``).

Ray Data's batch-inference pattern, with the single-machine steps of
:mod:`elsd_core.runs.pipeline` around it:

1. :func:`~elsd_core.runs.pipeline.open_run` on the driver: the output checked and
   opened, images already in it skipped (resume), the work planned;
2. the images left become a Ray dataset of ``(key, path)`` rows, one block per batch;
3. ``map_batches`` runs :class:`_Worker`, a stateful callable class: each actor loads one
   detector once (torch or onnxruntime, ``threads_per_worker`` CPU threads, ``gpus_per_worker``
   GPUs), then reads and decodes its batches (in parallel across actors) and runs
   :func:`~elsd_core.runs.pipeline.infer_batch` on them (overlays, if asked, are drawn
   by the actor too);
4. the driver streams the outcome rows, in whatever order they come, into the one
   :class:`~elsd_core.runs.pipeline.ResultsWriter`, so the file is the same as a
   single-process run's (same groups, attributes and ``elsd info``), and complete after
   every batch.

A lost worker: Ray restarts the actor and reruns its batch (``max_task_retries`` times);
a batch still lost after that is left out (Ray Data's ``max_errored_blocks``) and its
images are reported as failed, so a re-run completes the file. Ctrl-C stops the run with
the finished batches in the file.

Ray is imported only here, and only when a run starts (``pip install 'elsd[ray]'``). The
inputs, the ``--lines`` file and the overlay folder must be reachable under the same paths
from every node (a shared file system); the output is written by the driver alone.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import pickle
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from elsd_core.data.images import ImageItem, iter_images
from elsd_core.io.h5 import ResultsFileError, image_keys, list_pairs, open_results, read_file_attrs
from elsd_core.io.settings import settings_diff
from elsd_core.runs.pipeline import (
    DetectionOptions,
    Outcome,
    Run,
    RunSummary,
    _reason,
    _to_decoded,
    draw_overlay,
    infer_batch,
    open_run,
    overlay_missing,
    run_settings,
)

logger = logging.getLogger(__name__)

INSTALL_HINT = "the Ray engine needs Ray: pip install 'elsd[ray]'"

MAX_TASK_RETRIES = 2
"""How many times a batch whose worker died is rerun (on a restarted actor) before its
images are reported as failed."""


class RayEngineError(Exception):
    """The Ray run cannot start or went wrong as a whole; ``str(e)`` is one line."""


def import_ray():
    """``ray`` with Ray Data, or ImportError with a one-line install hint."""
    try:
        import ray
        import ray.data
    except ImportError:
        raise ImportError(INSTALL_HINT) from None
    return ray


@dataclass(frozen=True)
class DetectorSpec:
    """How to load a detector: what each Ray actor loads its own from (picklable).

    Calling the spec loads the detector: a :class:`elsd_core.inference.detector.Detector`,
    or an :class:`elsd_core.deploy.backends.onnx.OnnxDetector` for ``backend="onnxruntime"``
    (``model`` then an ``.onnx`` file). ``threads``: the CPU threads it uses.
    """

    model: str = "default"
    backend: str = "torch"
    device: str = "cpu"
    input_size: int | None = None
    threshold: float | None = None
    max_lines: int | None = None
    refine: bool | None = None
    threads: int = 1
    flip: bool | None = None

    def __call__(self):
        if self.backend == "onnxruntime":  # without torch (descriptors pool on one torch thread)
            from elsd_core.deploy.backends.onnx import OnnxDetector

            return OnnxDetector(
                self.model,
                input_size=self.input_size,
                threshold=self.threshold,
                max_lines=self.max_lines,
                threads=self.threads,
                refine=self.refine,
                flip=self.flip,
            )
        from elsd_core.threads import import_torch

        import_torch().set_num_threads(max(1, self.threads))
        from elsd_core.inference.detector import Detector

        return Detector(
            model=self.model,
            device=self.device,
            input_size=self.input_size,
            threshold=self.threshold,
            max_lines=self.max_lines,
            refine=self.refine,
            flip=self.flip,
        )


class _Worker:
    """One Ray actor: holds one detector, loaded once; turns a batch of ``(key, path,
    stored)`` rows into outcome rows (``stored``: the pickled stored lines and scores of an
    image already in the file whose overlay is to be drawn, else empty)."""

    def __init__(
        self,
        make_detector: Callable,
        settings: dict,
        descriptors: bool,
        lines_from: str | None,
        overlay_dir: str | None,
        max_pixels: int | None,
        decode_threads: int,
        threads: int,
    ):
        self.descriptors = descriptors
        self.lines_file = None
        self.lines_name = Path(lines_from).name if lines_from else ""
        self.overlay_dir = overlay_dir
        self.max_pixels, self.decode_threads = max_pixels, decode_threads
        # A worker that cannot load the model says so in its rows (the driver stops the run
        # with that one line) rather than by raising, which Ray would retry and print at length.
        self.fatal = ""
        try:
            from elsd_core.threads import import_torch

            import_torch().set_num_threads(max(1, threads))
            self.detector = make_detector()
            got = run_settings(self.detector, descriptors, lines_from)
            if got != settings:
                diffs = "; ".join(settings_diff(settings, got)[:5])
                raise ValueError(f"its model differs from the driver's ({diffs})")
            if lines_from:
                self.lines_file = open_results(lines_from, "r")
        except Exception as e:
            self.fatal = f"a Ray worker cannot load the model: {_reason(e)}"

    def __call__(self, batch: dict) -> dict:
        keys = [str(k) for k in batch["key"]]
        if self.fatal:
            return {
                "key": np.array(keys, dtype=object),
                "outcome": np.array([b""] * len(keys), dtype=object),
                "fatal": np.array([self.fatal] * len(keys), dtype=object),
            }
        items = [ImageItem(k, Path(str(p))) for k, p in zip(keys, batch["path"])]
        stored = [bytes(s) for s in batch["stored"]]
        loaded = list(iter_images(items, workers=min(self.decode_threads, len(items)), max_pixels=self.max_pixels))
        new = [b for b, s in zip(loaded, stored) if not s]
        outcomes = {
            o.key: o
            for o in infer_batch(
                self.detector, new, descriptors=self.descriptors, lines_file=self.lines_file, lines_name=self.lines_name
            )
        }
        rows = []
        for b, s in zip(loaded, stored):
            key = b.item.key
            if s:  # already in the file: only its overlay
                o = Outcome(key, redrawn=True, error=b.error)
                if b.error is None:
                    lines, scores = pickle.loads(s)
                    o.lines = _to_decoded(lines, b)
                    self._overlay(o, b.image, scores)
            else:
                o = outcomes[key]
                if o.record is not None:
                    self._overlay(o, b.image, o.record["scores"])
                    o.lines = None  # the driver needs only the record
            rows.append(pickle.dumps(o, protocol=pickle.HIGHEST_PROTOCOL))
        return {
            "key": np.array(keys, dtype=object),
            "outcome": np.array(rows, dtype=object),
            "fatal": np.array([""] * len(keys), dtype=object),
        }

    def _overlay(self, o: Outcome, image: np.ndarray, scores) -> None:
        if self.overlay_dir is None:
            return
        try:
            draw_overlay(self.overlay_dir, o.key, image, o.lines, scores)
            o.overlay_written = True
        except Exception as e:
            o.overlay_error = _reason(e)


@contextlib.contextmanager
def _quiet_ray_data() -> Iterator[None]:
    """Ray Data without its console logs and progress bars (ours shows the run), without
    giving up on the whole run for a lost batch; restored on exit."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Ray's deprecation notes are for Ray's users, not ours
        with _ray_data_settings(), _no_raylet_messages():
            yield


@contextlib.contextmanager
def _no_raylet_messages() -> Iterator[None]:
    """The driver's copies of the raylet's error messages (a worker died, a task is retried,
    with tracebacks) dropped inside: the run reports its lost images on one line each, and
    the messages stay in the session's logs. (Ray prints them from a background thread
    through ``ray._private.worker.print_to_stdstream``; left alone if that is not there.)"""
    try:
        import ray._private.worker as worker_module
    except ImportError:  # pragma: no cover - another Ray layout
        yield
        return
    original = getattr(worker_module, "print_to_stdstream", None)
    if not callable(original):  # pragma: no cover
        yield
        return

    def filtered(data, *args, **kwargs):
        if isinstance(data, dict) and data.get("pid") == "raylet":
            return None
        return original(data, *args, **kwargs)

    worker_module.print_to_stdstream = filtered
    try:
        yield
    finally:
        worker_module.print_to_stdstream = original


@contextlib.contextmanager
def _ray_data_settings() -> Iterator[None]:
    from ray.data import DataContext

    logger = logging.getLogger("ray.data")
    consoles = [
        h for h in logger.handlers if isinstance(h, logging.StreamHandler) and not isinstance(h, logging.FileHandler)
    ]
    levels = [h.level for h in consoles]
    for h in consoles:
        h.setLevel(logging.CRITICAL + 1)  # the session's log files still get everything
    ctx = DataContext.get_current()
    wanted = {
        "enable_progress_bars": False,
        "enable_operator_progress_bars": False,
        "print_on_execution_start": False,
        "enable_auto_log_stats": False,
        "max_errored_blocks": -1,
    }
    saved = {k: getattr(ctx, k) for k in wanted if hasattr(ctx, k)}
    options = getattr(ctx, "execution_options", None)
    verbose = getattr(options, "verbose_progress", None)
    try:
        for k in saved:
            setattr(ctx, k, wanted[k])
        if verbose is not None:
            options.verbose_progress = False
        yield
    finally:
        for k, v in saved.items():
            setattr(ctx, k, v)
        if verbose is not None:
            options.verbose_progress = verbose
        for h, level in zip(consoles, levels):
            h.setLevel(level)


@contextlib.contextmanager
def _environ(values: dict[str, str]) -> Iterator[None]:
    """Environment variables set inside (those the user set are kept), restored on exit."""
    added = {k: v for k, v in values.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


@contextlib.contextmanager
def _stderr_fd_silenced() -> Iterator[None]:
    """File descriptor 2 to /dev/null inside (what native code writes there is dropped)."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """RayEngineError at once if nothing listens at ``address`` (``[ray://]host:port``):
    Ray itself would retry for minutes."""
    import socket

    hostport = address.split("://", 1)[-1].rstrip("/")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        return  # let Ray parse (and refuse) it
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as e:
        raise RayEngineError(
            f"cannot reach the Ray cluster at {address!r}: {e.strerror or e} (is `ray start --head` running there?)"
        ) from None


def connect(address: str | None = None, num_cpus: int | None = None) -> bool:
    """Connect to the Ray cluster at ``address`` (``"auto"``: the one ``ray start`` began on
    this machine), or start a local Ray instance (``num_cpus``: default all); quietly (no
    dashboard, no worker logs on the console). Returns True if this call connected or
    started Ray (the caller then shuts it down), False if Ray was already initialized.

    Raises:
        ImportError: Ray is not installed (one-line hint).
        RayEngineError: the cluster cannot be reached.
    """
    ray = import_ray()
    if ray.is_initialized():
        return False
    # Ray's C++ core prints its own log lines on stderr (at start-up, at each actor pool's
    # start, for a lost worker); this run reports on one line per image instead, and the
    # session's log files (/tmp/ray/session_latest/logs) keep everything.
    env = {"RAY_BACKEND_LOG_LEVEL": "fatal"}
    if address and address not in ("auto", "local"):
        _check_reachable(address)
        # Give up on a cluster that stops answering after a few tries, not ~5 minutes.
        env["RAY_gcs_server_port_wait_time_s"] = "5"
    kwargs = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
    try:
        with _stderr_fd_silenced(), _environ(env):
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=num_cpus, **kwargs)
    except Exception as e:
        where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
        raise RayEngineError(f"cannot start or reach {where}: {_reason(e)}") from None
    return True


def _plan_workers(
    ray, num_workers: int | None, threads: int, gpus: float | None, device: str, n_batches: int
) -> tuple[int, float]:
    """(actors, GPUs per actor): by default as many actors as the cluster's CPUs hold at
    ``threads`` each (or its GPUs, one per actor, when it has GPUs and ``device`` allows)."""
    resources = ray.cluster_resources()
    cluster_gpus = float(resources.get("GPU", 0))
    if gpus is None:
        gpus = 1.0 if cluster_gpus > 0 and device != "cpu" else 0.0
    if num_workers is None:
        by_cpu = int(float(resources.get("CPU", 1)) // max(1, threads))
        num_workers = int(cluster_gpus // gpus) if gpus > 0 else by_cpu
    return max(1, min(num_workers, n_batches)), gpus


def _rows(run: Run) -> list[dict]:
    """One dataset row per image to decode: key, absolute path (the same on every node of
    a shared file system), and for an image already in the file its stored lines and scores
    (pickled) to draw the overlay from."""
    redraw = sorted(run.redraw & {it.key for it in run.stream})
    stored = run.writer.results.read_images(redraw) if redraw else {}
    rows = []
    for it in run.stream:
        s = b""
        if it.key in stored:
            f = stored[it.key]
            scores = f["scores"] if f["scores"] is not None else np.ones(len(f["lines"]), np.float32)
            s = pickle.dumps((f["lines"], scores), protocol=pickle.HIGHEST_PROTOCOL)
        rows.append({"key": it.key, "path": os.path.abspath(it.path), "stored": s})
    return rows


def _dataset(
    ray,
    rows: list[dict],
    batch_size: int,
    actors: int,
    threads: int,
    gpus: float,
    constructor: dict,
    max_task_retries: int,
):
    """The Ray dataset of the run: ``rows`` in blocks of ``batch_size`` through the actor pool."""
    blocks = max(1, math.ceil(len(rows) / batch_size))
    try:
        ds = ray.data.from_items(rows, override_num_blocks=blocks)
    except TypeError:  # Ray < 2.10
        ds = ray.data.from_items(rows, parallelism=blocks)
    args = dict(
        batch_size=batch_size,
        batch_format="numpy",
        fn_constructor_kwargs=constructor,
        num_cpus=threads,
        compute=ray.data.ActorPoolStrategy(size=actors),
    )
    if gpus:
        args["num_gpus"] = gpus
    # Restart a dead actor as often as needed (a lost node), but rerun one batch only a few
    # times (an image that kills its worker every time must not stall the run).
    retries = {"max_restarts": -1, "max_task_retries": max_task_retries}
    try:
        return ds.map_batches(_Worker, **args, **retries)
    except TypeError:  # a Ray that no longer takes remote args here: its defaults
        return ds.map_batches(_Worker, **args)


def run_detection_ray(
    make_detector: Callable,
    items: Sequence[ImageItem],
    output: str | Path,
    options: DetectionOptions | None = None,
    *,
    detector=None,
    address: str | None = None,
    num_workers: int | None = None,
    threads_per_worker: int = 1,
    gpus_per_worker: float | None = None,
    max_task_retries: int = MAX_TASK_RETRIES,
    num_cpus: int | None = None,
    on_phase: Callable[[str | None], None] | None = None,
    **kwargs,
) -> RunSummary:
    """:func:`elsd_core.runs.pipeline.run_detection` on a Ray cluster: the same file,
    the same skipping, failures and hooks, with inference in Ray actors.

    Args:
        make_detector: a picklable callable that loads the detector (a :class:`DetectorSpec`);
            each actor calls it once.
        items, output, options, kwargs: as :func:`~elsd_core.runs.pipeline.run_detection`
            (a :class:`~elsd_core.runs.pipeline.DetectionOptions`, some of its fields
            replaced by ``kwargs``; ``batch_size``: images per actor call and per write;
            ``workers``: decoding threads per actor).
        detector: the driver's copy, for the run's settings (default: ``make_detector()``).
        address: the Ray cluster to use (``"auto"``, ``"ray://host:10001"``, ...); default:
            the Ray already initialized in this process, else a new local instance with
            ``num_cpus`` CPUs (default: all), shut down at the end.
        num_workers: actors (default: as many as the cluster's CPUs, or GPUs, hold).
        threads_per_worker: CPU threads (and Ray CPUs) per actor.
        gpus_per_worker: GPUs per actor (default: 1 when the cluster has GPUs, else 0).
        max_task_retries: reruns of a batch whose actor died before its images are failed.
        on_phase(text): what the run waits for before its first results, as it begins:
            ``"starting a local Ray instance"`` (or connecting to ``address``), then ``"N Ray
            actors loading the model"``; ``None`` when the first results come. Each phase
            is logged (INFO) with the seconds it took.
    Returns:
        a :class:`~elsd_core.runs.pipeline.RunSummary`; images of a batch lost after
        its reruns are in ``failed`` (a re-run computes them).
    Raises:
        ImportError: Ray is not installed (one-line hint).
        ResultsFileError: as ``run_detection`` (checked before Ray starts).
        RayEngineError: Ray cannot start, or its actors cannot load the model (one line).
        TypeError: a keyword argument that is not an option.
    """
    opts = DetectionOptions.of(options, kwargs)
    ray = import_ray()
    t_start = time.perf_counter()
    if detector is None:
        detector = make_detector()
    lines_from, overlay_dir = opts.lines_from, opts.overlay_dir
    # Ray first (a cluster that cannot be reached leaves no output file behind), unless the
    # run needs none: a finished file run again, or one that open_run will refuse.
    phases = _Phases(on_phase)
    started = False
    if _needs_ray(items, output, opts.overwrite, overlay_dir, run_settings(detector, opts.descriptors, lines_from)):
        started = _connect(ray, address, num_cpus, phases)
    try:
        with open_run(detector, items, output, opts, queue_overlays=False) as run:
            if opts.on_start:
                opts.on_start(len(run.stream))
            if run.stream:
                if not ray.is_initialized():
                    started = _connect(ray, address, num_cpus, phases)
                _run_on_ray(
                    ray,
                    make_detector,
                    run,
                    num_workers=num_workers,
                    threads=threads_per_worker,
                    gpus=gpus_per_worker,
                    batch_size=max(1, opts.batch_size),
                    decode_threads=max(0, opts.workers),
                    lines_from=lines_from,
                    overlay_dir=overlay_dir,
                    max_pixels=opts.max_pixels,
                    max_task_retries=max_task_retries,
                    phases=phases,
                )
    finally:
        phases.done()
        if started:
            ray.shutdown()
    summary = run.summary
    summary.seconds = time.perf_counter() - t_start
    summary.write_seconds = run.writer.results.write_seconds
    return summary


class _Phases:
    """The phases of a Ray run before its first results (``on_phase`` of
    :func:`run_detection_ray`), each logged with the seconds it took."""

    def __init__(self, hook: Callable[[str | None], None] | None):
        self.hook, self.text, self.t0 = hook, None, time.perf_counter()

    def begin(self, text: str) -> None:
        self._end()
        self.text, self.t0 = text, time.perf_counter()
        logger.info("%s ...", text)
        if self.hook:
            self.hook(text)

    def _end(self) -> None:
        if self.text is not None:
            logger.info("%s: %.1f s", self.text, time.perf_counter() - self.t0)
            self.text = None

    def done(self) -> None:
        """The first results came (or the run ended)."""
        if self.text is not None:
            self._end()
            if self.hook:
                self.hook(None)


def _connect(ray, address: str | None, num_cpus: int | None, phases: _Phases) -> bool:
    """:func:`connect`, reported as a phase."""
    if not ray.is_initialized():
        phases.begin(
            f"connecting to the Ray cluster at {address}"
            if address and address != "local"
            else "starting a local Ray instance"
        )
    return connect(address, num_cpus)


def start_ray_while(
    load: Callable,
    *,
    items: Sequence[ImageItem],
    output,
    overwrite: bool = False,
    overlay_dir=None,
    address: str | None = None,
    num_cpus: int | None = None,
    on_phase: Callable[[str | None], None] | None = None,
):
    """``load()`` (the driver's copy of the model, say) on a thread while Ray starts, or is
    reached, on this one, so that the two waits overlap; Ray is not started when the run
    surely needs none (every item already in ``output``, with its overlay).

    Returns ``(load's result, started)``; ``started``: Ray was started here, and the caller
    shuts it down (:func:`run_detection_ray` then uses it as it finds it). An exception of
    ``load`` is raised first (Ray shut down again), then Ray's (:class:`RayEngineError`).
    ``on_phase``: as :func:`run_detection_ray`'s.
    """
    from concurrent.futures import ThreadPoolExecutor

    ray = import_ray()
    phases = _Phases(on_phase)
    started, ray_error = False, None
    with ThreadPoolExecutor(1, thread_name_prefix="elsd-load") as pool:
        job = pool.submit(load)
        try:
            if not ray.is_initialized() and _needs_ray(items, output, overwrite, overlay_dir, None):
                started = _connect(ray, address, num_cpus, phases)
        except RayEngineError as e:
            ray_error = e
        finally:
            phases.done()
        try:
            result = job.result()
        except BaseException:
            if started:
                ray.shutdown()
            raise
    if ray_error is not None:
        raise ray_error
    return result, started


def _needs_ray(items: Sequence[ImageItem], output, overwrite: bool, overlay_dir, settings: dict | None) -> bool:
    """False if the run has nothing for Ray: every item already in ``output`` (with its
    overlay), or ``output`` holds results of other settings (the run is refused; not
    checked when ``settings`` is None)."""
    if not items:
        return False
    output = Path(output)
    if overwrite or not output.is_file():
        return True
    try:
        with open_results(output, "r") as f:
            keys = set(image_keys(f))
            old = read_file_attrs(f).get("settings")
            has_pairs = bool(list_pairs(f))
    except (ResultsFileError, OSError, RuntimeError, KeyError, ValueError):
        return True  # open_run says what is wrong (or recovers a damaged file)
    if has_pairs or (settings is not None and keys and old != settings):
        return False
    if any(it.key not in keys for it in items):
        return True
    return overlay_dir is not None and any(overlay_missing(overlay_dir, it.key) for it in items)


def _run_on_ray(
    ray,
    make_detector,
    run: Run,
    *,
    num_workers,
    threads,
    gpus,
    batch_size,
    decode_threads,
    lines_from,
    overlay_dir,
    max_pixels,
    max_task_retries,
    phases: _Phases | None = None,
) -> None:
    """Stream the run's images through the actors and the outcomes into its writer; report
    the images lost."""
    phases = phases or _Phases(None)
    seen: set[str] = set()
    rows = _rows(run)
    device = getattr(make_detector, "device", "cpu")
    if getattr(make_detector, "backend", "") == "onnxruntime":
        device = "cpu"  # onnxruntime runs on the CPU here: its actors take no GPU
    actors, gpus = _plan_workers(ray, num_workers, threads, gpus, device, math.ceil(len(rows) / batch_size))
    if gpus == 0 and isinstance(make_detector, DetectorSpec):
        make_detector = dataclasses.replace(make_detector, device="cpu")
    elif gpus and isinstance(make_detector, DetectorSpec) and not make_detector.device.startswith("cuda"):
        make_detector = dataclasses.replace(make_detector, device="cuda")
    constructor = {
        "make_detector": make_detector,
        "settings": run.settings,
        "descriptors": run.descriptors,
        "lines_from": os.path.abspath(lines_from) if lines_from is not None else None,
        "overlay_dir": os.path.abspath(overlay_dir) if overlay_dir is not None else None,
        "max_pixels": max_pixels,
        "decode_threads": decode_threads,
        "threads": threads,
    }
    phases.begin(f"{actors} Ray actor{'s' if actors != 1 else ''} loading the model")
    with _quiet_ray_data():
        ds = _dataset(ray, rows, batch_size, actors, threads, gpus, constructor, max_task_retries)
        try:
            for block in ds.iter_batches(batch_size=None, batch_format="numpy"):
                phases.done()
                fatal = [str(f) for f in block["fatal"] if f]
                if fatal:
                    raise RayEngineError(fatal[0])
                outcomes = [pickle.loads(o) for o in block["outcome"]]
                seen.update(o.key for o in outcomes)
                run.writer.write(outcomes)
        except ray.exceptions.RayError as e:
            raise RayEngineError(f"the Ray run failed: {_one_line(e)}") from None
    _report_lost(run, seen, max_task_retries)


def _one_line(e: BaseException) -> str:
    """The last line of a Ray error that is not part of a traceback: the original error's
    ``Type: message`` for a task or actor that raised."""
    text = str(e).splitlines()
    lines = [t.strip() for t in text if t.strip() and not t.startswith((" ", "\t", "Traceback", "During handling"))]
    return lines[-1] if lines else type(e).__name__


def _report_lost(run: Run, seen: set[str], retries: int) -> None:
    """Images whose batch never came back (its worker died on every try): failed."""
    reason = (
        f"lost: its worker died on its batch {retries + 1} time{'s' if retries else ''} "
        "(Ray's logs: /tmp/ray/session_latest/logs); run again to retry it"
    )
    for it in run.stream:
        if it.key in seen:
            continue
        if it.key in run.redraw:
            run.writer.fail_overlay(it.key, reason)
        else:
            run.writer.fail(it.key, reason)
        run.writer.image_done(it.key, -1)
