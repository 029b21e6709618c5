"""Registry of the scene families: name -> builder(rng) -> Layout."""

from __future__ import annotations

from . import outdoor, rooms

SCENES_3D = {
    "room": rooms.room,
    "corridor": rooms.corridor,
    "stairs": rooms.stairs,
    "facade": outdoor.facade,
    "street": outdoor.street,
}
FAMILIES = tuple(SCENES_3D) + ("shapes2d",)
