"""Contact vertex sets: the JSON format, and their geometric definition.

The JSON format, shared with the Blender extension::

    {"body_model": "anny", "vertex_count": 13718,
     "sets": {"left_heel": [...], "left_toe": [...], "right_heel": [...],
              "right_toe": [...], "hips": [...]}}

The geometric definition (:func:`derive_contact_sets`) works on any body model
in the rest pose of this product's convention (Z up, facing -Y):

- the sole of a foot is every vertex of the ankle/foot joints within ``sole_band``
  of the foot's lowest point;
- the heel is the back ``heel_fraction`` of the sole along the foot's axis (ankle
  to ball), the toe is its front ``toe_fraction``;
- the hips are the vertices of the pelvis and hip joints that lie behind the
  pelvis and between the pelvis and the middle of the thigh: buttocks and upper
  back thighs, which carry the weight when sitting.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hps_core.atomic import write_atomic
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.skeleton import VERTEX_SET_NAMES
from hps_core.errors import InputError, read_json

if TYPE_CHECKING:
    from hps_core.body.model import BodyModel

SHIPPED_DIR = Path(__file__).parent / "vertex_sets"


def load_vertex_sets(path: Path, body_model: str, vertex_count: int) -> dict[str, np.ndarray]:
    path = Path(path)
    data = read_json(path, "vertex-set")
    if not isinstance(data, dict) or not isinstance(data.get("sets"), dict):
        raise InputError(path, 'expected an object with a "sets" table')
    if data.get("body_model") != body_model:
        raise InputError(path, f"vertex sets are for body model {data.get('body_model')!r}, not {body_model!r}")
    if data.get("vertex_count") != vertex_count:
        raise InputError(
            path,
            f"vertex sets are for a mesh of {data.get('vertex_count')} vertices, "
            f"this {body_model} mesh has {vertex_count}",
        )
    sets = {}
    for name in VERTEX_SET_NAMES:
        ids = data["sets"].get(name)
        if not isinstance(ids, list) or not ids or not all(isinstance(i, int) and not isinstance(i, bool) for i in ids):
            raise InputError(path, f"set {name!r} must be a non-empty list of vertex indices")
        arr = np.asarray(ids, dtype=np.int64)
        if arr.min() < 0 or arr.max() >= vertex_count:
            raise InputError(path, f"set {name!r} has an index outside 0..{vertex_count - 1}")
        sets[name] = np.unique(arr)
    unknown = set(data["sets"]) - set(VERTEX_SET_NAMES)
    if unknown:
        raise InputError(path, f"unknown vertex sets {sorted(unknown)} (known: {', '.join(VERTEX_SET_NAMES)})")
    return sets


def vertex_sets_json(sets: dict[str, np.ndarray], body_model: str, vertex_count: int) -> str:
    # One line per set keeps the file short and its diffs readable.
    lines = [f'    "{n}": {json.dumps([int(i) for i in np.sort(sets[n])])}' for n in VERTEX_SET_NAMES]
    return (
        f'{{\n  "body_model": {json.dumps(body_model)},\n  "vertex_count": {int(vertex_count)},\n'
        f'  "sets": {{\n' + ",\n".join(lines) + "\n  }\n}\n"
    )


def save_vertex_sets(path: Path, sets: dict[str, np.ndarray], body_model: str, vertex_count: int) -> None:

    write_atomic(Path(path), vertex_sets_json(sets, body_model, vertex_count))


def foot_frame(model: BodyModel, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sole vertex ids, their coordinate along the foot axis, foot axis) of one foot."""
    ankle, ball = J[f"{side}_ankle"], J[f"{side}_foot"]
    dominant = model.dense_weights().argmax(axis=1)
    foot = np.flatnonzero(np.isin(dominant, [ankle, ball]))
    axis = model.rest_joints[ball] - model.rest_joints[ankle]
    axis[2] = 0.0
    axis /= np.linalg.norm(axis)
    s = (model.rest_vertices[foot] - model.rest_joints[ankle]) @ axis
    return foot, s, axis


def derive_contact_sets(
    model: BodyModel, sole_band: float = 0.015, heel_fraction: float = 0.25, toe_fraction: float = 0.25
) -> dict[str, np.ndarray]:
    v, joints = model.rest_vertices, model.rest_joints
    sets: dict[str, np.ndarray] = {}
    for side in ("left", "right"):
        foot, s, _ = foot_frame(model, side)
        low = v[foot, 2] < v[foot, 2].min() + sole_band
        sole, s_sole = foot[low], s[low]
        length = s_sole.max() - s_sole.min()
        sets[f"{side}_heel"] = np.sort(sole[s_sole <= s_sole.min() + heel_fraction * length])
        sets[f"{side}_toe"] = np.sort(sole[s_sole >= s_sole.max() - toe_fraction * length])

    dominant = model.dense_weights().argmax(axis=1)
    left = joints[J["left_hip"]] - joints[J["right_hip"]]
    left /= np.linalg.norm(left)
    forward = np.cross(left, [0.0, 0.0, 1.0])
    forward /= np.linalg.norm(forward)
    pelvis = joints[J["pelvis"]]
    hip_z = 0.5 * (joints[J["left_hip"], 2] + joints[J["right_hip"], 2])
    knee_z = 0.5 * (joints[J["left_knee"], 2] + joints[J["right_knee"], 2])
    region = np.isin(dominant, [J["pelvis"], J["left_hip"], J["right_hip"]])
    behind = (v - pelvis) @ forward < -0.02
    band = (v[:, 2] < pelvis[2]) & (v[:, 2] > knee_z + 0.5 * (hip_z - knee_z))
    sets["hips"] = np.flatnonzero(region & behind & band)
    for name in VERTEX_SET_NAMES:
        if len(sets[name]) == 0:
            raise ValueError(f"{model.name}: the geometric rule found no {name} vertices")
    return sets
