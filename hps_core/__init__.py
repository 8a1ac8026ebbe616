"""HPS core: every pipeline stage as plain Python. Never imports bpy."""

__version__ = "0.1.0"
