"""Random but plausible colours and materials for man-made scenes (linear RGB)."""

from __future__ import annotations

import colorsys

import numpy as np


def hsv(rng: np.random.Generator, h=(0, 1), s=(0, 1), v=(0, 1)) -> np.ndarray:
    """A colour with hue/saturation/value drawn from the given ranges, as linear RGB (3,)."""
    c = colorsys.hsv_to_rgb(rng.uniform(*h) % 1.0, rng.uniform(*s), rng.uniform(*v))
    return np.array(c) ** 2.2


def wall(rng):
    return hsv(rng, (0.0, 1.0), (0.0, 0.25), (0.6, 0.95))


def wood(rng):
    return hsv(rng, (0.04, 0.11), (0.35, 0.75), (0.3, 0.8))


def any_color(rng):
    return hsv(rng, (0, 1), (0.1, 0.8), (0.15, 0.95))


def wall_material(scene, rng):
    k = rng.choice(["plain", "plaster", "plaster", "stripes", "noise", "tiles"], p=[0.3, 0.3, 0.1, 0.1, 0.1, 0.1])
    c = wall(rng)
    c1 = c * rng.uniform(0.6, 0.9) if k != "stripes" else wall(rng)
    return scene.material(
        str(k),
        c,
        c1,
        scale=rng.uniform(0.1, 0.4) if k != "tiles" else rng.uniform(0.15, 0.4),
        contrast=rng.uniform(0.05, 0.3),
    )


def floor_material(scene, rng):
    k = str(rng.choice(["wood", "tiles", "noise", "plain"], p=[0.4, 0.35, 0.15, 0.1]))
    if k == "wood":
        c = wood(rng)
        return scene.material(
            k, c, c * rng.uniform(0.5, 0.8), scale=rng.uniform(0.3, 1.0), angle=rng.choice([0, np.pi / 2]), contrast=0.3
        )
    c = hsv(rng, (0, 1), (0, 0.3), (0.3, 0.9))
    return scene.material(
        k, c, c * rng.uniform(0.4, 1.3), scale=rng.uniform(0.25, 0.6), contrast=rng.uniform(0.05, 0.3)
    )


def furniture_material(scene, rng):
    if rng.random() < 0.5:
        c = wood(rng)
        return scene.material("wood", c, c * rng.uniform(0.5, 0.8), scale=rng.uniform(0.5, 1.5), contrast=0.3)
    return scene.material(
        str(rng.choice(["plain", "noise"])),
        any_color(rng),
        any_color(rng),
        scale=rng.uniform(0.2, 1.0),
        contrast=rng.uniform(0.05, 0.2),
    )


def facade_material(scene, rng):
    k = str(rng.choice(["brick", "plaster", "plain", "tiles", "noise"], p=[0.3, 0.25, 0.2, 0.15, 0.1]))
    if k == "brick":
        c = hsv(rng, (0.0, 0.08), (0.4, 0.75), (0.35, 0.7))
        return scene.material(k, c, hsv(rng, (0, 1), (0, 0.1), (0.5, 0.8)), scale=rng.uniform(0.2, 0.26), contrast=0.3)
    c = hsv(rng, (0.0, 1.0), (0.0, 0.35), (0.4, 0.9))
    return scene.material(
        k, c, c * rng.uniform(0.6, 0.9), scale=rng.uniform(0.5, 1.5), contrast=rng.uniform(0.05, 0.25)
    )


def glass_material(scene, rng, indoor: bool):
    if indoor:
        c = hsv(rng, (0.5, 0.65), (0.0, 0.3), (0.8, 1.0))
        return scene.material("glass", c, c * 0.7, scale=1.0)
    c = hsv(rng, (0.5, 0.7), (0.1, 0.5), (0.1, 0.45))
    return scene.material("glass", c, hsv(rng, (0.5, 0.7), (0.0, 0.3), (0.5, 0.9)), scale=2.0)
