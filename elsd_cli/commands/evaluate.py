"""`elsd eval`: score a detector on a line-segment benchmark (logic in elsd_core.evaluation.detection)."""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path

import typer

from elsd_cli.commands._common import FLAG, prepare_eval_output
from elsd_cli.commands._common import data_root as find_data_root
from elsd_cli.commands._common import usage_error as fail


class TaskName(str, Enum):
    detection = "detection"
    matching = "matching"


class DatasetName(str, Enum):
    wireframe = "wireframe"
    york = "york"
    synthetic = "synthetic"
    scannet = "scannet"  # --task matching (elsd_cli/commands/eval_matching.py)
    homography = "homography"  # --task matching


class MethodName(str, Enum):
    elsd = "elsd"
    lsd = "lsd"
    fld = "fld"
    mlsd = "mlsd"  # M-LSD with public weights (--weights)
    lbd = "lbd"  # --task matching
    lbd_lsd = "lbd-lsd"  # --task matching


_WHERE = {
    "wireframe": "valid.json (L-CNN raw form) or test.json (HAWP form) beside an images/ folder",
    "york": "NAME/NAME.jpg + NAME/NAMELinesAndVP.mat folders, or test.json + images/ (HAWP form)",
    "synthetic": "valid.json + images/ as written by `elsd synth wireframe OUT`",
}


def _fmt(v) -> str:
    return "-" if v is None or v != v else f"{v:.1f}"


def _print_table(result, console) -> None:
    from rich.table import Table

    t = Table(title=f"{result.method} on {result.dataset}")
    cols = ("sAP5", "sAP10", "sAP15", "msAP", "sF10", "APH", "FH")
    for c in (*cols, "FPS", "images"):
        t.add_column(c, justify="right")
    t.add_row(*(_fmt(result.metrics[c]) for c in cols), _fmt(result.fps), str(result.n_images))
    console.print(t)
    size = f", input {result.input_size}" if result.input_size else ""
    fps_note = (
        f"FPS over {result.n_timed} images, batch 1, decoded images, method call only"
        if result.fps is not None
        else "FPS: none (every image came from the cache)"
    )
    import torch

    console.print(
        f"device {result.device}, torch threads {torch.get_num_threads()}, "
        f"{result.method} threads {result.threads}{size}, descriptors "
        f"{'on' if result.descriptors else 'off'}; {fps_note}",
        highlight=False,
    )
    console.print(
        f"mid-point AP {result.metrics['mAPmid']:.1f}"
        + (f"; {result.n_skipped} unreadable images skipped (not scored)" if result.n_skipped else ""),
        highlight=False,
    )


def _prepare_output(output_dir: Path, dataset: str, root: Path, tag: str, limit, sap_only: bool) -> Path:
    """``config.json`` of a detection evaluation in ``output_dir``; its predictions file."""
    return prepare_eval_output(
        output_dir,
        {
            "task": "detection",
            "dataset": dataset,
            "data_root": root,
            "method": tag,
            "limit": limit,
            "sap_only": sap_only,
        },
    )


def _check_outputs(json_out, plot_dir, cache, output_dir) -> None:
    """A usage error (exit 2) before any work unless every output path can be written."""
    from elsd_cli.commands._common import check_output_file, check_output_folder

    if json_out is not None:
        check_output_file(json_out, "--json")
    if cache is not None:
        check_output_file(cache, "--cache")
    if plot_dir is not None:
        check_output_folder(plot_dir, "plots (--plot-dir)")
    if output_dir is not None:
        check_output_folder(output_dir, "results (--output-dir)")


def _check_task_options(
    task: TaskName,
    dataset: DatasetName,
    method: MethodName,
    weights: Path | None,
    cache: Path | None,
    pairs: Path | None,
) -> None:
    """Refuse (exit 2) options that do not apply to the task or method."""
    if weights is not None and method is not MethodName.mlsd:
        raise fail("--weights is for --method mlsd")
    if task is TaskName.matching:
        if cache is not None:
            raise fail("--cache is for --task detection")
    elif dataset.value in ("scannet", "homography") or method.value in ("lbd", "lbd-lsd") or pairs:
        raise fail("--dataset scannet/homography, --method lbd/lbd-lsd and --pairs need --task matching")


def evaluate(
    task: TaskName = typer.Option(
        TaskName.detection,
        "--task",
        help="detection, or matching (line matching P/R/F; see docs/matching.md).",
    ),
    dataset: DatasetName = typer.Option(..., "--dataset", help="Benchmark to score on."),
    data_root: Path = typer.Option(None, "--data-root", help="Dataset folder (default: data/<dataset>)."),
    method: MethodName = typer.Option(MethodName.elsd, "--method", help="Detector to evaluate."),
    model: str = typer.Option(None, "--model", help="ELSD model name or checkpoint path."),
    weights: Path = typer.Option(
        None,
        "--weights",
        help="--method mlsd: M-LSD weights, a .pth (PyTorch) or .tflite file (TFLite needs "
        'pip install "elsd\\[mlsd]"); decoded at score 0.05, minimum length 5 (256-map pixels).',
    ),
    input_size: int = typer.Option(None, "--input-size", help="ELSD network input side."),
    device: str = typer.Option("cpu", "--device", help="ELSD device: cpu, cuda, cuda:N, auto."),
    refine: bool | None = typer.Option(
        None,
        "--refine/--no-refine",
        show_default=False,
        metavar=FLAG,
        help="ELSD: gradient refinement of the lines on or off (default: as the model says).",
    ),
    flip: bool | None = typer.Option(
        None,
        "--flip/--no-flip",
        show_default=False,
        metavar=FLAG,
        help="ELSD detection: test-time flip on or off (default: as the model says; on for sap).",
    ),
    limit: int = typer.Option(None, "--limit", min=1, help="Only the first N images."),
    json_out: Path = typer.Option(None, "--json", help="Write the scores to this JSON file."),
    plot_dir: Path = typer.Option(None, "--plot-dir", help="Write PR-curve PNGs here."),
    cache: Path = typer.Option(None, "--cache", help="HDF5 predictions cache (re-scoring skips the detector)."),
    sap_only: bool = typer.Option(
        False,
        "--sap-only",
        metavar=FLAG,
        help="Skip AP^H / F^H (the slow pixel matching): sAP, sF and FPS in seconds.",
    ),
    output_dir: Path = typer.Option(
        None,
        "--output-dir",
        help="Write config.json, predictions.h5, summary.json and the PR curves here; a re-run of the same config "
        "re-scores the stored predictions (docs/evaluation.md).",
    ),
    pairs: Path = typer.Option(
        None,
        "--pairs",
        help="Matching on scannet: SuperGlue/LoFTR pair list to read (written there if missing).",
    ),
) -> None:
    """Score a detector with sAP^5/10/15, sF^10, AP^H/F^H and FPS (L-CNN / HAWP protocol).

    With --task matching: line matching precision/recall/F/AP on --dataset scannet or
    homography with --method elsd, lbd or lbd-lsd (docs/matching.md).
    """
    _check_task_options(task, dataset, method, weights, cache, pairs)
    _check_outputs(json_out, plot_dir, cache, output_dir)
    if task is TaskName.matching:
        if flip is not None:
            raise fail("--flip/--no-flip applies to the detection task")
        from elsd_cli.commands.eval_matching import run_matching

        return run_matching(
            dataset.value,
            data_root,
            method.value,
            model,
            input_size,
            device,
            pairs,
            limit,
            json_out,
            plot_dir,
            refine,
            output_dir,
        )
    from rich.console import Console

    from elsd_cli.commands._common import parameter_message
    from elsd_core.data.wireframe import DatasetError
    from elsd_core.evaluation.detection import EvalError, make_method
    from elsd_core.evaluation.detection import evaluate as run_eval
    from elsd_core.inference.params import ParameterError

    root, samples = _detection_samples(dataset.value, data_root, limit)
    if output_dir is not None and cache is not None:
        raise fail("--output-dir keeps its predictions in OUTPUT_DIR/predictions.h5; leave out --cache")
    try:
        m = make_method(
            method.value,
            model,
            input_size,
            device,
            refine=refine,
            weights=None if weights is None else str(weights),
            flip=flip,
        )
        if output_dir is not None:
            cache = _prepare_output(output_dir, dataset.value, root, m.tag, limit, sap_only)
        result = run_eval(samples, m, dataset.value, cache, heatmap=not sap_only)
    except ParameterError as e:
        raise fail(parameter_message(e)) from None
    except (EvalError, DatasetError) as e:
        raise fail(str(e)) from None
    _print_table(result, Console())
    _write_detection_outputs(result, json_out, plot_dir, output_dir)
    if result.n_skipped:
        raise typer.Exit(1)  # as elsd detect: the others are scored, each skipped one reported


def _detection_samples(dataset: str, data_root, limit):
    """``(root, samples)`` of a detection benchmark (the first ``limit``), or a usage error."""
    from elsd_core.data.registry import DEFAULT_ROOTS, load_dataset
    from elsd_core.data.wireframe import DatasetError

    root = find_data_root(
        dataset, data_root, DEFAULT_ROOTS[dataset], f"a folder with {_WHERE[dataset]}", annotation_file_ok=True
    )
    try:
        samples = load_dataset(dataset, root)
    except DatasetError as e:
        raise fail(str(e)) from None
    if limit is not None:
        samples = samples[:limit]
    if not samples:
        raise fail(f"no images in {root}")
    return root, samples


def _write_detection_outputs(result, json_out, plot_dir, output_dir) -> None:
    """The scores as JSON, the PR curves and the run folder's summary, each where asked."""
    from elsd_core.evaluation.detection import plot_curves

    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(result.summary(), indent=2) + "\n")
    for folder in (plot_dir, output_dir):
        if folder is not None:
            for p in plot_curves(result, folder):
                typer.echo(f"wrote {p}")
    if output_dir is not None:
        from elsd_core.evaluation.pipeline import save_summary

        typer.echo(f"wrote {save_summary(output_dir, result.summary())}")
