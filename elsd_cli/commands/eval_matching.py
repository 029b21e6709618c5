"""`elsd eval --task matching`: line matching precision / recall / F / AP on ScanNet-format
RGB-D pairs or on homography pairs of any images (logic in elsd_core.evaluation.matching;
protocol in docs/matching.md). Called from elsd_cli/commands/evaluate.py."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from elsd_cli.commands._common import data_root, prepare_eval_output, say
from elsd_cli.commands._common import usage_error as fail

DATASETS = ("scannet", "homography")
DEFAULT_ROOTS = {"scannet": "data/scannet", "homography": "data/homography"}


def _root(dataset: str, given: Path | None) -> Path:
    what = (
        "ScanNet scenes (scene*/color, depth, pose, intrinsic) or one scene"
        if dataset == "scannet"
        else "a folder of images (searched recursively)"
    )
    return data_root(dataset, given, DEFAULT_ROOTS[dataset], what)


def _scannet_pairs(root: Path, pairs: Path | None, limit: int | None):
    from elsd_core.data.scannet_pairs import find_scenes, read_pairs, select_pairs, write_pairs

    if pairs is not None and pairs.is_file():
        try:
            specs = read_pairs(pairs)
        except (ValueError, OSError, UnicodeDecodeError) as e:
            raise fail(f"bad pair list: {e}") from None
        if limit is not None:
            specs = specs[:limit]
    else:
        if not find_scenes(root):
            raise fail(f"no ScanNet scene under {root} (a scene has color/ and intrinsic/ folders)")
        specs = select_pairs(root, max_pairs=limit or 1000)
        if pairs is not None and specs:
            write_pairs(pairs, specs)
    if not specs:
        raise fail(
            f"no pairs found in {pairs if pairs is not None and pairs.is_file() else root}"
            " (selection: rotation 10-60 deg, camera distance 0.05-3 m, overlap 0.3-0.8)"
        )
    return specs


def _print(result, console) -> None:
    from rich.table import Table

    s = result.summary()
    t = Table(title=f"{result.method} matching on {result.dataset}")
    for c in ("precision", "recall", "F", "AP", "pairs", "matches", "correct", "GT"):
        t.add_column(c, justify="right")
    t.add_row(
        f"{s['precision']:.1f}",
        f"{s['recall']:.1f}",
        f"{s['f_score']:.1f}",
        f"{s['ap']:.1f}",
        str(s["n_pairs"]),
        str(s["n_pred"]),
        str(s["n_correct"]),
        str(s["n_gt"]),
    )
    console.print(t)
    console.print(result.description, highlight=False)


def _prepare_output(output_dir: Path, dataset: str, root: Path, description: str, limit, pairs) -> Path:
    """``config.json`` of a matching evaluation in ``output_dir``; its predictions file."""
    return prepare_eval_output(
        output_dir,
        {
            "task": "matching",
            "dataset": dataset,
            "data_root": root,
            "method": description,
            "limit": limit,
            "pairs": None if pairs is None else str(pairs),
        },
    )


def _samples(dataset: str, root: Path, pairs: Path | None, limit: int | None, on_skip):
    """``(number of pairs, iterator of PairSample)`` of the dataset."""
    from elsd_core.evaluation.matching import homography_samples, scannet_samples

    if dataset == "scannet":
        specs = _scannet_pairs(root, pairs, limit)
        return len(specs), scannet_samples(root, specs, on_skip=on_skip)
    if pairs is not None:
        raise fail("--pairs is for --dataset scannet (homography pairs come from a seed)")
    return homography_samples(root, limit, on_skip=on_skip)


def run_matching(
    dataset: str,
    data_root: Path | None,
    method: str,
    model: str | None,
    input_size: int | None,
    device: str,
    pairs: Path | None,
    limit: int | None,
    json_out: Path | None,
    plot_dir: Path | None,
    refine: bool | None = None,
    output_dir: Path | None = None,
) -> None:
    """Evaluate line matching; see docs/matching.md. Exit 2 with one line on bad usage."""
    from rich.console import Console

    from elsd_cli.commands._common import make_progress, parameter_message
    from elsd_core.evaluation.matching import (
        METHODS,
        MatchingEvalError,
        evaluate_matching,
        make_matching_method,
    )
    from elsd_core.inference.params import ParameterError

    _check_options(dataset, method, METHODS, input_size)
    root = _root(dataset, data_root)
    skipped: list[str] = []
    progress = make_progress("pair")
    state = {"task": None}

    def on_skip(name: str, reason: str) -> None:
        # as elsd detect: report the file, leave its pair out, count it, exit 1 at the end
        say(f"skipped {name!r}: {reason}")
        skipped.append(name)
        if state["task"] is not None:
            progress.advance(state["task"])

    try:
        n, samples = _samples(dataset, root, pairs, limit, on_skip)
        m = make_matching_method(method, model, input_size, device, refine)
        cache = None
        if output_dir is not None:
            cache = _prepare_output(output_dir, dataset, root, m.description, limit, pairs)
        with progress:
            state["task"] = progress.add_task(f"{method} {dataset}", total=n)
            result = evaluate_matching(
                samples, m, method, dataset, plot_dir, on_pair=lambda: progress.advance(state["task"]), cache=cache
            )
    except MatchingEvalError as e:
        raise fail(str(e)) from None
    except ParameterError as e:
        raise fail(parameter_message(e)) from None
    if not result.per_pair:
        raise fail(f"no pair could be read ({len(skipped)} unreadable images skipped)")
    _print(result, Console())
    if skipped:
        say(f"{len(skipped)} unreadable image(s) skipped: their pairs are not scored")
    _write_outputs(result, output_dir, json_out)
    if skipped:
        raise typer.Exit(1)


def _check_options(dataset: str, method: str, methods, input_size: int | None) -> None:
    """A usage error (exit 2) for a dataset, method or input size matching cannot take."""
    if dataset not in DATASETS:
        raise fail(f"--task matching needs --dataset {' or '.join(DATASETS)} (got {dataset!r})")
    if method not in methods:
        raise fail(f"--task matching needs --method {', '.join(methods)} (got {method!r})")
    if input_size is not None and (input_size < 32 or input_size % 32):
        raise fail(f"--input-size must be a positive multiple of 32, got {input_size}")


def _write_outputs(result, output_dir: Path | None, json_out: Path | None) -> None:
    """The run folder's summary and the scores as JSON, each where asked."""
    if output_dir is not None:
        from elsd_core.evaluation.pipeline import save_summary

        print(f"wrote {save_summary(output_dir, result.summary())}")
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(result.summary(), indent=2) + "\n")
