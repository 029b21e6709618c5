"""Outdoor scene families: a building facade with a window grid, and a street block."""

from __future__ import annotations

import numpy as np

from . import palette
from .camera import pose_from_angles
from .scene3d import Layout, Scene

Z = np.array([0.0, 0.0, 1.0])


def _sun(rng):
    az, el = rng.uniform(-np.pi, np.pi), rng.uniform(0.3, 1.1)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def _ground(S, rng, half=150.0):
    k = str(rng.choice(["noise", "tiles", "plain"]))
    c = palette.hsv(rng, (0, 1), (0, 0.15), (0.15, 0.5))
    m = S.material(k, c, c * rng.uniform(0.6, 1.2), scale=rng.uniform(0.3, 1.5), contrast=0.2)
    return S.add_quad((-half, -half, 0), (2 * half, 0, 0), (0, 2 * half, 0), m)


def building(S, rng, x0, x1, y0, depth, height, ground, facing=-1, recessed=True, windows=True):
    """A box building whose facade plane is y = y0 (facing -y if facing < 0, +y otherwise)
    with a grid of windows and a door. Returns the facade's face ids."""
    fac_m = palette.facade_material(S, rng)
    glass = palette.glass_material(S, rng, indoor=False)
    frame_m = S.material("plain", palette.hsv(rng, (0, 1), (0, 0.2), (0.1, 0.9)))
    ya, yb = (y0, y0 + depth) if facing < 0 else (y0 - depth, y0)
    lo, hi = np.array([x0, ya, 0.0]), np.array([x1, yb, height])
    W = x1 - x0
    floor_h = rng.uniform(2.8, 3.6)
    nfl = max(1, int((height - 0.5) / floor_h))
    ncol = max(1, int(W / rng.uniform(2.0, 4.0)))
    ww = min(rng.uniform(0.8, 1.8), W / ncol - 0.4)
    wh = min(rng.uniform(1.0, 1.9), floor_h - 0.8)
    holes = []
    if windows and ww > 0.3:
        pitch = W / ncol
        first = 1 if rng.random() < 0.6 else 0
        for f in range(first, nfl):
            for c in range(ncol):
                a = c * pitch + (pitch - ww) / 2
                z = f * floor_h + rng.uniform(0.8, 0.95) if f else 0.9
                holes.append((a, a + ww, z, z + wh))
        if first:
            dw = rng.uniform(1.0, 2.2)
            a = rng.uniform(0.3, max(0.35, W - dw - 0.3))
            holes.append((a, a + dw, 0.0, min(2.4, floor_h - 0.3)))
    o = np.array([x0, y0, 0.0]) if facing < 0 else np.array([x1, y0, 0.0])
    uh = np.array([1.0, 0, 0]) if facing < 0 else np.array([-1.0, 0, 0])
    inward = np.array([0, 1.0, 0]) if facing < 0 else np.array([0, -1.0, 0])
    if recessed:
        faces = S.add_wall(o, uh * W, Z * height, fac_m, holes)
    else:
        faces = [S.add_quad(o, uh * W, Z * height, fac_m)]
    for a, b, z0, z1 in holes:
        c = o + a * uh + z0 * Z
        door = z0 == 0.0
        if recessed:
            S.add_recess(
                c,
                uh,
                Z,
                inward,
                b - a,
                z1 - z0,
                rng.uniform(0.1, 0.3),
                fac_m,
                frame_m if door else glass,
                faces,
                door=door,
            )
        else:
            c = c - inward * 0.03
            g = S.add_quad(c, uh * (b - a), Z * (z1 - z0), frame_m if door else glass)
            for p, q in (
                (c, c + uh * (b - a)),
                (c + Z * (z1 - z0), c + uh * (b - a) + Z * (z1 - z0)),
                (c, c + Z * (z1 - z0)),
                (c + uh * (b - a), c + uh * (b - a) + Z * (z1 - z0)),
            ):
                S.add_edge(p, q, (g, *faces))
    # the building's other sides and roof, with its box edges
    ex, ey, ez = np.diag(hi - lo)
    f = {}
    f["-x"] = S.add_quad(lo, ey, ez, fac_m)
    f["+x"] = S.add_quad(lo + ex, ey, ez, fac_m)
    back = S.add_quad(lo + (ey if facing < 0 else 0), ex, ez, fac_m)
    f["top"] = S.add_quad(lo + ez, ex, ey, S.material("noise", palette.hsv(rng, (0, 1), (0, 0.2), (0.2, 0.5))))
    front = tuple(faces)
    for sx in (0, 1):
        p = lo + sx * ex + (0 if facing < 0 else 1) * ey
        side = f["+x" if sx else "-x"]
        S.add_edge(p, p + ez, (side, *front))
        S.add_edge(p + ez, p + ez + (ey if facing < 0 else -ey), (side, f["top"]))
        S.add_edge(p, p + (ey if facing < 0 else -ey), (side, ground))
    p = np.array([x0, y0, 0.0])
    S.add_edge(p + ez, p + ex + ez, (f["top"], *front))
    S.add_edge(p, p + ex, (ground, *front))
    # string courses (horizontal ledges) between floors
    if rng.random() < 0.5:
        t = rng.uniform(0.1, 0.25)
        for fl in range(1, nfl):
            z = fl * floor_h
            ylo, yhi = (y0 - t, y0) if facing < 0 else (y0, y0 + t)
            S.add_box((x0, ylo, z - 0.15), (x1, yhi, z), fac_m, bottom=True, adjacent=front)
    _ = back
    return front


def facade(rng: np.random.Generator) -> Layout:
    """One building (plus neighbours) seen from across the street."""
    S = Scene(outdoor=True, sun=_sun(rng))
    ground = _ground(S, rng)
    W = rng.uniform(10, 30)
    Hb = rng.uniform(7, 25)
    building(S, rng, -W / 2, W / 2, 0.0, rng.uniform(8, 15), Hb, ground)
    for side in (-1, 1):
        if rng.random() < 0.7:
            w2 = rng.uniform(6, 15)
            a = W / 2 + rng.uniform(0, 0.5)
            x0, x1 = (a, a + w2) if side > 0 else (-a - w2, -a)
            building(S, rng, x0, x1, rng.uniform(-1, 1.5), 10, rng.uniform(5, 25), ground, recessed=False)
    _street_props(S, rng, ground, (-W, W), -rng.uniform(2, 4))

    def sample_view(r):
        p = np.array([r.uniform(-W / 3, W / 3), -r.uniform(6, 25), r.uniform(1.4, 2.0)])
        target = np.array([r.uniform(-W / 4, W / 4), 0, r.uniform(2, Hb * 0.7)])
        d = target - p
        yaw = np.arctan2(d[1], d[0]) + r.normal(0, 0.15)
        pitch = np.clip(np.arctan2(d[2], np.linalg.norm(d[:2])), 0, 0.7)
        return pose_from_angles(p, yaw, pitch, r.normal(0, 0.03)), r.uniform(50, 100)

    return Layout(S, sample_view, np.array([[-W / 3, -25, 1.4], [W / 3, -6, 2.0]]))


def _street_props(S, rng, ground, xr, y):
    """Lamp posts, bollards and trees (blobs) along a line y = const."""
    pole = S.material("plain", palette.hsv(rng, (0, 1), (0, 0.3), (0.05, 0.4)))
    x = xr[0] + rng.uniform(0, 6)
    while x < xr[1]:
        if rng.random() < 0.5:
            h = rng.uniform(3, 6)
            S.add_box((x, y, 0), (x + 0.12, y + 0.12, h), pole, adjacent=(ground,))
        else:
            S.add_box(
                (x, y, 0),
                (x + 0.25, y + 0.25, rng.uniform(1.5, 3)),
                S.material("wood", palette.wood(rng), palette.wood(rng) * 0.6, scale=0.5),
                adjacent=(ground,),
            )
            leaf = S.material(
                "noise",
                palette.hsv(rng, (0.2, 0.4), (0.4, 0.9), (0.08, 0.4)),
                palette.hsv(rng, (0.2, 0.4), (0.4, 0.9), (0.08, 0.4)),
                scale=0.3,
            )
            c = np.array([x, y, rng.uniform(3, 5)])
            for _ in range(int(rng.integers(3, 8))):
                S.add_blob(c + rng.normal(0, 0.8, 3), rng.uniform(0.8, 1.8), leaf, rng.uniform(0.7, 1.0))
        x += rng.uniform(5, 15)


def street(rng: np.random.Generator) -> Layout:
    """Buildings of varying heights along both sides of a street with sidewalks."""
    S = Scene(outdoor=True, sun=_sun(rng))
    ground = _ground(S, rng)
    sw, walk = rng.uniform(7, 16), rng.uniform(2, 4)
    curb_m = S.material("noise", palette.hsv(rng, (0, 1), (0, 0.1), (0.4, 0.7)), scale=0.5)
    L = rng.uniform(40, 70)
    for side in (-1, 1):
        x_in = side * sw / 2
        xa, xb = sorted([x_in, x_in + side * walk])
        S.add_box((xa, -5, 0), (xb, L, 0.15), curb_m, adjacent=(ground,))
        yy = -5.0
        xf = side * (sw / 2 + walk)
        while yy < L:
            w = rng.uniform(8, 22)
            h = rng.uniform(6, 30)
            _building_x(S, rng, xf + side * rng.uniform(0, 0.8), yy, yy + w, h, ground, side)
            yy += w + (rng.uniform(0, 3) if rng.random() < 0.3 else 0.0)
        _street_props_x(S, rng, ground, x_in + side * 0.6, L)

    def sample_view(r):
        p = np.array([r.uniform(-sw / 3, sw / 3), r.uniform(0, 10), r.uniform(1.4, 2.2)])
        return pose_from_angles(p, np.pi / 2 + r.normal(0, 0.35), r.uniform(-0.05, 0.35), r.normal(0, 0.03)), r.uniform(
            55, 100
        )

    return Layout(S, sample_view, np.array([[-sw / 3, 0, 1.4], [sw / 3, 10, 2.2]]))


def _swap(P):
    P = np.array(P, dtype=float)
    return P[..., [1, 0, 2]]


class _Swapped:
    """Adapter that swaps x and y of everything added to a scene (a mirror that maps
    y-facing builders onto x-facing facades)."""

    def __init__(self, S):
        self.S = S

    def __getattr__(self, k):
        return getattr(self.S, k)

    def add_quad(self, o, u, v, mat):
        return self.S.add_quad(_swap(o), _swap(u), _swap(v), mat)

    def add_polygon(self, verts, mat, axes=None):
        return self.S.add_polygon(_swap(verts), mat, None if axes is None else _swap(axes))

    def add_edge(self, p, q, faces=()):
        return self.S.add_edge(_swap(p), _swap(q), faces)

    def add_blob(self, center, radius, mat, aspect=1.0):
        return self.S.add_blob(_swap(center), radius, mat, aspect)

    def add_box(self, lo, hi, mat, **kw):
        # add_box builds from quads and edges through this adapter's methods
        return type(self.S).add_box(self, lo, hi, mat, **kw)

    def add_wall(self, o, u, v, mat, holes=()):
        return type(self.S).add_wall(self, o, u, v, mat, holes)

    def add_recess(self, *a, **kw):
        return type(self.S).add_recess(self, *a, **kw)


def _building_x(S, rng, xf, y0, y1, h, ground, side):
    """A building on the side ``side`` of the street with its facade at x = xf facing the street."""
    A = _Swapped(S)
    # In swapped coordinates the facade is the plane "y = xf" facing -side.
    building(
        A, rng, y0, y1, xf, rng.uniform(8, 15), h, ground, facing=1 if side < 0 else -1, recessed=rng.random() < 0.15
    )


def _street_props_x(S, rng, ground, x, L):
    _street_props(_Swapped(S), rng, ground, (0, L), x)
