"""Scene meshes and scans on disk, in the world frame.

glTF (GLB/GLTF) is Y up by its specification, and Blender's importer turns it into
Blender's (and this product's) Z up. So a GLB stores world point (x, y, z) as
(x, z, -y): :func:`export_glb` converts on the way out and :func:`load_scene` on the
way in. PLY and OBJ files are stored in the world frame as they are.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hps_core.atomic import atomic_path
from hps_core.errors import InputError

WORLD_TO_GLTF = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
GLTF_SUFFIXES = (".glb", ".gltf")


def load_scene(path: str | Path, file_type: str | None = None):
    """A trimesh object (Trimesh, PointCloud or Scene) in the world frame, Z up."""
    import trimesh  # Blender's side imports this module: numpy only  # noqa: PLC0415

    path = Path(path)
    loaded = trimesh.load(path, file_type=file_type, process=False)
    if (file_type or path.suffix.lower().lstrip(".")) in ("glb", "gltf"):
        loaded.apply_transform(np.linalg.inv(WORLD_TO_GLTF))
    return loaded


def export_glb(geometry, path: str | Path) -> None:
    """Write a trimesh Trimesh or Scene in the world frame as a Y-up GLB, atomically."""
    import trimesh  # Blender's side imports this module: numpy only  # noqa: PLC0415

    scene = geometry.copy() if isinstance(geometry, trimesh.Scene) else trimesh.Scene([geometry.copy()])
    scene.apply_transform(WORLD_TO_GLTF)
    with atomic_path(Path(path)) as tmp:
        scene.export(tmp, file_type="glb")


def load_scan(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) float32 points and (P, 3) uint8 colours of a coloured point cloud (PLY)."""

    try:
        cloud = load_scene(path)
    except Exception as exc:  # trimesh raises many types on a damaged file
        raise InputError(path, f"cannot read the scan: {exc}") from None
    vertices = np.asarray(getattr(cloud, "vertices", np.zeros((0, 3))), dtype=np.float32)
    if len(vertices) == 0:
        raise InputError(path, "the scan has no points")
    colors = getattr(cloud, "colors", None)
    if colors is None or len(colors) != len(vertices):
        visual = getattr(cloud, "visual", None)
        colors = getattr(visual, "vertex_colors", None)
    colors = (
        np.full((len(vertices), 3), 200, np.uint8)
        if colors is None or len(colors) != len(vertices)
        else np.asarray(colors)[:, :3].astype(np.uint8)
    )
    return vertices, colors
