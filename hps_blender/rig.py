"""The body model as a rigged Blender mesh: an armature with the 24 SMPL-order joints,
the skin weights as vertex groups (one per joint, named after it), and the contact vertex
sets as vertex groups named after the sets.

Every bone points at its child, so its rest frame is not the world's; a pose keeps SMPL
semantics (local rotations in world-aligned axes, see ``hps_core.body.model``) and is
turned into each bone's own frame on import: ``basis_j = B_j^T R_j B_j`` with ``B_j`` the
bone's rest rotation. Blender's armature deform with these groups is the core's linear
blend skinning (``hps_core.body.model.lbs``); SMPL's pose corrective blend shapes are not
carried over (Anny, the default, has none).
"""

from __future__ import annotations

import bpy
import numpy as np

from .properties import VERTEX_SET_NAMES

# Joints whose bone points at a given child (the others at their only child).
_TAIL_CHILD = {"pelvis": "spine1", "spine3": "neck"}
_LEAF_LENGTH = {"head": 0.12, "left_hand": 0.08, "right_hand": 0.08, "left_foot": 0.06, "right_foot": 0.06}


def _bone_tails(names, parents, joints: np.ndarray) -> np.ndarray:
    index = {n: i for i, n in enumerate(names)}
    children: dict[int, list[int]] = {}
    for j, p in enumerate(parents):
        if p >= 0:
            children.setdefault(int(p), []).append(j)
    tails = np.empty_like(joints)
    for j, name in enumerate(names):
        kids = children.get(j, [])
        if kids:
            child = index[_TAIL_CHILD[name]] if name in _TAIL_CHILD else kids[0]
            tails[j] = joints[child]
        else:
            direction = np.array([0.0, 0.0, 1.0]) if name == "head" else joints[j] - joints[parents[j]]
            tails[j] = joints[j] + _LEAF_LENGTH.get(name, 0.05) * direction / np.linalg.norm(direction)
        if np.linalg.norm(tails[j] - joints[j]) < 1e-4:  # Blender deletes zero-length bones
            tails[j] = joints[j] + np.array([0.0, 0.0, 0.02])
    return tails


def _set_active(obj) -> None:
    view_layer = bpy.context.view_layer
    for other in view_layer.objects.selected:
        other.select_set(False)
    view_layer.objects.active = obj
    obj.select_set(True)


def build_mesh(model, name: str):
    """A mesh object of ``model``'s rest pose, built in bulk (not linked to a collection)."""
    from .render import triangle_mesh

    return bpy.data.objects.new(name, triangle_mesh(name, model.rest_vertices, model.faces, smooth=True))


def write_skin_weights(obj, model, joint_names) -> None:
    """One vertex group per joint holding its skin weights: one ``VertexGroup.add`` per
    distinct weight value, not per vertex."""
    joints = np.asarray(model.skin_joints)
    weights = np.asarray(model.skin_weights, dtype=np.float32)
    vertex = np.repeat(np.arange(len(joints)), joints.shape[1])
    joints, weights = joints.ravel(), weights.ravel()
    keep = weights > 0
    vertex, joints, weights = vertex[keep], joints[keep], weights[keep]
    for j, name in enumerate(joint_names):
        group = obj.vertex_groups.new(name=name)
        mine = joints == j
        if not mine.any():
            continue
        values, inverse = np.unique(weights[mine], return_inverse=True)
        order = np.argsort(inverse, kind="stable")
        ids = vertex[mine][order]
        bounds = np.searchsorted(inverse[order], np.arange(len(values) + 1))
        for k, w in enumerate(values):
            group.add(ids[bounds[k] : bounds[k + 1]].tolist(), float(w), "REPLACE")


def write_vertex_sets(obj, sets: dict[str, np.ndarray]) -> None:
    """Replace the contact-set vertex groups of ``obj`` with ``sets`` (name -> ids), one
    bulk ``add`` each (Object Mode)."""
    for name in VERTEX_SET_NAMES:
        group = obj.vertex_groups.get(name)
        if group is not None:
            obj.vertex_groups.remove(group)
        group = obj.vertex_groups.new(name=name)
        ids = np.asarray(sets.get(name, []), dtype=np.int64)
        if len(ids):
            group.add(ids.tolist(), 1.0, "REPLACE")
    update_set_counts(obj)


def group_members(obj, names) -> dict[str, np.ndarray]:
    """name -> sorted vertex indices of each named vertex group of ``obj`` (Object Mode
    data), read in one pass over the mesh's weights."""
    mesh = obj.data
    wanted = {obj.vertex_groups[n].index: n for n in names if n in obj.vertex_groups}
    members: dict[str, list[int]] = {n: [] for n in names}
    for v in mesh.vertices:
        for g in v.groups:
            name = wanted.get(g.group)
            if name is not None and g.weight > 0.0:
                members[name].append(v.index)
    return {n: np.asarray(sorted(ids), dtype=np.int64) for n, ids in members.items()}


def update_set_counts(obj) -> dict[str, int]:
    counts = {n: int(len(ids)) for n, ids in group_members(obj, VERTEX_SET_NAMES).items()}
    obj["hps_set_counts"] = counts
    return counts


def build_body(model, name: str = "HPS_body", collection=None):
    """An armature object ``name`` with the 24 joints of ``model`` (a
    :class:`hps_core.body.BodyModel`) and its skinned mesh as a child (``<name>_mesh``),
    deformed by an Armature modifier. Returns the armature object."""
    from hps_core.body.skeleton import JOINT_NAMES

    collection = collection or bpy.context.scene.collection
    joints = np.asarray(model.rest_joints, dtype=np.float64)
    parents = np.asarray(model.parents)
    tails = _bone_tails(JOINT_NAMES, parents, joints)

    arm_data = bpy.data.armatures.new(name)
    arm = bpy.data.objects.new(name, arm_data)
    collection.objects.link(arm)
    arm["hps_body_model"] = model.name
    arm_data.display_type = "STICK"
    previous_active = bpy.context.view_layer.objects.active
    _set_active(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        bones = []
        for j, bone_name in enumerate(JOINT_NAMES):
            eb = arm_data.edit_bones.new(bone_name)
            eb.head, eb.tail, eb.roll = joints[j].tolist(), tails[j].tolist(), 0.0
            eb.use_deform = True
            if parents[j] >= 0:
                eb.parent = bones[parents[j]]
                eb.use_connect = False
            bones.append(eb)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    for pb in arm.pose.bones:
        pb.rotation_mode = "QUATERNION"

    body = build_mesh(model, f"{name}_mesh")
    collection.objects.link(body)
    body.parent = arm
    write_skin_weights(body, model, JOINT_NAMES)
    write_vertex_sets(body, model.vertex_sets)
    mod = body.modifiers.new("HPS_armature", "ARMATURE")
    mod.object = arm
    mod.use_vertex_groups = True
    body["hps_body_model"] = model.name
    body["hps_vertex_count"] = int(model.num_vertices)
    _set_active(previous_active if previous_active is not None else arm)
    return arm


def bone_rest_rotations(arm) -> np.ndarray:
    """(24, 3, 3) rest rotation of each bone in armature space, in joint order."""
    from hps_core.body.skeleton import JOINT_NAMES

    return np.array([np.array(arm.data.bones[n].matrix_local.to_3x3()) for n in JOINT_NAMES])
