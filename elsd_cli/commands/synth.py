"""`elsd synth`: write synthetic training / test data (engine in elsd_core.data.synthetic)."""

from __future__ import annotations

from pathlib import Path

import typer

from elsd_cli.commands._common import FLAG, Command, Group, check_output_folder
from elsd_cli.errors import fail

app = typer.Typer(cls=Group, help="Render synthetic line-segment data (no downloads needed).", no_args_is_help=True)


def _parse_size(text: str | None, name: str):
    if text is None:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if w < 16 or h < 16:
            raise ValueError
    except ValueError:
        raise fail(f"{name} must look like WIDTHxHEIGHT with both at least 16, got {text!r}") from None
    return (w, h)


def _progress(total: int, what: str):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    p = Progress(TextColumn(what), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    return p, p.add_task(what, total=total)


@app.command("wireframe", cls=Command)
def wireframe(
    out: Path = typer.Argument(..., help="Output directory (images/, train.json, valid.json)."),
    n: int = typer.Option(5000, "--n", help="Number of images."),
    size: int = typer.Option(512, "--size", help="Square image size in pixels."),
    seed: int = typer.Option(0, "--seed", help="Random seed (same seed, same data)."),
    val_fraction: float = typer.Option(
        0.1,
        "--val-fraction",
        help="Fraction of images in valid.json (1 = a test set only).",
    ),
    families: str = typer.Option("", "--families", help="Comma-separated subset of families (default: all)."),
    held_out: bool = typer.Option(
        False,
        "--held-out",
        metavar=FLAG,
        help="Test set with held-out camera parameters: 3D scenes seen with a roll of 0.15-0.35 rad and a 35-48 "
        "degree field of view, ranges training never draws.",
    ),
) -> None:
    """Write a Wireframe-format dataset (L-CNN raw layout)."""
    from elsd_core.data.synthetic.families import FAMILIES
    from elsd_core.data.synthetic.writers import write_wireframe

    if n < 1:
        raise fail(f"--n must be at least 1, got {n}")
    if size < 16:
        raise fail(f"--size must be at least 16, got {size}")
    if not 0.0 <= val_fraction <= 1.0:
        raise fail(f"--val-fraction must be in [0, 1], got {val_fraction}")
    fams = [f.strip() for f in families.split(",") if f.strip()] or None
    bad = [f for f in fams or [] if f not in FAMILIES]
    if bad:
        raise fail(f"unknown families {', '.join(bad)}; choose from {', '.join(FAMILIES)}")
    check_output_folder(out, "the dataset")
    prog, task = _progress(n, "wireframe")
    with prog:
        counts = write_wireframe(
            out, n, size, seed, val_fraction, fams, progress=lambda k: prog.advance(task, k), held_out=held_out
        )
    typer.echo(f"wrote {counts['train']} train and {counts['valid']} valid images to {out}")


@app.command("scannet", cls=Command)
def scannet(
    out: Path = typer.Argument(..., help="Output directory; the scene goes into OUT/<scene>/."),
    frames: int = typer.Option(300, "--frames", help="Number of frames."),
    seed: int = typer.Option(0, "--seed", help="Random seed."),
    scene: str = typer.Option("scene0000_00", "--scene", help="Scene directory name."),
    color_size: str = typer.Option("640x480", "--color-size", help="Colour resolution WxH."),
    depth_size: str = typer.Option(None, "--depth-size", help="Depth resolution WxH (default: half the colour)."),
    family: str = typer.Option("room", "--family", help="3D scene family."),
) -> None:
    """Write a ScanNet-format RGB-D sequence (SensReader export layout) with line GT."""
    from elsd_core.data.synthetic.families import SCENES_3D
    from elsd_core.data.synthetic.writers import write_scannet

    if frames < 1:
        raise fail(f"--frames must be at least 1, got {frames}")
    if family not in SCENES_3D:
        raise fail(f"unknown 3D family {family!r}; choose from {', '.join(SCENES_3D)}")
    if not scene or "/" in scene:
        raise fail(f"--scene must be a plain directory name, got {scene!r}")
    cs = _parse_size(color_size, "--color-size")
    ds = _parse_size(depth_size, "--depth-size")
    check_output_folder(out / scene, "the scene")
    prog, task = _progress(frames, "scannet")
    with prog:
        root = write_scannet(out, frames, seed, scene, cs, ds, family, progress=lambda k: prog.advance(task, k))
    typer.echo(f"wrote {frames} frames to {root}")
