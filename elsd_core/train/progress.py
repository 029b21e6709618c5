"""Training progress: a rich progress bar with the loss terms and samples/s, and a PNG of
the loss and validation curves from the JSONL log."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path


def format_eta(seconds: float | None) -> str:
    """``H:MM:SS`` (``-:--:--`` when not known yet)."""
    if seconds is None or not math.isfinite(seconds):
        return "-:--:--"
    s = max(0, int(round(seconds)))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class TrainProgress:
    """Context manager; a no-op when ``enabled`` is false (non-main processes, tests).

    The bar is the current epoch's (with its own elapsed time and ETA); ``run eta`` after
    it is the whole run's: the steps left to the last epoch at the mean time per step
    since this process started (validation and checkpoints included after the first
    epoch)."""

    def __init__(
        self, enabled: bool, epochs: int, steps_per_epoch: int, clock: Callable[[], float] = time.perf_counter
    ) -> None:
        self.enabled, self.epochs, self.steps = enabled, epochs, steps_per_epoch
        self._clock = clock
        self._progress = None
        self._task = None
        self._t0: float | None = None
        self._start = 0  # run position (steps) when this process started
        self._pos = 0  # steps of the whole run done

    def __enter__(self):
        if self.enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                TextColumn("run eta {task.fields[run_eta]}"),
                TextColumn("{task.fields[info]}"),
            )
            self._progress.__enter__()
        return self

    def __exit__(self, *exc):
        if self._progress is not None:
            self._progress.__exit__(*exc)

    @property
    def run_remaining(self) -> float | None:
        """Seconds to the end of the last epoch (None before the first step)."""
        done = self._pos - self._start
        if self._t0 is None or done <= 0:
            return None
        per_step = (self._clock() - self._t0) / done
        return max(0, self.epochs * self.steps - self._pos) * per_step

    def start_epoch(self, epoch: int, done: int) -> None:
        self._pos = epoch * self.steps + done
        if self._t0 is None:
            self._t0, self._start = self._clock(), self._pos
        if self._progress is None:
            return
        if self._task is not None:
            self._progress.remove_task(self._task)
        self._task = self._progress.add_task(
            f"epoch {epoch + 1}/{self.epochs}",
            total=self.steps,
            completed=done,
            info="",
            run_eta=format_eta(self.run_remaining),
        )

    def advance(self, record: dict, rate: float) -> None:
        self._pos += 1
        if self._progress is None:
            return
        keys = ("total", "mid", "cen", "geo", "off", "desc_static", "desc_dynamic")
        info = " ".join(f"{k}={record[k]:.3g}" for k in keys if k in record)
        self._progress.update(
            self._task, advance=1, info=f"{info} {rate:.1f} samples/s", run_eta=format_eta(self.run_remaining)
        )


def plot_curves(log: str | Path, out: str | Path) -> Path | None:
    """Loss terms against steps and validation sAP against epochs, from metrics.jsonl."""
    log = Path(log)
    if not log.is_file():
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    train = [r for r in rows if "total" in r]
    val = [r for r in rows if "val_sAP10" in r]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for key in ("total", "mid", "cen", "geo", "off", "desc_static", "desc_dynamic"):
        pts = [(r["step"], r[key]) for r in train if key in r]
        if pts:
            axes[0].plot(*zip(*pts), label=key)
    axes[0].set_yscale("log")
    axes[0].set_xlabel("step")
    axes[0].set_title("training losses")
    for key in ("val_sAP5", "val_sAP10", "val_sAP15"):
        pts = [(r["epoch"], r[key]) for r in val if key in r]
        if pts:
            axes[1].plot(*zip(*pts), marker="o", label=key[4:])
    axes[1].set_xlabel("epoch")
    axes[1].set_title("validation sAP")
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return Path(out)
