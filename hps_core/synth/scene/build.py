"""A whole procedural scene from its seed and preset: the layout, the textured mesh and
the scan (:func:`generate_scene`), and the files of a capture (:func:`write_scene`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hps_core.atomic import atomic_path, write_atomic
from hps_core.geometry.scene_io import export_glb
from hps_core.synth.realism import REALISMS
from hps_core.synth.scene.finishes import FINISHES, apply_hard_finishes, face_finishes
from hps_core.synth.scene.mesh import build_mesh
from hps_core.synth.scene.params import check_spacing, preset_params
from hps_core.synth.scene.placement import make_layout
from hps_core.synth.scene.scan import ply_bytes, sample_scan, scan_errors
from hps_core.synth.scene.textures import make_atlas, texture_names


def generate_scene(seed: int, preset: str = "tiny", realism: str = "clean", face_textures: list | None = None):
    """One textured ``trimesh.Trimesh`` (a single atlas material) and its ``SceneLayout``;
    ``realism="hard"`` gives it the finishes of :mod:`~hps_core.synth.scene.finishes`.
    ``face_textures``, when given, receives every face's texture (see :func:`build_mesh`)."""
    params = preset_params(preset)
    if realism not in REALISMS:
        raise ValueError(f"unknown realism {realism!r} (expected one of {', '.join(REALISMS)})")
    layout = make_layout(int(seed), preset, params)
    if realism == "hard":
        apply_hard_finishes(layout, int(seed))
    layout.textures = texture_names(layout)
    atlas = make_atlas(int(seed), layout.textures, params.texture_px)
    return build_mesh(layout, params, atlas, face_textures), layout


def write_scene(root: Path, seed: int, preset: str = "tiny", spacing: float = 0.01, realism: str = "clean") -> dict:
    """Write ``scene/mesh.glb``, ``scene/scan.ply`` and ``gt/scene.json`` under ``root``
    (each atomically) and return a small summary. A hard scene also writes
    ``gt/surfaces.npz``: its triangles in the scene frame (``vertices``, ``faces``) and the
    ``finish`` of each face (an index into ``names``: unique, repeated, blank), and its scan
    carries a scanner's errors (:func:`~hps_core.synth.scene.scan.scan_errors`)."""
    preset_params(preset)
    check_spacing(spacing)
    root = Path(root)
    face_textures: list[str] = []
    mesh, layout = generate_scene(seed, preset, realism, face_textures)
    points, colours, normals = sample_scan(mesh, spacing, seed)
    scan_error = {}
    if realism == "hard":  # the scan is off the true surfaces as a real scanner's is
        points, scan_error = scan_errors(points, normals, seed)
    export_glb(mesh, root / "scene" / "mesh.glb")  # Y up, as glTF requires
    with atomic_path(root / "scene" / "scan.ply") as tmp:
        tmp.write_bytes(ply_bytes(points, colours, normals))
    write_atomic(root / "gt" / "scene.json", layout.to_json())
    finish_area = {}
    if realism == "hard":
        finish = face_finishes(face_textures, layout)
        with atomic_path(root / "gt" / "surfaces.npz") as tmp:
            np.savez_compressed(tmp, vertices=mesh.vertices, faces=mesh.faces, finish=finish, names=np.array(FINISHES))
        area = mesh.area_faces
        finish_area = {name: round(float(area[finish == k].sum()), 3) for k, name in enumerate(FINISHES)}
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
        "realism": realism,
        "finish_area_m2": finish_area,
        "scan_error": scan_error,
        "files": {"mesh": "scene/mesh.glb", "scan": "scene/scan.ply", "layout": "gt/scene.json"},
    }
