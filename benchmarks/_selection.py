"""The selection sets and their scores, shared by the decoding-choice benchmarks
(``tripoint_decoding.py``, ``flip_decoding.py``, ``fast_decoding.py``): sAP^10 on labelled
YorkUrban photos and synthetic interiors, repeatability on photos under one random
homography each."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SelectionSets:
    york: list  # YorkUrban samples (elsd_core.data.york)
    synth: list  # Wireframe-form samples, their test split
    photos: list  # (name, image) pairs, longer side at most 512
    pairs: list  # one random homography per photo (repeatability.make_pairs, seed 0)


def load_selection_sets(york: str, wireframe: str, photos: str, photo_limit: int) -> SelectionSets:
    """The sets of the folders given (``--york``, ``--wireframe``, ``--photos``)."""
    from repeatability import load_photos, make_pairs

    from elsd_core.data.registry import load_dataset

    shots = load_photos([photos], 512)[:photo_limit]
    return SelectionSets(
        york=load_dataset("york", york),
        synth=load_dataset("wireframe", wireframe, "test"),
        photos=shots,
        pairs=make_pairs(shots, 1, seed=0),
    )


def selection_scores(name: str, fn, sets: SelectionSets) -> dict:
    """``fn(rgb) -> (lines, scores)`` on the selection sets: ``york_sAP10``,
    ``synth_sAP10``, ``rep5``, ``loc5`` and ``lines_per_photo`` (of the repeatability
    photos)."""
    from real_images import accuracy_rows
    from repeatability import score_method

    y = accuracy_rows(sets.york, [(name, fn)], "york", bootstrap=0)[0]
    s = accuracy_rows(sets.synth, [(name, fn)], "wireframe", bootstrap=0)[0]
    r = score_method(lambda img: (fn(img)[0], None), sets.photos, sets.pairs)
    return {
        "york_sAP10": y["sAP10"],
        "synth_sAP10": s["sAP10"],
        "rep5": round(r["rep5"], 1),
        "loc5": round(r["loc5"], 2),
        "lines_per_photo": round(r["lines_per_image"], 1),
    }


def detector_fn(det):
    """fn(rgb) -> (lines, scores) of a Detector."""

    def fn(img):
        out = det.detect(img)
        return out["lines"], out["scores"]

    return fn
