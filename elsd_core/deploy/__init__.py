"""Deployment: export of a model to ONNX, and the backends that run an exported model
without PyTorch (onnxruntime)."""
