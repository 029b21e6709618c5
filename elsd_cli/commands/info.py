"""`elsd info`: what a results file holds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from elsd_cli.commands._common import FLAG, out_console, usage_error


def summarize(path: Path) -> dict:
    """Counts and metadata of a results file (reads shapes only, not the data)."""
    from elsd_core.io.h5 import image_keys, list_pairs, open_results, read_file_attrs

    with open_results(path, "r") as f:
        attrs = read_file_attrs(f)
        images = image_keys(f)
        n_lines = [f[k]["lines"].shape[0] for k in images]
        dims = sorted({f[k]["descriptors"].shape[1] for k in images if "descriptors" in f[k]})
        with_desc = sum("descriptors" in f[k] for k in images)
        models = sorted({str(f[k].attrs.get("model", "")) for k in images} - {""})
        pairs = list_pairs(f)
        n_matches = [int((f[p]["matches0"][()] >= 0).sum()) for p in pairs]
    total = int(sum(n_lines))
    settings = attrs.get("settings") if isinstance(attrs.get("settings"), dict) else {}
    return {
        "file": str(path),
        "elsd_version": attrs.get("elsd_version"),
        "created_by": attrs.get("created_by"),
        # A matches file of --pairs records its model in settings only (from the features file).
        "model": (attrs.get("model") or settings.get("model") or (models[0] if len(models) == 1 else models or None)),
        "lines_from": settings.get("lines_from"),
        "config": attrs.get("config") or settings.get("config"),
        "images": len(images),
        "lines_total": total,
        "lines_mean": total / len(images) if images else 0.0,
        "lines_min": int(min(n_lines)) if n_lines else 0,
        "lines_max": int(max(n_lines)) if n_lines else 0,
        "images_with_descriptors": with_desc,
        "descriptor_dim": dims[0] if len(dims) == 1 else (dims or None),
        "pairs": len(pairs),
        "matches_total": int(sum(n_matches)),
        "matches_mean": sum(n_matches) / len(pairs) if pairs else 0.0,
    }


def info(
    file: Annotated[
        Path, typer.Argument(help="A results file (.h5) from elsd detect, describe or match.", show_default=False)
    ],
    as_json: Annotated[bool, typer.Option("--json", metavar=FLAG, help="Print the summary as JSON.")] = False,
    images: Annotated[
        bool, typer.Option("--images", metavar=FLAG, help="Also list every image and its number of lines.")
    ] = False,
) -> None:
    """Show what a results file holds: images, lines, descriptors, model, pairs.

    Shows only what the file records: a row is left out when the file has no value for
    it (e.g. no model in a tracks file); --json gives every key, null for those.
    """
    from elsd_core.io.h5 import ResultsFileError, image_keys, open_results

    if file.is_dir():
        raise usage_error(f"{str(file)!r} is a folder; give a results .h5 file (from elsd detect, describe or match)")
    if not file.is_file():
        raise usage_error(f"no such file: {str(file)!r}")
    try:
        s = summarize(file)
    except ResultsFileError as e:
        raise usage_error(str(e)) from None
    con = out_console()
    if images:
        with open_results(file, "r") as f:
            s["per_image"] = {k: int(f[k]["lines"].shape[0]) for k in image_keys(f)}
    if as_json:
        con.print_json(json.dumps(s, default=str))
        return
    cfg = s.pop("config")
    per_image = s.pop("per_image", None)
    from rich.markup import escape
    from rich.table import Table

    con.print(_summary_table(s, cfg))
    if per_image:
        rows = Table(box=None, pad_edge=False, padding=(0, 2))
        rows.add_column("image")
        rows.add_column("lines", justify="right")
        for k, n in per_image.items():
            rows.add_row(escape(k), str(n))
        con.print(rows)


def _config_text(cfg: dict) -> str:
    """One line of a stored model config: preset, input, threshold, top-K, refinement,
    and the test-time flip when it is on."""
    dec = cfg.get("decode") or {}
    ref = dec.get("refine") or {}
    passes = ref.get("passes", 1)
    refine = f"on ({passes} pass{'es' if passes != 1 else ''})" if ref.get("enabled") else "off"
    return (
        f"{cfg.get('name', '?')} input {cfg.get('input_size', '?')}, "
        f"threshold {dec.get('threshold', '?')}, max_lines {dec.get('max_lines', '?')}, "
        f"refinement {refine}" + (", test-time flip" if dec.get("flip") else "")
    )


def _summary_table(summary: dict, cfg):
    """The rich table of :func:`summarize`'s values (those recorded) and the model config."""
    from rich.markup import escape
    from rich.table import Table

    t = Table(show_header=False, box=None, pad_edge=False)
    t.add_column(style="bold")
    t.add_column()
    for k, v in summary.items():
        if v is None:  # not recorded in this file
            continue
        t.add_row(k, escape(f"{v:.1f}" if isinstance(v, float) else str(v)))
    if isinstance(cfg, dict):
        t.add_row("config", escape(_config_text(cfg)))
    return t
