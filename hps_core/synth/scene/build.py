"""A whole procedural scene from its seed and preset: the layout, the textured mesh and
the scan (:func:`generate_scene`), and the files of a capture (:func:`write_scene`)."""

from __future__ import annotations

from pathlib import Path

from hps_core.atomic import atomic_path, write_atomic
from hps_core.geometry.scene_io import export_glb
from hps_core.synth.scene.mesh import build_mesh
from hps_core.synth.scene.params import check_spacing, preset_params
from hps_core.synth.scene.placement import make_layout
from hps_core.synth.scene.scan import ply_bytes, sample_scan
from hps_core.synth.scene.textures import make_atlas, texture_names


def generate_scene(seed: int, preset: str = "tiny"):
    """One textured ``trimesh.Trimesh`` (a single atlas material) and its ``SceneLayout``."""
    params = preset_params(preset)
    layout = make_layout(int(seed), preset, params)
    layout.textures = texture_names(layout)
    atlas = make_atlas(int(seed), layout.textures, params.texture_px)
    return build_mesh(layout, params, atlas), layout


def write_scene(root: Path, seed: int, preset: str = "tiny", spacing: float = 0.01) -> dict:
    """Write ``scene/mesh.glb``, ``scene/scan.ply`` and ``gt/scene.json`` under ``root``
    (each atomically) and return a small summary."""
    preset_params(preset)
    check_spacing(spacing)
    root = Path(root)
    mesh, layout = generate_scene(seed, preset)
    points, colours, normals = sample_scan(mesh, spacing, seed)
    export_glb(mesh, root / "scene" / "mesh.glb")  # Y up, as glTF requires
    with atomic_path(root / "scene" / "scan.ply") as tmp:
        tmp.write_bytes(ply_bytes(points, colours, normals))
    write_atomic(root / "gt" / "scene.json", layout.to_json())
    return {
        "seed": int(seed),
        "preset": preset,
        "spacing": spacing,
        "rooms": len(layout.rooms),
        "doorways": len(layout.doorways),
        "seats": len(layout.seats),
        "stairs": len(layout.stairs),
        "faces": int(len(mesh.faces)),
        "area_m2": round(float(mesh.area), 3),
        "points": int(len(points)),
        "files": {"mesh": "scene/mesh.glb", "scan": "scene/scan.ply", "layout": "gt/scene.json"},
    }
