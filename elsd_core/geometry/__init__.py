"""Geometry of line segments: the CAL representation, clipping, sampling."""
