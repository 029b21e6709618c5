"""ScanNet pair selection and SuperGlue/LoFTR pair lists (elsd_core.data.scannet_pairs)."""

from __future__ import annotations

import numpy as np
import pytest

from elsd_core.data.scannet_pairs import (
    PairSpec,
    estimate_overlap,
    find_scenes,
    read_pairs,
    relative_pose,
    rotation_angle_deg,
    scene_and_frame,
    select_pairs,
    write_pairs,
)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """Two synthetic scenes (12 and 10 frames, 160x120, depth 80x60) under one root."""
    from elsd_core.data.synthetic.writers import write_scannet

    r = tmp_path_factory.mktemp("scans")
    write_scannet(r, frames=12, seed=0, scene_name="scene0000_00", color_size=(160, 120), invalid_fraction=0.0)
    write_scannet(r, frames=10, seed=3, scene_name="scene0001_00", color_size=(160, 120), invalid_fraction=0.0)
    # an invalid pose, as ScanNet has them: the frame must never be paired
    (r / "scene0001_00" / "pose" / "4.txt").write_text("-inf -inf -inf -inf\n" * 4)
    return r


def _rot(axis, deg):
    import cv2

    return cv2.Rodrigues(np.asarray(axis, np.float64) / np.linalg.norm(axis) * np.radians(deg))[0]


def test_relative_pose_maps_camera0_to_camera1():
    rng = np.random.default_rng(0)
    poses = []
    for _ in range(2):
        P = np.eye(4)
        P[:3, :3] = _rot(rng.normal(size=3), rng.uniform(10, 90))
        P[:3, 3] = rng.normal(size=3)
        poses.append(P)
    X_w = np.array([0.3, -0.2, 2.0, 1.0])
    x0 = np.linalg.inv(poses[0]) @ X_w
    x1 = np.linalg.inv(poses[1]) @ X_w
    np.testing.assert_allclose(relative_pose(poses[0], poses[1]) @ x0, x1, atol=1e-12)
    assert rotation_angle_deg(_rot([0, 1, 0], 37.0)) == pytest.approx(37.0)


def test_pair_list_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    K = np.array([[1169.6, 0, 646.3], [0, 1167.1, 489.9], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = _rot([1, 2, 3], 25)
    T[:3, 3] = rng.normal(size=3)
    pairs = [PairSpec("scene0707_00/color/15.jpg", "scene0707_00/color/585.jpg", K, K * 0.5, T)]
    path = tmp_path / "pairs.txt"
    write_pairs(path, pairs)
    fields = path.read_text().split()
    assert len(fields) == 38 and fields[:4] == [pairs[0].name0, pairs[0].name1, "0", "0"]
    # row-major T: fields 22..25 are T's first row
    np.testing.assert_allclose([float(v) for v in fields[22:26]], T[0], rtol=1e-8)
    back = read_pairs(path)
    assert len(back) == 1 and (back[0].name0, back[0].name1) == (pairs[0].name0, pairs[0].name1)
    np.testing.assert_allclose(back[0].K0, K, rtol=1e-8)
    np.testing.assert_allclose(back[0].K1, K * 0.5, rtol=1e-8)
    np.testing.assert_allclose(back[0].T_0to1, T, rtol=1e-8, atol=1e-12)


def test_pair_list_errors(tmp_path):
    p = tmp_path / "bad.txt"
    p.write_text("# comment\n\na.jpg b.jpg\n")
    with pytest.raises(ValueError, match=r"bad.txt:3: expected 38 fields"):
        read_pairs(p)
    p.write_text("a b 0 0 " + " ".join(["x"] * 34) + "\n")
    with pytest.raises(ValueError, match="non-numeric"):
        read_pairs(p)
    with pytest.raises(ValueError, match="spaces"):
        write_pairs(tmp_path / "o.txt", [PairSpec("a b.jpg", "c.jpg", np.eye(3), np.eye(3), np.eye(4))])


def test_overlap_estimate(root):
    from elsd_core.data.scannet import ScanNetScene

    sc = ScanNetScene(root / "scene0000_00")
    d = sc.depth(0)
    assert estimate_overlap(d, d, sc.K_depth, np.eye(4)) == pytest.approx(1.0)
    away = np.eye(4)
    away[:3, :3] = _rot([0, 1, 0], 180)  # turned around: nothing in front
    assert estimate_overlap(d, d, sc.K_depth, away) == 0.0
    T = relative_pose(sc.pose(0), sc.pose(1))
    assert 0.0 < estimate_overlap(d, sc.depth(1), sc.K_depth, T) < 1.0


def test_selection_respects_ranges_and_is_deterministic(root):
    from elsd_core.data.scannet import ScanNetScene

    kw = dict(rotation_deg=(5.0, 50.0), translation_m=(0.05, 3.0), overlap=(0.2, 0.9), frame_step=1)
    pairs = select_pairs(root, **kw)
    assert len(pairs) >= 10
    assert [p.line() for p in pairs] == [p.line() for p in select_pairs(root, **kw)]
    scenes = {p.name0.split("/")[0] for p in pairs}
    assert scenes == {"scene0000_00", "scene0001_00"}
    for p in pairs:
        sdir, i = scene_and_frame(root, p.name0)
        _, j = scene_and_frame(root, p.name1)
        sc = ScanNetScene(sdir)
        assert (sdir / "color" / f"{i}.jpg").is_file() and i != j
        assert 4 not in (i, j) or sdir.name != "scene0001_00"
        np.testing.assert_allclose(p.T_0to1, relative_pose(sc.pose(i), sc.pose(j)))
        np.testing.assert_allclose(p.K0, sc.K_color)
        ang = rotation_angle_deg(p.T_0to1[:3, :3])
        dist = np.linalg.norm(sc.pose(i)[:3, 3] - sc.pose(j)[:3, 3])
        ov = estimate_overlap(sc.depth(i), sc.depth(j), sc.K_depth, p.T_0to1)
        assert 5.0 <= ang <= 50.0 and 0.05 <= dist <= 3.0 and 0.2 <= ov <= 0.9
        assert p.info["overlap"] == pytest.approx(ov, abs=1e-3)


def test_selection_quota_and_limits(root):
    few = select_pairs(
        root, max_pairs=3, frame_step=1, rotation_deg=(0, 180), translation_m=(0, 100), overlap=(0.0, 1.0)
    )
    assert len(few) == 3
    assert select_pairs(root, overlap=(0.99, 1.0), frame_step=1) == []
    # a scene as the root: names relative to it
    one = select_pairs(
        root / "scene0000_00",
        max_pairs=2,
        frame_step=1,
        overlap=(0.0, 1.0),
        rotation_deg=(0, 180),
        translation_m=(0, 100),
    )
    assert one and all(p.name0.startswith("color/") for p in one)
    assert find_scenes(root / "scene0000_00" / "color") == []
