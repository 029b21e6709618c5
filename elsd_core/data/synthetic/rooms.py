"""Indoor scene families: furnished Manhattan rooms, corridors and stairwells."""

from __future__ import annotations

import itertools

import numpy as np

from . import palette
from .camera import pose_from_angles
from .scene3d import Layout, Scene

Z = np.array([0.0, 0.0, 1.0])


def _walls(W, D):
    """(origin, u vector, inward normal) of the 4 walls of a [0,W]x[0,D] room."""
    return [
        (np.array([0.0, 0, 0]), np.array([W, 0, 0.0]), np.array([0, -1.0, 0])),
        (np.array([W, 0, 0.0]), np.array([0, D, 0.0]), np.array([1.0, 0, 0])),
        (np.array([W, D, 0.0]), np.array([-W, 0, 0.0]), np.array([0, 1.0, 0])),
        (np.array([0, D, 0.0]), np.array([0, -D, 0.0]), np.array([-1.0, 0, 0])),
    ]


def _box_at_wall(o, uh, n, a, b, depth, z0, z1, gap=0.003):
    """lo/hi of a box against a wall: u in [a, b], ``depth`` into the room, z in [z0, z1]."""
    p = [o + a * uh - gap * n, o + b * uh - (gap + depth) * n]
    P = np.stack(p)
    lo, hi = P.min(0), P.max(0)
    lo[2], hi[2] = z0, z1
    return lo, hi


def _place(intervals, length, width, rng, margin=0.15, tries=8):
    """A free interval [a, a+width] along [0, length] avoiding ``intervals``; None if full."""
    for _ in range(tries):
        if length - 2 * margin < width:
            return None
        a = rng.uniform(margin, length - margin - width)
        if all(a + width + 0.05 < i0 or a > i1 + 0.05 for i0, i1 in intervals):
            intervals.append((a, a + width))
            return a
    return None


def _bookshelf(S, lo, hi, mat, rng, adjacent):
    """Open shelf unit: two sides, top, bottom, boards, and a few books."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    t = 0.025
    span = np.argmax((hi - lo)[:2])  # the long horizontal axis
    e = np.zeros(3)
    e[span] = 1
    L = (hi - lo)[span]
    S.add_box(lo, hi - e * (L - t), mat, adjacent=adjacent)
    S.add_box(lo + e * (L - t), hi, mat, adjacent=adjacent)
    n = int(rng.integers(2, 6))
    zs = np.linspace(lo[2], hi[2] - t, n + 1)
    back_dir = 1 - e
    back_dir[2] = 0
    for z in zs:
        blo, bhi = lo + e * t, hi - e * t
        blo[2], bhi[2] = z, z + t
        S.add_box(blo, bhi, mat)
    for z0, z1 in itertools.pairwise(zs):
        x = lo[span] + t + 0.01
        while x < hi[span] - t - 0.05 and rng.random() < 0.9:
            w = rng.uniform(0.02, 0.06)
            h = min(rng.uniform(0.15, 0.32), (z1 - z0 - t) * 0.95)
            if x + w > hi[span] - t:
                break
            blo, bhi = lo.copy(), hi.copy()
            blo[span], bhi[span] = x, x + w
            blo[2], bhi[2] = z0 + t, z0 + t + h
            other = 1 - span
            d = (hi - lo)[other]
            blo[other] = lo[other] + d * rng.uniform(0.05, 0.3)
            bhi[other] = hi[other] - d * 0.05
            S.add_box(blo, bhi, S.material("plain", palette.any_color(rng), contrast=0.05))
            x += w + (rng.uniform(0.0, 0.01) if rng.random() < 0.8 else rng.uniform(0.05, 0.2))


def _table(S, x, y, w, d, h, mat, floor):
    t = 0.04
    S.add_box((x, y, h - t), (x + w, y + d, h), mat, bottom=True)
    lw = 0.05
    for lx, ly in ((x, y), (x + w - lw, y), (x, y + d - lw), (x + w - lw, y + d - lw)):
        S.add_box((lx, ly, 0), (lx + lw, ly + lw, h - t), mat, top=False, adjacent=(floor,))


# One long recipe of the scene, step after step (walls, openings, furniture, lamps, clutter):
# split, it would pass a dozen shared locals around. Its random draws fix the datasets.
def furnished_room(rng: np.random.Generator, W=None, D=None, H=None, corridor=False) -> Layout:  # noqa: C901
    """A closed Manhattan room with doors, windows, furniture, frames, lamps and clutter."""
    S = Scene()
    W = W or rng.uniform(3.0, 7.0)
    D = D or rng.uniform(3.5, 9.0)
    H = H or rng.uniform(2.4, 3.3)
    wall_m = palette.wall_material(S, rng)
    wall_m2 = palette.wall_material(S, rng) if rng.random() < 0.3 else wall_m
    floor_m = palette.floor_material(S, rng)
    ceil_m = S.material("plaster", palette.hsv(rng, (0, 1), (0, 0.05), (0.8, 0.95)), contrast=0.05)
    door_m = palette.furniture_material(S, rng)
    glass_m = palette.glass_material(S, rng, indoor=True)
    floor = S.add_quad((0, 0, 0), (W, 0, 0), (0, D, 0), floor_m)
    ceil = S.add_quad((0, 0, H), (W, 0, 0), (0, D, 0), ceil_m)
    wall_faces, frames = [], []
    obstacles = []
    for wi, (o, u, n) in enumerate(_walls(W, D)):
        L = np.linalg.norm(u)
        uh = u / L
        occ: list = []
        holes, recesses = [], []
        n_doors = rng.integers(0, 2) if not corridor else (int(L / rng.uniform(2.5, 5)) if wi % 2 else 0)
        if corridor and wi % 2 == 0 and rng.random() < 0.5:
            n_doors = 1
        for _ in range(int(n_doors)):
            dw, dh = rng.uniform(0.8, 1.0), min(rng.uniform(2.0, 2.2), H - 0.2)
            a = _place(occ, L, dw, rng, margin=0.2)
            if a is not None:
                holes.append((a, a + dw, 0.0, dh))
                recesses.append(("door", a, dw, dh, 0.0))
        n_win = rng.integers(0, 3) if (not corridor or wi % 2 == 0) else 0
        for _ in range(int(n_win)):
            ww, wh = rng.uniform(0.6, 1.8), rng.uniform(0.8, 1.5)
            sill = rng.uniform(0.7, 1.0)
            if sill + wh > H - 0.15:
                continue
            a = _place(occ, L, ww, rng, margin=0.3)
            if a is not None:
                holes.append((a, a + ww, sill, sill + wh))
                recesses.append(("window", a, ww, wh, sill))
        wm = wall_m if wi % 2 == 0 else wall_m2
        faces = S.add_wall(o, u, Z * H, wm, holes)
        wall_faces.append(faces)
        for kind, a, w, h, z0 in recesses:
            c = o + a * uh + z0 * Z
            if kind == "door":
                S.add_recess(c, uh, Z, n, w, h, rng.uniform(0.08, 0.2), wm, door_m, faces, door=True)
            else:
                S.add_recess(c, uh, Z, n, w, h, rng.uniform(0.1, 0.3), wm, glass_m, faces)
                if rng.random() < 0.5:  # mullion
                    m = S.material("plain", palette.hsv(rng, (0, 1), (0, 0.1), (0.7, 0.95)))
                    dep = c + n * 0.1
                    S.add_box(*_sorted(dep + (w / 2 - 0.03) * uh, dep + (w / 2 + 0.03) * uh + h * Z - 0.05 * n), m)
                if rng.random() < 0.4:  # sill board
                    lo, hi = _box_at_wall(o, uh, n, a - 0.05, a + w + 0.05, 0.12, z0 - 0.03, z0, gap=-0.05)
                    S.add_box(lo, hi, palette.furniture_material(S, rng), bottom=True)
        # furniture along this wall
        for _ in range(int(rng.integers(0, 4 if not corridor else 2))):
            kind = rng.choice(["cabinet", "shelf", "low", "frame", "frame", "radiator"])
            if kind == "frame":
                fw, fh = rng.uniform(0.3, 1.2), rng.uniform(0.3, 0.9)
                a = _place(frames, L, fw, rng)
                if a is None:
                    continue
                z0 = rng.uniform(1.0, max(1.05, H - fh - 0.3))
                lo, hi = _box_at_wall(o, uh, n, a, a + fw, rng.uniform(0.015, 0.04), z0, z0 + fh)
                S.add_box(
                    lo,
                    hi,
                    S.material("noise", palette.any_color(rng), palette.any_color(rng), scale=rng.uniform(0.05, 0.3)),
                    bottom=True,
                    adjacent=faces,
                )
                continue
            fw = rng.uniform(0.5, 2.0)
            a = _place(occ, L, fw, rng)
            if a is None:
                continue
            m = palette.furniture_material(S, rng)
            if kind == "cabinet":
                lo, hi = _box_at_wall(
                    o, uh, n, a, a + fw, rng.uniform(0.35, 0.6), 0, rng.uniform(0.7, min(2.2, H - 0.1))
                )
                S.add_box(lo, hi, m, adjacent=(floor,))
                if rng.random() < 0.6:  # doors of the cabinet as thin boxes on its front
                    k = int(rng.integers(1, 4))
                    ww = fw / k
                    for j in range(k):
                        dlo, dhi = _box_at_wall(
                            o,
                            uh,
                            n,
                            a + j * ww + 0.01,
                            a + (j + 1) * ww - 0.01,
                            0.015,
                            0.08,
                            hi[2] - 0.03,
                            gap=0.003 + (hi - lo)[:2].dot(np.abs(n[:2])),
                        )
                        S.add_box(dlo, dhi, m, bottom=True)
            elif kind == "shelf":
                lo, hi = _box_at_wall(
                    o, uh, n, a, a + fw, rng.uniform(0.25, 0.4), 0, rng.uniform(1.0, min(2.2, H - 0.1))
                )
                _bookshelf(S, lo, hi, m, rng, (floor,))
            elif kind == "low":
                lo, hi = _box_at_wall(o, uh, n, a, a + fw, rng.uniform(0.4, 0.7), 0, rng.uniform(0.4, 0.8))
                S.add_box(lo, hi, m, adjacent=(floor,))
                if rng.random() < 0.6:
                    top = (lo + hi) / 2
                    top[2] = hi[2]
                    r = rng.uniform(0.06, 0.2)
                    S.add_blob(top + Z * r * 0.9, r, S.material("plain", palette.any_color(rng)), rng.uniform(0.7, 1.5))
            else:
                lo, hi = _box_at_wall(o, uh, n, a, a + fw, 0.08, 0.15, rng.uniform(0.5, 0.8), gap=0.04)
                S.add_box(
                    lo,
                    hi,
                    S.material("stripes", palette.wall(rng), palette.wall(rng) * 0.6, scale=0.06, angle=0.0),
                    bottom=True,
                )
            obstacles.append((lo, hi))
    # floor/ceiling corners and vertical corners
    for wi, (o, u, _n) in enumerate(_walls(W, D)):
        L = np.linalg.norm(u)
        uh = u / L
        faces = wall_faces[wi]
        S.add_edge(o + H * Z, o + u + H * Z, (ceil,) + tuple(faces))
        nxt = wall_faces[(wi + 1) % 4]
        S.add_edge(o + u, o + u + H * Z, tuple(faces) + tuple(nxt))
        # floor corner, interrupted by doors (the threshold continues the floor)
        doors = sorted((h0, h1) for (h0, h1, v0, v1) in _holes_of(S, faces, o, uh) if v0 < 1e-6)
        a = 0.0
        for d0, d1 in doors + [(L, L)]:
            if d0 - a > 1e-6:
                S.add_edge(o + a * uh, o + d0 * uh, (floor,) + tuple(faces))
            a = d1
    # tables, lamps, plants
    for _ in range(int(rng.integers(0, 3 if not corridor else 1))):
        w, d = rng.uniform(0.6, 1.8), rng.uniform(0.5, 1.0)
        x, y = rng.uniform(0.6, max(0.7, W - w - 0.6)), rng.uniform(0.6, max(0.7, D - d - 0.6))
        h = rng.uniform(0.45, 0.8)
        _table(S, x, y, w, d, h, palette.furniture_material(S, rng), floor)
        obstacles.append((np.array([x, y, 0]), np.array([x + w, y + d, h])))
        for _ in range(int(rng.integers(0, 3))):
            r = rng.uniform(0.04, 0.15)
            c = np.array([rng.uniform(x + r, x + w - r), rng.uniform(y + r, y + d - r), h + r])
            S.add_blob(c, r, S.material("noise", palette.any_color(rng), palette.any_color(rng), scale=0.1))
    n_lamps = max(1, int(W * D / 12))
    for _ in range(n_lamps):
        p = np.array([rng.uniform(0.8, W - 0.8), rng.uniform(0.8, D - 0.8), H - 0.3])
        S.add_light(p, rng.uniform(0.6, 1.4))
        if rng.random() < 0.5:
            a, b = rng.uniform(0.3, 0.6), rng.uniform(0.3, 1.2)
            S.add_box(
                (p[0] - a / 2, p[1] - b / 2, H - 0.03),
                (p[0] + a / 2, p[1] + b / 2, H),
                S.material("emissive", np.ones(3)),
                bottom=True,
                top=False,
                adjacent=(ceil,),
            )
        else:
            S.add_blob(p + Z * 0.1, rng.uniform(0.12, 0.25), S.material("emissive", np.ones(3) * 0.9), 0.6)
    if rng.random() < 0.5:  # plant
        c = np.array([rng.uniform(0.4, W - 0.4), rng.uniform(0.4, D - 0.4), 0])
        S.add_box(c - (0.15, 0.15, 0), c + (0.15, 0.15, 0.35), palette.furniture_material(S, rng), adjacent=(floor,))
        leaf = S.material(
            "noise",
            palette.hsv(rng, (0.22, 0.4), (0.4, 0.9), (0.1, 0.5)),
            palette.hsv(rng, (0.22, 0.4), (0.4, 0.9), (0.1, 0.5)),
            scale=0.05,
        )
        for _ in range(int(rng.integers(6, 16))):
            S.add_blob(
                c + (rng.normal(0, 0.15), rng.normal(0, 0.15), rng.uniform(0.5, 1.1)),
                rng.uniform(0.06, 0.15),
                leaf,
                rng.uniform(0.4, 1.0),
            )
        obstacles.append((c - (0.3, 0.3, 0), c + (0.3, 0.3, 1.2)))
    S.add_light(np.array([W / 2, D / 2, H * 0.8]), 0.3)

    def sample_view(r):
        for _ in range(50):
            p = np.array(
                [
                    r.uniform(0.4, W - 0.4),
                    r.uniform(0.4, D - 0.4),
                    r.uniform(1.0, 1.8) if r.random() < 0.8 else r.uniform(0.4, H - 0.3),
                ]
            )
            if corridor and r.random() < 0.7:
                p[1] = r.uniform(0.3, D * 0.3)
            if not any((lo[:2] - 0.3 < p[:2]).all() and (p[:2] < hi[:2] + 0.3).all() for lo, hi in obstacles):
                break
        yaw = r.uniform(-np.pi, np.pi) if not corridor or r.random() < 0.3 else np.pi / 2 + r.normal(0, 0.3)
        pitch = np.clip(r.normal(0, 0.2), -0.6, 0.6)
        T = pose_from_angles(p, yaw, pitch, r.normal(0, 0.04))
        return T, r.uniform(50, 100) if r.random() < 0.85 else r.uniform(100, 120)

    return Layout(S, sample_view, np.array([[0.4, 0.4, 1.0], [W - 0.4, D - 0.4, 1.8]]))


def _sorted(p, q):
    P = np.stack([p, q])
    return P.min(0), P.max(0)


def _holes_of(S, faces, o, uh):
    """Recover door openings on a wall from its pieces: gaps at floor level."""
    # pieces touching the floor, as u intervals
    iv = []
    for f in faces:
        v = S.face_verts[f]
        if v[:, 2].min() < 1e-6:
            uu = (v - o) @ uh
            iv.append((uu.min(), uu.max()))
    iv.sort()
    gaps = []
    for (_a0, a1), (b0, _b1) in itertools.pairwise(iv):
        if b0 - a1 > 1e-6:
            gaps.append((a1, b0, 0.0, 1.0))
    return gaps


def room(rng: np.random.Generator) -> Layout:
    """A furnished room (3-7 m by 3.5-9 m)."""
    return furnished_room(rng)


def corridor(rng: np.random.Generator) -> Layout:
    """A long narrow room with doors along its sides and ceiling lights."""
    return furnished_room(rng, W=rng.uniform(1.6, 3.0), D=rng.uniform(10, 25), H=rng.uniform(2.4, 3.0), corridor=True)


def stairs(rng: np.random.Generator) -> Layout:
    """A two-storey stairwell with a straight flight, a landing slab, handrail and posts."""
    S = Scene()
    W, D = rng.uniform(2.8, 4.5), rng.uniform(6.0, 9.0)
    Hf = rng.uniform(2.6, 3.2)
    H = Hf * 2
    wall_m = palette.wall_material(S, rng)
    floor_m = palette.floor_material(S, rng)
    step_m = palette.floor_material(S, rng) if rng.random() < 0.5 else floor_m
    side_m = S.material("plaster", palette.wall(rng), contrast=0.05)
    floor = S.add_quad((0, 0, 0), (W, 0, 0), (0, D, 0), floor_m)
    ceil = S.add_quad((0, 0, H), (W, 0, 0), (0, D, 0), S.material("plain", palette.wall(rng)))
    walls = []
    for o, u, _n in _walls(W, D):
        walls.append(S.add_wall(o, u, Z * H, wall_m))
    for wi, (o, u, _n) in enumerate(_walls(W, D)):
        S.add_edge(o, o + u, (floor, *walls[wi]))
        S.add_edge(o + H * Z, o + u + H * Z, (ceil, *walls[wi]))
        S.add_edge(o + u, o + u + H * Z, (*walls[wi], *walls[(wi + 1) % 4]))
    sw = rng.uniform(1.0, min(1.6, W - 1.0))
    nstep = int(round(Hf / rng.uniform(0.16, 0.19)))
    r, g = Hf / nstep, rng.uniform(0.25, 0.32)
    y0 = rng.uniform(0.5, max(0.6, D - nstep * g - 1.5))
    left = walls[3]
    side_faces = []
    prev_tread = floor
    for i in range(nstep):
        y, z = y0 + i * g, i * r
        riser = S.add_quad((0, y, z), (sw, 0, 0), (0, 0, r), step_m)
        tread = S.add_quad((0, y, z + r), (sw, 0, 0), (0, g, 0), step_m)
        side = S.add_polygon(
            np.array([[sw, y, 0], [sw, y + g, 0], [sw, y + g, z + r], [sw, y, z + r]]),
            side_m,
            np.array([[sw, 0, 0], [0, 1, 0], [0, 0, 1.0]]),
        )
        side_faces.append(side)
        S.add_edge((0, y, z), (sw, y, z), (riser, prev_tread))  # inner corner
        S.add_edge((0, y, z + r), (sw, y, z + r), (riser, tread))  # nosing
        S.add_edge((sw, y, z), (sw, y, z + r), (riser, side))
        S.add_edge((sw, y, z + r), (sw, y + g, z + r), (tread, side))
        S.add_edge((0, y, z), (0, y, z + r), (riser, *left))
        S.add_edge((0, y, z + r), (0, y + g, z + r), (tread, *left))
        prev_tread = tread
    ye = y0 + nstep * g
    S.add_edge((sw, y0, 0), (sw, ye, 0), (floor, *side_faces))
    # landing slab of the upper floor
    slab = S.add_box((0, ye, Hf - 0.25), (W, D, Hf), floor_m, bottom=True)
    # handrail along the flight
    post_m = palette.furniture_material(S, rng)
    hr = 0.9
    for i in range(0, nstep + 1, max(1, nstep // 4)):
        y = y0 + i * g
        S.add_box((sw - 0.06, y + 0.02, i * r + (r if i < nstep else 0)), (sw - 0.02, y + 0.06, i * r + hr), post_m)
    a, b = np.array([sw - 0.07, y0, hr + r]), np.array([sw - 0.07, ye, Hf + hr])
    t = 0.05
    top = S.add_polygon(np.stack([a + Z * t, b + Z * t, b + Z * t + (0.08, 0, 0), a + Z * t + (0.08, 0, 0)]), post_m)
    front = S.add_polygon(np.stack([a + (0.08, 0, 0), b + (0.08, 0, 0), b + (0.08, 0, t), a + (0.08, 0, t)]), post_m)
    S.add_edge(a + (0.08, 0, t), b + (0.08, 0, t), (top, front))
    S.add_edge(a + (0.08, 0, 0), b + (0.08, 0, 0), (front,))
    # doors on both levels
    door_m = palette.furniture_material(S, rng)
    for lvl in (0.0, Hf):
        x0 = rng.uniform(sw + 0.3, max(sw + 0.35, W - 1.2))
        c = np.array([x0, D - 0.002, lvl])
        S.add_box(c + (0, -0.03, 0), c + (0.9, 0, 2.05), door_m, adjacent=(*walls[2], floor, slab["+z"]))
    for lvl in (Hf * 0.9, H * 0.95):
        S.add_light(np.array([W / 2, D / 2, lvl]), 1.2)
        S.add_blob(np.array([W / 2, D / 2, lvl]), 0.15, S.material("emissive", np.ones(3)), 0.5)

    def sample_view(rr):
        if rr.random() < 0.6:  # from the bottom, looking up the flight
            p = np.array([rr.uniform(sw * 0.5, W - 0.4), rr.uniform(0.3, max(0.35, y0 - 0.2)), rr.uniform(1.2, 1.8)])
            yaw, pitch = np.pi / 2 + rr.normal(0, 0.35), rr.uniform(0.0, 0.5)
        else:  # from the landing, looking down
            p = np.array(
                [rr.uniform(0.4, W - 0.4), rr.uniform(min(ye + 0.3, D - 0.4), D - 0.4), Hf + rr.uniform(1.2, 1.8)]
            )
            yaw, pitch = -np.pi / 2 + rr.normal(0, 0.35), rr.uniform(-0.6, -0.1)
        return pose_from_angles(p, yaw, pitch, rr.normal(0, 0.04)), rr.uniform(55, 105)

    return Layout(S, sample_view, np.array([[sw + 0.3, 0.3, 1.2], [W - 0.4, max(0.35, y0 - 0.2), 1.8]]))
