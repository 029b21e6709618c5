"""One-line user errors for the CLI (exit code 2 for bad usage, as click does)."""
from __future__ import annotations

import typer
from rich.console import Console

err_console = Console(stderr=True)


def fail(message: str, code: int = 2) -> "typer.Exit":
    """Print ``message`` as one line on stderr and return an Exit to raise.

    Usage: ``raise fail("no images found in 'imgs/'")``.
    """
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    return typer.Exit(code)
