"""Synthetic data engine: ground truth, occlusion, pairs, writers, determinism, CLI."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from elsd_core.data.synthetic.camera import intrinsics, pose_from_angles
from elsd_core.data.synthetic.dataset import SyntheticLines, generate, generate_pair
from elsd_core.data.synthetic.raster import rasterize
from elsd_core.data.synthetic.render import render
from elsd_core.data.synthetic.scene3d import Scene
from elsd_core.data.synthetic.visibility import edge_ground_truth
from elsd_core.geometry.lines import sample_points

SIZE = 96


def _grad(img):
    g = cv2.GaussianBlur(img.astype(np.float32).mean(-1), (0, 0), 1.0)
    return np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))


@pytest.mark.parametrize("family", ["room", "corridor", "stairs", "facade", "street", "shapes2d"])
def test_gt_lines_lie_on_image_edges(family):
    ratios = []
    for seed in range(2):
        d = generate(family, SIZE, seed, effects=0.0)
        assert d["image"].shape == (SIZE, SIZE, 3) and d["image"].dtype == np.uint8
        assert d["lines"].dtype == np.float32 and d["lines"].ndim == 3
        assert len(d["lines"]) > 0
        assert (d["lines"] >= -1e-3).all() and (d["lines"] <= SIZE - 1 + 1e-3).all()
        g = _grad(d["image"])
        pts = sample_points(d["lines"], 9)[:, 1:-1].reshape(-1, 2)
        on = g[np.round(pts[:, 1]).astype(int), np.round(pts[:, 0]).astype(int)].mean()
        ratios.append(on / (np.median(g) + 1e-3))
    assert np.mean(ratios) > 4.0, ratios


def _corner_scene():
    """Back wall y=6 made of two quads meeting at x=0 with a registered vertical corner edge;
    a box in front of the camera hides the middle of that edge."""
    S = Scene()
    a = S.material("plain", (0.8, 0.8, 0.8))
    b = S.material("plain", (0.3, 0.3, 0.3))
    left = S.add_quad((-4, 6, 0), (4, 0, 0), (0, 0, 6), a)
    right = S.add_quad((0, 6, 0), (4, 0, 0), (0, 0, 6), b)
    corner = S.add_edge((0, 6, 0), (0, 6, 6), (left, right))
    S.add_box((-0.4, 2.0, 1.2), (0.4, 2.6, 1.6), S.material("plain", (0.9, 0.2, 0.1)))
    return S, corner


def test_edge_hidden_behind_box_is_absent():
    S, corner = _corner_scene()
    K = intrinsics((SIZE, SIZE), 90)
    T = pose_from_angles((0.0, 0.0, 1.4), np.pi / 2, 0.0)
    ras = rasterize(S, K, T, (SIZE, SIZE))
    lines, eid, et = edge_ground_truth(S, ras, K, T, (SIZE, SIZE))
    pieces = lines[eid == corner]
    assert len(pieces) == 2  # above and below the box
    box_px = ras.face >= 2  # faces 2.. are the box
    for seg in pieces:
        pts = sample_points(seg[None], 20)[0]
        inside = box_px[np.round(pts[:, 1]).astype(int), np.round(pts[:, 0]).astype(int)]
        assert inside.sum() <= 2  # at most the endpoint pixel touching the box silhouette
    # spans along the 3D edge: the hidden middle is missing, the ends are kept
    spans = np.sort(np.sort(et[eid == corner], 1), 0)
    assert spans[0, 1] < spans[1, 0]
    # the box's front edges are labelled
    assert len(set(eid.tolist()) - {corner}) >= 4
    # without the box the corner is one piece
    S2 = Scene(
        materials=S.materials,
        face_verts=S.face_verts[:2],
        face_mat=S.face_mat[:2],
        face_axes=S.face_axes[:2],
        edges=S.edges[:1],
        edge_faces=S.edge_faces[:1],
    )
    ras2 = rasterize(S2, K, T, (SIZE, SIZE))
    l2, _e2, _ = edge_ground_truth(S2, ras2, K, T, (SIZE, SIZE))
    assert len(l2) == 1


def test_texture_lines_and_creases_are_not_ground_truth():
    """A tiled wall split in coplanar pieces around a hole-free strip: strong texture
    gradients and seams, but no structural edge in view -> no GT."""
    S = Scene()
    m = S.material("tiles", (0.9, 0.9, 0.9), (0.1, 0.1, 0.1), scale=0.3)
    S.add_wall((-5, 4, -3), (10, 0, 0), (0, 0, 8), m, holes=[(4.0, 6.0, 3.0, 5.0)])
    S.add_quad((-1, 4, 0), (2, 0, 0), (0, 0, 2), m)  # plugs the hole, coplanar
    K = intrinsics((SIZE, SIZE), 60)
    T = pose_from_angles((0.0, 0.0, 1.0), np.pi / 2, 0.0)
    fr = render(S, K, T, (SIZE, SIZE), np.random.default_rng(0), effects=0.0)
    assert len(fr.lines) == 0
    assert np.median(_grad(fr.image)) < _grad(fr.image).max() / 5  # there are strong grout edges
    assert _grad(fr.image).max() > 50


def test_homography_pair_correspondences():
    d = generate_pair("shapes2d", SIZE, 3, "homography")
    m, Hm = d["matches"], d["H"]
    assert len(m) > 3
    from elsd_core.data.synthetic.pairs import warp_points

    w = warp_points(d["lines0"][m[:, 0]].reshape(-1, 2), Hm).reshape(-1, 2, 2)
    l1 = d["lines1"][m[:, 1]]
    dirn = w[:, 1] - w[:, 0]
    nrm = np.stack([-dirn[:, 1], dirn[:, 0]], 1) / np.linalg.norm(dirn, axis=1, keepdims=True)
    for k in range(2):
        dist = np.abs(((l1[:, k] - w[:, 0]) * nrm).sum(1))
        assert dist.max() < 1e-2
    # the warped image agrees with the source image at warped pixel positions
    img0, img1 = d["image0"].astype(float), d["image1"].astype(float)
    ys, xs = np.mgrid[10 : SIZE - 10 : 7, 10 : SIZE - 10 : 7]
    p1 = np.stack([xs.ravel(), ys.ravel()], 1).astype(float)
    p0 = warp_points(p1, np.linalg.inv(Hm))
    ok = (p0 >= 0).all(1) & (p0 <= SIZE - 1).all(1)
    a = img1[p1[ok, 1].astype(int), p1[ok, 0].astype(int)]
    b = img0[np.round(p0[ok, 1]).astype(int), np.round(p0[ok, 0]).astype(int)]
    assert np.median(np.abs(a - b)) < 20


def _project(X, K, T):
    Xc = (X - T[:3, 3]) @ T[:3, :3]
    return Xc[:, :2] / Xc[:, 2:] * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2]), Xc[:, 2]


def _dist_to_line(p, seg):
    d = seg[:, 1] - seg[:, 0]
    n = np.stack([-d[:, 1], d[:, 0]], 1) / np.linalg.norm(d, axis=1, keepdims=True)
    return np.abs(((p - seg[:, 0]) * n).sum(1))


def test_multiview_correspondences_reproject():
    d = generate_pair("room", SIZE, 5, "multiview")
    m = d["matches"]
    assert len(m) >= 3
    E = d["edges3d"]
    i, j = m[:, 0], m[:, 1]
    assert (d["edge_id0"][i] == d["edge_id1"][j]).all()
    a0, b0 = np.sort(d["edge_t0"][i], 1).T
    a1, b1 = np.sort(d["edge_t1"][j], 1).T
    t = (np.maximum(a0, a1) + np.minimum(b0, b1)) / 2  # inside both spans
    P, Q = E[d["edge_id0"][i], 0], E[d["edge_id0"][i], 1]
    X = P + t[:, None] * (Q - P)
    for K, T, L in ((d["K0"], d["T_wc0"], d["lines0"][i]), (d["K1"], d["T_wc1"], d["lines1"][j])):
        uv, z = _project(X, K, T)
        assert (z > 0).all()
        assert _dist_to_line(uv, L).max() < 0.05
        lo = np.minimum(L[:, 0], L[:, 1]) - 0.6
        hi = np.maximum(L[:, 0], L[:, 1]) + 0.6
        assert ((uv >= lo) & (uv <= hi)).all()
    # lines of other edges do not match
    other = d["edge_id0"][:, None] != d["edge_id1"][None, :]
    assert not other[i, j].any()


def test_same_seed_same_sample_and_dataset_items():
    a, b = generate("stairs", 64, 11), generate("stairs", 64, 11)
    assert np.array_equal(a["image"], b["image"]) and np.array_equal(a["lines"], b["lines"])
    c = generate("stairs", 64, 12)
    assert not np.array_equal(a["image"], c["image"])
    ds = SyntheticLines(4, 48, seed=3)
    x, y = ds[2], SyntheticLines(4, 48, seed=3)[2]
    assert np.array_equal(x["image"], y["image"]) and np.array_equal(x["lines"], y["lines"])
    assert x["image"].shape == (48, 48, 3) and x["lines"].shape[1:] == (2, 2)
    p = SyntheticLines(2, 48, families=["shapes2d", "room"], seed=1, pairs="homography")[0]
    assert set(p) >= {"image0", "lines0", "image1", "lines1", "matches"}
    with pytest.raises(ValueError):
        SyntheticLines(2, 48, families=["nope"])


def test_dataloader_workers_match_main_process():
    import torch

    ds = SyntheticLines(4, 40, families=["shapes2d", "corridor"], seed=9)
    dl = torch.utils.data.DataLoader(ds, batch_size=None, num_workers=2, multiprocessing_context="fork")
    for k, item in enumerate(dl):
        ref = ds[k]
        assert np.array_equal(item["image"].numpy(), ref["image"])
        assert np.array_equal(item["lines"].numpy(), ref["lines"])


def test_wireframe_writer_round_trip(tmp_path):
    from elsd_core.data.synthetic.writers import write_wireframe

    counts = write_wireframe(tmp_path, 4, 48, seed=2, val_fraction=0.25)
    assert counts == {"train": 3, "valid": 1}
    ds = SyntheticLines(4, 48, seed=2)
    entries = json.loads((tmp_path / "train.json").read_text()) + json.loads((tmp_path / "valid.json").read_text())
    assert [e["filename"] for e in entries] == [f"{i:05d}.png" for i in range(4)]
    for i, e in enumerate(entries):
        ref = ds[i]
        img = cv2.imread(str(tmp_path / "images" / e["filename"]))[..., ::-1]
        assert np.array_equal(img, ref["image"])
        got = np.array(e["lines"], np.float32).reshape(-1, 2, 2)
        assert got.shape == ref["lines"].shape and np.allclose(got, ref["lines"], atol=1e-3)
    _round_trip_wireframe_loader(tmp_path, entries, ds)


def _round_trip_wireframe_loader(root, entries, ds):
    """The files read back through the project's own Wireframe loader."""
    from elsd_core.data.wireframe import load_wireframe

    train, valid = load_wireframe(root, "train"), load_wireframe(root, "valid")
    assert [s.key for s in train + valid] == [f"images/{e['filename']}" for e in entries]
    for i, s in enumerate(train + valid):
        ref = ds[i]
        assert s.image_size == (48, 48)
        assert np.array_equal(s.load_image(), ref["image"])
        assert s.lines.dtype == np.float32 and np.allclose(s.lines, ref["lines"], atol=1e-3)


def test_scannet_writer_round_trips_through_reader(tmp_path):
    from elsd_core.data.scannet import ScanNetScene
    from elsd_core.data.synthetic.writers import write_scannet

    root = write_scannet(tmp_path, frames=4, seed=1, color_size=(64, 48), invalid_fraction=0.0)
    (root / "pose" / "2.txt").write_text("-inf -inf -inf -inf\n" * 4)  # as ScanNet has
    sc = ScanNetScene(root)
    assert sc.all_frames == [0, 1, 2, 3] and sc.frames == [0, 1, 3]
    assert sc.color(0).shape == (48, 64, 3) and sc.color(0).dtype == np.uint8
    d = sc.depth(1)
    assert d.shape == (24, 32) and d.dtype == np.float32 and d.max() > 0.3
    Kc, Kd = sc.K_color, sc.K_depth
    assert Kc.shape == Kd.shape == (3, 3) and np.isclose(Kd[0, 0], Kc[0, 0] / 2)
    T = sc.pose(1)
    assert (
        T.shape == (4, 4)
        and np.allclose(T[3], [0, 0, 0, 1])
        and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4)
    )
    # depth agrees with the scene geometry: back-project a valid depth pixel, re-render
    from elsd_core.data.synthetic.families import SCENES_3D

    layout = SCENES_3D["room"](np.random.default_rng(1))
    ref = rasterize(layout.scene, Kd, T, (32, 24)).depth
    ok = (d > 0) & (ref > 0)
    assert ok.mean() > 0.9 and np.abs(d[ok] - ref[ok]).max() < 2e-3
    gt = json.loads((root / "lines" / "1.json").read_text())
    edges = json.loads((root / "edges3d.json").read_text())["edges"]
    assert len(gt["lines"]) == len(gt["edge_id"]) == len(gt["edge_t"])
    assert all(0 <= e < len(edges) for e in gt["edge_id"])


def test_cli_synth(tmp_path):
    from typer.testing import CliRunner

    from elsd_cli.app import app

    r = CliRunner()
    res = r.invoke(
        app,
        [
            "synth",
            "wireframe",
            str(tmp_path / "wf"),
            "--n",
            "3",
            "--size",
            "32",
            "--seed",
            "4",
            "--val-fraction",
            "0.34",
        ],
    )
    assert res.exit_code == 0, res.output
    assert len(json.loads((tmp_path / "wf" / "train.json").read_text())) == 2
    assert len(json.loads((tmp_path / "wf" / "valid.json").read_text())) == 1
    res = r.invoke(
        app, ["synth", "scannet", str(tmp_path / "sn"), "--frames", "2", "--seed", "1", "--color-size", "48x36"]
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "sn" / "scene0000_00" / "depth" / "1.png").exists()
    for bad in (
        ["wireframe", str(tmp_path / "x"), "--n", "0"],
        ["wireframe", str(tmp_path / "x"), "--families", "moon"],
        ["scannet", str(tmp_path / "y"), "--color-size", "big"],
        ["scannet", str(tmp_path / "y"), "--family", "shapes2d"],
    ):
        res = r.invoke(app, ["synth", *bad])
        assert res.exit_code == 2, (bad, res.output)
        assert "error" in res.output


@pytest.mark.parametrize("family", ["street", "facade", "room"])
def test_no_gt_line_floats_in_empty_sky(family):
    """Every GT segment's midpoint touches rendered geometry (regression: misplaced roof edges)."""
    from elsd_core.data.synthetic.dataset import render_view
    from elsd_core.data.synthetic.families import SCENES_3D
    from elsd_core.data.synthetic.visibility import _neighbours

    for seed in range(2):
        rng = np.random.default_rng(seed)
        layout = SCENES_3D[family](rng)
        fr = render_view(layout, (SIZE, SIZE), rng, effects=0.0)
        ras = rasterize(layout.scene, fr.K, fr.T_wc, (SIZE, SIZE))
        nb = _neighbours(ras.face, fr.lines.mean(1))
        assert ((nb >= 0).any(1)).all()


def test_held_out_camera_ranges():
    """--held-out scenes are seen with a roll and a field of view outside the training
    ranges, and their ground truth still lies on image edges."""
    from elsd_core.data.synthetic.dataset import HELD_OUT_HFOV, HELD_OUT_ROLL

    for seed in range(3):
        d = generate("room", SIZE, seed, effects=0.0, held_out=True)
        K, R = d["K"], d["T_wc"][:3, :3]
        hfov = np.degrees(2 * np.arctan(SIZE / 2 / K[0, 0]))
        assert HELD_OUT_HFOV[0] - 1e-6 <= hfov <= HELD_OUT_HFOV[1] + 1e-6
        # Roll: the angle of the camera's x axis out of the world's horizontal plane.
        roll = abs(np.arcsin(np.clip(R[2, 0] / np.linalg.norm(R[:, 0]), -1, 1)))
        assert roll > 0.1, roll
        g = _grad(d["image"])
        pts = sample_points(d["lines"], 9)[:, 1:-1].reshape(-1, 2)
        on = g[np.round(pts[:, 1]).astype(int), np.round(pts[:, 0]).astype(int)].mean()
        assert on / (np.median(g) + 1e-3) > 4.0
        normal = generate("room", SIZE, seed, effects=0.0)
        assert np.degrees(2 * np.arctan(SIZE / 2 / normal["K"][0, 0])) >= 50 - 1e-6
    assert HELD_OUT_ROLL[0] > 3 * 0.04  # well outside the training roll N(0, 0.04)
