import dataclasses

import numpy as np
import pytest
import torch

from elsd_core.inference.refine_kernels import _median, padded_gradients, walk_endpoint


def gradient_row(support: list[bool], strong: float = 100.0) -> np.ndarray:
    """A padded gradient whose row y = 5 has d/dy = ``strong`` at x = 6 + j where
    ``support[j]``, and 0 elsewhere."""
    gx = np.zeros((12, 24), np.int16)
    gy = np.zeros((12, 24), np.int16)
    for j, ok in enumerate(support):
        gy[5, 6 + j] = strong if ok else 0
    return padded_gradients(gx, gy)


T, F = True, False


@pytest.mark.parametrize(
    "support, expected",
    [
        ([F, T, T, F, T, F, F, F, T], 4),  # a gap of 3 after index 4 stops the walk there
        ([T, T, T, T, T, T, T, T, T], 8),  # all supported -> the outermost
        ([F, F, F, F, F, F, F, F, F], None),  # none -> the endpoint stays
        ([F, F, F, F, T, T, F, F, F], 5),  # leading misses do not stop the walk
        ([T, F, F, T, F, F, F, T, T], 3),  # a gap of 2 is bridged, 3 is not
    ],
)
def test_walk_endpoint_stops_at_the_first_gap(support, expected):
    # endpoint (10, 5), outwards +x, reach 4 px in 9 samples: sample j lies at x = 6 + j,
    # at signed distance j - 4 from the endpoint
    g = gradient_row(support)
    s = walk_endpoint(g, 10.0, 5.0, 1.0, 0.0, 0.0, 1.0, 4.0, 9, 50.0, 3, 0.0, 0.0)
    assert s == (0.0 if expected is None else expected - 4.0)


def test_walk_endpoint_alignment_and_band():
    g = gradient_row([T] * 9)
    g[1:, 1:, 0] = 200  # a strong gradient along the line everywhere: not aligned with the normal
    assert walk_endpoint(g, 10.0, 5.0, 1.0, 0.0, 0.0, 1.0, 4.0, 9, 50.0, 3, 0.0, 0.0) == 4.0
    assert walk_endpoint(g, 10.0, 5.0, 1.0, 0.0, 0.0, 1.0, 4.0, 9, 50.0, 3, 0.577, 0.0) == 0.0
    # the support lies 1 px beside the line: found only with a band of 1 px
    g = gradient_row([T] * 9)
    assert walk_endpoint(g, 10.0, 4.0, 1.0, 0.0, 0.0, 1.0, 4.0, 9, 50.0, 3, 0.0, 0.0) == 0.0
    assert walk_endpoint(g, 10.0, 4.0, 1.0, 0.0, 0.0, 1.0, 4.0, 9, 50.0, 3, 0.0, 1.0) == 4.0


def test_without_a_writable_cache_the_loops_still_compile(tmp_path):
    """Numba refuses ``cache=True`` when no cache location is writable (a read-only
    install and home): the kernels then compile uncached, with a warning."""
    import os
    import subprocess
    import sys

    from numba.core import config

    if not hasattr(config, "CACHE_LOCATOR_CLASSES"):
        pytest.skip("this Numba cannot override its cache locators")
    (tmp_path / "no_locator.py").write_text(
        "class Never:\n    @classmethod\n    def from_function(cls, py_func, path):\n        return None\n"
    )
    code = (
        "import warnings; warnings.simplefilter('error', RuntimeWarning)\n"
        "try:\n    import elsd_core.inference.refine_kernels\nexcept RuntimeWarning as w:\n"
        "    print('warned', 'NUMBA_CACHE_DIR' in str(w))\n"
        "warnings.simplefilter('ignore')\n"
        "import numpy as np, elsd_core.inference.refine_kernels as k\n"
        "g = k.padded_gradients(np.zeros((8, 8), np.int16), np.full((8, 8), 9, np.int16))\n"
        "import elsd_core.compiled as c\n"
        "print(c.CACHE_ON_DISK, k.walk_endpoint(g, 3.0, 3.0, 1.0, 0.0, 0.0, 1.0, 2.0, 5, 5.0, 3, 0.0, 0.0),\n"
        "      k.compiled_on_disk())\n"
    )
    env = dict(
        os.environ,
        NUMBA_CACHE_LOCATOR_CLASSES="no_locator.Never",
        PYTHONPATH=os.pathsep.join([str(tmp_path)] + sys.path),
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["warned", "True", "False", "2.0", "False"]


def test_support_shares_count_aligned_strong_gradient():
    from elsd_core.inference.refine_kernels import support_shares

    # A horizontal edge along row 10 from x = 0 to 19 (d/dy = 100), weaker (30) from 20 to 39.
    gx = np.zeros((24, 48), np.int16)
    gy = np.zeros((24, 48), np.int16)
    gy[10, :20] = 100
    gy[10, 20:40] = 30
    g = padded_gradients(gx, gy)
    lines = np.array(
        [
            [[2.0, 10.0], [17.0, 10.0]],  # on the strong part
            [[0.0, 10.0], [39.0, 10.0]],  # half strong, half weak
            [[22.0, 10.0], [38.0, 10.0]],  # on the weak part only
            [[5.0, 2.0], [5.0, 20.0]],
        ],
        np.float32,
    )  # across it: gradient along the segment
    # Two tests on the same samples: step 4's (48, 22.5 degrees) and a lower threshold
    # with no alignment test, which counts the weak part too (not the crossing segment:
    # the gradient along it has no component across it).
    share = support_shares(lines, g, 32, np.array([48.0, 20.0]), np.array([np.tan(np.deg2rad(22.5)), 0.0]))
    assert share.shape == (4, 2) and share.dtype == np.float32
    np.testing.assert_allclose(share[[0, 2, 3], 0], [1.0, 0.0, 0.0])
    assert 0.4 < share[1, 0] < 0.6
    np.testing.assert_allclose(share[:, 1], [1.0, 1.0, 1.0, 0.0])
    # each column is the share of a call with that test alone
    np.testing.assert_array_equal(support_shares(lines, g, 32, np.array([20.0]), np.array([0.0]))[:, 0], share[:, 1])


def test_compiled_on_disk_once_every_loop_has_run():
    from elsd_core.inference import refine_kernels as k

    g = padded_gradients(np.zeros((8, 8), np.int16), np.full((8, 8), 9, np.int16))
    lines = np.array([[[1.0, 1.0], [6.0, 5.0]]], np.float32)
    k.refine_position(lines, g, 4, np.array([-1.0, 0.0, 1.0], np.float32), 0.9)
    k.refine_endpoints(lines, g, 8, 0.6, 2.0, 0.5, 3, 0.0, 0.0)
    k.duplicate_mask(np.zeros((2, 2, 2)), 4.0)
    k.support_shares(lines, g, 4, np.array([1.0]), np.array([0.0]))
    k.clip_box(lines, 8.0, 8.0, 1.0)
    k.still_moving(lines, lines, 1.0, 0.6, 6.0, 48)
    # the other loops of CPU detection: the input resize and the regression at the peaks
    from elsd_core.inference.area_resize import resize_area_normalized
    from elsd_core.model.peak_regression import regress_at

    resize_area_normalized(np.zeros((80, 100, 3), np.uint8), (64, 64), np.zeros(3), np.ones(3))
    regress_at(
        torch.zeros(1, 4, 3, 3),
        torch.zeros(1, 2, dtype=torch.long),
        np.zeros((4, 4, 2, 4), np.float32),
        np.zeros(2, np.float32),
    )
    from elsd_core import compiled

    assert k.compiled_on_disk() is (True if compiled.CACHE_ON_DISK else False)


def test_compiled_clip_gives_the_geometry_clip():
    from elsd_core.geometry.lines import clip_segments
    from elsd_core.inference.refine import clip_lines

    rng = np.random.default_rng(0)
    lines = (rng.random((600, 2, 2)) * [200, 150] - 25).astype(np.float32)
    lines[:60, 1, 0] = lines[:60, 0, 0]  # vertical, some left or right of the box
    lines[60:120, 1, 1] = lines[60:120, 0, 1]  # horizontal
    lines[120:150, 1] = lines[120:150, 0]  # points
    lines[150:160, :, 0] = -3.0  # outside, parallel to a side
    lines = np.round(lines * 2) / 2  # endpoints exactly on the box's sides too
    for min_length in (0.0, 1.0, 20.0):
        want, keep = clip_segments(lines, (160, 120), min_length)
        got, got_keep = clip_lines(lines, (160, 120), min_length)
        np.testing.assert_array_equal(got_keep, keep)
        np.testing.assert_allclose(got, want, atol=1e-4)
        assert got.dtype == np.float32 and 0 < len(got) < len(lines)
    got, got_keep = clip_lines(np.zeros((0, 2, 2)), (160, 120))
    assert got.shape == (0, 2, 2) and got_keep.shape == (0,)


@pytest.mark.parametrize("n", [1, 2, 3, 12, 16])
def test_median_is_numpys(n):
    rng = np.random.default_rng(n)
    for _ in range(50):
        v = np.round(rng.standard_normal(n) * 2) / 2  # ties included
        scratch = np.empty(n)
        assert _median(v, scratch) == np.median(v)
        assert np.array_equal(scratch, np.sort(v))  # the scratch holds the sorted values
    v = np.array([3.0, np.nan, 1.0, 2.0])  # a NaN sorts last, as in np.sort
    scratch = np.empty(4)
    assert _median(v, scratch) == 2.5
    assert np.array_equal(scratch, np.sort(v), equal_nan=True)


def test_still_moving_is_the_numpy_test():
    """refine_passes' settle test, compiled: the same booleans as the NumPy expression it
    replaced, also for changes one float32 step either side of the threshold."""
    from elsd_core.inference.refine import endpoint_step
    from elsd_core.inference.refine_kernels import still_moving
    from elsd_core.model.config import RefineConfig

    rng = np.random.default_rng(0)
    cfg = RefineConfig(settle=1.0, extend=0.6, min_extend=6.0, end_samples=48)
    old = (rng.random((500, 2, 2)) * 700).astype(np.float32)
    threshold = cfg.settle * endpoint_step(old, cfg)
    cases = [old + (rng.standard_normal(old.shape) * 2).astype(np.float32), old.copy()]
    for toward in (-np.inf, np.inf):
        near = old.copy()
        near[:, 1, 1] = np.nextafter(old[:, 1, 1] + threshold, np.float32(toward))
        cases.append(near)
    for new in cases:
        want = np.abs(new - old).max((1, 2)) >= threshold
        got = still_moving(new, old, cfg.settle, cfg.extend, cfg.min_extend, cfg.end_samples)
        np.testing.assert_array_equal(got, want)
    assert 0 < still_moving(cases[0], old, 1.0, 0.6, 6.0, 48).sum() < len(old)


def _rows(values: dict, width: int = 48, height: int = 24, columns=slice(None)) -> np.ndarray:
    """A float32 padded gradient with d/dy = ``values[y]`` on row y (over ``columns``)."""
    gx = np.zeros((height, width), np.float32)
    gy = np.zeros((height, width), np.float32)
    for y, v in values.items():
        gy[y, columns] = v
    return padded_gradients(gx, gy)


def test_position_peak_is_sub_pixel_in_steps_of_radius_step():
    """Rows 10, 11, 12 have d/dy = 60, 100, 80; from a segment on y = 10 the offsets
    -3..3 in steps of 0.5 sample (bilinearly) 60, 80, 100, 90, 80 at y = 10 .. 12. The
    peak is at offset 1 with neighbours 80 and 90: the parabola's vertex lies
    0.5 (80 - 90) / (80 - 200 + 90) = 1/6 of a step beyond, a step being 0.5 px:
    y = 11 + 1/12."""
    from elsd_core.inference.refine import refine_position
    from elsd_core.model.config import RefineConfig

    g = _rows({10: 60.0, 11: 100.0, 12: 80.0})
    lines = np.array([[[4.0, 10.0], [40.0, 10.0]]], np.float32)
    cfg = RefineConfig(enabled=True, radius=3.0, radius_step=0.5)
    out = refine_position(lines, g, cfg)
    np.testing.assert_allclose(out[0], [[4.0, 11 + 1 / 12], [40.0, 11 + 1 / 12]], atol=1e-4)
    # with steps of 1 px the neighbours are 60 and 80: 0.5 (60 - 80) / (60 - 200 + 80) = 1/6 px
    out = refine_position(lines, g, dataclasses.replace(cfg, radius_step=1.0))
    np.testing.assert_allclose(out[0], [[4.0, 11 + 1 / 6], [40.0, 11 + 1 / 6]], atol=1e-4)


def test_position_fit_leaves_out_points_off_the_median_offset():
    """An edge on row 10 for x < 30 and a stronger one on row 12 from x = 30 on. From a
    segment on y = 10.5, 12 of its 16 points find row 10 (offset -0.5) and 4 find row 12
    (offset 1.5, 2 px from the median): the fit through the 12 is y = 10."""
    from elsd_core.inference.refine import refine_position
    from elsd_core.model.config import RefineConfig

    gx = np.zeros((24, 48), np.float32)
    gy = np.zeros((24, 48), np.float32)
    gy[10, :30] = 100.0
    gy[12, 30:] = 150.0
    g = padded_gradients(gx, gy)
    lines = np.array([[[0.0, 10.5], [40.0, 10.5]]], np.float32)
    out = refine_position(
        lines, g, RefineConfig(enabled=True, samples=16, radius=3.0, radius_step=0.5, max_turn_deg=10.0)
    )
    np.testing.assert_allclose(out[0], [[0.0, 10.0], [40.0, 10.0]], atol=1e-4)


def test_endpoint_search_reaches_at_least_min_extend():
    """A 4 px segment on an edge from x = 2 to 40: with extend 0.5 its search would reach
    2 px; min_extend 6 makes it 6 px (13 samples, 1 px apart), so both endpoints move out
    by 6 px."""
    from elsd_core.inference.refine import refine_endpoints
    from elsd_core.model.config import RefineConfig

    g = _rows({5: 100.0}, columns=slice(2, 41))
    lines = np.array([[[12.0, 5.0], [16.0, 5.0]]], np.float32)
    cfg = RefineConfig(enabled=True, extend=0.5, min_extend=6.0, end_samples=13, gap=3)
    np.testing.assert_allclose(refine_endpoints(lines, g, cfg)[0], [[6.0, 5.0], [22.0, 5.0]], atol=1e-5)
    # a long one reaches extend x length: 20 px -> 10 px (21 samples)
    lines = np.array([[[12.0, 5.0], [32.0, 5.0]]], np.float32)
    cfg = dataclasses.replace(cfg, end_samples=21)
    np.testing.assert_allclose(refine_endpoints(lines, g, cfg)[0], [[2.0, 5.0], [40.0, 5.0]], atol=1e-5)
