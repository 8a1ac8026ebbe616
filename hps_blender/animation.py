"""Results as Blender animation: bulk F-curves on Blender 5.0 slotted actions.

Every channel is written with ``keyframe_points.add`` + ``foreach_set`` (never
``keyframe_insert``), into an action slot's channelbag (``Action.fcurves`` is gone in
Blender 5.0). Blender frame ``k`` is video frame ``k``; the scene's frame rate is the
video's.
"""

from __future__ import annotations

import bpy
import numpy as np

from .points import add_point_cloud
from .render import _CV_TO_BLENDER as CV_TO_BLENDER
from .render import remove_objects

TRACK_COLOURS = {"imu": (0.95, 0.55, 0.1), "camera": (0.15, 0.45, 0.95), "fit": (0.1, 0.75, 0.3)}
SET_COLOURS = ((0.9, 0.2, 0.2), (0.95, 0.6, 0.2), (0.2, 0.3, 0.9), (0.2, 0.7, 0.95), (0.7, 0.3, 0.8))


def _enum_value(struct, prop: str, item: str) -> int:
    return struct.bl_rna.properties[prop].enum_items[item].value


def set_scene_timing(scene, fps: float, frames: int, first: int = 0) -> None:
    """The scene's frame rate (an integer rate and a base, 30000/1001 as 30 / 1.001) and range."""
    rate = max(1, int(round(fps)))
    scene.render.fps = rate
    scene.render.fps_base = rate / float(fps)
    scene.frame_start = first
    scene.frame_end = first + frames - 1


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """(T, ..., 4) quaternions with the sign of each frame chosen nearest the previous
    frame's, so that interpolation between keys takes the short way."""
    q = np.array(q, dtype=np.float64)
    if len(q) < 2:
        return q
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    q[1:] *= flips[..., None]
    return q


def keyframe_channels(id_block, action_name: str, channels, frames: np.ndarray):
    """A new action on ``id_block`` with one F-curve per channel.

    channels: iterable of (data_path, index, values (T,), group name); frames: (T,) Blender
    frames. Linear interpolation: the keys are samples, every frame is one.
    Returns the action."""
    action = bpy.data.actions.new(action_name)
    slot = action.slots.new(id_type=id_block.id_type, name=id_block.name)
    strip = action.layers.new("HPS").strips.new(type="KEYFRAME")
    bag = strip.channelbag(slot, ensure=True)
    frames = np.asarray(frames, dtype=np.float32)
    count = len(frames)
    co = np.empty((count, 2), dtype=np.float32)
    co[:, 0] = frames
    linear = np.full(count, _enum_value(bpy.types.Keyframe, "interpolation", "LINEAR"), dtype=np.int32)
    for data_path, index, values, group in channels:
        fc = bag.fcurves.new(data_path, index=index, group_name=group or "")
        fc.keyframe_points.add(count)
        co[:, 1] = values
        fc.keyframe_points.foreach_set("co", co.ravel())
        fc.keyframe_points.foreach_set("interpolation", linear)
        fc.update()
    anim = id_block.animation_data or id_block.animation_data_create()
    anim.action = action
    anim.action_slot = slot
    return action


def bone_channels(arm, pose: np.ndarray, trans: np.ndarray):
    """The F-curve channels that pose the HPS armature ``arm`` with a (T, 24, 3) axis-angle
    ``pose`` and (T, 3) pelvis positions ``trans`` (world; the armature at the origin)."""
    from hps_core.body.skeleton import JOINT_NAMES
    from hps_core.geometry.rotations import matrix_to_wxyz, rotvec_to_matrix

    from .rig import bone_rest_rotations

    rest = bone_rest_rotations(arm)  # (24, 3, 3)
    local = rotvec_to_matrix(pose)
    # Blender poses a bone in its own rest frame B_j: basis = B_j^T R_j B_j.
    basis = np.einsum("jba,tjbc,jcd->tjad", rest, local, rest)
    quats = continuous_quaternions(matrix_to_wxyz(basis))  # (T, 24, 4)
    root_head = np.array(arm.data.bones[JOINT_NAMES[0]].head_local)
    loc = (np.asarray(trans, np.float64) - root_head) @ rest[0]  # B_0^T (trans - head), per frame
    channels = [(f'pose.bones["{JOINT_NAMES[0]}"].location', i, loc[:, i], JOINT_NAMES[0]) for i in range(3)]
    for j, name in enumerate(JOINT_NAMES):
        channels += [(f'pose.bones["{name}"].rotation_quaternion', i, quats[:, j, i], name) for i in range(4)]
    return channels


def animate_body(arm, pose: np.ndarray, trans: np.ndarray, first_frame: int = 0, action_name: str = "HPS_motion"):
    """Key the armature ``arm`` on every frame of a (T, 24, 3) pose and (T, 3) trans."""
    for pb in arm.pose.bones:
        pb.rotation_mode = "QUATERNION"
    frames = first_frame + np.arange(len(pose))
    return keyframe_channels(arm, action_name, bone_channels(arm, pose, trans), frames)


def set_camera_intrinsics(cam_data, camera) -> None:
    """Field of view and principal point of a camera (an hps_core Camera or its camera.json
    entry); distortion is not modelled."""
    from hps_core.geometry.camera import Camera

    from .render import camera_settings

    if isinstance(camera, dict):
        camera = Camera(
            str(camera["model"]), int(camera["width"]), int(camera["height"]), np.asarray(camera["params"], float)
        )
    for key, value in camera_settings(camera).items():
        setattr(cam_data, key, value)


def camera_channels(cam_to_world: np.ndarray):
    """Location and quaternion channels of a Blender camera object following (T, 4, 4)
    camera-to-world poses in OpenCV camera axes."""
    from hps_core.geometry.rotations import matrix_to_wxyz

    poses = np.asarray(cam_to_world, np.float64)
    quats = continuous_quaternions(matrix_to_wxyz(poses[:, :3, :3] @ CV_TO_BLENDER))
    return [("location", i, poses[:, i, 3], "Object Transforms") for i in range(3)] + [
        ("rotation_quaternion", i, quats[:, i], "Object Transforms") for i in range(4)
    ]


def add_animated_camera(
    name: str,
    cam_to_world: np.ndarray,
    collection,
    camera: dict | None = None,
    first_frame: int = 0,
    clip=(0.02, 200.0),
):
    """A camera object keyed on every frame of (T, 4, 4) camera-to-world poses (OpenCV axes)."""
    data = bpy.data.cameras.new(name)
    data.clip_start, data.clip_end = clip
    data.display_size = 0.15
    if camera is not None:
        set_camera_intrinsics(data, camera)
    obj = bpy.data.objects.new(name, data)
    collection.objects.link(obj)
    obj.rotation_mode = "QUATERNION"
    frames = first_frame + np.arange(len(cam_to_world))
    keyframe_channels(obj, f"{name}_motion", camera_channels(cam_to_world), frames)
    return obj


def colour_material(name: str, rgb) -> bpy.types.Material:
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.diffuse_color = (*rgb, 1.0)  # Workbench's material colour
    if mat.node_tree is None:  # Blender 4.x; 5.0 gives every new material its nodes
        mat.use_nodes = True
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = (*rgb, 1.0)
    return mat


def add_track_curve(name: str, positions: np.ndarray, collection, rgb=(1.0, 1.0, 1.0), radius: float = 0.01):
    """A curve object through the finite rows of (T, 3) ``positions``: one poly spline per
    run of frames without NaN. None when no row is finite."""
    positions = np.asarray(positions, np.float64)
    finite = np.isfinite(positions).all(axis=1)
    if not finite.any():
        return None
    edges = np.diff(np.concatenate([[0], finite.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    curve = bpy.data.curves.new(name, type="CURVE")
    curve.dimensions = "3D"
    curve.bevel_depth = radius
    curve.bevel_resolution = 1
    for a, b in zip(starts, stops):
        if b - a < 2:
            continue
        spline = curve.splines.new("POLY")
        spline.points.add(b - a - 1)
        co = np.ones((b - a, 4), dtype=np.float32)
        co[:, :3] = positions[a:b]
        spline.points.foreach_set("co", co.ravel())
    obj = bpy.data.objects.new(name, curve)
    curve.materials.append(colour_material(f"{name}_colour", rgb))
    collection.objects.link(obj)
    return obj


def replace_collection(name: str, parent=None):
    """An empty collection ``name`` under ``parent`` (the scene's), its earlier objects removed."""
    parent = parent or bpy.context.scene.collection
    coll = bpy.data.collections.get(name)
    if coll is not None:
        remove_objects(list(coll.all_objects))
        bpy.data.batch_remove(list(coll.children_recursive))
    else:
        coll = bpy.data.collections.new(name)
    if coll.name not in parent.children:
        parent.children.link(coll)
    return coll


def import_playback(
    playback, arm, tracks: dict | None = None, camera: dict | None = None, scene=None, first_frame: int | None = None
):
    """Show a :class:`hps_core.render.playback.Playback` in Blender: key the body armature ``arm``
    on every frame, add the head camera (when the motion has one) and the trajectories
    ``tracks`` (name -> (T, 3), NaN gaps) with the contact frames marked on the body's
    contact points. Sets the scene's frame rate and range. Returns the created objects.
    The scene frame of row 0 is ``first_frame``, by default the playback's own (the video
    frame where a fit starts), so that the scene's frames are the video's."""
    scene = scene or bpy.context.scene
    first_frame = playback.first_frame if first_frame is None else first_frame
    created = {}
    set_scene_timing(scene, playback.fps, playback.frames, first_frame)
    animate_body(arm, playback.pose, playback.trans, first_frame, action_name=f"HPS_{playback.source}")
    arm["hps_source"] = playback.source
    arm["hps_result"] = str(playback.path)
    coll = replace_collection(f"HPS_result_{playback.source}")
    if playback.cam_poses is not None:
        created["camera"] = add_animated_camera(
            f"HPS_headcam_{playback.source}", playback.cam_poses, coll, camera, first_frame
        )
    for name, positions in (tracks or {}).items():
        obj = add_track_curve(f"HPS_track_{name}", positions, coll, TRACK_COLOURS.get(name, (1.0, 1.0, 1.0)))
        if obj is not None:
            created[f"track_{name}"] = obj
    if playback.contacts is not None and playback.contacts[:, :4].any():
        frame, which = np.nonzero(playback.contacts[:, :4])
        points = playback.contact_points[frame, which]
        colours = np.asarray(SET_COLOURS, np.float32)[which]
        obj = add_point_cloud(f"HPS_contacts_{playback.source}", points, colours, radius=0.012, collection=coll)
        obj["hps_contact_frames"] = int(len(np.unique(frame)))
        created["contacts"] = obj
    return created
