"""Results in Blender: `hps.import_result` keys the armature in bulk on slotted actions, and the
posed joints equal hps_core's forward pass. bpy module, in-process."""

import numpy as np
import pytest

from hps_core.body.skeleton import JOINT_NAMES


def _channelbag(obj):
    anim = obj.animation_data
    action, slot = anim.action, anim.action_slot
    assert slot is not None and action.is_action_layered
    return action.layers[0].strips[0].channelbag(slot)


def _posed_joints(bpy, arm, frame):
    bpy.context.scene.frame_set(frame)
    return np.array([list(arm.matrix_world @ arm.pose.bones[n].head) for n in JOINT_NAMES])


def test_imported_fit_matches_the_core_forward_pass(blender, fitted_capture, anny_body):
    bpy = blender
    cap, _, _ = fitted_capture
    settings = bpy.context.scene.hps
    settings.capture_dir = str(cap)
    assert bpy.ops.hps.import_result() == {"FINISHED"}
    arm = settings.body_object
    result = np.load(cap / "work" / "result.npz")
    frames = len(result["pose"])
    bag = _channelbag(arm)
    assert len(bag.fcurves) == 3 + 24 * 4
    assert all(len(fc.keyframe_points) == frames for fc in bag.fcurves)
    assert {kp.interpolation for kp in bag.fcurves[5].keyframe_points} == {"LINEAR"}
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (0, frames - 1)
    assert abs(scene.render.fps / scene.render.fps_base - float(result["fps"])) < 1e-5  # fps_base is a float32

    joints, _, _ = anny_body.posed(result["pose"], result["trans"])
    for frame in (0, 1, frames // 3, frames // 2 + 7, frames - 1):
        err = np.abs(_posed_joints(bpy, arm, frame) - joints[frame]).max()
        assert err < 1e-3, (frame, err)

    # The skinned mesh too: Blender's armature deform is the core's skinning.
    from hps_blender.panels import body_mesh

    frame = frames // 2
    scene.frame_set(frame)
    mesh = body_mesh(arm)
    evaluated = mesh.evaluated_get(bpy.context.evaluated_depsgraph_get())
    data = evaluated.to_mesh()
    verts = np.empty(len(data.vertices) * 3, np.float32)
    data.vertices.foreach_get("co", verts)
    evaluated.to_mesh_clear()
    _, _, expected = anny_body.posed(
        result["pose"][frame : frame + 1], result["trans"][frame : frame + 1], np.arange(anny_body.num_vertices)
    )
    assert np.abs(verts.reshape(-1, 3) - expected[0]).max() < 1e-3


def test_import_adds_the_head_camera_tracks_and_contacts(blender, fitted_capture, anny_body):
    bpy = blender
    cap, _, _ = fitted_capture
    settings = bpy.context.scene.hps
    settings.capture_dir = str(cap)
    assert bpy.ops.hps.import_result() == {"FINISHED"}
    objects = bpy.data.objects
    camera = objects["HPS_headcam_fit"]
    result = np.load(cap / "work" / "result.npz")
    joints, rotations, _ = anny_body.posed(result["pose"], result["trans"])
    head = JOINT_NAMES.index("head")
    frame = 123
    bpy.context.scene.frame_set(frame)
    expected_pos = joints[frame, head] + rotations[frame, head] @ result["camera_offset_translation"]
    expected_rot = rotations[frame, head] @ result["camera_offset_rotation"] @ np.diag([1.0, -1.0, -1.0])
    world = np.array(camera.matrix_world)
    assert np.abs(world[:3, 3] - expected_pos).max() < 1e-4
    assert np.abs(world[:3, :3] - expected_rot).max() < 1e-4
    for name in ("imu", "camera", "fit"):
        curve = objects[f"HPS_track_{name}"].data
        points = sum(len(s.points) for s in curve.splines)
        assert points > 0.5 * len(result["pose"]), name
    contacts = np.load(cap / "work" / "imu.npz")["contacts"][:, :4]
    marker = objects["HPS_contacts_fit"]
    assert len(marker.data.vertices) == int(contacts.sum())
    assert marker["hps_contact_frames"] == int(contacts.any(axis=1).sum())


def test_baselines_and_ground_truth_import_and_reimport_replaces(blender, fitted_capture):
    bpy = blender
    cap, _, _ = fitted_capture
    settings = bpy.context.scene.hps
    settings.capture_dir = str(cap)
    for source in ("imu_only", "camera_only", "gt"):
        settings.result_source = source
        assert bpy.ops.hps.import_result() == {"FINISHED"}
        assert settings.body_object.animation_data.action.name.startswith(f"HPS_{source}")
        assert f"HPS_headcam_{source}" in bpy.data.objects
    before = len(bpy.data.objects)
    assert bpy.ops.hps.import_result() == {"FINISHED"}
    assert len(bpy.data.objects) == before  # the same body, its result collection replaced
    bodies = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert len(bodies) == 1


def test_missing_or_broken_results_are_refused(blender, tiny_capture, tmp_path):
    bpy = blender
    settings = bpy.context.scene.hps
    with pytest.raises(RuntimeError, match="set the capture folder"):
        bpy.ops.hps.import_result()
    settings.capture_dir = str(tiny_capture)  # synthesized, never fitted
    with pytest.raises(RuntimeError, match=r"result.npz: no fit motion here \(run `hps fit` first\)"):
        bpy.ops.hps.import_result()
    broken = tmp_path / "result.npz"
    np.savez(broken, pose=np.zeros((5, 23, 3)), trans=np.zeros((5, 3)), fps=30.0)
    settings.result_path = str(broken)
    with pytest.raises(RuntimeError, match=r"result.npz: pose \(5, 23, 3\)"):
        bpy.ops.hps.import_result()
    assert not [o for o in bpy.data.objects if o.type == "ARMATURE"]
