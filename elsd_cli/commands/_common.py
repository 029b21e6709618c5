"""Shared pieces of the inference commands (detect, describe, match): model loading,
progress display, per-image messages, exit codes.

Exit codes: 0 every image (pair) is in the output, 1 some failed (each reported on one
line; the others are written), 2 bad usage (no images, unwritable output, bad option,
unknown model), 130 interrupted (what was finished is saved; run again to continue).
"""

from __future__ import annotations

import contextlib
import re
import signal
import sys
from pathlib import Path
from typing import Annotated

import typer

from elsd_cli import errors
from elsd_cli.errors import fail

EXIT_SOME_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 1, 2, 130

# The metavar of on/off flags: none (typer would show "<bool>" for a flag that takes no value).
FLAG = ""


class _FlagHelpMixin:
    """--help is a flag too: no "<bool>" after it in the help."""

    def get_help_option(self, ctx):
        option = super().get_help_option(ctx)
        if option is not None and option.metavar is None:
            option.metavar = FLAG
        return option


class Command(_FlagHelpMixin, typer.core.TyperCommand):
    """The command class of every ``elsd`` command (``cls=`` of ``app.command``)."""


class Group(_FlagHelpMixin, typer.core.TyperGroup):
    """The group class of ``elsd`` and its sub-apps (``cls=`` of ``typer.Typer``)."""


# Options shared by several commands (typer.Option objects can be reused).
ModelOpt = Annotated[
    str,
    typer.Option(
        "--model",
        "-m",
        help=(
            "Bundled model name, checkpoint path, or random:<preset> (untrained, for "
            "tests). Bundled: default (M-LSD's detector with ELSD's descriptor, input 512, "
            "lines refined against the image gradient and checked by LSD's a-contrario "
            "test; with --no-refine its lines as the network gives them, which score "
            "higher against hand labels but repeat less across views); sap (default's "
            "network for detection benchmarks: unrefined, up to 1000 lines, and run on "
            "the photo and its mirror image, fused: the highest sAP, about 1.8x "
            "default's time, the least repeatable lines); tiny (a 0.11 M "
            "parameter network, input 512, refined and checked alike; also called "
            "accurate); fast (tiny's network at input 448, without the test) and "
            "thorough (tiny with 6 refinement passes at lower thresholds). Accuracy and "
            "speed of each: docs/model-card.md."
        ),
    ),
]
DeviceOpt = Annotated[str, typer.Option(help="auto (cuda if available), cpu, cuda or cuda:N.")]
InputSizeOpt = Annotated[
    int | None,
    typer.Option(help="Network input side in pixels (multiple of 32); default: the model's."),
]
ThresholdOpt = Annotated[
    float | None,
    typer.Option(
        min=0.0,
        max=1.0,
        help=(
            "Keep lines whose network score is at least this. With the refinement, the bundled "
            "models then re-score each line by how much of it the image gradient supports and "
            "drop those under their min_score (0.10 for default and tiny, 0.12 for fast, "
            "0.08 for thorough)."
        ),
    ),
]
RefineOpt = Annotated[
    bool | None,
    typer.Option(
        "--refine/--no-refine",
        metavar=FLAG,
        help="Snap each line onto the image edge that supports it (position, angle, "
        "endpoints), drop duplicates and, for the bundled model, re-score each line by its "
        "gradient support; about 21 ms per 640x480 photo on 2 CPU cores with the default "
        "model (about 15 with fast), more with more lines; default: as the model says "
        "(on for every bundled model).",
        show_default=False,
    ),
]
FlipOpt = Annotated[
    bool | None,
    typer.Option(
        "--flip/--no-flip",
        metavar=FLAG,
        help="Also run the network on the image mirrored left-right and fuse both passes' "
        "lines (test-time flip): twice the network's time; the bundled sap model has it on; "
        "default: as the model says (off for the others).",
        show_default=False,
    ),
]
MaxLinesOpt = Annotated[int | None, typer.Option(min=1, help="Keep at most this many lines per image.")]
WorkersOpt = Annotated[int, typer.Option(min=0, help="Image-decoding threads (0: decode in the main thread).")]
BatchOpt = Annotated[int, typer.Option(min=1, help="Images per network forward pass.")]
RecursiveOpt = Annotated[bool, typer.Option("--recursive", "-r", help="Descend into sub-folders.", metavar=FLAG)]
NewFileOpt = Annotated[
    bool,
    typer.Option(
        metavar=FLAG,
        help="Replace the output file: start a new one (everything in the old one is "
        "dropped; the summary says how many groups of images not in this run) and process "
        "every image (default: add to the file, skipping images already in it).",
    ),
]

EngineOpt = Annotated[
    str,
    typer.Option(
        help="local: this process; ray: detector actors on a Ray cluster (--address; a local "
        "Ray instance without it; needs pip install 'elsd\\[ray]'). Same output file either way.",
    ),
]
AddressOpt = Annotated[
    str | None,
    typer.Option(
        help="--engine ray: the cluster to use: auto (the one `ray start --head` began on this "
        "machine), ray://HOST:10001 or HOST:6379; default: start a local Ray instance.",
        show_default=False,
    ),
]
NumWorkersOpt = Annotated[
    int | None,
    typer.Option(
        min=1,
        help="--engine ray: detector actors, each holding one model (default: as many as "
        "the cluster's CPUs hold at --threads-per-worker, or one per GPU).",
        show_default=False,
    ),
]
ThreadsPerWorkerOpt = Annotated[
    int | None,
    typer.Option(min=1, help="--engine ray: CPU threads (and Ray CPUs) per actor (default 1).", show_default=False),
]
GpusPerWorkerOpt = Annotated[
    float | None,
    typer.Option(
        min=0.0,
        help="--engine ray: GPUs per actor (default: 1 when the cluster has GPUs and --device is not cpu, else 0).",
        show_default=False,
    ),
]
ShardOpt = Annotated[
    str | None,
    typer.Option(
        metavar="K/N",
        help="Process only shard K of N (1 <= K <= N): the K-th of N contiguous blocks of the "
        "image list sorted by key (e.g. a SLURM array task each; combine the parts with elsd merge).",
        show_default=False,
    ),
]


def escape(text: str) -> str:
    """``rich.markup.escape`` (rich imported on first use)."""
    from rich.markup import escape as _escape

    return _escape(text)


def say(message: str) -> None:
    """A one-line note on stderr (file names are printed literally)."""
    errors.err_console.print(escape(message), highlight=False, soft_wrap=True)


# The core's messages name the parameters of its functions (``overwrite=True``), never a
# flag: the flags that set them, as the command line says them.
_FLAG_SPELLINGS = (
    (re.compile(r"\boverwrite=True\b"), "--overwrite"),
    (re.compile(r"\bdynamic=True\b"), "--dynamic"),
    (re.compile(r"\binput_size=(\d+)"), r"--input-size \1"),
    (re.compile(r"\bthe lines_from file\b"), "the --lines file"),
    (re.compile(r"\banother output_dir\b"), "another --output-dir"),
    (re.compile(r"\banother cache file\b"), "another --cache file"),
    (re.compile(r"^the Ray engine needs Ray\b"), "--engine ray needs Ray"),
)


def flag_message(message: str) -> str:
    """A core message as the command line says it: the parameters it names
    (``overwrite=True``, ``the lines_from file``) spelled as their flags (``--overwrite``,
    ``the --lines file``)."""
    for pattern, flag in _FLAG_SPELLINGS:
        message = pattern.sub(flag, message)
    return message


def usage_error(message: str) -> typer.Exit:
    """One-line error, exit code 2 (parameters the core names are said as their flags:
    :func:`flag_message`)."""
    return fail(escape(flag_message(message)), EXIT_USAGE)


def core_error(e: Exception) -> typer.Exit:
    """A core error as a one-line usage error (exit 2): a ``ParameterError`` as its flag
    says it (:func:`parameter_message`), any other as :func:`usage_error` says it."""
    from elsd_core.inference.params import ParameterError

    return usage_error(parameter_message(e) if isinstance(e, ParameterError) else str(e))


def list_input_images(inputs: list[str], recursive: bool):
    """The images of the files, folders and globs ``inputs``
    (:func:`elsd_core.data.images.list_images`), or a usage error (exit 2) when there is
    none (suggesting ``--recursive`` when sub-folders hold some) or an input is bad."""
    from elsd_core.data.images import InputError, has_subfolders, list_images

    try:
        items = list_images(inputs, recursive=recursive)
    except InputError as e:
        raise usage_error(str(e)) from None
    if not items:
        hint = " (use --recursive for sub-folders)" if not recursive and has_subfolders(inputs) else ""
        raise usage_error(f"no images found in {', '.join(map(repr, inputs))}{hint}")
    return items


@contextlib.contextmanager
def saved_on_interrupt(what: str, output, overwrite: bool = False):
    """Inside: SIGTERM is a KeyboardInterrupt (:func:`sigterm_as_interrupt`), and a
    KeyboardInterrupt ends the command with exit code 130, saying that ``what``
    ("finished images", "labelled images") are saved in ``output`` and how to continue."""
    try:
        with sigterm_as_interrupt():
            yield
    except KeyboardInterrupt:
        say(
            f"interrupted: {what} are saved in {str(output)!r}; "
            f"run the same command{' without --overwrite' if overwrite else ''} again to continue"
        )
        raise typer.Exit(EXIT_INTERRUPTED) from None


def data_root(
    dataset: str, given: Path | None, default: str | Path, expected: str, annotation_file_ok: bool = False
) -> Path:
    """The dataset folder of ``elsd eval``: ``given`` (``--data-root``), else ``default``;
    a usage error (exit 2) saying what is ``expected`` there when it does not exist, or is
    a file (unless ``annotation_file_ok`` and it is a ``.json``: the annotations)."""
    root = Path(given) if given is not None else Path(default)
    if not root.exists():
        where, fix = ("", "") if given is not None else (" (the default)", "; put it there or pass --data-root PATH")
        raise usage_error(f"no {dataset} data at {root}{where}; expected {expected}{fix}")
    if root.is_file() and not (annotation_file_ok and root.suffix.lower() == ".json"):
        also = " (or the annotation .json itself)" if annotation_file_ok else ""
        raise usage_error(f"--data-root {root} is a file, not a folder: expected {expected}{also}")
    return root


def prepare_eval_output(output_dir: Path, config: dict) -> Path:
    """Write (or check) ``config.json`` of an evaluation in ``output_dir``
    (:func:`elsd_core.evaluation.pipeline.prepare_run`; ``config``'s ``data_root`` is
    resolved, and the version added); its predictions file, or a usage error (exit 2)."""
    from elsd_core import __version__
    from elsd_core.evaluation.pipeline import EvalDirError, prepare_run

    config = {k: str(Path(v).resolve()) if k == "data_root" else v for k, v in config.items()}
    config["elsd_version"] = __version__
    try:
        return prepare_run(output_dir, config)
    except EvalDirError as e:
        raise usage_error(str(e)) from None


def check_output_folder(path, what: str) -> None:
    """A usage error (exit 2) if files cannot be written under the folder ``path`` (``what``
    names them in the message: "overlays", "the dataset"); creates nothing.

    Every command checks its output paths with this or :func:`check_output_file` before
    any work starts."""
    from elsd_core.io.paths import folder_reason

    reason = folder_reason(path)
    if reason is not None:
        raise usage_error(f"cannot write {what} to {str(path)!r}: {reason}")


def check_output_file(path, what: str, suffixes: tuple[str, ...] | None = None) -> None:
    """A usage error (exit 2) if the file ``path`` cannot be written (``what`` names it in
    the message, e.g. "--overlay"), or, with ``suffixes``, if its suffix is not one of
    them (lower case, with the dot); creates nothing."""
    from elsd_core.io.paths import file_reason

    if suffixes is not None and Path(path).suffix.lower() not in suffixes:
        raise usage_error(
            f"{what} {str(path)!r}: the file name must end in "
            f"{', '.join(suffixes[:-1])}{' or ' if len(suffixes) > 1 else ''}{suffixes[-1]}"
        )
    reason = file_reason(path)
    if reason is not None:
        raise usage_error(f"cannot write {what} {str(path)!r}: {reason}")


def check_overlay_dir(path) -> None:
    """A usage error (exit 2) if overlays cannot be written under ``path``; creates nothing."""
    check_output_folder(path, "overlays")


def check_output(path) -> None:
    """A usage error (exit 2) if ``path`` cannot be written as a results file; creates nothing."""
    from elsd_core.io.h5 import ResultsFileError
    from elsd_core.io.h5 import check_output as _check

    try:
        _check(path)
    except ResultsFileError as e:
        raise usage_error(str(e)) from None


BackendOpt = Annotated[
    str,
    typer.Option(
        help="torch, or onnxruntime (--model is then an .onnx file from elsd export; needs "
        "pip install 'elsd\\[onnx]'); auto: onnxruntime for an .onnx model, else torch.",
    ),
]


def resolve_backend(model: str, backend: str) -> str:
    """``auto`` -> onnxruntime for an ``.onnx`` model, else torch; others unchanged."""
    if backend == "auto":
        return "onnxruntime" if str(model).lower().endswith(".onnx") else "torch"
    return backend


def parse_shard(text: str | None) -> tuple[int, int] | None:
    """``"K/N"`` -> (K, N), or a usage error (exit 2) unless 1 <= K <= N."""
    if text is None:
        return None
    k, sep, n = text.partition("/")
    try:
        k_i, n_i = int(k), int(n)
    except ValueError:
        k_i = n_i = 0
    if not sep or not 1 <= k_i <= n_i:
        raise usage_error(f"--shard takes K/N with 1 <= K <= N (e.g. 2/8), got {text!r}")
    return k_i, n_i


def parameter_message(e) -> str:
    """A core ``ParameterError`` (``input_size: reason``) as the flag says it
    (``--input-size: reason``)."""
    return f"--{e.param.replace('_', '-')}: {e.reason}"


def load_detector(
    model: str,
    device: str,
    input_size=None,
    threshold=None,
    max_lines=None,
    backend: str = "auto",
    refine: bool | None = None,
    note: bool = True,
    flip: bool | None = None,
):
    """A Detector (or an OnnxDetector for ``backend="onnxruntime"``), or a usage error
    (exit 2) with a one-line reason. ``note``: say so when the refinement is not compiled
    for this machine yet (:func:`note_first_compilation`)."""
    if input_size is not None and (input_size < 32 or input_size % 32):
        raise usage_error(f"--input-size: must be a positive multiple of 32, got {input_size}")
    backend = resolve_backend(model, backend)
    if backend == "onnxruntime":
        detector = _load_onnx(model, device, input_size, threshold, max_lines, refine, flip)
    else:
        detector = _load_torch(model, device, input_size, threshold, max_lines, backend, refine, flip)
    if note and detector.config.decode.refine.enabled:
        note_first_compilation(network_loops=backend != "onnxruntime")
    return detector


def _load_torch(model, device, input_size, threshold, max_lines, backend, refine, flip=None):
    if backend != "torch":
        raise usage_error(f"unknown backend {backend!r}; choose torch, onnxruntime or auto")
    if str(model).lower().endswith(".onnx"):
        raise usage_error(f"{model!r} is an ONNX file: add --backend onnxruntime")
    try:
        from elsd_core.inference.detector import Detector
        from elsd_core.inference.params import ParameterError
    except ImportError as e:  # pragma: no cover - broken install
        raise usage_error(f"the model code cannot be imported: {e}") from None
    try:
        return Detector(
            model=model,
            device=device,
            input_size=input_size,
            threshold=threshold,
            max_lines=max_lines,
            refine=refine,
            flip=flip,
        )
    except ParameterError as e:
        raise usage_error(parameter_message(e)) from None
    except (ValueError, FileNotFoundError, KeyError, OSError, RuntimeError) as e:
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise usage_error(f"cannot load model {model!r}: {reason}") from None


def note_first_compilation(network_loops: bool = True) -> None:
    """Say so when the refinement's loops are not compiled on this machine yet: the first
    image then waits about 30 s for Numba (once; later runs load the cache).
    ``network_loops``: also the loop only the PyTorch backend calls, the regression at the
    midpoints (``refine_kernels.compiled_on_disk``); False for the onnxruntime backend
    (which neither calls it nor imports torch)."""
    from elsd_core.inference.refine_kernels import compiled_on_disk

    if (compiled_on_disk() if network_loops else compiled_on_disk(network_loops=False)) is False:
        say("compiling the line refinement for this machine (about 30 s, once; later runs load it from the cache)")


def _load_onnx(model, device, input_size, threshold, max_lines, refine=None, flip=None):
    if device not in ("auto", "cpu"):
        raise usage_error("the onnxruntime backend runs on the CPU: use --device cpu")
    if not str(model).lower().endswith(".onnx"):
        raise usage_error(f"--backend onnxruntime needs an .onnx file from `elsd export` as --model (got {model!r})")
    try:
        from elsd_core.deploy.backends.onnx import OnnxDetector

        return OnnxDetector(
            model, input_size=input_size, threshold=threshold, max_lines=max_lines, refine=refine, flip=flip
        )
    except ImportError as e:
        raise usage_error(str(e).splitlines()[0]) from None
    except (ValueError, FileNotFoundError, KeyError, OSError) as e:
        raise usage_error(f"cannot load model {model!r}: {str(e).strip().splitlines()[0]}") from None


@contextlib.contextmanager
def sigterm_as_interrupt():
    """Turn SIGTERM into KeyboardInterrupt while inside (so `kill` saves like Ctrl-C)."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def make_progress(unit: str = "img"):
    """A rich Progress on stderr with a rate column; disabled when stderr is not a TTY."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        ProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.text import Text

    class RateColumn(ProgressColumn):
        def render(self, task):
            speed = task.finished_speed or task.speed
            return Text(f"{speed:.1f} {unit}/s" if speed else f"- {unit}/s", style="cyan")

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        RateColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        console=errors.err_console,
        disable=not errors.err_console.is_terminal,
        transient=False,
    )


def dropped_report(n: int) -> str:
    """The summary line of the groups that --overwrite dropped from the old file."""
    return f"--overwrite dropped {n} group{'s' if n != 1 else ''} of the old file (not among this run's inputs)"


def out_console():
    from rich.console import Console

    return Console(file=sys.stdout, highlight=False, soft_wrap=True)
