"""`elsd export`: the network's dense maps as an ONNX file, checked against PyTorch."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from elsd_cli.commands._common import (
    FLAG,
    InputSizeOpt,
    ModelOpt,
    check_output_file,
    out_console,
    usage_error,
)

EXIT_CHECK_FAILED = 1


class ExportFormat(str, Enum):
    onnx = "onnx"


def export(
    output: Annotated[Path, typer.Option("--output", "-o", help="The file to write (.onnx).")] = Path("model.onnx"),
    format: Annotated[ExportFormat, typer.Option("--format", "-f", help="Export format.")] = ExportFormat.onnx,
    model: ModelOpt = "default",
    input_size: InputSizeOpt = None,
    dynamic: Annotated[
        bool,
        typer.Option(
            "--dynamic/--fixed",
            metavar=FLAG,
            help="Dynamic input height and width (any multiple of 32) instead of the input size only; always "
            "dynamic for models that keep the aspect ratio.",
        ),
    ] = False,
    opset: Annotated[int, typer.Option(min=13, help="ONNX opset version.")] = 17,
    tolerance: Annotated[
        float,
        typer.Option(min=0.0, help="Largest accepted max abs difference to PyTorch, relative to max(1, max |output|)."),
    ] = 1e-3,
) -> None:
    """Export the network (image -> dense maps) to ONNX, for `elsd detect --backend onnxruntime`.

    Decoding and line pooling are not in the graph: they run in PyTorch on the
    onnxruntime outputs, with the model config and pooling weights stored in the file's
    metadata. The export is checked against PyTorch on a random and a rendered image
    (and, with --dynamic, a non-square batch) before the file is written; the max abs
    difference of each is printed.

    Exit codes: 0 written, 1 the check exceeded --tolerance (nothing written), 2 bad usage.
    """
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError:
        raise usage_error("export needs onnx and onnxruntime: pip install 'elsd[onnx]'") from None
    if output.is_dir():
        raise usage_error(f"{str(output)!r} is a folder; give a .onnx file path")
    check_output_file(output, "--output")
    from elsd_cli.commands._common import load_detector
    from elsd_core.deploy.export import ExportError, export_onnx

    det = load_detector(model, "cpu", input_size)
    con = out_console()
    try:
        result = export_onnx(det, output, dynamic=dynamic, opset=opset, tolerance=tolerance)
    except ExportError as e:
        from elsd_cli.commands._common import say

        say(f"error: {e}")
        raise typer.Exit(EXIT_CHECK_FAILED) from None
    for name, diffs in result["check"].items():
        worst = max(v for k, v in diffs.items() if k != "scale")
        con.print(f"check {name}: max abs diff {worst:.3g} (outputs up to {diffs['scale']:.3g})")
    size = "dynamic" if result["dynamic"] else f"{det.config.input_size}x{det.config.input_size}"
    con.print(f"export: {det.name} ({size} input, outputs {', '.join(result['outputs'])}) -> {output}")
