"""Other line detectors, run as peers of ELSD: baselines to measure against and teachers
whose lines label photos for training (:mod:`elsd_core.peers.mlsd`)."""
