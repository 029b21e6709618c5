import cv2
import numpy as np
import pytest

from elsd_core.inference.area_resize import area_taps, resize_area_normalized

SHIFT = np.array([10.0, 20.0, 30.0], np.float32)
SCALE = np.array([0.5, 0.25, 2.0], np.float32)


@pytest.mark.parametrize("n_in, n_out", [(640, 512), (480, 320), (97, 40), (8, 8), (9, 3), (5, 1)])
def test_area_taps_cover_each_output_cell_once(n_in, n_out):
    first, weight = area_taps(n_in, n_out)
    np.testing.assert_allclose(weight.sum(axis=1), 1.0, atol=1e-6)
    index = first[:, None] + np.arange(weight.shape[1])
    assert first.min() >= 0 and index.max() < n_in  # every tap read inside the axis
    # every input pixel's weights over the outputs add up to n_out / n_in
    per_input = np.bincount(index[weight > 0], weight[weight > 0], minlength=n_in)
    np.testing.assert_allclose(per_input, n_out / n_in, atol=1e-5)


def test_area_taps_refuse_upscaling():
    with pytest.raises(ValueError, match="n_out <= n_in"):
        area_taps(10, 11)


def levels(out: np.ndarray) -> np.ndarray:
    """The 8-bit values behind a normalized output."""
    return np.rint(out / SCALE + SHIFT)


@pytest.mark.parametrize(
    "shape, size",
    [
        ((480, 640), (512, 384)),
        ((480, 640), (448, 320)),
        ((61, 97), (40, 31)),
        ((64, 64), (32, 32)),
        ((200, 300), (250, 150)),
        ((99, 30), (10, 33)),
        ((480, 640), (640, 360)),
        ((50, 2000), (300, 40)),
        ((7, 5), (1, 1)),
        ((384, 512), (384, 288)),
    ],
)
def test_equals_opencv_area_resize_normalized(rng, shape, size):
    img = rng.integers(0, 256, shape + (3,), dtype=np.uint8)
    img[: shape[0] // 2] = cv2.GaussianBlur(img[: shape[0] // 2], (7, 7), 2)  # smooth half
    want = cv2.resize(img, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    got = resize_area_normalized(img, size, SHIFT, SCALE)
    assert got.shape == (size[1], size[0], 3) and got.dtype == np.float32
    np.testing.assert_array_equal(levels(got), want)  # OpenCV's 8-bit values, bit for bit
    np.testing.assert_allclose(got, (want - SHIFT) * SCALE, atol=1e-5)


def test_two_threads_give_the_one_thread_result(rng, monkeypatch):
    from elsd_core.inference import workers

    img = rng.integers(0, 256, (200, 300, 3), dtype=np.uint8)
    both = resize_area_normalized(img, (250, 150), SHIFT, SCALE)
    monkeypatch.setattr(workers, "worker_pool", lambda: None)
    np.testing.assert_array_equal(resize_area_normalized(img, (250, 150), SHIFT, SCALE), both)


def test_rejects_other_images():
    with pytest.raises(ValueError, match="uint8"):
        resize_area_normalized(np.zeros((20, 20, 3), np.float32), (10, 10), SHIFT, SCALE)
    with pytest.raises(ValueError, match="n_out <= n_in"):
        resize_area_normalized(np.zeros((20, 20, 3), np.uint8), (30, 10), SHIFT, SCALE)


def test_writes_into_a_given_array_of_the_output_shape_only(rng):
    img = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    out = np.full((32, 40, 3), np.nan, np.float32)
    assert resize_area_normalized(img, (40, 32), SHIFT, SCALE, out=out) is out
    np.testing.assert_array_equal(out, resize_area_normalized(img, (40, 32), SHIFT, SCALE))
    for bad in (
        np.empty((32, 41, 3), np.float32),
        np.empty((32, 40, 3), np.float64),
        np.empty((32, 80, 3), np.float32)[:, ::2],
    ):  # a strided view
        with pytest.raises(ValueError, match="C-contiguous"):
            resize_area_normalized(img, (40, 32), SHIFT, SCALE, out=bad)


def test_equals_opencv_on_a_bundled_photo():
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "examples" / "facade_1.png"
    img = np.ascontiguousarray(cv2.imread(str(path))[:, :, ::-1])
    h, w = img.shape[:2]
    for size in ((w * 4 // 5, h * 4 // 5), (w * 7 // 10, h * 2 // 3)):
        want = cv2.resize(img, size, interpolation=cv2.INTER_AREA).astype(np.float32)
        np.testing.assert_array_equal(levels(resize_area_normalized(img, size, SHIFT, SCALE)), want)
