"""The NumPy decoding (onnxruntime backend) gives the PyTorch decoding's segments."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from elsd_core.inference import decode as torch_decode
from elsd_core.inference import decode_numpy as np_decode
from elsd_core.model.config import DecodeConfig


def _maps(rng, b=2, h=37, w=52):
    return {
        "mid_logits": rng.normal(0, 3, (b, 1, h, w)).astype(np.float32),
        "cen_logits": rng.normal(0, 3, (b, 1, h, w)).astype(np.float32),
        "angle": rng.random((b, 1, h, w)).astype(np.float32),
        "length": (0.3 * rng.random((b, 1, h, w))).astype(np.float32),
        "offset": rng.normal(0, 1, (b, 2, h, w)).astype(np.float32),
    }


@pytest.mark.parametrize(
    "cfg, length_norm",
    [
        (DecodeConfig(centerness_power=0.0, threshold=0.05), 0.0),
        (DecodeConfig(centerness_power=0.5, threshold=0.05, max_lines=60), 128.0),
        (DecodeConfig(centerness_power=0.5, line_nms=1.5, threshold=0.05), 0.0),
        (DecodeConfig(centerness_power=0.0, line_nms=1.0, max_lines=40, threshold=0.0), 64.0),
    ],
)
def test_decode_matches_torch(rng, cfg, length_norm):
    maps = _maps(rng)
    want = torch_decode.decode({k: torch.from_numpy(v) for k, v in maps.items()}, cfg, length_norm)
    got = np_decode.decode(maps, cfg, length_norm)
    assert got["lines"].dtype == np.float32 and got["scores"].dtype == np.float32
    np.testing.assert_array_equal(got["valid"], want["valid"].numpy())
    for b in range(2):
        valid = got["valid"][b]
        assert valid.sum() > 10
        np.testing.assert_array_equal(got["index"][b][valid], want["index"][b][valid].numpy())
        np.testing.assert_allclose(got["scores"][b][valid], want["scores"][b][valid].numpy(), atol=1e-6)
        np.testing.assert_allclose(got["lines"][b][valid], want["lines"][b][valid].numpy(), atol=1e-4)


@pytest.mark.parametrize("kernel", [1, 3, 5])
def test_max_filter_equals_max_pool(kernel):
    x = np.random.default_rng(kernel).random((3, 2, 17, 23)).astype(np.float32)
    x[1, 1, 8:11, 8:11] = 2.0  # ties on a plateau
    want = F.max_pool2d(torch.from_numpy(x), kernel, stride=1, padding=kernel // 2).numpy()
    np.testing.assert_array_equal(np_decode.max_filter(x, kernel), want)
    with pytest.raises(ValueError, match="odd"):
        np_decode.max_filter(x, 4)


def test_top_k_is_descending_with_ties_by_index():
    row = np.array([[0.1, 0.5, 0.0, 0.5, 0.9, 0.5, 0.0]], np.float32)
    values, index = np_decode.top_k(row, 4)
    np.testing.assert_array_equal(index, [[4, 1, 3, 5]])
    np.testing.assert_array_equal(values, row[:, [4, 1, 3, 5]])
    values, index = np_decode.top_k(row, 3)  # the cut falls among the ties: the lower indices
    np.testing.assert_array_equal(index, [[4, 1, 3]])
    _, index = np_decode.top_k(row, 7)
    np.testing.assert_array_equal(index, [[4, 1, 3, 5, 0, 2, 6]])


def test_ncs_needs_the_centerness_map():
    with pytest.raises(ValueError, match="centerness"):
        np_decode.ncs_score(np.zeros((1, 1, 4, 4), np.float32), None, 0.5)
    np.testing.assert_array_equal(np_decode.sigmoid(np.array([-1e4, 0.0, 1e4], np.float32)), [0.0, 0.5, 1.0])
