"""elsd_core: the ELSD line segment detector and descriptor, as a library.

Importing this package has no side effects; heavy modules are imported where used.
"""
__version__ = "0.1.0"
