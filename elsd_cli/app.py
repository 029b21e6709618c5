"""The ``elsd`` typer application: a thin root that registers one module per command."""
from __future__ import annotations

import logging
import os

import typer

from elsd_cli.commands._common import FLAG, Command, Group
from elsd_cli.commands import (
    describe, detect, evaluate, export, info, match, pseudo_label, synth, train,
)

app = typer.Typer(
    name="elsd",
    cls=Group,
    help="Detect, describe and match line segments with ELSD (ICCV 2021).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(
    verbose: bool = typer.Option(False, "--verbose", "-v", metavar=FLAG, help="Log debug messages."),
) -> None:
    """Detect, describe and match line segments with ELSD (ICCV 2021)."""
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )


app.command("detect", cls=Command)(detect.detect)
app.command("describe", cls=Command)(describe.describe)
app.command("match", cls=Command)(match.match)
app.command("info", cls=Command)(info.info)
app.command("train", cls=Command)(train.train)
app.command("eval", cls=Command)(evaluate.evaluate)
app.command("export", cls=Command)(export.export)
app.command("pseudo-label", cls=Command)(pseudo_label.pseudo_label)
app.add_typer(synth.app, name="synth")


def _thread_defaults() -> None:
    """Thread settings for a shared machine, set before torch is imported.

    torch's OpenMP threads spin-wait between operations by default; beside another busy
    process they then fight it for the cores (``elsd detect`` ran 4x slower with one of
    two cores busy). Passive waiting gives the core back (docs/deployment.md has the
    measured table). A value the user set wins.
    """
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def main() -> None:
    _thread_defaults()
    app()
