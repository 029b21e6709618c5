"""Training: configs, data, dynamic lines, the loop, multi-process setup."""
