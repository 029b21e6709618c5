"""2D curriculum in the style of SuperPoint's synthetic shapes: polygons, stars, line fans,
checkerboards, cubes and (edge-free) ellipses drawn in order on a smooth background.

Ground truth is exact for what stays visible: every shape is also drawn into a label map
with its own id, and an edge sample is visible when one of the 4 pixels around it still
carries the id of the shape that owns the edge.
"""

from __future__ import annotations

import cv2
import numpy as np

from .effects import camera_effects
from .visibility import _neighbours, sample_segments, visible_runs

SHIFT = 4


def _pts(p):
    return np.round(np.asarray(p) * (1 << SHIFT)).astype(np.int32)


def background(size, rng) -> np.ndarray:
    """(H, W, 3) float32 smooth random background in [0, 1]."""
    W, H = size
    small = rng.uniform(0, 1, (int(rng.integers(2, 8)), int(rng.integers(2, 8)), 3)).astype(np.float32)
    bg = cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC)
    grey = rng.uniform(0.1, 0.9)
    bg = grey + (bg - 0.5) * rng.uniform(0.1, 0.6)
    bg += rng.normal(0, 0.03, (H, W, 1)).astype(np.float32)
    return np.clip(cv2.GaussianBlur(bg, (0, 0), 1.0), 0, 1)


def _color(rng, ref: float) -> np.ndarray:
    """A colour whose brightness differs from ``ref`` by at least 0.25."""
    for _ in range(20):
        c = rng.uniform(0, 1, 3)
        if abs(c.mean() - ref) > 0.25:
            return c
    return np.full(3, 0.0 if ref > 0.5 else 1.0)


def _random_homography(rng, center, scale):
    """Random perspective map of the unit square around ``center`` (2,) of size ``scale``."""
    src = np.float32([[0, 0], [1, 0], [1, 1], [0, 1]])
    a = rng.uniform(0, 2 * np.pi)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    dst = ((src - 0.5) * scale) @ R.T + center
    dst += rng.normal(0, 0.08 * scale, dst.shape)
    return cv2.getPerspectiveTransform(src, dst.astype(np.float32))


def _apply_h(Hm, p):
    q = np.concatenate([p, np.ones((len(p), 1))], 1) @ Hm.T
    return q[:, :2] / q[:, 2:3]


def render_shapes(  # noqa: C901 (one branch per shape kind)
    size: tuple[int, int],
    rng: np.random.Generator,
    n_shapes: int | None = None,
    effects: float = 1.0,
    min_length: float = 4.0,
):
    """Draw random shapes and their visible edges.

    Args:
        size: (W, H).
    Returns:
        image (H, W, 3) uint8 RGB, lines (N, 2, 2) float32 pixels.
    """
    W, H = size
    img = background(size, rng)
    label = np.zeros((H, W), np.int32)
    edges, owner = [], []
    n_shapes = n_shapes or int(rng.integers(2, 7))
    m = min(W, H)
    for sid in range(1, n_shapes + 1):
        kind = rng.choice(["polygon", "polygon", "star", "fan", "checker", "cube", "ellipse"])
        c = rng.uniform(0.1, 0.9, 2) * (W, H)
        r = rng.uniform(0.08, 0.35) * m
        ref = float(img[int(np.clip(c[1], 0, H - 1)), int(np.clip(c[0], 0, W - 1))].mean())
        col = tuple(float(x) for x in _color(rng, ref))
        segs = []
        if kind == "polygon":
            k = int(rng.integers(3, 9))
            pts = c + rng.uniform(0.3, 1.0, (k, 1)) * r * np.stack(
                [np.cos(a := np.sort(rng.uniform(0, 2 * np.pi, k))), np.sin(a)], 1
            )
            hull = cv2.convexHull(pts.astype(np.float32))[:, 0].astype(np.float64)
            if len(hull) < 3:
                continue
            cv2.fillPoly(img, [_pts(hull)], col, cv2.LINE_AA, SHIFT)
            cv2.fillPoly(label, [_pts(hull)], sid, cv2.LINE_8, SHIFT)
            segs = [(hull[i], hull[(i + 1) % len(hull)]) for i in range(len(hull))]
        elif kind in ("star", "fan"):
            k = int(rng.integers(3, 8))
            a0 = rng.uniform(0, 2 * np.pi)
            spread = 2 * np.pi if kind == "star" else rng.uniform(0.5, 2.0)
            ang = a0 + np.sort(rng.uniform(0, spread, k))
            th = int(rng.integers(1, 4))
            for a in ang:
                q = c + rng.uniform(0.5, 1.0) * r * 1.5 * np.array([np.cos(a), np.sin(a)])
                cv2.line(img, tuple(_pts(c)), tuple(_pts(q)), col, th, cv2.LINE_AA, SHIFT)
                cv2.line(label, tuple(_pts(c)), tuple(_pts(q)), sid, th, cv2.LINE_8, SHIFT)
                segs.append((c, q))
        elif kind == "checker":
            nr, nc = int(rng.integers(3, 7)), int(rng.integers(3, 7))
            Hm = _random_homography(rng, c, 2 * r)
            col2 = tuple(float(x) for x in _color(rng, float(np.mean(col))))
            for i in range(nr):
                for j in range(nc):
                    cell = np.array([[j, i], [j + 1, i], [j + 1, i + 1], [j, i + 1]], float) / (nc, nr)
                    q = _apply_h(Hm, cell)
                    cv2.fillConvexPoly(img, _pts(q), col if (i + j) % 2 else col2, cv2.LINE_AA, SHIFT)
                    cv2.fillConvexPoly(label, _pts(q), sid, cv2.LINE_8, SHIFT)
            for i in range(nr + 1):
                p = _apply_h(Hm, np.array([[0, i / nr], [1, i / nr]]))
                segs.append((p[0], p[1]))
            for j in range(nc + 1):
                p = _apply_h(Hm, np.array([[j / nc, 0], [j / nc, 1]]))
                segs.append((p[0], p[1]))
        elif kind == "cube":
            V = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
            V *= rng.uniform(0.4, 1.0, 3)
            Rm = cv2.Rodrigues(rng.normal(0, 1.5, 3))[0]
            P = V @ Rm.T
            P[:, 2] += rng.uniform(4, 8)
            uv = P[:, :2] / P[:, 2:3] * r * 3 + c
            faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
            vis = set()
            for f in faces:
                q = P[list(f)]
                nrm = np.cross(q[1] - q[0], q[2] - q[0])
                if nrm @ q.mean(0) < 0:  # faces the camera
                    shade = float(np.clip(0.3 + 0.7 * abs(nrm[2]) / np.linalg.norm(nrm), 0, 1))
                    cv2.fillConvexPoly(img, _pts(uv[list(f)]), tuple(x * shade for x in col), cv2.LINE_AA, SHIFT)
                    cv2.fillConvexPoly(label, _pts(uv[list(f)]), sid, cv2.LINE_8, SHIFT)
                    for i in range(4):
                        vis.add(tuple(sorted((f[i], f[(i + 1) % 4]))))
            segs = [(uv[a], uv[b]) for a, b in sorted(vis)]
        else:  # ellipse: occludes, no edges
            axes = (int(r * (1 << SHIFT)), int(r * rng.uniform(0.3, 1.0) * (1 << SHIFT)))
            angle = float(rng.uniform(0, 180))
            cv2.ellipse(img, tuple(_pts(c)), axes, angle, 0, 360, col, -1, cv2.LINE_AA, SHIFT)
            cv2.ellipse(label, tuple(_pts(c)), axes, angle, 0, 360, sid, -1, cv2.LINE_8, SHIFT)
        for p, q in segs:
            edges.append((p, q))
            owner.append(sid)
    if edges:
        E = np.array(edges, dtype=np.float64)
        from elsd_core.geometry.lines import clip_segments

        clipped, keep = clip_segments(E, size, min_length=min_length)
        own = np.array(owner)[keep]
        xy, o, s, start = sample_segments(clipped, 1.0)
        ok = (_neighbours(label, xy) == own[o][:, None]).any(1)
        lines, _, _ = visible_runs(clipped, ok, s, start, min_length=min_length)
    else:
        lines = np.zeros((0, 2, 2), np.float32)
    img = camera_effects(np.clip(img, 0, 1), rng, effects)
    return img, lines
