"""Checkerboard calibration of the head camera: board geometry, detection, solving."""
