"""The torch-free input batch (elsd_core.inference.preprocess.cpu_batch)."""

import numpy as np
import pytest

from elsd_core.inference.preprocess import cpu_batch, normalized_batch, resized, shape_groups
from elsd_core.model.config import preset


@pytest.mark.parametrize("shape", [(480, 640), (301, 517), (256, 256), (200, 90), (64, 96), (1000, 700)])
@pytest.mark.parametrize("normalized", [False, True])
def test_cpu_batch_is_opencvs_resize_bit_for_bit(shape, normalized):
    """Downscaled photos take the compiled pixel-area pass, the others OpenCV: the values
    of cv2.resize then ``/ 255`` (or the normalization) either way."""
    cfg = preset("tiny")
    image = np.random.default_rng(shape[0]).integers(0, 256, (*shape, 3), dtype=np.uint8)
    got, sizes = cpu_batch([image], cfg, normalized)
    small = np.stack(resized([image], cfg.input_shape(shape[1], shape[0])))
    want = normalized_batch(small) if normalized else small.astype(np.float32) / np.float32(255.0)
    assert sizes == [(shape[1], shape[0])] and got.dtype == np.float32
    if normalized:  # the compiled pass normalizes with its own float32 arithmetic
        np.testing.assert_allclose(got, want, atol=1e-5)
    else:
        np.testing.assert_array_equal(got, want)


def test_shape_groups_keep_the_order_of_first_appearance():
    cfg = preset("mbv2")  # aspect-kept input: a portrait and a landscape photo differ
    images = [np.zeros((480, 640)), np.zeros((640, 480)), np.zeros((470, 640)), np.zeros((640, 480))]
    assert shape_groups(images, cfg) == [[0, 2], [1, 3]]
