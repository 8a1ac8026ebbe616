"""The HPS Blender extension's entry point: the repository builds into one extension zip
(``make extension``), and Blender loads this file as the add-on. Everything is in
``hps_blender/``."""

if __package__:  # Blender loads the extension as a package (bl_ext.<repository>.hps)
    from .hps_blender import register, unregister  # noqa: F401
else:
    # A checkout whose folder is not a valid package name (a clone in "hps-blender" or
    # "tmp.x1y2"): pytest imports this file as a plain module while it collects the tests.
    from hps_blender import register, unregister  # noqa: F401
