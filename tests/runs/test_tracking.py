"""``track_video``: the lines of a video's frames in a features file tracked into a tracks file."""

from __future__ import annotations

import numpy as np
import pytest

from elsd_core.inference.params import ParameterError
from elsd_core.io.errors import MissingDescriptorsError, ResultsFileError
from elsd_core.io.h5 import ResultsFile
from elsd_core.runs.tracking import TrackSummary, read_tracks, track_video


def _frames(path, video="clip.mp4", n=3, descriptors=True, seed=0):
    """``n`` frames of 5 lines whose descriptors stay the same (so every line keeps its id)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(5, 16)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    lines = rng.uniform(0, 32, (5, 2, 2)).astype(np.float32)
    ResultsFile(path).write_images(
        [
            {
                "key": f"{video}/{t:06d}",
                "lines": lines,
                "scores": np.ones(5, np.float32),
                "image_size": (32, 32),
                **({"descriptors": d} if descriptors else {}),
            }
            for t in range(n)
        ]
    )
    return path


def test_track_video(tmp_path):
    feats = _frames(tmp_path / "f.h5")
    s = track_video(feats, tmp_path / "t.h5", max_displacement=5.0)
    assert isinstance(s, TrackSummary)
    assert (s.video_key, len(s.frames), s.tracks, s.max_length) == ("clip.mp4", 3, 5, 3)
    ids = read_tracks(tmp_path / "t.h5", "clip.mp4")
    assert list(ids) == s.frames and all(v.dtype == np.int64 and v.shape == (5,) for v in ids.values())
    assert len({tuple(v) for v in ids.values()}) == 1


def test_track_video_refusals(tmp_path):
    feats = _frames(tmp_path / "f.h5")
    _frames(feats, video="other.mp4")
    with pytest.raises(ParameterError) as e:
        track_video(feats, tmp_path / "t.h5")
    assert e.value.param == "video_key" and "2 videos" in e.value.reason
    with pytest.raises(ResultsFileError, match=r"no frames of 'x.mp4'"):
        track_video(feats, tmp_path / "t.h5", "x.mp4")
    with pytest.raises(ParameterError) as e:
        track_video(feats, feats, "clip.mp4")
    assert e.value.param == "output"
    with pytest.raises(ResultsFileError, match="does not exist"):
        track_video(tmp_path / "none.h5", tmp_path / "t.h5")
    bare = _frames(tmp_path / "bare.h5", descriptors=False)
    with pytest.raises(MissingDescriptorsError, match="frames without descriptors"):
        track_video(bare, tmp_path / "t.h5")
    assert not (tmp_path / "t.h5").exists()
