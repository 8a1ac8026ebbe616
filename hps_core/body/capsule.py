"""A procedural test body: capsules on the 24-joint skeleton.

Fast unit tests use it; it is never a fallback for Anny. Its rest pose is a
T-pose of a 1.75 m figure, Z up, facing -Y, feet on z = 0.
"""

from __future__ import annotations

import numpy as np

from hps_core.body.model import BodyModel
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.skeleton import NUM_JOINTS, PARENTS
from hps_core.body.vertex_sets import derive_contact_sets

# Rest joint positions (x left, y back, z up), metres.
REST_JOINTS = np.array(
    [
        [0.00, 0.00, 0.95],  # pelvis
        [0.09, 0.00, 0.88],  # left_hip
        [-0.09, 0.00, 0.88],  # right_hip
        [0.00, 0.01, 1.05],  # spine1
        [0.10, 0.00, 0.49],  # left_knee
        [-0.10, 0.00, 0.49],  # right_knee
        [0.00, 0.01, 1.18],  # spine2
        [0.10, 0.02, 0.09],  # left_ankle
        [-0.10, 0.02, 0.09],  # right_ankle
        [0.00, 0.00, 1.30],  # spine3
        [0.11, -0.12, 0.035],  # left_foot (ball)
        [-0.11, -0.12, 0.035],  # right_foot
        [0.00, 0.00, 1.50],  # neck
        [0.07, 0.00, 1.42],  # left_collar
        [-0.07, 0.00, 1.42],  # right_collar
        [0.00, -0.01, 1.60],  # head
        [0.18, 0.00, 1.43],  # left_shoulder
        [-0.18, 0.00, 1.43],  # right_shoulder
        [0.45, 0.00, 1.43],  # left_elbow
        [-0.45, 0.00, 1.43],  # right_elbow
        [0.70, 0.00, 1.43],  # left_wrist
        [-0.70, 0.00, 1.43],  # right_wrist
        [0.78, 0.00, 1.43],  # left_hand
        [-0.78, 0.00, 1.43],  # right_hand
    ]
)


def _segments() -> list[tuple[int, np.ndarray, np.ndarray, float]]:
    """(joint, start, end, radius) of every capsule."""
    r = REST_JOINTS
    segs = []
    for j in range(NUM_JOINTS):
        children = [c for c in range(NUM_JOINTS) if PARENTS[c] == j]
        radius = 0.05
        if j in (J["left_ankle"], J["right_ankle"]):
            heel = r[j] + np.array([0.0, 0.05, -0.05])
            segs.append((j, heel, r[j + 3], 0.035))  # heel to ball
            continue
        if j in (J["left_foot"], J["right_foot"]):
            segs.append((j, r[j], r[j] + np.array([0.0, -0.06, 0.0]), 0.03))
            continue
        if j in (J["left_hand"], J["right_hand"]):
            segs.append((j, r[j], r[j] + np.sign(r[j, 0]) * np.array([0.08, 0.0, 0.0]), 0.03))
            continue
        if j == J["head"]:
            segs.append((j, r[j], r[j] + np.array([0.0, 0.0, 0.12]), 0.09))
            continue
        if j == J["pelvis"]:
            segs.append((j, r[J["left_hip"]], r[J["right_hip"]], 0.11))
            continue
        for c in children:
            if j in (J["spine3"],) and c != J["neck"]:
                continue
            if j in (J["left_hip"], J["right_hip"]):
                radius = 0.07
            elif j in (J["left_knee"], J["right_knee"]):
                radius = 0.05
            elif j in (J["spine1"], J["spine2"], J["spine3"]):
                radius = 0.13
            elif j in (J["left_collar"], J["right_collar"], J["neck"]):
                radius = 0.05
            else:
                radius = 0.04
            segs.append((j, r[j], r[c], radius))
    return segs


def make_capsule_body(sections: int = 12) -> BodyModel:
    import trimesh  # Blender's side imports this module: numpy only  # noqa: PLC0415

    verts, faces, owners, params = [], [], [], []
    offset = 0
    for joint, a, b, radius in _segments():
        axis = b - a
        length = float(np.linalg.norm(axis))
        mesh = trimesh.creation.capsule(height=length, radius=radius, count=[sections, sections])
        # trimesh's capsule runs along +Z from -height/2 to +height/2.
        z = np.array([0.0, 0.0, 1.0])
        d = axis / length
        v = np.cross(z, d)
        s, c = np.linalg.norm(v), float(z @ d)
        if s < 1e-9:
            rot = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
        else:
            k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
            ang = np.arctan2(s, c)
            rot = np.eye(3) + np.sin(ang) * k + (1 - np.cos(ang)) * k @ k
        local = np.asarray(mesh.vertices)
        t = np.clip((local[:, 2] + length / 2) / length, 0.0, 1.0)
        verts.append(local @ rot.T + (a + b) / 2)
        faces.append(np.asarray(mesh.faces) + offset)
        owners.append(np.full(len(local), joint))
        params.append(t)
        offset += len(local)
    rest_vertices = np.concatenate(verts)
    owners = np.concatenate(owners)
    t = np.concatenate(params)
    # Two weights per vertex: blend into the parent joint near the segment's start.
    parent = np.where(PARENTS[owners] < 0, owners, PARENTS[owners])
    w_parent = np.clip(0.4 - t, 0.0, 0.4)
    skin_joints = np.stack([owners, parent], axis=1)
    skin_weights = np.stack([1.0 - w_parent, w_parent], axis=1)
    model = BodyModel(
        name="capsule",
        rest_vertices=rest_vertices,
        faces=np.concatenate(faces).astype(np.int64),
        rest_joints=REST_JOINTS.copy(),
        skin_joints=skin_joints.astype(np.int64),
        skin_weights=skin_weights,
        meta={"rest_pose": "T-pose"},
    )

    model.vertex_sets = derive_contact_sets(model)
    return model
