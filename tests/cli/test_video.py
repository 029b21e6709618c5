"""Video input end to end (detect per frame, --every, resume, overlays) and line tracks
(hand-built features with known tracks, gating, and a synthetic moving camera)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from image_factory import scene

W, H = 128, 96


def write_video(path, frames) -> None:
    import cv2

    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (W, H))
    assert vw.isOpened()
    for rgb in frames:
        vw.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    vw.release()


def moving_rectangles(n: int = 10) -> list[np.ndarray]:
    import cv2

    out = []
    for t in range(n):
        img = np.full((H, W, 3), 40, np.uint8)
        cv2.rectangle(img, (10 + 3 * t, 15), (60 + 3 * t, 70), (200, 120, 60), -1)
        cv2.rectangle(img, (70 - 2 * t, 30 + t), (115 - 2 * t, 85), (60, 200, 220), -1)
        out.append(img)
    return out


def moving_camera(n: int = 8, step: int = 3) -> list[np.ndarray]:
    """A wider drawn scene seen through a window that pans ``step`` px per frame."""
    big = scene(W + n * step, H, seed=4)
    return [np.ascontiguousarray(big[:, t * step : t * step + W]) for t in range(n)]


def test_video_detect_every_resume_overlays(tmp_path, runner, fast_args):
    from elsd_cli.app import app
    from elsd_core.io.h5 import image_keys, open_results, read_features
    from elsd_core.runs.video import video_info

    clip = tmp_path / "clip.mp4"
    write_video(clip, moving_rectangles(10))
    out = tmp_path / "out.h5"
    r = runner.invoke(app, ["detect", str(clip), "-o", str(out), "--every", "3", *fast_args])
    assert r.exit_code == 0, r.output
    with open_results(out) as f:
        assert image_keys(f) == [f"clip.mp4/{i:06d}" for i in (0, 3, 6, 9)]
        feats = read_features(f, "clip.mp4/000003")
    assert feats["image_size"] == (W, H) and len(feats["lines"]) == 12
    assert (feats["lines"] >= -0.5).all() and (feats["lines"][..., 0] <= W - 0.5).all()

    ov = tmp_path / "ov" / "lines.mp4"
    r = runner.invoke(
        app,
        [
            "detect",
            str(clip),
            "-o",
            str(out),
            *fast_args,
            "--overlay-video",
            str(ov),
            "--overlay-dir",
            str(tmp_path / "png"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "6 frames processed, 4 already in the file" in r.output
    with open_results(out) as f:
        assert len(image_keys(f)) == 10
    # The overlay video covers every frame in the file, also those of the first run; so
    # do the PNGs: those of the first run's frames are drawn from their stored lines.
    assert video_info(ov).frames == 10 and video_info(ov).size == (W, H)
    assert sorted(p.name for p in (tmp_path / "png" / "clip.mp4").iterdir()) == [f"{i:06d}.png" for i in range(10)]
    assert "overlays: 10 written (4 of frames already in the file)" in r.output


def test_video_usage_errors(tmp_path, runner, fast_args, folder):
    from elsd_cli.app import app

    clip = tmp_path / "clip.mp4"
    write_video(clip, moving_rectangles(3))
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video")
    r = runner.invoke(app, ["detect", str(clip), str(folder / "a.png"), "-o", str(tmp_path / "x.h5")])
    assert r.exit_code == 2 and "separate runs" in r.output
    r = runner.invoke(app, ["detect", str(bad), "-o", str(tmp_path / "x.h5"), *fast_args])
    assert r.exit_code == 2 and "bad.mp4" in r.output
    r = runner.invoke(app, ["detect", str(folder), "-o", str(tmp_path / "x.h5"), "--every", "2"])
    assert r.exit_code == 2 and "video" in r.output
    r = runner.invoke(app, ["detect", str(tmp_path / "none*.mp4"), "-o", str(tmp_path / "x.h5")])
    assert r.exit_code == 2 and "no videos match" in r.output


def test_video_glob_pattern(tmp_path, runner, fast_args):
    from elsd_cli.app import app
    from elsd_core.io.h5 import image_keys, open_results

    (tmp_path / "clips").mkdir()
    for name in ("b.mp4", "a.mp4"):
        write_video(tmp_path / "clips" / name, moving_rectangles(2))
    out = tmp_path / "out.h5"
    r = runner.invoke(app, ["detect", str(tmp_path / "clips" / "*.mp4"), "-o", str(out), *fast_args])
    assert r.exit_code == 0, r.output
    assert "2 video(s), 4 frames processed" in r.output
    with open_results(out) as f:
        assert sorted(image_keys(f)) == [f"{v}.mp4/00000{i}" for v in "ab" for i in (0, 1)]


def test_video_overwrite_keeps_every_video_of_the_run(tmp_path, runner, fast_args):
    from elsd_cli.app import app
    from elsd_core.io.h5 import image_keys, open_results

    for name in ("a.mp4", "b.mp4"):
        write_video(tmp_path / name, moving_rectangles(2))
    out = tmp_path / "out.h5"
    args = ["detect", str(tmp_path / "a.mp4"), str(tmp_path / "b.mp4"), "-o", str(out), *fast_args]
    assert runner.invoke(app, args).exit_code == 0
    r = runner.invoke(app, [*args, "--max-lines", "5", "--overwrite"])
    assert r.exit_code == 0, r.output
    assert "4 frames processed, 0 already in the file" in r.output
    with open_results(out) as f:
        assert len(image_keys(f)) == 4  # b.mp4 did not drop a.mp4's frames


def test_video_bad_usage_creates_nothing(tmp_path, runner, fast_args):
    from elsd_cli.app import app

    clip = tmp_path / "clip.mp4"
    write_video(clip, moving_rectangles(2))
    (tmp_path / "a_file").write_text("x")
    out = tmp_path / "new" / "x.h5"
    for extra in (["--model", "nosuch"], [*fast_args, "--overlay-dir", str(tmp_path / "a_file" / "ov")]):
        r = runner.invoke(app, ["detect", str(clip), "-o", str(out), *extra])
        assert r.exit_code == 2 and not (tmp_path / "new").exists(), r.output


# ----------------------------------------------------------------------------- tracks


def known_tracks(n_frames: int = 6, seed: int = 0):
    """Features of a sequence with known line identities: 8 lines translating 3 px per
    frame with noisy descriptors, line 5 gone from frame 2 on, a new line from frame 3,
    a random order per frame. Returns ``(frames, true_ids)``."""
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(9, 16)).astype(np.float32)
    start = rng.uniform(10, 100, size=(9, 2, 2)).astype(np.float32)
    frames, truth = [], []
    for t in range(n_frames):
        ids = [i for i in range(8) if not (i == 5 and t >= 2)] + ([8] if t >= 3 else [])
        ids = list(rng.permutation(ids))
        desc = base[ids] + 0.1 * rng.normal(size=(len(ids), 16)).astype(np.float32)
        desc /= np.linalg.norm(desc, axis=1, keepdims=True)
        lines = start[ids] + np.float32(3 * t) * np.array([1, 0.5], np.float32)
        frames.append({"lines": lines, "scores": np.ones(len(ids), np.float32), "descriptors": desc})
        truth.append(np.array(ids))
    return frames, truth


def assert_tracks_follow(track_ids, truth) -> None:
    """Same true line <=> same track id, over the whole sequence; ids never reused."""
    seen: dict[int, int] = {}
    for ids, true in zip(track_ids, truth):
        assert len(set(ids.tolist())) == len(ids)
        for tid, gt in zip(ids.tolist(), true.tolist()):
            assert seen.setdefault(tid, gt) == gt
    by_truth = {}
    for ids, true in zip(track_ids, truth):
        for tid, gt in zip(ids.tolist(), true.tolist()):
            by_truth.setdefault(gt, set()).add(tid)
    assert all(len(v) == 1 for v in by_truth.values()), by_truth


def test_track_lines_known_tracks():
    from elsd_core.runs.tracking import track_lines, track_stats

    frames, truth = known_tracks()
    ids, links = track_lines(frames)
    assert_tracks_follow(ids, truth)
    assert len(links) == len(frames) - 1
    st = track_stats(ids)
    assert st == {"tracks": 9, "mean_length": pytest.approx((7 * 6 + 2 + 3) / 9), "max_length": 6}


def tracks_with_a_gap():
    """known_tracks(7) with line 2 missed in frames 2 and 3 (occluded, or below the
    threshold) and back in frame 4."""
    frames, truth = known_tracks(n_frames=7)
    for t in (2, 3):
        keep = truth[t] != 2
        frames[t] = {k: v[keep] for k, v in frames[t].items()}
        truth[t] = truth[t][keep]
    return frames, truth


def test_bridge_resumes_a_track_that_missed_frames():
    from elsd_core.runs.tracking import track_lines

    frames, truth = tracks_with_a_gap()

    def id_of_line2(ids, t):
        return int(ids[t][truth[t] == 2][0])

    ids, _ = track_lines(frames)
    assert id_of_line2(ids, 1) != id_of_line2(ids, 4)  # without bridging: a new track
    ids, _ = track_lines(frames, bridge=1)
    assert id_of_line2(ids, 1) != id_of_line2(ids, 4)  # a 2-frame gap is too long for 1
    ids, _ = track_lines(frames, bridge=2, max_displacement=30)
    assert_tracks_follow(ids, truth)  # one id per true line over the whole sequence
    ids, _ = track_lines(frames, bridge=2)
    assert_tracks_follow(ids, truth)


def test_max_displacement_resolves_repeated_structure():
    from elsd_core.runs.tracking import link_frames

    # Two lines look alike (windows of a facade); line 0's descriptor in frame 1 is even
    # closer to line 1's in frame 0. Only position tells them apart.
    a, b = np.eye(4, dtype=np.float32)[:2]
    mix = (a + 0.2 * b) / np.linalg.norm(a + 0.2 * b)
    mix2 = (b + 0.2 * a) / np.linalg.norm(b + 0.2 * a)
    f0 = {"descriptors": np.stack([a, b]), "lines": np.array([[[10, 10], [10, 40]], [[80, 10], [80, 40]]], np.float32)}
    f1 = {"descriptors": np.stack([mix2, mix]), "lines": f0["lines"] + np.array([2, 1], np.float32)}
    m, _ = link_frames(f0, f1)
    assert m.tolist() == [1, 0]  # appearance alone swaps them
    m, s = link_frames(f0, f1, max_displacement=10)
    assert m.tolist() == [0, 1] and np.allclose(s, 0.2 / np.sqrt(1.04))
    m, _ = link_frames(f0, f1, max_displacement=1)
    assert m.tolist() == [-1, -1]


def test_cli_track_hand_built_features(tmp_path, runner):
    from elsd_cli.app import app
    from elsd_core.io.h5 import ResultsFile, open_results, read_matches
    from elsd_core.runs.tracking import read_tracks

    frames, truth = known_tracks()
    feats = tmp_path / "feats.h5"
    rf = ResultsFile(feats)
    rf.write_images([{"key": f"cam.mp4/{2 * t:06d}", "image_size": (W, H), **fr} for t, fr in enumerate(frames)])
    rf.write_images([{"key": "other.png", "image_size": (W, H), **frames[0]}])
    out = tmp_path / "tracks.h5"
    r = runner.invoke(app, ["match", "--track", "--features", str(feats), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "6 frames, 9 tracks" in r.output
    tracks = read_tracks(out, "cam.mp4")
    assert list(tracks) == [f"cam.mp4/{2 * t:06d}" for t in range(6)]
    assert_tracks_follow(list(tracks.values()), truth)
    keys = list(tracks)
    with open_results(out) as f:  # consecutive pairs, consistent with the ids
        for k0, k1 in itertools.pairwise(keys):
            m, _ = read_matches(f, k0, k1)
            ok = m >= 0
            assert (tracks[k1][m[ok]] == tracks[k0][ok]).all()
    # Running again replaces the tracks (no duplicates, same result).
    r = runner.invoke(app, ["match", "--track", "--features", str(feats), "-o", str(out), "--video-key", "cam.mp4"])
    assert r.exit_code == 0 and list(read_tracks(out, "cam.mp4")) == keys
    r = runner.invoke(app, ["match", "--track", "--features", str(feats), "--video-key", "x.mp4", "-o", str(out)])
    assert r.exit_code == 2 and "cam.mp4" in r.output


def test_cli_track_bridge(tmp_path, runner):
    from elsd_cli.app import app
    from elsd_core.io.h5 import ResultsFile
    from elsd_core.runs.tracking import read_tracks

    frames, truth = tracks_with_a_gap()
    feats = tmp_path / "feats.h5"
    ResultsFile(feats).write_images(
        [{"key": f"cam.mp4/{t:06d}", "image_size": (W, H), **fr} for t, fr in enumerate(frames)]
    )
    out = tmp_path / "tracks.h5"
    r = runner.invoke(app, ["match", "--track", "--features", str(feats), "-o", str(out), "--bridge", "2"])
    assert r.exit_code == 0, r.output
    assert "9 tracks" in r.output
    assert_tracks_follow(list(read_tracks(out, "cam.mp4").values()), truth)
    r = runner.invoke(app, ["match", "a.png", "b.png", "--bridge", "2"])
    assert r.exit_code == 2 and "--bridge" in r.output


def test_cli_track_without_descriptors_is_usage_error(tmp_path, runner):
    from elsd_cli.app import app
    from elsd_core.io.h5 import ResultsFile

    frames, _ = known_tracks(2)
    feats = tmp_path / "f.h5"
    ResultsFile(feats).write_images(
        [
            {"key": f"v.mp4/{t:06d}", "image_size": (W, H), "lines": fr["lines"], "scores": fr["scores"]}
            for t, fr in enumerate(frames)
        ]
    )
    r = runner.invoke(app, ["match", "--track", "--features", str(feats), "-o", str(tmp_path / "t.h5")])
    assert r.exit_code == 2 and "--descriptors" in r.output


def test_moving_camera_end_to_end(tmp_path, runner, fast_args):
    """Detect + describe a panning video with the random model, track with gating: the
    tracks file is consistent with the features and some lines are followed."""
    from elsd_cli.app import app
    from elsd_core.io.h5 import read_all_features
    from elsd_core.runs.tracking import read_tracks

    clip = tmp_path / "pan.mp4"
    write_video(clip, moving_camera(8, 3))
    feats = tmp_path / "f.h5"
    r = runner.invoke(app, ["detect", str(clip), "-o", str(feats), "--descriptors", *fast_args])
    assert r.exit_code == 0, r.output
    out = tmp_path / "t.h5"
    r = runner.invoke(app, ["match", "--track", "--features", str(feats), "-o", str(out), "--max-displacement", "8"])
    assert r.exit_code == 0, r.output
    f = read_all_features(feats)
    tracks = read_tracks(out, "pan.mp4")
    assert list(tracks) == [f"pan.mp4/{i:06d}" for i in range(8)]
    lengths: dict[int, int] = {}
    prev = None
    for k, ids in tracks.items():
        assert ids.shape == (len(f[k]["lines"]),) and len(set(ids.tolist())) == len(ids)
        if prev is not None:  # a carried id moved at most the gate
            pk, pids = prev
            common = set(ids.tolist()) & set(pids.tolist())
            for tid in common:
                a = f[pk]["lines"][pids.tolist().index(tid)].mean(0)
                b = f[k]["lines"][ids.tolist().index(tid)].mean(0)
                assert np.linalg.norm(a - b) <= 8 + 1e-4
        for tid in ids.tolist():
            lengths[tid] = lengths.get(tid, 0) + 1
        prev = (k, ids)
    assert max(lengths.values()) >= 3


def test_frames_without_lines_with_descriptors(tmp_path, runner, fast_args):
    """A frame with no line still gets its (empty) groups, descriptors (0, D) included."""
    from elsd_cli.app import app
    from elsd_core.io.h5 import read_all_features

    clip = tmp_path / "dark.mp4"
    write_video(clip, [np.zeros((H, W, 3), np.uint8)] * 2)
    args = [a for a in fast_args if a not in ("--threshold", "0")] + ["--threshold", "1"]
    r = runner.invoke(app, ["detect", str(clip), "-o", str(tmp_path / "o.h5"), "--descriptors", *args])
    assert r.exit_code == 0, r.output
    f = read_all_features(tmp_path / "o.h5")
    assert [v["descriptors"].shape for v in f.values()] == [(0, 64), (0, 64)]


def test_each_tracked_video_records_its_own_settings(tmp_path, runner):
    import json

    import h5py

    from elsd_cli.app import app
    from elsd_core.io.h5 import ResultsFile

    frames, _ = known_tracks()
    feats = tmp_path / "feats.h5"
    rf = ResultsFile(feats)
    for clip in ("a.mp4", "b.mp4"):
        rf.write_images([{"key": f"{clip}/{t:06d}", "image_size": (W, H), **fr} for t, fr in enumerate(frames)])
    out = tmp_path / "tracks.h5"
    base = ["match", "--track", "--features", str(feats), "-o", str(out), "--video-key"]
    assert runner.invoke(app, [*base, "a.mp4"]).exit_code == 0
    assert runner.invoke(app, [*base, "b.mp4", "--ratio", "0.9"]).exit_code == 0
    with h5py.File(out, "r") as f:
        a, b = (json.loads(f[v].attrs["matching"]) for v in ("a.mp4", "b.mp4"))
        assert a["ratio"] is None and b["ratio"] == 0.9  # each video says how it was tracked
        assert "matching" not in f.attrs  # the file does not claim one setting for both
