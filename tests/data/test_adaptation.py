"""Homographic adaptation: views are warped and mapped back correctly, and the vote keeps
the lines the views agree on and drops the ones a single view saw."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from elsd_core.data.adaptation import AdaptationConfig, aggregate_views, homographic_adaptation
from elsd_core.evaluation.metrics.sap import segment_distances
from elsd_core.peers.classical import lsd_detector

TRUE = np.array([[[40, 40], [160, 40]], [[40, 40], [40, 120]], [[60, 150], [170, 100]]], np.float32)


class LsdDetector:
    """The Detector interface over OpenCV LSD: a detector that really sees the image."""

    def __init__(self):
        self.fn = lsd_detector()
        self.calls = 0

    def detect_batch(self, images):
        self.calls += len(images)
        return [dict(zip(("lines", "scores"), self.fn(img))) for img in images]


def _nearest(a, b):
    return np.sqrt(segment_distances(a.astype(np.float64), b.astype(np.float64)).min(1))


def test_vote_keeps_consistent_lines_and_drops_one_off_lines():
    rng = np.random.default_rng(0)
    n_views = 8
    Hs = np.stack([np.eye(3)] * n_views)
    lines, scores = [], []
    for v in range(n_views):
        noisy = TRUE + rng.normal(0, 0.7, TRUE.shape).astype(np.float32)
        if v % 2:  # endpoints swapped in half the views: order must not matter
            noisy = noisy[:, ::-1]
        spurious = rng.uniform(0, 199, (2, 2, 2)).astype(np.float32)  # seen in one view only
        lines.append(np.concatenate([noisy, spurious]))
        scores.append(np.ones(len(lines[-1]), np.float32))
    out = aggregate_views(lines, scores, Hs, (200, 200), AdaptationConfig(tolerance=5.0))
    assert len(out["lines"]) == 3
    assert _nearest(TRUE, out["lines"]).max() < 1.0  # averaged over the views
    np.testing.assert_allclose(out["support"], 1.0)
    assert (out["views"] == n_views).all()


def test_lines_outside_a_view_do_not_count_against_it():
    # View 1 shows only the left half of the image (a 2x zoom); the right-hand line is
    # outside it, so its support is 1 of 1 views containing it, not 1 of 2.
    H = np.diag([2.0, 2.0, 1.0])
    left = np.array([[[10, 10], [10, 80]]], np.float32)
    right = np.array([[[150, 20], [150, 180]]], np.float32)
    lines = [np.concatenate([left, right]), left + 0.2]
    out = aggregate_views(
        lines,
        [np.ones(2), np.ones(1)],
        np.stack([np.eye(3), H]),
        (200, 200),
        AdaptationConfig(tolerance=5.0, min_support=0.9, min_views=1),
    )
    assert len(out["lines"]) == 2
    assert sorted(out["views"].tolist()) == [1, 2]


def test_adaptation_of_a_real_detector_recovers_the_drawn_lines():
    img = np.full((200, 200, 3), 30, np.uint8)
    cv2.rectangle(img, (50, 60), (150, 140), (220, 220, 220), -1)
    edges = np.array(
        [[[50, 60], [150, 60]], [[150, 60], [150, 140]], [[150, 140], [50, 140]], [[50, 140], [50, 60]]], np.float32
    )
    det = LsdDetector()
    cfg = AdaptationConfig(homographies=6, tolerance=6.0, batch_size=4)
    out = homographic_adaptation(det, img, cfg, np.random.default_rng(1))
    assert det.calls == 7  # the image and 6 views
    # If views were mapped back with the wrong homography they would not agree with the
    # image's own lines: every rectangle edge must come back, near its true place.
    assert _nearest(edges, out["lines"]).max() < 4.0
    again = homographic_adaptation(LsdDetector(), img, cfg, np.random.default_rng(1))
    np.testing.assert_array_equal(out["lines"], again["lines"])


def test_nothing_detected_gives_empty_arrays():
    class Blind:
        def detect_batch(self, images):
            return [{"lines": np.zeros((0, 2, 2), np.float32), "scores": np.zeros(0, np.float32)} for _ in images]

    black = np.zeros((64, 64, 3), np.uint8)
    out = homographic_adaptation(Blind(), black, AdaptationConfig(homographies=2))
    assert out["lines"].shape == (0, 2, 2) and out["support"].shape == (0,)


def test_fast_distances_equal_the_sap_ones():
    from elsd_core.data.adaptation import _squared_distances

    rng = np.random.default_rng(3)
    a, b = rng.uniform(0, 512, (50, 2, 2)), rng.uniform(0, 512, (40, 2, 2))
    b[:5] = a[:5, ::-1]  # exact matches, swapped endpoint order
    np.testing.assert_allclose(_squared_distances(a, b), segment_distances(a, b), atol=1e-6)
    assert (_squared_distances(a, b)[np.arange(5), np.arange(5)] < 1e-6).all()


def test_lsd_coverage_counts_the_length_on_reference_segments():
    from elsd_core.data.adaptation import lsd_coverage

    line = np.array([[[0.0, 10.0], [100.0, 10.0]]])
    half = np.array([[[0.0, 11.0], [50.0, 11.0]]])  # 1 px across, covers the left half
    np.testing.assert_allclose(lsd_coverage(line, half), [0.5])
    far = half + [0.0, 5.0]  # 6 px across: not on the line
    turned = np.array([[[0.0, 10.0], [50.0, 20.0]]])  # 11 degrees off
    np.testing.assert_allclose(lsd_coverage(line, np.concatenate([far, turned])), [0.0])
    np.testing.assert_allclose(lsd_coverage(line, np.concatenate([half, half + [50, 0]])), [1.0])
    assert lsd_coverage(line, np.zeros((0, 2, 2))).tolist() == [0.0]


def test_lsd_agreement_drops_lines_lsd_never_sees(rng):
    """A detector that reports the real edge of a square and a line across a flat region:
    only the edge survives the LSD check."""
    img = np.full((120, 160, 3), 40, np.uint8)
    img[30:90, 40:120] = 220
    edge = np.array([[40.0, 29.5], [119.0, 29.5]], np.float32)
    ghost = np.array([[10.0, 105.0], [150.0, 105.0]], np.float32)

    class Fixed:  # finds both lines in every view (mapped into it)
        def __init__(self):
            self.calls = 0

        def detect_batch(self, views):
            out = []
            for _ in views:
                H = Hs[self.calls]
                self.calls += 1
                from elsd_core.data.synthetic.pairs import warp_points

                lines = warp_points(np.stack([edge, ghost]), H).astype(np.float32)
                out.append({"lines": lines, "scores": np.ones(2, np.float32)})
            return out

    from elsd_core.data.adaptation import sample_views

    cfg = AdaptationConfig(homographies=4, min_views=1)
    Hs = sample_views((160, 120), cfg, np.random.default_rng(3))
    plain = homographic_adaptation(Fixed(), img, cfg, np.random.default_rng(3))
    assert len(plain["lines"]) == 2
    checked = homographic_adaptation(Fixed(), img, dataclasses.replace(cfg, agree_lsd=0.5), np.random.default_rng(3))
    assert len(checked["lines"]) == 1
    np.testing.assert_allclose(np.sort(checked["lines"][0][:, 0]), [40, 119], atol=1.5)


def test_min_length_drops_short_labels():
    class Fixed:
        def detect_batch(self, views):
            lines = np.array([[[10, 10], [100, 10]], [[10, 50], [25, 50]]], np.float32)
            return [{"lines": lines, "scores": np.ones(2, np.float32)} for _ in views]

    img = np.zeros((120, 160, 3), np.uint8)
    cfg = AdaptationConfig(homographies=0, min_views=1)
    assert len(homographic_adaptation(Fixed(), img, cfg)["lines"]) == 2
    out = homographic_adaptation(Fixed(), img, dataclasses.replace(cfg, min_length=20))
    np.testing.assert_allclose(out["lines"], [[[10, 10], [100, 10]]])
