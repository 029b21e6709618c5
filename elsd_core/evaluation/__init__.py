"""Evaluation: predictions first, then scoring (sAP, AP^H, matching), with baselines."""
