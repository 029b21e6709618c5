"""Inference: the Detector (network, decoding, refinement), line descriptors, matching,
batch runs over folders and videos, backends and export."""
