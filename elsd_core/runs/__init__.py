"""Runs over collections: a detector over folders of images (locally or on a Ray cluster)
and over videos, the pairs of a list matched, the lines of a video tracked; each into a
results file that is added to, checked against the settings that made it, and resumed
after an interruption."""
