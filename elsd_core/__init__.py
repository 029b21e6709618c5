"""elsd_core: the ELSD line segment detector and descriptor, as a library.

Importing this package has no side effects; heavy modules are imported where used.
"""

__version__ = "0.3.0"

_API = {
    "Detector",
    "match",
    "load_image",
    "list_images",
    "detect_folder",
    "run_matching",
    "read_features",
    "read_matches",
    "draw_lines",
    "draw_matches",
    "save_png",
}


def __getattr__(name: str):
    """Lazy public API (``from elsd_core import Detector, match``); see elsd_core.api."""
    if name in _API:
        from elsd_core import api

        return getattr(api, name)
    raise AttributeError(f"module 'elsd_core' has no attribute {name!r}")
