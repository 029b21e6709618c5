"""The ``elsd`` typer application: a thin root that registers one module per command."""

from __future__ import annotations

import logging

import typer

from elsd_cli.commands import (
    describe,
    detect,
    evaluate,
    export,
    info,
    match,
    merge,
    pseudo_label,
    synth,
    train,
)
from elsd_cli.commands._common import FLAG, Command, Group
from elsd_core.threads import OMP_VARIABLES, set_thread_defaults  # noqa: F401 (OMP_VARIABLES: re-exported)

app = typer.Typer(
    name="elsd",
    cls=Group,
    help="Detect, describe and match line segments with ELSD (ICCV 2021).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _print_version(value: bool) -> None:
    """``--version``: print the package version and exit 0 (before any command runs)."""
    if value:
        from elsd_core import __version__

        typer.echo(f"elsd {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    verbose: bool = typer.Option(False, "--verbose", "-v", metavar=FLAG, help="Log debug messages."),
    version: bool = typer.Option(
        False, "--version", metavar=FLAG, is_eager=True, callback=_print_version, help="Print the version and exit."
    ),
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
app.command("merge", cls=Command)(merge.merge)
app.command("train", cls=Command)(train.train)
app.command("eval", cls=Command)(evaluate.evaluate)
app.command("export", cls=Command)(export.export)
app.command("pseudo-label", cls=Command)(pseudo_label.pseudo_label)
app.add_typer(synth.app, name="synth")


def _thread_defaults() -> None:
    """Thread settings for a shared machine, set before torch is imported
    (:func:`elsd_core.threads.set_thread_defaults`, the settings ``Detector`` applies too).

    torch's OpenMP threads spin-wait for about 300k iterations at every barrier (libgomp's
    default); beside another busy process they then wait for each other's time slices
    (``elsd detect`` ran 4x slower with one of two cores busy). Passive waiting gives the
    core back at once (docs/deployment.md has the measured table). Nothing is changed when
    the user set any of :data:`OMP_VARIABLES`. The command sets them in its own environment,
    so that the processes it starts (a local Ray instance) inherit them.
    """
    set_thread_defaults()


def main() -> None:
    _thread_defaults()
    app()
