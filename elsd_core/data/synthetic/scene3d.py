"""A 3D scene made of planar convex polygons, labelled structural edges and round blobs.

Faces carry a material (see :mod:`textures`) and texture axes in metres. Structural edges
are registered explicitly by the builders, together with the faces they bound: a seam
between two coplanar pieces of one wall is never registered (an invisible crease), while an
edge between two faces of the same colour is (as human annotators do). Blobs (balls, lamp
shades, leaves) occlude but carry no edges.

World frame: z up, metres.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np


def _cross(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (much faster than np.cross for one pair)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


KINDS = ("plain", "noise", "plaster", "wood", "tiles", "stripes", "brick", "glass", "emissive")
KIND_ID = {k: i for i, k in enumerate(KINDS)}


@dataclass
class Material:
    """Appearance of a face. Colours are linear RGB in [0, 1]; ``scale`` is the texture
    period in metres; ``angle`` rotates the texture in its face plane (radians)."""

    kind: str
    color0: np.ndarray
    color1: np.ndarray
    scale: float = 0.3
    angle: float = 0.0
    contrast: float = 0.15


@dataclass
class Scene:
    """Faces, edges, blobs and lights of one scene. Use the ``add_*`` methods."""

    outdoor: bool = False
    materials: list[Material] = field(default_factory=list)
    face_verts: list[np.ndarray] = field(default_factory=list)  # (k, 3) each, convex, planar
    face_mat: list[int] = field(default_factory=list)
    face_axes: list[np.ndarray] = field(default_factory=list)  # (3, 3): origin, u-axis, v-axis
    edges: list[np.ndarray] = field(default_factory=list)  # (2, 3) each
    edge_faces: list[tuple[int, ...]] = field(default_factory=list)
    blobs: list[tuple[np.ndarray, float, float, int]] = field(default_factory=list)
    lights: list[tuple[np.ndarray, float]] = field(default_factory=list)  # (pos (3,), power)
    sun: np.ndarray | None = None  # (3,) unit direction towards the sun (outdoor)

    # -- building blocks ------------------------------------------------------------------
    def material(
        self, kind: str, color0, color1=None, scale: float = 0.3, angle: float = 0.0, contrast: float = 0.15
    ) -> int:
        """Register a material; returns its index."""
        if kind not in KIND_ID:
            raise ValueError(f"unknown material kind {kind!r}")
        c0 = np.asarray(color0, dtype=np.float64)
        c1 = c0 * 0.7 if color1 is None else np.asarray(color1, dtype=np.float64)
        self.materials.append(Material(kind, c0, c1, scale, angle, contrast))
        return len(self.materials) - 1

    def add_polygon(self, verts, mat: int, axes=None) -> int:
        """Add a convex planar polygon (k, 3); ``axes`` (3, 3) = texture origin, u, v."""
        verts = np.asarray(verts, dtype=np.float64)
        if axes is None:
            u = verts[1] - verts[0]
            u /= np.linalg.norm(u)
            n = _cross(verts[1] - verts[0], verts[2] - verts[0])
            v = _cross(n, u)
            v /= np.linalg.norm(v)
            axes = np.stack([verts[0], u, v])
        self.face_verts.append(verts)
        self.face_mat.append(mat)
        self.face_axes.append(np.asarray(axes, dtype=np.float64))
        return len(self.face_verts) - 1

    def add_quad(self, o, u, v, mat: int) -> int:
        """Parallelogram with corners o, o+u, o+u+v, o+v (each (3,)); returns its face id."""
        o, u, v = (np.asarray(a, dtype=np.float64) for a in (o, u, v))
        axes = np.array([o, u / np.sqrt(u @ u), v / np.sqrt(v @ v)])
        return self.add_polygon(np.array([o, o + u, o + u + v, o + v]), mat, axes)

    def add_edge(self, p, q, faces=()) -> int:
        """Register a structural edge p-q (3,) bounding ``faces``; returns its edge id."""
        self.edges.append(np.array([p, q], dtype=np.float64))
        self.edge_faces.append(tuple(faces))
        return len(self.edges) - 1

    def add_box(
        self, lo, hi, mat: int, bottom: bool = False, top: bool = True, edges: bool = True, adjacent=()
    ) -> dict[str, int]:
        """Axis-aligned box [lo, hi] (3,) with its 12 edges (bottom/top faces optional).

        ``adjacent`` lists faces the box rests on or against (added to the adjacency of
        every edge, which only helps the visibility test). Returns face ids by side name
        ('-x', '+x', '-y', '+y', '-z', '+z').
        """
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        d = hi - lo
        ex, ey, ez = np.diag(d)
        f = {}
        f["-x"] = self.add_quad(lo, ey, ez, mat)
        f["+x"] = self.add_quad(lo + ex, ey, ez, mat)
        f["-y"] = self.add_quad(lo, ex, ez, mat)
        f["+y"] = self.add_quad(lo + ey, ex, ez, mat)
        if bottom:
            f["-z"] = self.add_quad(lo, ex, ey, mat)
        if top:
            f["+z"] = self.add_quad(lo + ez, ex, ey, mat)
        if edges:
            adj = tuple(adjacent)
            g = lambda k: (f[k],) if k in f else ()  # noqa: E731
            for sx, sy in ((0, 0), (1, 0), (0, 1), (1, 1)):  # vertical edges
                p = lo + sx * ex + sy * ey
                self.add_edge(p, p + ez, g("+x" if sx else "-x") + g("+y" if sy else "-y") + adj)
            for sz in (0, 1):
                zk = "+z" if sz else "-z"
                for sy in (0, 1):  # along x
                    p = lo + sy * ey + sz * ez
                    self.add_edge(p, p + ex, g("+y" if sy else "-y") + g(zk) + adj)
                for sx in (0, 1):  # along y
                    p = lo + sx * ex + sz * ez
                    self.add_edge(p, p + ey, g("+x" if sx else "-x") + g(zk) + adj)
        return f

    def add_wall(self, o, u, v, mat: int, holes=()) -> list[int]:
        """Rectangle o + a u + b v with rectangular openings, as a few coplanar quads.

        ``holes``: (u0, u1, v0, v1) in metres along the unit directions of u and v. The seams
        between the pieces are not edges. Returns the face ids of the pieces.
        """
        o, u, v = (np.asarray(a, dtype=np.float64) for a in (o, u, v))
        lu, lv = np.linalg.norm(u), np.linalg.norm(v)
        uh, vh = u / lu, v / lv
        axes = np.stack([o, uh, vh])
        vs = sorted({0.0, lv, *[c for h in holes for c in h[2:]]})
        ids = []
        for v0, v1 in itertools.pairwise(vs):
            if v1 - v0 < 1e-9:
                continue
            vm = (v0 + v1) / 2
            cuts = sorted((h[0], h[1]) for h in holes if h[2] < vm < h[3])
            a = 0.0
            for u0, u1 in cuts + [(lu, lu)]:
                if u0 - a > 1e-9:
                    p = o + a * uh + v0 * vh
                    q = np.stack([p, p + (u0 - a) * uh, p + (u0 - a) * uh + (v1 - v0) * vh, p + (v1 - v0) * vh])
                    ids.append(self.add_polygon(q, mat, axes))
                a = max(a, u1)
        return ids

    def add_recess(
        self,
        corner,
        uh,
        vh,
        inward,
        w: float,
        h: float,
        depth: float,
        mat_reveal: int,
        mat_back: int,
        outer_adjacent=(),
        door: bool = False,
    ) -> int:
        """A recessed opening (window or door) of size w x h behind a wall hole.

        ``corner`` (3,) is the hole's (u0, v0) corner on the wall plane, ``uh``/``vh`` unit
        wall axes, ``inward`` the unit direction into the wall. A door has no bottom reveal
        edge on the outer side (the threshold continues the floor). Returns the back face id.
        """
        c = np.asarray(corner, float)
        uh, vh, n = (np.asarray(a, float) for a in (uh, vh, inward))
        W, H, D = uh * w, vh * h, n * depth
        back = self.add_quad(c + D, W, H, mat_back)
        rev = {
            "bottom": self.add_quad(c, W, D, mat_reveal),
            "top": self.add_quad(c + H, W, D, mat_reveal),
            "left": self.add_quad(c, H, D, mat_reveal),
            "right": self.add_quad(c + W, H, D, mat_reveal),
        }
        oa = tuple(outer_adjacent)
        sides = {"bottom": (c, c + W), "top": (c + H, c + H + W), "left": (c, c + H), "right": (c + W, c + W + H)}
        for name, (p, q) in sides.items():
            if not (door and name == "bottom"):
                self.add_edge(p, q, (rev[name],) + oa)
            self.add_edge(p + D, q + D, (rev[name], back))
        for p, a, b in (
            (c, "bottom", "left"),
            (c + W, "bottom", "right"),
            (c + H, "top", "left"),
            (c + W + H, "top", "right"),
        ):
            self.add_edge(p, p + D, (rev[a], rev[b]))
        return back

    def add_blob(self, center, radius: float, mat: int, aspect: float = 1.0) -> None:
        """A round object (sphere, squashed vertically by ``aspect``); occludes, no edges."""
        self.blobs.append((np.asarray(center, float), float(radius), float(aspect), mat))

    def add_light(self, pos, power: float = 1.0) -> None:
        """Point light at ``pos`` (3,)."""
        self.lights.append((np.asarray(pos, float), float(power)))

    # -- arrays ---------------------------------------------------------------------------
    def face_arrays(self):
        """Cached arrays of the faces: verts (F, 8, 3) padded by repeating the last vertex,
        counts (F,), normals (F, 3) unit, axes (F, 3, 3), materials (F,)."""
        key = (len(self.face_verts), len(self.materials))
        if getattr(self, "_cache_key", None) != key:
            F = len(self.face_verts)
            V = np.zeros((F, 8, 3))
            cnt = np.array([len(v) for v in self.face_verts], dtype=np.int64)
            for i, v in enumerate(self.face_verts):
                V[i, : len(v)] = v
                V[i, len(v) :] = v[-1]
            n = np.cross(V[:, 1] - V[:, 0], V[:, 2] - V[:, 0]) if F else np.zeros((0, 3))
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            axes = np.stack(self.face_axes) if F else np.zeros((0, 3, 3))
            self._cache = (V, cnt, n, axes, np.array(self.face_mat, dtype=np.int64))
            self._cache_key = key
        return self._cache

    def edge_array(self) -> np.ndarray:
        """(E, 2, 3) float64 edge endpoints."""
        return np.stack(self.edges) if self.edges else np.zeros((0, 2, 3))

    def edge_adjacency(self, width: int = 12) -> np.ndarray:
        """(E, width) int32 face ids per edge, padded with -9."""
        out = np.full((len(self.edges), width), -9, np.int32)
        for i, fs in enumerate(self.edge_faces):
            fs = fs[:width]
            out[i, : len(fs)] = fs
        return out


@dataclass
class Layout:
    """A scene plus how to look at it.

    sample_view(rng) -> (T_wc (4, 4), hfov_deg) draws a plausible camera for this scene;
    walk_box: (2, 3) lo/hi corners of the free space a hand-held camera may move in.
    """

    scene: Scene
    sample_view: object
    walk_box: np.ndarray
