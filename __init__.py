"""The HPS Blender extension's entry point: the repository builds into one extension zip
(``make extension``), and Blender loads this file as the add-on. Everything is in
``hps_blender/``."""

from .hps_blender import register, unregister  # noqa: F401
