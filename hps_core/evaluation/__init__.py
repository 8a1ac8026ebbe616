"""Metrics against ground truth, and RGB-D ground truth."""
