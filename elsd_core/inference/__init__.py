"""Inference: the Detector (network, decoding, refinement), line descriptors and matching
(runs over collections are in :mod:`elsd_core.runs`, export and backends in
:mod:`elsd_core.deploy`)."""
