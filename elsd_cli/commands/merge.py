"""`elsd merge`: combine the results files of a sharded run (--shard K/N) into one."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from elsd_cli.commands._common import (
    EXIT_INTERRUPTED,
    make_progress,
    out_console,
    say,
    sigterm_as_interrupt,
    usage_error,
)


def merge(
    output: Annotated[
        Path, typer.Argument(help="The merged results file (HDF5); created, or added to.", show_default=False)
    ],
    parts: Annotated[
        list[Path],
        typer.Argument(
            help="Results files to merge (e.g. out.1.h5 ... out.8.h5 of elsd detect --shard K/8).", show_default=False
        ),
    ],
) -> None:
    """Merge results files (the shards of one run) into OUTPUT.

    Copies every image (and pair) group that OUTPUT does not hold yet, one at a time with
    its completeness marker last: a merge that is interrupted leaves a valid file, and
    running it again copies only what is missing. Refused, writing nothing, with a
    one-line error (exit 2): parts made with other settings (model, config, descriptors),
    and a key found in several files with different data. Groups found again with the
    same data are copied once. OUTPUT gets the first part's file attributes, so it is the
    file an unsharded run would have written.

    Exit codes: 0 merged, 2 refused or bad usage, 130 interrupted.
    """
    from elsd_core.io.h5 import ResultsFileError
    from elsd_core.io.merge import merge_results

    for p in parts:
        if not p.is_file():
            raise usage_error(f"no such file: {str(p)!r}")
    progress = make_progress("group")
    state = {"task": None}

    def on_start(n: int) -> None:
        state["task"] = progress.add_task("merge", total=n)

    def on_group(key: str) -> None:
        progress.advance(state["task"])

    try:
        with sigterm_as_interrupt(), progress:
            s = merge_results(output, parts, on_start=on_start, on_group=on_group)
    except ResultsFileError as e:
        raise usage_error(str(e)) from None
    except KeyboardInterrupt:
        say(
            f"interrupted: the groups copied so far are saved in {str(output)!r}; "
            "run the same command again to continue"
        )
        raise typer.Exit(EXIT_INTERRUPTED) from None
    out_console().print(
        f"merge: {s.copied} groups copied from {s.parts} parts, {s.already} already in the file, "
        f"{s.duplicates} found in several parts (identical); {s.images} images, {s.pairs} pairs "
        f"({s.seconds:.1f} s) -> {output}"
    )
