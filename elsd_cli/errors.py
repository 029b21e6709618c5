"""One-line user errors for the CLI (exit code 2 for bad usage, as click does).

``err_console`` (a rich Console on stderr) is made on first use, so that a start that
prints nothing of its own (``elsd --version``) does not import rich's console.
"""

from __future__ import annotations

import functools
import threading

import typer


@functools.cache
def _err_console():
    from rich.console import Console

    return Console(stderr=True)


def __getattr__(name: str):
    if name == "err_console":
        return _err_console()
    raise AttributeError(f"module 'elsd_cli.errors' has no attribute {name!r}")


class DeferredExit(typer.Exit):
    """A user error found off the main thread: not printed there (the main thread may hold
    stderr silenced, as while Ray starts); :func:`fail` it again on the main thread."""

    def __init__(self, message: str, code: int):
        super().__init__(code)
        self.message = message


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print ``message`` as one line on stderr and return an Exit to raise.

    Usage: ``raise fail("no images found in 'imgs/'")``. Off the main thread nothing is
    printed: a :class:`DeferredExit` is returned instead.
    """
    if threading.current_thread() is not threading.main_thread():
        return DeferredExit(message, code)
    _err_console().print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    return typer.Exit(code)
