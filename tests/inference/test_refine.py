import dataclasses

import cv2
import numpy as np
import pytest

from elsd_core.inference.refine import image_gradients, normal_response, refine_segments, suppress_duplicates
from elsd_core.model.config import DecodeConfig, RefineConfig, from_dict, to_dict

CFG = RefineConfig(enabled=True)


@pytest.fixture(scope="module")
def box_image():
    """A bright rectangle on a dark, slightly noisy background; its top edge runs from
    (100, 149.5) to (299, 149.5) (between pixel rows 149 and 150)."""
    img = np.full((320, 400), 40, np.uint8)
    img[150:270, 100:300] = 200
    img = cv2.GaussianBlur(img, (5, 5), 1.0)
    noise = np.random.default_rng(0).normal(0, 3, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def test_refine_moves_a_rough_segment_onto_the_edge(box_image):
    # 2 px too low, slightly tilted, 40 px short at the left and 30 px at the right.
    rough = np.array([[[140.0, 151.0], [270.0, 153.0]]])
    ((p, q),) = refine_segments(box_image, rough, CFG)
    assert abs(p[1] - 149.5) < 0.6 and abs(q[1] - 149.5) < 0.6
    assert abs(p[0] - 100) < 3 and abs(q[0] - 299) < 3


def test_refine_keeps_segments_without_edge_support():
    flat = np.full((100, 100, 3), 128, np.uint8)
    lines = np.array([[[10.0, 20.0], [80.0, 30.0]], [[50.0, 50.0], [52.0, 90.0]]])
    np.testing.assert_allclose(refine_segments(flat, lines, CFG), lines, atol=1e-5)
    assert refine_segments(flat, np.zeros((0, 2, 2)), CFG).shape == (0, 2, 2)


def test_gradients_of_another_layout_are_refused(box_image):
    gx, gy = cv2.spatialGradient(box_image)
    with pytest.raises(ValueError, match="image_gradients"):
        refine_segments(
            None, np.array([[[140.0, 151.0], [270.0, 153.0]]]), CFG, grads=np.stack([gx, gy]).astype(np.float32)
        )


def test_refine_leaves_segments_with_nan_or_far_outside_alone(box_image):
    lines = np.array([[[np.nan, 151.0], [270.0, 153.0]], [[-1e9, 5.0], [1e9, 7.0]]])
    out = refine_segments(box_image, lines, dataclasses.replace(CFG, passes=2))
    assert np.isnan(out[0]).any() and np.isfinite(out[1]).all()
    np.testing.assert_array_equal(out[1], lines[1].astype(np.float32))  # no support: unchanged


def test_refine_with_precomputed_gradients_is_the_same(box_image):
    rough = np.array([[[140.0, 151.0], [270.0, 153.0]], [[95.0, 160.0], [96.0, 250.0]]])
    a = refine_segments(box_image, rough, CFG)
    b = refine_segments(None, rough, CFG, grads=image_gradients(box_image))
    np.testing.assert_array_equal(a, b)


def test_image_gradients_layout_and_normal_response():
    img = np.zeros((6, 8), np.uint8)
    img[:, 4:] = 100  # a vertical step between columns 3 and 4
    g = image_gradients(img)
    gx, gy = cv2.spatialGradient(img)
    assert g.shape == (9, 11, 2) and g.dtype == np.int16
    np.testing.assert_array_equal(g[1:7, 1:9, 0], gx)
    np.testing.assert_array_equal(g[1:7, 1:9, 1], gy)
    assert not g[0].any() and not g[7:].any() and not g[:, 0].any() and not g[:, 9:].any()
    # bilinear between columns 3 and 4 on row 2; nothing outside the image
    x = np.array([3.0, 3.5, -5.0, 20.0, 7.5]), np.array([2.0, 2.0, 2.0, 2.0, 2.0])
    r = normal_response(g, *x, 1.0, 0.0)
    np.testing.assert_allclose(r[:2], [abs(gx[2, 3]), 0.5 * abs(gx[2, 3]) + 0.5 * abs(gx[2, 4])])
    assert r[2] == 0 and r[3] == 0 and r[4] == 0.5 * abs(gx[2, 7])
    # the alignment test: a normal along y sees the x-gradient as pointing off the normal
    assert normal_response(g, x[0][:1], x[1][:1], 0.0, 1.0, max_tan=0.5)[0] == 0


def test_suppress_duplicates():
    lines = np.array(
        [
            [[0, 0], [100, 0]],
            [[101, 1], [1, 2]],  # the first, reversed, within 4 px: dropped
            [[0, 10], [100, 10]],  # a parallel line 10 px away: kept
            [[0, 0], [50, 0]],  # shares one endpoint only: kept
        ],
        np.float32,
    )
    np.testing.assert_array_equal(suppress_duplicates(lines, 4.0), [True, False, True, True])
    assert suppress_duplicates(lines, 0.0).all()
    assert suppress_duplicates(lines[:0], 4.0).shape == (0,)


def test_refine_config_in_decode_config_round_trip():
    cfg = DecodeConfig(threshold=0.2, refine=RefineConfig(enabled=True, support=0.4))
    assert from_dict(DecodeConfig, to_dict(cfg)) == cfg
    # A decoding config saved before refinement existed loads with it off.
    old = {k: v for k, v in to_dict(DecodeConfig()).items() if k != "refine"}
    assert from_dict(DecodeConfig, old).refine.enabled is False
    with pytest.raises(TypeError, match="enabled"):  # wrong kinds are one-line errors
        from_dict(DecodeConfig, {"refine": {"enabled": "yes"}})


def test_large_images_are_refined_reduced():
    """At 4x the box image's size, a segment 8 px off its edge (2 px in the reduced
    frame) still lands on it: the search radius is meant in the reduced frame."""
    from elsd_core.inference.refine import refine_scale

    img = np.full((1280, 1600), 40, np.uint8)
    img[600:1080, 400:1200] = 200
    img = cv2.GaussianBlur(img, (9, 9), 2.0)
    assert refine_scale((1600, 1280), CFG) == 640 / 1600
    rough = np.array([[[560.0, 608.0], [1080.0, 608.0]]])  # edge at y = 599.5
    ((p, q),) = refine_segments(img, rough, CFG)
    assert abs(p[1] - 599.5) < 2.0 and abs(q[1] - 599.5) < 2.0
    assert abs(p[0] - 400) < 10 and abs(q[0] - 1199) < 10
    # Refined at full size (max_side 0), the edge is beyond the 3 px search radius.
    ((p, q),) = refine_segments(img, rough, dataclasses.replace(CFG, max_side=0))
    assert abs(p[1] - 599.5) > 4.0


def test_refine_detections_clips_and_drops_duplicates(box_image):
    from elsd_core.inference.refine import refine_detections

    rough = np.array(
        [
            [[140.0, 151.0], [270.0, 153.0]],  # two rough copies of the top edge
            [[150.0, 152.0], [260.0, 150.0]],
            [[100.5, 200.0], [100.5, 400.0]],
        ]
    )  # left edge, running off the image
    lines, scores = refine_detections(np.dstack([box_image] * 3), rough, np.array([0.9, 0.8, 0.7]), CFG)
    np.testing.assert_array_equal(scores, [0.9, 0.7])  # the second copy is a duplicate
    assert lines[:, :, 1].max() <= 319 and lines.dtype == np.float32


def test_support_scores_rank_and_drop_by_gradient_support(box_image):
    from elsd_core.inference.refine import refine_detections, support_scores

    lines = np.array(
        [
            [[120.0, 149.5], [280.0, 149.5]],  # on the top edge
            [[150.0, 60.0], [250.0, 60.0]],  # on the flat background
            [[110.0, 149.5], [110.0, 260.0]],
        ],
        np.float32,
    )  # across the box
    cfg = dataclasses.replace(CFG, score_power=1.0)
    grads = image_gradients(box_image)
    scores = support_scores(lines, np.array([0.3, 0.9, 0.6]), grads, cfg)
    assert scores[0] == pytest.approx(0.3) and scores[1] < 0.01 and scores[2] < 0.1
    np.testing.assert_array_equal(support_scores(lines, [0.3, 0.9, 0.6], grads, CFG), [0.3, 0.9, 0.6])
    # refine_detections re-sorts by the new scores and drops those under min_score
    out, out_scores = refine_detections(
        np.dstack([box_image] * 3), lines[[1, 0]], np.array([0.9, 0.3]), dataclasses.replace(cfg, min_score=0.1)
    )
    assert len(out) == 1 and out_scores[0] == pytest.approx(0.3)
    assert abs(out[0, :, 1] - 149.5).max() < 0.6
    out, out_scores = refine_detections(np.dstack([box_image] * 3), lines[[1, 0]], np.array([0.9, 0.3]), cfg)
    assert list(np.argsort(-out_scores)) == [0, 1] and out_scores[0] == pytest.approx(0.3)


def test_more_passes_grow_a_short_piece_to_the_whole_edge(box_image):
    piece = np.array([[[185.0, 150.5], [215.0, 150.5]]])  # 30 px of the 200 px top edge
    ((p, q),) = refine_segments(box_image, piece, CFG)  # one pass reaches 0.6 x 30 px
    assert q[0] - p[0] < 100
    ((p, q),) = refine_segments(box_image, piece, dataclasses.replace(CFG, passes=6))
    assert abs(p[0] - 100) < 3 and abs(q[0] - 299) < 3
    assert abs(p[1] - 149.5) < 0.6 and abs(q[1] - 149.5) < 0.6


def test_settled_segments_are_not_refined_again(box_image, monkeypatch):
    from elsd_core.inference import refine

    seen = []
    original = refine.refine_pass
    monkeypatch.setattr(
        refine,
        "refine_pass",
        lambda lines, grads, cfg, placed=None: seen.append(len(lines)) or original(lines, grads, cfg, placed),
    )
    lines = np.array(
        [
            [[140.0, 151.0], [270.0, 153.0]],  # moves in pass 1, settles after
            [[185.0, 150.5], [215.0, 150.5]],
        ]
    )  # grows for several passes
    grads = image_gradients(box_image)
    refine.refine_passes(lines.astype(np.float32), grads, dataclasses.replace(CFG, passes=6))
    assert seen[:2] == [2, 2] and seen[-1] == 1 and len(seen) <= 6


def test_later_passes_search_within_radius_later(box_image, monkeypatch):
    from elsd_core.inference import refine

    radii = []
    original = refine.refine_pass
    monkeypatch.setattr(
        refine,
        "refine_pass",
        lambda lines, grads, cfg, placed=None: (
            radii.append((placed or cfg).radius) or original(lines, grads, cfg, placed)
        ),
    )
    piece = np.array([[[185.0, 151.5], [215.0, 151.5]]], np.float32)  # 2 px below the edge
    cfg = dataclasses.replace(CFG, passes=4, radius_later=1.0)
    ((p, q),) = refine.refine_passes(piece, image_gradients(box_image), cfg)[0]
    assert radii[0] == 3.0 and set(radii[1:]) == {1.0} and len(radii) > 1
    assert abs(p[1] - 149.5) < 0.6 and abs(q[1] - 149.5) < 0.6 and q[0] - p[0] > 150


def test_refine_passes_drop_duplicates_between_passes(box_image):
    from elsd_core.inference.refine import refine_passes

    rough = np.array(
        [
            [[140.0, 151.0], [270.0, 153.0]],  # converge onto the same edge
            [[150.0, 152.0], [260.0, 150.0]],
            [[99.5, 160.0], [100.5, 260.0]],
        ],
        np.float32,
    )  # the left edge
    cfg = dataclasses.replace(CFG, passes=3)
    out, kept = refine_passes(rough, image_gradients(box_image), cfg, drop_duplicates=True)
    np.testing.assert_array_equal(kept, [0, 2])
    all_lines, all_kept = refine_passes(rough, image_gradients(box_image), cfg)
    np.testing.assert_array_equal(all_kept, [0, 1, 2])
    assert out.shape == (2, 2, 2) and all_lines.shape == (3, 2, 2)


def test_refinement_split_over_threads_gives_the_same_lines(box_image, monkeypatch):
    from elsd_core.inference import refine, workers

    rng = np.random.default_rng(0)
    start = rng.uniform(60, 340, (40, 2))
    lines = np.stack([start, start + rng.uniform(-60, 60, (40, 2))], 1).astype(np.float32)
    grads = image_gradients(box_image)
    cfg = dataclasses.replace(CFG, passes=3, align_deg=30.0)
    monkeypatch.setattr(refine, "refine_threads", lambda: 1)
    one, kept_one = refine.refine_passes(lines, grads, cfg, drop_duplicates=True)
    monkeypatch.setattr(refine, "refine_threads", lambda: 2)
    monkeypatch.setattr(workers, "refine_threads", lambda: 2)
    monkeypatch.setattr(refine, "MIN_CHUNK", 4)
    monkeypatch.setattr(workers, "_pool", None)
    calls = []
    original = refine._split
    monkeypatch.setattr(refine, "_split", lambda k, l, *a: calls.append(len(l)) or original(k, l, *a))
    two, kept_two = refine.refine_passes(lines, grads, cfg, drop_duplicates=True)
    np.testing.assert_array_equal(one, two)
    np.testing.assert_array_equal(kept_one, kept_two)
    assert calls[0] == 40 and workers._pool is not None


def test_aligned_support_stops_endpoints_at_texture():
    """A faint edge (y = 99.5, x 40..200) runs into strong diagonal stripes (x 200..360):
    their gradient has a large component along the edge's normal, so without the
    alignment test the endpoint walks into them; with it, it stops at the edge's end."""
    img = np.full((200, 400), 100, np.uint8)
    img[100:, 40:200] = 130  # the faint edge
    yy, xx = np.mgrid[0:200, 0:400]
    stripes = (((xx + yy) // 4) % 2 == 0) & (xx >= 200) & (xx < 360) & (np.abs(yy - 100) < 30)
    img[stripes] = 250
    img = cv2.GaussianBlur(img, (3, 3), 0.8)
    piece = np.array([[[60.0, 99.5], [180.0, 99.5]]])
    cfg = dataclasses.replace(CFG, passes=3)
    ((_, q),) = refine_segments(img, piece, cfg)
    assert q[0] > 215  # grew into the stripes
    ((_, q),) = refine_segments(img, piece, dataclasses.replace(cfg, align_deg=30.0))
    assert abs(q[0] - 200) < 4


@pytest.mark.parametrize("p, log_p", [(0.0625, 5.0), (0.125, 3.0), (1 / 6, 8.0)])
def test_min_aligned_is_the_binomial_tail_test(p, log_p):
    from scipy.special import bdtrc

    from elsd_core.inference.refine import min_aligned

    table = min_aligned(p, log_p, 300)
    for n in (1, 2, 5, 9, 17, 40, 120, 300):
        # the least k with P[X >= k] = P[X > k - 1] < 10 ** -log_p, or n_max + 1
        rare = [k for k in range(1, n + 1) if bdtrc(k - 1, n, p) < 10.0**-log_p]
        assert table[n] == (rare[0] if rare else 301), n


def test_significant_asks_short_segments_for_more_support(box_image):
    from elsd_core.inference.refine import significant

    grads = image_gradients(box_image)
    lines = np.array(
        [
            [[120.0, 149.5], [280.0, 149.5]],  # 160 px on the top edge
            [[200.0, 149.5], [204.0, 149.5]],  # 4 px of it: 4 of 4 aligned
            [[0.0, 149.5], [200.0, 149.5]],  # half on the edge, 200 px
            [[95.0, 149.5], [105.0, 149.5]],  # half on it, 10 px
            [[150.0, 60.0], [250.0, 60.0]],
        ],
        np.float32,
    )  # flat background
    cfg = RefineConfig(nfa_log_p=5.0, nfa_align_deg=11.25, nfa_gradient=48.0)
    # 4 aligned of 4 by chance: 0.0625 ** 4 = 1.5e-5, above 1e-5 and below 1e-4
    assert significant(lines, grads, cfg).tolist() == [True, False, True, False, False]
    loose = dataclasses.replace(cfg, nfa_log_p=4.0)
    assert significant(lines, grads, loose).tolist() == [True, True, True, False, False]
    assert significant(lines, grads, RefineConfig()).all()  # nfa_log_p = 0: off
    assert significant(np.zeros((0, 2, 2)), grads, cfg).shape == (0,)


def test_refine_detections_drops_segments_that_fail_the_a_contrario_test(box_image):
    from elsd_core.inference.refine import refine_detections

    lines = np.array(
        [[[120.0, 149.5], [280.0, 149.5]], [[200.0, 269.5], [204.0, 269.5]]], np.float32
    )  # the top edge, 4 px of the bottom edge
    image = np.dstack([box_image] * 3)
    cfg = dataclasses.replace(CFG, passes=0, nfa_log_p=5.0, nfa_gradient=48.0)
    out, scores = refine_detections(image, lines, np.array([0.5, 0.9]), cfg)
    assert len(out) == 1 and scores[0] == pytest.approx(0.5)
    out, _ = refine_detections(image, lines, np.array([0.5, 0.9]), dataclasses.replace(cfg, nfa_log_p=0.0))
    assert len(out) == 2


def test_support_and_significance_split_over_threads_give_the_one_thread_result(box_image, monkeypatch):
    """Steps 4 and 5 split many segments over the refinement's threads (every n-th one to
    each); the shares are those of one call over all of them, in order."""
    from elsd_core.inference import refine, workers
    from elsd_core.inference.refine_kernels import support_shares

    monkeypatch.setattr(refine, "refine_threads", lambda: 2)  # split on any machine
    monkeypatch.setattr(workers, "refine_threads", lambda: 2)
    rng = np.random.default_rng(1)
    n = 4 * refine.MIN_CHUNK + 3
    lines = (rng.random((n, 2, 2)) * [400, 320]).astype(np.float32)
    lines[::3] = [[120.0, 149.5], [280.0, 149.5]]  # supported ones among them
    grads = image_gradients(box_image)
    cfg = RefineConfig(score_power=1.0, nfa_log_p=5.0, nfa_gradient=48.0)
    scores = rng.random(n)
    want = support_shares(
        lines,
        grads,
        cfg.score_samples,
        np.array([cfg.score_gradient, cfg.nfa_gradient]),
        np.tan(np.deg2rad([cfg.score_align_deg, cfg.nfa_align_deg])),
    )
    np.testing.assert_array_equal(refine.gradient_shares(lines, grads, cfg), want)
    np.testing.assert_allclose(refine.support_scores(lines, scores, grads, cfg), scores * np.maximum(want[:, 0], 1e-3))
    assert refine.significant(lines, grads, cfg)[::3].all()
    # given the shares, steps 4 and 5 do not measure them again, and agree
    np.testing.assert_array_equal(
        refine.significant(lines, grads, cfg, share=want[:, 1]), refine.significant(lines, grads, cfg)
    )


def test_refine_pass_is_position_then_endpoints(box_image):
    """One pass on both threads' shares (more segments than MIN_CHUNK per thread) gives the
    segments of the two steps called one after the other."""
    from elsd_core.inference import refine

    rng = np.random.default_rng(0)
    start = rng.uniform([100, 90], [300, 210], (300, 2))
    lines = np.stack([start, start + rng.uniform(-40, 40, (300, 2))], 1).astype(np.float32)
    grads = image_gradients(box_image)
    wide = dataclasses.replace(CFG, radius=2.0)
    want = refine.refine_endpoints(refine.refine_position(lines, grads, wide), grads, CFG)
    np.testing.assert_array_equal(refine.refine_pass(lines, grads, CFG, wide), want)
    assert not np.array_equal(want, lines)


def test_contrast_adapted_lowers_the_gradient_tests_to_the_image_percentile():
    from elsd_core.inference.refine import contrast_adapted

    grads = np.zeros((13, 13, 2), np.int16)
    grads[1:11, 1:11, 0] = np.arange(100).reshape(10, 10)  # |d/dx| 0..99, d/dy 0
    cfg = dataclasses.replace(CFG, gradient_contrast=0.5, gradient_percentile=100.0)
    out = contrast_adapted(cfg, grads)
    assert (out.score_gradient, out.nfa_gradient) == (48.0, 49.5)  # min(48, 49.5), min(64, 49.5)
    assert contrast_adapted(CFG, grads) is CFG  # 0: the fixed tests


def test_contrast_adaptive_tests_keep_a_faint_edge(box_image):
    from elsd_core.inference.refine import refine_detections

    faint = np.dstack([(box_image.astype(np.int16) - 40) // 10 + 60] * 3).astype(np.uint8)
    lines = np.array([[[120.0, 149.5], [280.0, 149.5]]], np.float32)  # the top edge
    cfg = dataclasses.replace(CFG, passes=0, nfa_log_p=5.0)
    assert len(refine_detections(faint, lines, np.array([0.5]), cfg)[0]) == 0
    adaptive = dataclasses.replace(cfg, gradient_contrast=1.0)
    assert len(refine_detections(faint, lines, np.array([0.5]), adaptive)[0]) == 1
    # on the sharp original the fixed test already passes and the adapted one agrees
    sharp = np.dstack([box_image] * 3)
    assert len(refine_detections(sharp, lines, np.array([0.5]), adaptive)[0]) == 1


def test_a_contrario_counts_nine_tenths_of_the_length():
    """n = round(0.9 L) points, k = round(share x n) aligned; with p = 11.25 / 180 = 1/16
    and 10 ** -5: 18 of 90 is likelier than that by chance (P[Bin(90, 1/16) >= 18] =
    1.02e-5), 19 of 90 is not; 20 of 100 (n = L) would be."""
    from scipy.special import bdtrc

    from elsd_core.inference.refine import aligned_counts, significant

    n, k = aligned_counts(np.array([1.0, 0.5, 0.2, 0.0]), np.array([10.0, 100.0, 100.0, 0.4]))
    assert n.tolist() == [9, 90, 90, 1] and k.tolist() == [9, 45, 18, 0]
    assert bdtrc(17, 90, 1 / 16) > 1e-5 > bdtrc(18, 90, 1 / 16) and bdtrc(19, 100, 1 / 16) < 1e-5
    lines = np.array([[[0.0, 0.0], [100.0, 0.0]]] * 2, np.float32)
    cfg = RefineConfig(nfa_log_p=5.0, nfa_align_deg=11.25)
    assert significant(lines, None, cfg, share=np.array([0.2, 0.21])).tolist() == [False, True]
