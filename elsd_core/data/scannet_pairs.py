"""Image pairs of ScanNet(-format) scenes for line matching evaluation (docs/matching.md).

Pairs are chosen for a large viewpoint change: relative rotation, camera-centre distance and
an overlap estimated from depth must fall in configurable ranges. The selection is
deterministic for a seed. Pair lists use the SuperGlue/LoFTR text form, one pair a line::

    name0 name1 rot0 rot1 K0(9 values) K1(9) T_0to1(16, row-major 4x4)

Names are paths relative to the data root, e.g. ``scene0000_00/color/12.jpg`` (or
``color/12.jpg`` when the root is a scene); depth is read from the sibling
``depth/12.png`` and the depth intrinsics from the scene's ``intrinsic/`` folder.
``T_0to1 = inv(pose1) @ pose0`` maps camera-0 coordinates to camera-1 coordinates.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "PairSelection",
    "PairSpec",
    "estimate_overlap",
    "find_scenes",
    "read_pairs",
    "relative_pose",
    "rotation_angle_deg",
    "scene_and_frame",
    "select_pairs",
    "write_pairs",
]


@dataclass
class PairSpec:
    """One line of a pair list. K0, K1: (3, 3) colour intrinsics; T_0to1: (4, 4)."""

    name0: str
    name1: str
    K0: np.ndarray
    K1: np.ndarray
    T_0to1: np.ndarray
    rot0: int = 0
    rot1: int = 0
    info: dict = field(default_factory=dict)  # rotation_deg, translation_m, overlap

    def line(self) -> str:
        vals = [self.name0, self.name1, str(int(self.rot0)), str(int(self.rot1))]
        vals += [_fmt(v) for v in np.asarray(self.K0, np.float64).reshape(9)]
        vals += [_fmt(v) for v in np.asarray(self.K1, np.float64).reshape(9)]
        vals += [_fmt(v) for v in np.asarray(self.T_0to1, np.float64).reshape(16)]
        return " ".join(vals)


def _fmt(v: float) -> str:
    return f"{float(v):.9g}"


def read_pairs(path: str | Path) -> list[PairSpec]:
    """Parse a SuperGlue/LoFTR pair list (blank lines and '#' comments skipped).

    Raises ValueError with the file and line number for a malformed line (a line with only
    the two names, as in hloc pair lists, is refused: the intrinsics and pose are needed).
    """
    path = Path(path)
    out = []
    for k, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 38:
            raise ValueError(
                f"{path}:{k}: expected 38 fields (name0 name1 rot0 rot1 K0(9) K1(9) T_0to1(16)), got {len(parts)}"
            )
        try:
            nums = np.array([float(v) for v in parts[4:]], np.float64)
            rot0, rot1 = int(parts[2]), int(parts[3])
        except ValueError:
            raise ValueError(f"{path}:{k}: non-numeric intrinsics or pose") from None
        out.append(
            PairSpec(
                parts[0],
                parts[1],
                nums[:9].reshape(3, 3),
                nums[9:18].reshape(3, 3),
                nums[18:].reshape(4, 4),
                rot0,
                rot1,
            )
        )
    return out


def write_pairs(path: str | Path, pairs: list[PairSpec]) -> None:
    """Write a pair list in the SuperGlue/LoFTR form (names must not contain spaces)."""
    for p in pairs:
        if any(c.isspace() for c in p.name0 + p.name1):
            raise ValueError(f"pair names cannot contain spaces: {p.name0!r} {p.name1!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(p.line() + "\n" for p in pairs), encoding="utf-8")


def relative_pose(pose0: np.ndarray, pose1: np.ndarray) -> np.ndarray:
    """T_0to1 (4, 4) from two camera-to-world poses (4, 4): ``inv(pose1) @ pose0``."""
    return np.linalg.inv(np.asarray(pose1, np.float64)) @ np.asarray(pose0, np.float64)


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angle in degrees of (..., 3, 3) rotation matrices."""
    R = np.asarray(R, np.float64)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def scene_and_frame(root: str | Path, name: str) -> tuple[Path, int]:
    """``scene/color/12.jpg`` under ``root`` -> (scene directory, frame 12)."""
    p = Path(root) / name
    return p.parent.parent, int(p.stem)


def find_scenes(root: str | Path) -> list[Path]:
    """``root`` itself if it is a scene (has color/ and intrinsic/), else its sub-folders
    that are scenes (sorted; one level, or two for ScanNet's ``scans_test/`` style)."""
    root = Path(root)

    def is_scene(p: Path) -> bool:
        return (p / "color").is_dir() and (p / "intrinsic").is_dir()

    if is_scene(root):
        return [root]
    found = []
    for p in sorted(root.iterdir()) if root.is_dir() else []:
        if p.is_dir() and is_scene(p):
            found.append(p)
        elif p.is_dir():
            found.extend(q for q in sorted(p.iterdir()) if q.is_dir() and is_scene(q))
    return found


@dataclass
class PairSelection:
    """Ranges for pair selection (closed intervals) and the sampling settings.

    rotation_deg: relative rotation angle; translation_m: distance of the camera centres;
    overlap: fraction of frame 0's (and of frame 1's) depth pixels, on a grid of
    ``depth_step`` pixels (None: width / 80, i.e. 8 for ScanNet's 640x480), that land
    inside the other depth image at a consistent depth (within ``depth_tol`` relative);
    the smaller of the two directions is used.
    frame_step: consider every k-th valid frame (None: about 300 frames per scene).
    max_pairs: total over scenes, spread evenly (each scene gets an equal quota).
    """

    rotation_deg: tuple[float, float] = (10.0, 60.0)
    translation_m: tuple[float, float] = (0.05, 3.0)
    overlap: tuple[float, float] = (0.3, 0.8)
    max_pairs: int = 1000
    frame_step: int | None = None
    depth_step: int | None = None
    depth_tol: float = 0.1
    seed: int = 0


class _DepthCache:
    """Per frame: back-projected grid points (M, 3) and the coarse depth map."""

    def __init__(self, scene, step: int | None, width: int | None = None):
        self.scene = scene
        if step is None:
            if width is None:
                width = scene.depth(scene.frames[0]).shape[1]
            step = max(1, int(round(width / 80)))
        self.step = step
        Kd = scene.K_depth
        self.Kd_coarse = Kd.copy()
        self.Kd_coarse[:2] /= step  # pixel (u, v) of the full map -> (u / step, v / step)
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def get(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        if i not in self._cache:
            d = self.scene.depth(i)
            coarse = d[:: self.step, :: self.step]
            v, u = np.nonzero(coarse > 0)
            z = coarse[v, u].astype(np.float64)
            Ki = np.linalg.inv(self.Kd_coarse)
            pts = np.stack([u * Ki[0, 0] + Ki[0, 2], v * Ki[1, 1] + Ki[1, 2], np.ones_like(z)], 1) * z[:, None]
            self._cache[i] = (pts, coarse)
        return self._cache[i]


def _one_way_overlap(pts0: np.ndarray, coarse1: np.ndarray, K: np.ndarray, T: np.ndarray, tol: float) -> float:
    if len(pts0) == 0:
        return 0.0
    X = pts0 @ T[:3, :3].T + T[:3, 3]
    z = X[:, 2]
    front = z > 1e-6
    zc = np.where(front, z, 1.0)
    u = np.round(K[0, 0] * X[:, 0] / zc + K[0, 2]).astype(np.int64)
    v = np.round(K[1, 1] * X[:, 1] / zc + K[1, 2]).astype(np.int64)
    h, w = coarse1.shape
    ok = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    d1 = np.zeros(len(z))
    d1[ok] = coarse1[v[ok], u[ok]]
    ok &= (d1 > 0) & (np.abs(z - d1) <= tol * np.maximum(d1, 1e-6))
    return float(ok.mean())


def estimate_overlap(
    depth0: np.ndarray,
    depth1: np.ndarray,
    K_depth: np.ndarray,
    T_0to1: np.ndarray,
    step: int | None = None,
    depth_tol: float = 0.1,
) -> float:
    """Co-visibility of two depth maps (h, w) of one camera (K_depth 3x3) in [0, 1].

    The minimum over both directions of the fraction of valid depth pixels (a grid every
    ``step`` pixels, None: width / 80) that project inside the other map with a depth within ``depth_tol``
    (relative) of the depth stored there.
    """

    class _S:  # a stand-in scene holding two frames
        def __init__(self):
            self.K_depth = np.asarray(K_depth, np.float64)

        def depth(self, i):
            return (depth0, depth1)[i]

    cache = _DepthCache(_S(), step, depth0.shape[1])
    T = np.asarray(T_0to1, np.float64)
    (p0, c0), (p1, c1) = cache.get(0), cache.get(1)
    return min(
        _one_way_overlap(p0, c1, cache.Kd_coarse, T, depth_tol),
        _one_way_overlap(p1, c0, cache.Kd_coarse, np.linalg.inv(T), depth_tol),
    )


def _scene_pairs(scene, prefix: str, cfg: PairSelection, quota: int, rng: np.random.Generator) -> list[PairSpec]:
    frames = list(scene.frames)
    step = cfg.frame_step or max(1, math.ceil(len(frames) / 300))
    frames = frames[::step]
    if len(frames) < 2 or quota <= 0:
        return []
    poses = np.stack([scene.pose(i) for i in frames])  # (F, 4, 4) camera-to-world
    i0, i1 = np.triu_indices(len(frames), 1)
    R_rel = np.einsum("pji,pjk->pik", poses[i0, :3, :3], poses[i1, :3, :3])  # R0^T R1
    ang = rotation_angle_deg(R_rel)
    dist = np.linalg.norm(poses[i0, :3, 3] - poses[i1, :3, 3], axis=1)
    keep = (
        (ang >= cfg.rotation_deg[0])
        & (ang <= cfg.rotation_deg[1])
        & (dist >= cfg.translation_m[0])
        & (dist <= cfg.translation_m[1])
    )
    cand = np.flatnonzero(keep)
    cand = cand[rng.permutation(len(cand))]
    cache = _DepthCache(scene, cfg.depth_step)
    K = scene.K_color
    chosen = []
    for c in cand:
        a, b = frames[i0[c]], frames[i1[c]]
        T = relative_pose(poses[i0[c]], poses[i1[c]])
        (p0, d0), (p1, d1) = cache.get(a), cache.get(b)
        ov = min(
            _one_way_overlap(p0, d1, cache.Kd_coarse, T, cfg.depth_tol),
            _one_way_overlap(p1, d0, cache.Kd_coarse, np.linalg.inv(T), cfg.depth_tol),
        )
        if cfg.overlap[0] <= ov <= cfg.overlap[1]:
            chosen.append(
                PairSpec(
                    f"{prefix}color/{a}.jpg",
                    f"{prefix}color/{b}.jpg",
                    K,
                    K,
                    T,
                    info={
                        "rotation_deg": round(float(ang[c]), 2),
                        "translation_m": round(float(dist[c]), 3),
                        "overlap": round(ov, 3),
                    },
                )
            )
            if len(chosen) >= quota:
                break
    chosen.sort(key=lambda p: (int(Path(p.name0).stem), int(Path(p.name1).stem)))
    return chosen


def select_pairs(root: str | Path, config: PairSelection | None = None, **overrides) -> list[PairSpec]:
    """Choose evaluation pairs in every scene under ``root`` (see :class:`PairSelection`).

    Candidates passing the rotation and translation ranges are visited in a seeded random
    order and kept while their depth overlap is in range, until the scene's quota
    (``ceil(max_pairs / n_scenes)``) is met; the result is cut to ``max_pairs``.
    Returns pairs sorted by scene then frame numbers. Deterministic for a seed.
    """
    from elsd_core.data.scannet import ScanNetScene

    cfg = dataclasses.replace(config or PairSelection(), **overrides)
    root = Path(root)
    scenes = find_scenes(root)
    if not scenes:
        return []
    quota = math.ceil(cfg.max_pairs / len(scenes))
    out: list[PairSpec] = []
    for k, sdir in enumerate(scenes):
        prefix = "" if sdir == root else sdir.relative_to(root).as_posix() + "/"
        rng = np.random.default_rng([cfg.seed, k])
        out.extend(_scene_pairs(ScanNetScene(sdir), prefix, cfg, quota, rng))
    return out[: cfg.max_pairs]
