"""The error of a bad parameter value (no heavy imports: the CLI catches it cheaply)."""

from __future__ import annotations


class ParameterError(ValueError):
    """A bad value of the parameter ``param`` (``device``, ``input_size``): ``str(e)`` is
    ``"param: reason"``; ``reason`` alone reads on after a command-line flag."""

    def __init__(self, param: str, reason: str):
        super().__init__(f"{param}: {reason}")
        self.param, self.reason = param, reason
