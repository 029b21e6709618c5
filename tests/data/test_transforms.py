import cv2
import numpy as np

from elsd_core.data.transforms import flip_rotate, photometric, resize_sample


def drawn(size=64):
    img = np.zeros((size, size, 3), np.uint8)
    lines = np.array([[[5, 10], [40, 12]], [[50, 5], [52, 60]]], np.float32)
    for (x1, y1), (x2, y2) in lines:
        cv2.line(img, (int(x1), int(y1)), (int(x2), int(y2)), (255, 255, 255), 1)
    return img, lines


def on_lines(img, lines):
    """Mean brightness of the pixels under each line (sampled at integer positions)."""
    t = np.linspace(0, 1, 50)[:, None]
    vals = []
    for a, b in lines:
        p = np.rint(a * (1 - t) + b * t).astype(int)
        vals.append(img[p[:, 1], p[:, 0], 0].mean())
    return np.array(vals)


def test_flip_rotate_keeps_lines_on_image_content():
    img, lines = drawn()
    assert on_lines(img, lines).min() > 200
    for seed in range(12):
        out, l2 = flip_rotate(img, lines, np.random.default_rng(seed))
        assert out.shape == img.shape
        assert on_lines(out, l2).min() > 200, seed


def test_resize_and_photometric():
    img, lines = drawn(64)
    out, l2 = resize_sample(img, lines, 128)
    assert out.shape == (128, 128, 3)
    np.testing.assert_allclose(l2, (lines + 0.5) * 2 - 0.5)
    p = photometric(img, np.random.default_rng(0))
    assert p.shape == img.shape and p.dtype == np.uint8 and not np.array_equal(p, img)
