"""Alternative inference backends with the :class:`elsd_core.inference.detector.Detector` interface
(``detect_batch``, ``detect``, ``describe``, ``name``, ``config``, ``has_descriptors``).

- :mod:`elsd_core.deploy.backends.onnx`: the network in onnxruntime (``elsd export`` files).
"""
