"""The training bar's run-wide ETA and what a short (--max-steps) run leaves behind."""

import json

import pytest

from elsd_core.train.config import load_train_config
from elsd_core.train.loop import Trainer
from elsd_core.train.progress import TrainProgress, format_eta

TINY = [
    "model.input_size=64",
    "data.train_length=8",
    "data.val_length=2",
    "optim.batch_size=2",
    "optim.epochs=2",
    "data.workers=0",
]


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_run_eta_covers_every_epoch_left():
    clock = Clock()
    bar = TrainProgress(False, epochs=60, steps_per_epoch=100, clock=clock)
    bar.start_epoch(0, 0)
    assert bar.run_remaining is None and format_eta(bar.run_remaining) == "-:--:--"
    for _ in range(10):
        clock.t += 0.6  # 0.6 s a step: an epoch is 1 min, the run 1 h
        bar.advance({"total": 1.0}, 1.0)
    assert bar.run_remaining == pytest.approx((6000 - 10) * 0.6)
    assert format_eta(bar.run_remaining) == "0:59:54"
    # Resumed in epoch 31 at step 50: the mean is over this process's steps only.
    clock = Clock()
    bar = TrainProgress(False, epochs=60, steps_per_epoch=100, clock=clock)
    bar.start_epoch(30, 50)
    clock.t += 2.0
    bar.advance({}, 1.0)
    bar.advance({}, 1.0)
    assert bar.run_remaining == pytest.approx((6000 - 3052) * 1.0)
    assert format_eta(3 * 3600 + 5 * 60 + 7.4) == "3:05:07"


def test_bar_shows_the_run_eta(capsys):
    clock = Clock()
    with TrainProgress(True, epochs=60, steps_per_epoch=100, clock=clock) as bar:
        bar.start_epoch(0, 0)
        clock.t += 3.6
        bar.advance({"total": 1.0}, 1.0)
        text = bar._progress.columns[5].render(bar._progress.tasks[0]).plain
    assert text == "run eta 5:59:56"  # 5999 steps of 3.6 s, not the epoch's 6 min


def test_max_steps_below_log_every_logs_the_last_step_and_plots(tmp_path):
    cfg = load_train_config("synthetic-tiny", TINY + ["log_every=50"])
    tr = Trainer(cfg, tmp_path / "r", progress=False)
    tr.fit(max_steps=3)
    rows = [json.loads(line) for line in (tmp_path / "r" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "total" in r] == [3]
    assert (tmp_path / "r" / "curves.png").is_file() and (tmp_path / "r" / "last.pt").is_file()
    # A step that log_every already logged is not written twice.
    cfg = load_train_config("synthetic-tiny", TINY + ["log_every=2"])
    tr = Trainer(cfg, tmp_path / "s", progress=False)
    tr.fit(max_steps=4)
    rows = [json.loads(line) for line in (tmp_path / "s" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "total" in r] == [2, 4]
