"""Head-camera frames: Blender renders a covering pinhole view, remapped through the
camera's distortion; the video is H.264 with the clap in its audio."""

from fractions import Fraction

import numpy as np
import pytest
import trimesh
from PIL import Image

from hps_core.geometry.camera import gopro_like
from hps_core.geometry.scene_io import export_glb
from hps_core.sync.clap import detect_audio_claps
from hps_core.synth.headcam import covering_pinhole, distort, distortion_maps, write_video


def room_with_marker(path, marker):
    rng = np.random.default_rng(0)
    room = trimesh.creation.box(extents=[6, 6, 3])
    room.invert()
    room.apply_translation([0, 0, 1.5])
    uv = np.stack([room.vertices[:, 0] / 6 + 0.5, room.vertices[:, 1] / 6 + 0.5], 1)
    texture = (rng.random((128, 128, 3)) * 110).astype(np.uint8)  # never red enough to be the card
    room.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(texture))
    cube = trimesh.creation.box(extents=[0.12, 0.002, 0.12])  # a card facing the camera
    cube.apply_translation(marker)
    red = np.zeros((2, 2, 3), np.uint8)
    red[..., 0] = 255
    cube.visual = trimesh.visual.TextureVisuals(uv=np.full((len(cube.vertices), 2), 0.5), image=Image.fromarray(red))
    export_glb(trimesh.Scene([room, cube]), path)


@pytest.mark.slow
def test_distorted_render_puts_points_where_the_camera_model_does(tmp_path, capfd, monkeypatch):
    from hps_core.render.renderer import find_renderer

    monkeypatch.delenv("HPS_BLENDER_VERBOSE", raising=False)

    cam = gopro_like(320, 180)
    pinhole = covering_pinhole(cam)
    # The camera at 1.5 m looking along +Y; a red cube off-centre, where distortion is strong.
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    pose[:3, 3] = [0, 0, 1.5]
    marker = np.array([1.6, 2.0, 0.8])
    room_with_marker(tmp_path / "room.glb", marker)
    capfd.readouterr()
    (frame,) = list(
        find_renderer().pinhole_views(
            tmp_path / "room.glb",
            pose[None],
            pinhole.width,
            pinhole.height,
            pinhole.f,
            light="FLAT",
            log_path=tmp_path / "logs" / "blender.log",
        )
    )
    # Blender's own lines (the glTF importer's, `Saved:` per frame) went to the log, not the terminal.
    seen = capfd.readouterr()
    assert "Saved:" not in seen.out + seen.err and "glTF" not in seen.out + seen.err, seen
    assert "Saved:" in (tmp_path / "logs" / "blender.log").read_text()
    image = distort(frame, distortion_maps(cam, pinhole))
    assert image.shape == (180, 320, 3)
    img = image.astype(np.float64)
    redness = np.clip(img[..., 0] - np.maximum(img[..., 1], img[..., 2]) - 110, 0, None)
    assert (redness > 100).sum() > 20
    ys, xs = np.mgrid[: image.shape[0], : image.shape[1]]
    xs, ys = (xs * redness).sum() / redness.sum(), (ys * redness).sum() / redness.sum()
    face = marker - [0, 0.001, 0]
    expected = cam.project((pose[:3, :3].T @ (face - pose[:3, 3]))[None])[0]
    assert np.hypot(xs - expected[0], ys - expected[1]) < 0.5
    # Undistorted, the same point would land far away: the distortion is really applied.
    fx, fy, cx, cy = cam.params[:4]
    p = pose[:3, :3].T @ (face - pose[:3, 3])
    assert np.hypot(fx * p[0] / p[2] + cx - expected[0], fy * p[1] / p[2] + cy - expected[1]) > 5


def test_video_has_its_frames_and_the_clap(tmp_path):
    from hps_core.media.video_summary import summarize_video

    fps = Fraction(30000, 1001)
    frames = [np.full((90, 160, 3), (7 * i) % 255, np.uint8) for i in range(45)]
    rate = 48000
    audio = np.random.default_rng(0).normal(0, 0.003, int(2 * rate)).astype(np.float32)
    clap_at = 0.8
    k = int(clap_at * rate)
    audio[k : k + 400] += 0.6 * np.exp(-np.arange(400) / 80.0) * np.random.default_rng(1).normal(0, 1, 400)
    path = tmp_path / "headcam.mp4"
    assert write_video(path, iter(frames), fps, audio, rate) == 45
    summary = summarize_video(path)
    assert (summary["codec"], summary["width"], summary["height"], summary["frames"]) == ("h264", 160, 90, 45)
    assert summary["fps"] == pytest.approx(29.97, abs=0.01) and summary["audio"]
    from hps_core.media.audio import read_audio

    samples, sr = read_audio(path)
    claps = detect_audio_claps(samples, sr)
    assert len(claps) == 1 and abs(claps[0].time_s - clap_at) < 0.003
