"""Readers and writers of the IMU recording formats (BVH, HPS txt, MVNX)."""
