import dataclasses

import numpy as np

from elsd_core.train.config import DataConfig
from elsd_core.train.data import TrainSamples


def _source(i):
    img = np.full((64, 64, 3), 90, np.uint8)
    img[:, 32:] = 200  # one vertical edge, x = 31.5
    return img, np.array([[[31.5, 0.0], [31.5, 63.0]]], np.float32)


def test_clutter_probability_controls_the_augmentation():
    cfg = DataConfig(flips=False, rotate=False, photometric=False, pairs=False)
    plain = TrainSamples(_source, 8, 64, cfg, augment=True, pairs=False)
    cluttered = TrainSamples(_source, 8, 64, dataclasses.replace(cfg, clutter=1.0), augment=True, pairs=False)
    visible = 0.0
    for i in range(8):
        a, b = plain[i], cluttered[i]
        np.testing.assert_array_equal(a["image0"], _source(0)[0])
        assert (b["image0"] != a["image0"]).any()
        # the visible pieces of the edge stay on it
        assert b["lines0"].shape[1:] == (2, 2)
        np.testing.assert_allclose(b["lines0"][..., 0], 31.5, atol=0.5)
        visible += np.abs(b["lines0"][:, 1, 1] - b["lines0"][:, 0, 1]).sum()
    assert 0 < visible < 8 * 63  # some of the edge is hidden, some is not
