"""hps_core.render.playback: what Blender shows, without bpy."""

import json

import numpy as np
import pytest

from hps_core.errors import InputError
from hps_core.render.playback import follow_camera, load_playback, trajectories


def test_follow_camera_stays_behind_and_above_a_walk():
    fps, frames = 30.0, 600
    trans = np.zeros((frames, 3))
    trans[:, 0] = np.arange(frames) / fps * 1.2  # 1.2 m/s along +X
    trans[:, 2] = 0.95
    trans[300:] = trans[299]  # then stands still
    eye, target = follow_camera(trans, fps, distance=3.0, height=1.5)
    mid = 150
    assert np.allclose(eye[mid, 1], 0.0, atol=1e-6) and eye[mid, 0] < target[mid, 0] - 2.9
    assert abs(eye[mid, 2] - (trans[mid, 2] + 1.5)) < 1e-6
    # Standing still: the camera keeps the last direction instead of spinning.
    assert np.allclose(eye[-1, :2], trans[-1, :2] - [3.0, 0.0], atol=0.05)
    # Smooth: no jumps between frames.
    assert np.abs(np.diff(eye, axis=0)).max() < 0.1


def test_the_fit_plays_back_with_its_camera_and_tracks(fitted_capture, anny_body):
    cap, _, _ = fitted_capture
    pb = load_playback(cap, anny_body, "fit")
    result = np.load(cap / "work" / "result.npz")
    assert pb.frames == len(result["pose"]) and pb.cam_poses.shape == (pb.frames, 4, 4)
    assert np.allclose(pb.joints[:, 0], result["trans"], atol=1e-5)  # trans is the pelvis joint
    assert pb.contacts.shape == (pb.frames, 5) and pb.contact_points.shape == (pb.frames, 5, 3)
    # The camera on its mount sits a few centimetres from the head joint.
    gap = np.linalg.norm(pb.cam_poses[:, :3, 3] - pb.joints[:, 15], axis=1)
    assert np.all(gap < 0.3)
    tracks = trajectories(cap, pb.frames)
    assert set(tracks) == {"imu", "camera", "fit"}
    loc = json.loads((cap / "work" / "localization.json").read_text())
    missing = [k for k in range(pb.frames) if loc.get(str(k)) is None]
    assert missing and np.isnan(tracks["camera"][missing]).all()
    gt = load_playback(cap, anny_body, "gt")
    assert gt.cam_poses.shape == (gt.frames, 4, 4)
    # The fit is close to the truth: the pelvis within a few centimetres on average.
    n = min(pb.frames, gt.frames)  # the truth may run a frame past the video's end
    assert np.linalg.norm(pb.trans[:n] - gt.trans[:n], axis=1).mean() < 0.1


def test_bad_motion_files_are_named(tmp_path, capsule_body):
    with pytest.raises(InputError, match=r"result.npz: no fit motion here"):
        load_playback(tmp_path, capsule_body, "fit")
    with pytest.raises(InputError, match="unknown motion source"):
        load_playback(tmp_path, capsule_body, "video")
    (tmp_path / "work").mkdir()
    path = tmp_path / "work" / "result.npz"
    np.savez(path, pose=np.zeros((4, 24, 3)), trans=np.zeros((4, 3)), fps=30.0, body_model="anny")
    with pytest.raises(InputError, match="made for body model 'anny', not 'capsule'"):
        load_playback(tmp_path, capsule_body, "fit")
    np.savez(path, pose=np.full((4, 24, 3), np.nan), trans=np.zeros((4, 3)), fps=30.0)
    with pytest.raises(InputError, match="NaN"):
        load_playback(tmp_path, capsule_body, "fit")
    np.savez(path, pose=np.zeros((4, 24, 3)), trans=np.zeros((4, 3)), fps=0.0)
    with pytest.raises(InputError, match="fps must be positive"):
        load_playback(tmp_path, capsule_body, "fit")
    path.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a readable .npz"):
        load_playback(tmp_path, capsule_body, "fit")


def test_follow_camera_starts_behind_a_still_body_facing_its_way(anny_body):
    from hps_core.render.playback import body_facing

    frames = 90
    pose = np.zeros((frames, 24, 3))
    pose[:, 0, 2] = np.pi / 2  # turned 90 degrees about Z: from facing -Y to facing +X
    trans = np.tile([1.0, 2.0, 0.95], (frames, 1))
    _, rotations, _ = anny_body.posed(pose, trans)
    facing = body_facing(rotations)
    assert np.allclose(facing[0] / np.linalg.norm(facing[0]), [1.0, 0.0], atol=1e-6)
    eye, target = follow_camera(trans, 30.0, distance=3.0, facing=facing)
    assert np.allclose(eye[:, :2], [1.0 - 3.0, 2.0], atol=1e-6)  # behind it, at -X


def test_the_demo_render_step_renders_once(fitted_capture, tmp_path):
    """hps demo's last step: work/render_fit.mp4, skipped when up to date."""
    import shutil

    import av

    from hps_core.capture import Capture
    from hps_core.workflows.run import render_result

    cap, _, _ = fitted_capture
    clone = tmp_path / "capture"
    shutil.copytree(cap, clone)
    capture = Capture.open(clone)
    lines = []
    out = render_result(capture, last=9, log=lines.append)
    with av.open(str(out)) as container:
        stream = container.streams.video[0]
        assert sum(1 for _ in container.decode(stream)) == 10
        assert (stream.width, stream.height) == (640, 360)  # no head-camera video here: no split screen
    mtime = out.stat().st_mtime_ns
    lines.clear()
    assert render_result(capture, last=9, log=lines.append) == out
    assert out.stat().st_mtime_ns == mtime and any("up to date" in line for line in lines)
    (clone / "work" / "result.npz").unlink()
    with pytest.raises(InputError, match="no fit to render"):
        render_result(Capture.open(clone), last=9)
