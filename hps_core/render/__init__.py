"""What to render, and the renderer seam: the core describes, a Renderer (Blender) draws."""
