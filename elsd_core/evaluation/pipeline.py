"""The one pattern of every evaluation (detection and matching), as glue-factory's
``eval/eval_pipeline.py`` has it:

1. **predictions first**: the method runs over the data and its outputs go to an HDF5 file
   in the results layout; what is already there is read back instead of run again;
2. **then scoring**, from the predictions alone;
3. **the config beside the results**: one output folder holds ``config.json`` (what was
   run, on what), ``predictions.h5``, ``summary.json`` (the scores) and the plots. A folder
   made with another config is refused, so its predictions never mix with other ones.

``elsd eval --output-dir DIR`` uses it for both tasks (detection:
:mod:`elsd_core.evaluation.detection`, matching: :mod:`elsd_core.evaluation.matching`).
"""

from __future__ import annotations

import json
from pathlib import Path

CONFIG_FILE = "config.json"
SUMMARY_FILE = "summary.json"
PREDICTIONS_FILE = "predictions.h5"


class EvalDirError(Exception):
    """An output folder that cannot be used; ``str(e)`` is one line."""


def _canonical(config: dict) -> dict:
    return json.loads(json.dumps(config, sort_keys=True, default=str))


def _differences(old: dict, new: dict) -> list[str]:
    keys = sorted(set(old) | set(new))
    return [f"{k} {old.get(k)!r} -> {new.get(k)!r}" for k in keys if old.get(k) != new.get(k)]


def prepare_run(out_dir: str | Path, config: dict) -> Path:
    """Make ``out_dir`` for a run of ``config`` and write its ``config.json``; return the
    path of its predictions file (reused by a re-run of the same config).

    Args:
        config: JSON-able description of the run (task, dataset, data root, method, model,
            options, elsd version): everything that decides the predictions or the scores.
    Raises:
        EvalDirError: ``out_dir`` holds a run of another config (one line naming the
            settings that differ) or cannot be created.
    """
    out = Path(out_dir)
    config = _canonical(config)
    path = out / CONFIG_FILE
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise EvalDirError(f"cannot read {path}: {e}") from None
        if old != config:
            diff = "; ".join(_differences(old, config)[:5])
            raise EvalDirError(f"{str(out)!r} holds an evaluation with another config ({diff}); use another output_dir")
    try:
        out.mkdir(parents=True, exist_ok=True)
        if not path.is_file():
            path.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
    except OSError as e:
        raise EvalDirError(f"cannot write {str(out)!r}: {e.strerror or e}") from None
    return out / PREDICTIONS_FILE


def save_summary(out_dir: str | Path, summary: dict, rows: list[dict] | None = None) -> Path:
    """Write the scores (and optional per-item ``rows``) to ``out_dir/summary.json``."""
    path = Path(out_dir) / SUMMARY_FILE
    record = {"summary": summary} if rows is None else {"summary": summary, "rows": rows}
    path.write_text(json.dumps(_canonical(record), indent=2) + "\n")
    return path
