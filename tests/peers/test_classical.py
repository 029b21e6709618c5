from __future__ import annotations

import numpy as np
import pytest

from elsd_core.peers.classical import fld, lsd, make_baseline


def scene(rng):
    img = (rng.random((200, 300)) * 20 + 100).astype(np.uint8)
    img[20:180, 150:] += 80  # long, strong vertical edges
    img[60:75, 30:50] -= 45  # a small, weaker box
    return np.repeat(img[..., None], 3, 2)


def test_lsd_score_is_minus_log10_nfa(rng):
    lines, scores = lsd(scene(rng))
    assert lines.dtype == np.float32 and lines.shape[1:] == (2, 2) and len(scores) == len(lines)
    # -log10(NFA) > 0 for every kept segment, and the strongest segment is the long edge
    assert (scores > 0).all()
    best = lines[np.argmax(scores)]
    assert abs(best[0, 0] - 150) < 2 and abs(best[1, 0] - 150) < 2
    assert np.hypot(*(best[1] - best[0])) > 100
    length = np.hypot(*(lines[:, 1] - lines[:, 0]).T)
    assert scores[length > 100].min() > scores[length < 30].max()


def test_fld_score_is_length(rng):
    lines, scores = fld(scene(rng))
    assert len(lines) > 0
    np.testing.assert_allclose(scores, np.hypot(*(lines[:, 1] - lines[:, 0]).T), rtol=1e-5)


@pytest.mark.parametrize("name", ["lsd", "fld"])
def test_blank_image_gives_empty(name):
    lines, scores = make_baseline(name)(np.full((64, 64, 3), 128, np.uint8))
    assert lines.shape == (0, 2, 2) and scores.shape == (0,)
