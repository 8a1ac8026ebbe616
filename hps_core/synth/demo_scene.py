"""The demo's content: a small room with a bench and a step, and the body model
posed in it so that its contact vertex sets rest on the scene.

Until the end-to-end pipeline lands, this is the product's main job (``make demo``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from hps_core.body.model import BodyModel
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.tpose import minimal_rotation, tpose_pose
from hps_core.imu.contacts import posed_vertices

SKIN = (0.86, 0.68, 0.58)


@dataclass
class ColouredMesh:
    name: str
    vertices: np.ndarray  # (V, 3)
    faces: np.ndarray  # (F, 3)
    colors: np.ndarray  # (V, 3) in [0, 1]


def box(name: str, lo, hi, color) -> ColouredMesh:

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    mesh = trimesh.creation.box(extents=hi - lo)
    return ColouredMesh(
        name,
        np.asarray(mesh.vertices) + (lo + hi) / 2,
        np.asarray(mesh.faces),
        np.tile(np.asarray(color, float), (len(mesh.vertices), 1)),
    )


def checker_floor(size: float = 5.0, tiles: int = 10) -> ColouredMesh:
    """A floor of separate tiles (so each tile keeps its own colour), centred on the origin."""
    step = size / tiles
    ij = np.stack(np.meshgrid(np.arange(tiles), np.arange(tiles), indexing="ij"), -1).reshape(-1, 2)
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    xy = (ij[:, None, :] + corners[None]) * step - size / 2
    verts = np.concatenate([xy, np.zeros(xy.shape[:2] + (1,))], axis=-1).reshape(-1, 3)
    base = 4 * np.arange(len(ij))[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    light = ij.sum(axis=1) % 2 == 0
    tile_colors = np.where(light[:, None], [0.78, 0.76, 0.72], [0.42, 0.40, 0.38])
    return ColouredMesh("floor", verts, faces, np.repeat(tile_colors, 4, axis=0))


def seated_pose(rest_joints: np.ndarray) -> np.ndarray:
    """(24, 3): hips flexed 90 degrees, knees bent 90 degrees, hands on the thighs,
    from the rest pose with these (24, 3) joints."""

    pose = np.zeros((24, 3))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        pose[J[f"{side}_hip"]] = [-np.pi / 2, 0.0, 0.0]
        pose[J[f"{side}_knee"]] = [np.pi / 2, 0.0, 0.0]
        shoulder, elbow, wrist = (J[f"{side}_{n}"] for n in ("shoulder", "elbow", "wrist"))
        upper = minimal_rotation(rest_joints[elbow] - rest_joints[shoulder], np.array([sign * 0.1, -0.35, -1.0]))
        fore = minimal_rotation(rest_joints[wrist] - rest_joints[elbow], np.array([sign * 0.05, -1.0, -0.3]))
        pose[shoulder] = Rotation.from_matrix(upper).as_rotvec()
        pose[elbow] = Rotation.from_matrix(upper.T @ fore).as_rotvec()
    return pose


def full_mesh(model: BodyModel, pose: np.ndarray) -> np.ndarray:
    """(V, 3) float64 vertices of the whole mesh in a (24, 3) pose, pelvis at the origin."""
    return posed_vertices(model, pose[None], np.zeros((1, 3)), np.arange(model.num_vertices))[0].astype(np.float64)


def build_demo_scene(model: BodyModel) -> tuple[list[ColouredMesh], dict]:
    """The meshes of the demo, and a report of how well the contacts fit."""
    sole_ids = np.concatenate([model.vertex_sets[n] for n in ("left_heel", "left_toe", "right_heel", "right_toe")])
    hips_ids = model.vertex_sets["hips"]
    meshes = [checker_floor()]

    # Seated on a bench whose height is the seated body's sole-to-hips drop.
    seated = full_mesh(model, seated_pose(model.rest_joints))
    seated -= [0.0, 0.0, seated[sole_ids, 2].min()]
    bench_top = float(seated[hips_ids, 2].min())
    hips_xy = seated[hips_ids, :2]
    bench = box(
        "bench",
        [-0.7, hips_xy[:, 1].min() - 0.03, 0.0],
        [0.7, hips_xy[:, 1].min() + 0.42, bench_top],
        (0.55, 0.36, 0.20),
    )
    meshes += [bench, ColouredMesh("body_seated", seated, model.faces, np.tile(SKIN, (len(seated), 1)))]

    # Standing in a T-pose on a 20 cm step beside the bench.
    step_h = 0.2
    standing = full_mesh(model, tpose_pose(model.rest_joints))
    standing += [1.6, 0.2, step_h - standing[sole_ids, 2].min()]
    meshes += [
        box("step", [1.1, -0.2, 0.0], [2.1, 0.6, step_h], (0.45, 0.55, 0.65)),
        ColouredMesh("body_tpose", standing, model.faces, np.tile(SKIN, (len(standing), 1))),
    ]

    report = {
        "body_model": model.name,
        "vertices": model.num_vertices,
        "bench_height_m": round(bench_top, 3),
        "seated_sole_gap_m": round(float(seated[sole_ids, 2].min()), 4),
        "seated_hips_gap_m": round(float(seated[hips_ids, 2].min() - bench_top), 4),
        "standing_sole_gap_m": round(float(standing[sole_ids, 2].min() - step_h), 4),
    }
    return meshes, report


def merged(meshes: list[ColouredMesh]):
    """One trimesh with vertex colours, for the PLY."""

    parts = [
        trimesh.Trimesh(m.vertices, m.faces, vertex_colors=(np.asarray(m.colors) * 255).astype(np.uint8), process=False)
        for m in meshes
    ]
    return trimesh.util.concatenate(parts)
