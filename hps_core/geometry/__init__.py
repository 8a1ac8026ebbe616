"""Cameras, rotations, pose errors, point splatting and the scene: its files, its distance field, its summary."""
