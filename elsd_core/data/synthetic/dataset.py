"""Deterministic sample generation and a torch Dataset that renders on the fly.

``sample(i)`` depends only on (seed, i, settings), never on the worker that draws it, so a
DataLoader with any number of workers yields identical data.
"""

from __future__ import annotations

import numpy as np

from .families import FAMILIES, SCENES_3D

MIN_LINES = 8


def _size(size) -> tuple[int, int]:
    return (int(size), int(size)) if np.isscalar(size) else (int(size[0]), int(size[1]))


# Held-out camera parameters: ranges the training scenes never draw (every family samples a
# horizontal field of view of at least 50 degrees and a roll of N(0, <= 0.04 rad)).
HELD_OUT_HFOV = (35.0, 48.0)  # degrees
HELD_OUT_ROLL = (0.15, 0.35)  # |roll| in radians, either sign


def held_out_camera(T_wc: np.ndarray, rng) -> tuple[np.ndarray, float]:
    """A view's pose rolled about its optical axis by +-U(HELD_OUT_ROLL), and a field of
    view drawn from HELD_OUT_HFOV. (4, 4) -> ((4, 4), degrees)."""
    roll = rng.uniform(*HELD_OUT_ROLL) * rng.choice([-1.0, 1.0])
    c, s = np.cos(roll), np.sin(roll)
    T = T_wc.copy()
    T[:3, :3] = T_wc[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return T, float(rng.uniform(*HELD_OUT_HFOV))


def render_view(layout, size, rng, effects: float = 1.0, T_wc=None, hfov=None, tries: int = 6, held_out: bool = False):
    """Render one view of a layout; without ``T_wc`` draw views until one shows at least
    8 lines (up to ``tries``); ``held_out`` draws the camera's roll and field of view from
    the held-out ranges. Returns a :class:`~.render.Frame`."""
    from .camera import intrinsics
    from .render import render

    best = None
    for _ in range(tries if T_wc is None else 1):
        if T_wc is None:
            T, fov = layout.sample_view(rng)
            if held_out:
                T, fov = held_out_camera(T, rng)
        else:
            T, fov = T_wc, hfov
        fr = render(layout.scene, intrinsics(size, fov), T, size, rng, effects)
        if best is None or len(fr.lines) > len(best.lines):
            best = fr
        if len(fr.lines) >= MIN_LINES:
            break
    return best


def generate(family: str, size=256, seed: int = 0, effects: float = 1.0, held_out: bool = False) -> dict:
    """One sample of ``family`` ('room', 'corridor', 'stairs', 'facade', 'street' or
    'shapes2d'). ``held_out``: 3D families use the held-out camera ranges (roll and field
    of view never drawn for training; 2D shapes are unaffected).

    Returns:
        dict with image (H, W, 3) uint8 RGB and lines (N, 2, 2) float32 pixels; 3D families
        add edge_id (N,), edge_t (N, 2), depth (H, W) float32 metres, K (3, 3), T_wc (4, 4).
    """
    size = _size(size)
    rng = np.random.default_rng(seed)
    if family == "shapes2d":
        from .shapes2d import render_shapes

        image, lines = render_shapes(size, rng, effects=effects)
        return {"image": image, "lines": lines}
    if family not in SCENES_3D:
        raise ValueError(f"unknown family {family!r}; choose from {', '.join(FAMILIES)}")
    layout = SCENES_3D[family](rng)
    fr = render_view(layout, size, rng, effects, held_out=held_out)
    return {
        "image": fr.image,
        "lines": fr.lines,
        "edge_id": fr.edge_id,
        "edge_t": fr.edge_t,
        "depth": fr.depth,
        "K": fr.K,
        "T_wc": fr.T_wc,
    }


def generate_pair(family: str, size=256, seed: int = 0, mode: str = "homography", effects: float = 1.0) -> dict:
    """A pair with correspondences.

    mode 'homography': image1 is a random homography of image0 (any family);
    mode 'multiview': two camera poses of one 3D scene (3D families only).
    Returns:
        dict with image0, lines0, image1, lines1 and matches (M, 2) int64 (index in lines0,
        index in lines1); 'homography' adds H (3, 3), 'multiview' adds K0, T_wc0, K1, T_wc1,
        depth0, depth1, edge_id0/1, edge_t0/1 and edges3d (E, 2, 3) world edge endpoints.
    """
    from .pairs import homography_pair, multiview_matches, second_view

    size = _size(size)
    if mode == "homography":
        a = generate(family, size, seed, effects)
        rng = np.random.default_rng([seed, 1])
        p = homography_pair(a["image"], a["lines"], rng)
        return {
            "image0": a["image"],
            "lines0": a["lines"],
            "image1": p["image1"],
            "lines1": p["lines1"],
            "matches": p["matches"],
            "H": p["H"],
        }
    if mode != "multiview":
        raise ValueError(f"unknown pair mode {mode!r}; use 'homography' or 'multiview'")
    if family not in SCENES_3D:
        raise ValueError(f"multi-view pairs need a 3D family, not {family!r}")
    rng = np.random.default_rng(seed)
    layout = SCENES_3D[family](rng)
    f0 = render_view(layout, size, rng, effects)
    fov = np.degrees(2 * np.arctan(size[0] / 2 / f0.K[0, 0]))
    f1 = render_view(layout, size, rng, effects, T_wc=second_view(f0.T_wc, rng), hfov=fov * rng.uniform(0.9, 1.1))
    m = multiview_matches(f0.edge_id, f0.edge_t, f1.edge_id, f1.edge_t)
    return {
        "image0": f0.image,
        "lines0": f0.lines,
        "image1": f1.image,
        "lines1": f1.lines,
        "matches": m,
        "K0": f0.K,
        "T_wc0": f0.T_wc,
        "K1": f1.K,
        "T_wc1": f1.T_wc,
        "depth0": f0.depth,
        "depth1": f1.depth,
        "edge_id0": f0.edge_id,
        "edge_id1": f1.edge_id,
        "edge_t0": f0.edge_t,
        "edge_t1": f1.edge_t,
        "edges3d": layout.scene.edge_array(),
    }


def family_of(index: int, seed: int, families) -> str:
    """The family used for sample ``index`` (uniform over ``families``, deterministic)."""
    return families[int(np.random.default_rng([seed, index, 7]).integers(len(families)))]


def _torch_dataset_base():
    import torch.utils.data

    return torch.utils.data.Dataset


class SyntheticLines(_torch_dataset_base()):
    """Synthetic line-segment samples rendered on the fly.

    Args:
        length: number of samples.
        size: int or (W, H).
        families: subset of :data:`FAMILIES` (default: all), drawn uniformly per sample.
        seed: base seed; sample i uses seed (seed, i).
        pairs: None, 'homography' or 'multiview' ('multiview' uses 3D families only).
        effects: camera degradation strength in [0, 1].
    Items (numpy arrays; the default collate turns them into tensors):
        single: image (H, W, 3) uint8 RGB, lines (N, 2, 2) float32;
        pairs: image0, lines0, image1, lines1, matches (M, 2) int64.
    Lines vary in number, so batch with a collate_fn that keeps lists.
    """

    def __init__(
        self,
        length: int,
        size=256,
        families=None,
        seed: int = 0,
        pairs: str | None = None,
        effects: float = 1.0,
        held_out: bool = False,
    ):
        fams = tuple(families or FAMILIES)
        if pairs == "multiview":
            fams = tuple(f for f in fams if f in SCENES_3D)
        bad = [f for f in fams if f not in FAMILIES]
        if bad or not fams:
            raise ValueError(f"unknown or empty families {bad or fams}; choose from {', '.join(FAMILIES)}")
        if pairs not in (None, "homography", "multiview"):
            raise ValueError(f"unknown pairs mode {pairs!r}")
        self.length, self.size, self.families, self.seed = int(length), _size(size), fams, int(seed)
        self.pairs, self.effects = pairs, float(effects)
        if held_out and pairs:
            raise ValueError("held_out applies to single images, not pairs")
        self.held_out = bool(held_out)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < self.length:
            raise IndexError(i)
        fam = family_of(i, self.seed, self.families)
        seed = int(np.random.default_rng([self.seed, i]).integers(2**63))
        if self.pairs:
            d = generate_pair(fam, self.size, seed, self.pairs, self.effects)
            keys = ("image0", "lines0", "image1", "lines1", "matches")
        else:
            d = generate(fam, self.size, seed, self.effects, self.held_out)
            keys = ("image", "lines")
        out = {k: d[k] for k in keys}
        out["family"] = fam
        return out
