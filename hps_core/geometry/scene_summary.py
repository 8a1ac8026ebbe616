"""Summaries of scene files (PLY, OBJ, GLB/GLTF) for ``hps inspect``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from hps_core.errors import InputError
from hps_core.geometry.scene_io import load_scene

SCENE_SUFFIXES = {".ply": "ply", ".obj": "obj", ".glb": "glb", ".gltf": "gltf"}


def _geometry_colours(geom: Any) -> str:
    """'vertex', 'face', 'texture' or 'none'."""

    if isinstance(geom, trimesh.PointCloud):
        colors = getattr(geom, "colors", None)
        return "vertex" if colors is not None and len(colors) == len(geom.vertices) else "none"
    visual = getattr(geom, "visual", None)
    if visual is None:
        return "none"
    kind = visual.kind
    if kind == "texture":
        material = getattr(visual, "material", None)
        image = getattr(material, "image", None) or getattr(material, "baseColorTexture", None)
        return "texture" if image is not None else "none"
    return kind if kind in ("vertex", "face") else "none"


def summarize_scene(path: str | Path) -> dict:
    """Point/vertex and face counts, bounds, and which colours are present."""

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file does not exist")
    fmt = SCENE_SUFFIXES.get(path.suffix.lower())
    if fmt is None:
        raise InputError(path, f"unsupported file type {path.suffix!r} (expected {', '.join(SCENE_SUFFIXES)})")
    if path.stat().st_size == 0:
        raise InputError(path, "file is empty")

    try:
        loaded = load_scene(path, file_type=fmt)
    except Exception as exc:  # the parser's own error, reported against the file
        raise InputError(path, f"cannot be read as {fmt.upper()}: {exc}") from None

    if isinstance(loaded, trimesh.Scene):
        geoms = list(loaded.dump()) if loaded.geometry else []
        kind = "scene"
    else:
        geoms = [loaded]
        kind = "point cloud" if isinstance(loaded, trimesh.PointCloud) else "mesh"
    if not geoms or sum(len(g.vertices) for g in geoms) == 0:
        raise InputError(path, "contains no points or vertices")

    vertices = np.concatenate([np.asarray(g.vertices, dtype=np.float64) for g in geoms])
    faces = sum(len(getattr(g, "faces", ())) for g in geoms)
    if not np.isfinite(vertices).all():
        raise InputError(path, "contains non-finite coordinates")
    colours = sorted({_geometry_colours(g) for g in geoms} - {"none"})
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    return {
        "file": str(path),
        "format": fmt.upper(),
        "kind": kind,
        "points": int(len(vertices)),
        "faces": int(faces),
        "geometries": len(geoms),
        "bounds_min": lo.round(6).tolist(),
        "bounds_max": hi.round(6).tolist(),
        "extent": (hi - lo).round(6).tolist(),
        "colours": colours or ["none"],
        "has_colours": bool(colours),
    }


def format_summary(summary: dict) -> str:
    lo = ", ".join(f"{v:.3f}" for v in summary["bounds_min"])
    hi = ", ".join(f"{v:.3f}" for v in summary["bounds_max"])
    ext = " x ".join(f"{v:.3f}" for v in summary["extent"])
    lines = [
        f"{summary['file']}",
        f"  format:   {summary['format']} ({summary['kind']}, {summary['geometries']} geometr{'y' if summary['geometries'] == 1 else 'ies'})",
        f"  points:   {summary['points']:,}",
        f"  faces:    {summary['faces']:,}",
        f"  bounds:   [{lo}] .. [{hi}]",
        f"  extent:   {ext} m",
        f"  colours:  {', '.join(summary['colours'])}",
    ]
    return "\n".join(lines)
