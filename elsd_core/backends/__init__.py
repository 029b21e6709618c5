"""Alternative inference backends with the :class:`elsd_core.inference.Detector` interface
(``detect_batch``, ``detect``, ``describe``, ``name``, ``config``, ``has_descriptors``).

- :mod:`elsd_core.backends.onnx`: the network in onnxruntime (``elsd export`` files).
"""
