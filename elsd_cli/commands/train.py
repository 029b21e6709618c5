"""`elsd train`: the paper's training recipe from a preset or YAML file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from elsd_cli import errors
from elsd_cli.commands._common import FLAG, check_output_folder, parameter_message
from elsd_cli.errors import fail


def train(
    config: Annotated[
        str,
        typer.Argument(
            help="A shipped preset (synthetic-tiny, york-tiny, wireframe-res34, wireframe-lite, "
            "mbv2-distill, mbv2-maps, mbv2-tripoints) or a YAML file."
        ),
    ],
    overrides: Annotated[
        list[str] | None,
        typer.Argument(
            help="key=value overrides with dotted keys, e.g. optim.lr=5e-4 model.input_size=320.", show_default=False
        ),
    ] = None,
    run_dir: Annotated[
        Path,
        typer.Option("--run-dir", "-o", help="Folder for config.yaml, metrics.jsonl, last.pt, best.pt and curves.png."),
    ] = Path("runs/elsd"),
    resume: Annotated[
        bool, typer.Option(metavar=FLAG, help="Continue from RUN_DIR/last.pt (its config wins; overrides are refused).")
    ] = False,
    device: Annotated[str, typer.Option(help="auto, cpu, cuda or cuda:N.")] = "auto",
    max_steps: Annotated[
        int | None, typer.Option(help="Stop (and save last.pt) after this many steps; for smoke tests.")
    ] = None,
    progress: Annotated[
        bool, typer.Option(metavar=FLAG, help="Show the progress bar (--no-progress: one line per epoch instead).")
    ] = True,
) -> None:
    """Train ELSD. Multi-GPU / multi-machine: `torchrun --nproc_per_node N -m elsd_cli train
    ...` (DistributedDataParallel; the effective batch is optim.batch_size x processes)."""
    from elsd_core.inference.params import ParameterError
    from elsd_core.model.checkpoint import CheckpointError
    from elsd_core.train.config import load_train_config
    from elsd_core.train.distributed import cleanup
    from elsd_core.train.loop import Trainer

    overrides = overrides or []
    if resume and overrides:
        raise fail("--resume continues with the run's saved config; drop the overrides")
    if resume and not (run_dir / "last.pt").is_file():
        raise fail(f"nothing to resume: {run_dir / 'last.pt'} does not exist")
    try:
        cfg = load_train_config(config, overrides)
    except ValueError as exc:
        raise fail(str(exc)) from None
    check_output_folder(run_dir, "the run")
    try:
        trainer = Trainer(
            cfg, run_dir, resume=resume, device=device, progress=progress, on_epoch=None if progress else _epoch_line
        )
    except ParameterError as exc:
        raise fail(parameter_message(exc)) from None
    except (CheckpointError, ValueError, FileNotFoundError) as exc:
        raise fail(str(exc)) from None
    try:
        state = trainer.fit(max_steps=max_steps)
    except KeyboardInterrupt:
        errors.err_console.print(
            f"interrupted: saved {run_dir / 'last.pt'}; continue with "
            f"`elsd train {config} --run-dir {run_dir} --resume`"
        )
        raise typer.Exit(130) from None
    finally:
        cleanup(trainer.ctx)
    if trainer.ctx.is_main:
        best = f"best val sAP10 {state.best_sap10:.1f}" if state.best_sap10 >= 0 else "no validation run"
        typer.echo(f"done: epoch {state.epoch}, step {state.global_step}, {best}; checkpoints in {run_dir}")


def _epoch_line(s: dict) -> None:
    """--no-progress: one line on stderr per epoch."""
    val = f", val sAP10 {s['val_sAP10']:.1f}" if "val_sAP10" in s else ""
    errors.err_console.print(
        f"epoch {s['epoch']}/{s['epochs']}: step {s['step']}, loss {s['loss']:.4f}, "
        f"{s['samples_per_s']:.1f} samples/s, {s['seconds']:.0f} s{val}",
        highlight=False,
    )
