from __future__ import annotations

import numpy as np
import pytest

from elsd_core.evaluation.metrics.midpoint import MidpointAPAccumulator

GT = np.array([[[10, 10], [60, 10]], [[20, 40], [20, 100]]], np.float32)


def run(pred, scores, gt=GT, size=(128, 128)):
    acc = MidpointAPAccumulator()
    acc.add(pred, scores, gt, size)
    return acc.compute()


def test_perfect_and_swapped():
    assert run(GT, [1, 2])["mAPmid"] == pytest.approx(100.0)
    assert run(GT[:, ::-1], [1, 2])["mAPmid"] == pytest.approx(100.0)


def test_offset_midpoint_thresholds_strict():
    # Mid-point moved by 0.75: FP at 0.5, TP at 1 and 2.
    out = run(GT + np.array([0.75, 0], np.float32), [1, 2])
    assert (out["APmid0.5"], out["APmid1"], out["APmid2"]) == (0.0, 100.0, 100.0)
    assert out["mAPmid"] == pytest.approx(200 / 3)
    # Moved by exactly 1: d == 1 is an FP at threshold 1.
    out = run(GT + np.array([0, 1.0], np.float32), [1, 2])
    assert (out["APmid1"], out["APmid2"]) == (0.0, 100.0)


def test_midpoint_only_ignores_length():
    # A shorter segment with the same mid-point is a mid-point hit.
    short = np.array([[[30, 10], [40, 10]]], np.float32)
    assert run(short, [1.0], GT[:1])["mAPmid"] == pytest.approx(100.0)


def test_empty():
    assert run(np.zeros((0, 2, 2)), np.zeros(0))["mAPmid"] == 0.0
