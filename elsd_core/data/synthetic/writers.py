"""Write synthetic data to disk: a Wireframe dataset (L-CNN raw layout) and ScanNet-format
RGB-D sequences with line ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from .families import SCENES_3D


def _lines_json(lines: np.ndarray) -> list:
    return [[round(float(v), 3) for v in seg.reshape(4)] for seg in lines]


def write_wireframe(
    out,
    n: int,
    size: int = 512,
    seed: int = 0,
    val_fraction: float = 0.1,
    families=None,
    effects: float = 1.0,
    progress=None,
    held_out: bool = False,
) -> dict:
    """Render ``n`` images into ``out`` in the Wireframe raw layout.

    Writes ``out/images/00000.png`` ... and ``out/train.json`` / ``out/valid.json``: JSON lists
    of ``{"filename", "lines": [[x1, y1, x2, y2], ...]}`` in pixels of the image. The last
    ``round(n * val_fraction)`` images form the validation split. ``progress(k)`` is called
    after each image. ``held_out`` renders 3D scenes with the held-out camera ranges (a test
    set whose camera roll and field of view training never drew).
    Returns {"train": n_train, "valid": n_valid}.
    """
    from .dataset import SyntheticLines

    out = Path(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    ds = SyntheticLines(n, size, families, seed, held_out=held_out)
    n_val = int(round(n * val_fraction))
    splits = {"train": [], "valid": []}
    for i in range(n):
        d = ds[i]
        name = f"{i:05d}.png"
        cv2.imwrite(str(out / "images" / name), d["image"][..., ::-1])
        splits["train" if i < n - n_val else "valid"].append({"filename": name, "lines": _lines_json(d["lines"])})
        if progress:
            progress(1)
    for k, v in splits.items():
        (out / f"{k}.json").write_text(json.dumps(v))
    return {k: len(v) for k, v in splits.items()}


def _smooth_path(rng, box: np.ndarray, n: int, n_keys: int = 6) -> np.ndarray:
    """(n, 3) smooth positions through random waypoints inside ``box`` (2, 3)."""
    keys = rng.uniform(box[0], box[1], (n_keys, 3))
    t = np.linspace(0, n_keys - 1, n)
    out = np.stack([np.interp(t, np.arange(n_keys), keys[:, k]) for k in range(3)], 1)
    w = max(1, n // (2 * n_keys))
    ker = np.ones(w) / w
    pad = np.pad(out, ((w, w), (0, 0)), mode="edge")
    return np.stack([np.convolve(pad[:, k], ker, "same")[w:-w] for k in range(3)], 1)


def write_4x4(path: Path, M: np.ndarray) -> None:
    path.write_text("".join(" ".join(f"{v:.6f}" if np.isfinite(v) else "-inf" for v in row) + "\n" for row in M))


def write_scannet(
    out,
    frames: int = 300,
    seed: int = 0,
    scene_name: str = "scene0000_00",
    color_size=(640, 480),
    depth_size=None,
    family: str = "room",
    invalid_fraction: float = 0.02,
    effects: float = 0.6,
    progress=None,
) -> Path:
    """Render a hand-held camera walk through one 3D scene in the ScanNet SensReader layout.

    Writes under ``out/<scene_name>/``: color/<i>.jpg, depth/<i>.png (uint16 mm, 0 invalid,
    rendered at ``depth_size``, default half of ``color_size``), pose/<i>.txt (4x4
    camera-to-world; a random ``invalid_fraction`` of frames get -inf rows as in ScanNet),
    intrinsic/intrinsic_color.txt and intrinsic_depth.txt (4x4), and the ground truth:
    lines/<i>.json ({"lines": [[x1, y1, x2, y2]...] in colour pixels, "edge_id": [...],
    "edge_t": [[t0, t1], ...]}) and edges3d.json ({"edges": [[[x, y, z], [x, y, z]], ...]}
    world endpoints indexed by edge id). Returns the scene directory.
    """
    from .camera import intrinsics, pose_from_angles, scale_intrinsics
    from .raster import rasterize
    from .render import render

    if family not in SCENES_3D:
        raise ValueError(f"unknown 3D family {family!r}")
    color_size = (int(color_size[0]), int(color_size[1]))
    depth_size = tuple(depth_size) if depth_size else (color_size[0] // 2, color_size[1] // 2)
    root = Path(out) / scene_name
    for sub in ("color", "depth", "pose", "intrinsic", "lines"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    layout = SCENES_3D[family](rng)
    K = intrinsics(color_size, rng.uniform(55, 70))
    Kd = scale_intrinsics(K, color_size, depth_size)
    for name, M in (("intrinsic_color.txt", K), ("intrinsic_depth.txt", Kd)):
        K4 = np.eye(4)
        K4[:3, :3] = M
        write_4x4(root / "intrinsic" / name, K4)
    (root / "edges3d.json").write_text(json.dumps({"edges": np.round(layout.scene.edge_array(), 5).tolist()}))
    pos = _smooth_path(rng, layout.walk_box, frames)
    yaw0, dyaw = rng.uniform(-np.pi, np.pi), rng.uniform(-1, 1) * 2 * np.pi
    ph = rng.uniform(0, 2 * np.pi, 2)
    invalid = rng.random(frames) < invalid_fraction
    for i in range(frames):
        s = i / max(frames - 1, 1)
        yaw = yaw0 + dyaw * s + 0.3 * np.sin(6 * s + ph[0])
        pitch = -0.15 + 0.15 * np.sin(4 * s + ph[1])
        T = pose_from_angles(pos[i], yaw, pitch, 0.03 * np.sin(9 * s))
        fr = render(layout.scene, K, T, color_size, np.random.default_rng([seed, i]), effects)
        cv2.imwrite(str(root / "color" / f"{i}.jpg"), fr.image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 92])
        dep = rasterize(layout.scene, Kd, T, depth_size).depth
        cv2.imwrite(str(root / "depth" / f"{i}.png"), np.clip(np.round(dep * 1000), 0, 65535).astype(np.uint16))
        write_4x4(root / "pose" / f"{i}.txt", np.full((4, 4), -np.inf) if invalid[i] else T)
        (root / "lines" / f"{i}.json").write_text(
            json.dumps(
                {
                    "lines": _lines_json(fr.lines),
                    "edge_id": fr.edge_id.tolist(),
                    "edge_t": np.round(fr.edge_t, 5).tolist(),
                }
            )
        )
        if progress:
            progress(1)
    return root
