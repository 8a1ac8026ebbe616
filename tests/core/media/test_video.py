"""The bpy-free half of the result video: undistortion maps, frame rates, the split-screen
composition, the audio clip under a frame range, and joined MP4s."""

from fractions import Fraction

import av
import cv2
import numpy as np
import pytest
from helpers.signals import write_video

from hps_core.geometry.camera import Camera, equidistant_ocam
from hps_core.media.video import audio_clip, compose_split, fps_fraction, read_frames, undistort_maps, write_mp4


def test_undistortion_maps_agree_with_opencv():
    camera = Camera("OPENCV", 640, 360, [320.0, 318.0, 321.5, 178.25, -0.25, 0.07, 0.001, -0.0005])
    K, dist = camera.K, camera.dist
    ref = cv2.initUndistortRectifyMap(K, dist, None, K, (640, 360), cv2.CV_32FC1)
    ours = undistort_maps(camera)
    inside = (ref[0] > 0) & (ref[0] < 639) & (ref[1] > 0) & (ref[1] < 359)
    assert np.abs(ours[0] - ref[0])[inside].max() < 0.01 and np.abs(ours[1] - ref[1])[inside].max() < 0.01


def test_undistortion_maps_follow_a_resized_frame_and_skip_a_pinhole():
    camera = Camera("OPENCV", 640, 360, [320.0, 320.0, 319.5, 179.5, -0.2, 0.05, 0.0, 0.0])
    full, half = undistort_maps(camera), undistort_maps(camera, (320, 180))
    assert half[0].shape == (180, 320)
    # Pixel (2u + 0.5, 2v + 0.5) of the full frame is pixel (u, v) of the half one.
    np.testing.assert_allclose((half[0] + 0.5) * 2 - 0.5, full[0][::2, ::2] + 0.5, atol=0.6)
    assert undistort_maps(Camera("PINHOLE", 64, 48, [50.0, 50.0, 31.5, 23.5])) is None


def test_an_ocam_frame_undistorts_onto_the_pinhole_of_its_central_focal_length():
    camera = equidistant_ocam(320, 240, fov_deg=180.0)
    map_x, map_y = undistort_maps(camera)
    # The principal point stays; a pixel 41 px right of it on the pinhole (f = camera.focal)
    # is the ray at atan(40.5 / f), which the equidistant lens puts at f times that angle.
    cy, cx = 119, 159  # the pixel nearest the principal point (159.5, 119.5)
    assert abs(map_x[cy, cx] - cx) < 0.01 and abs(map_y[cy, cx] - cy) < 0.01
    f = camera.focal
    assert map_x[cy, cx + 41] == pytest.approx(159.5 + f * np.arctan(40.5 / f), abs=0.1)


@pytest.mark.parametrize(
    ("fps", "expected"),
    [(29.97002997, Fraction(30000, 1001)), (30.0, Fraction(30)), (59.94, Fraction(60000, 1001)), (25.0, Fraction(25))],
)
def test_frame_rates_as_fractions(fps, expected):
    assert fps_fraction(fps) == expected


def test_split_screen_frames_audio_and_joined_segments(tmp_path):
    rate = 48000
    tone = 0.3 * np.sin(2 * np.pi * 440 * np.arange(3 * rate) / rate)
    video = tmp_path / "headcam.mp4"
    write_video(video, tone, rate, frames=60)
    w, h = 32, 24
    for k in range(60):
        cv2.imwrite(str(tmp_path / f"l_{k}.png"), np.full((h, w, 3), 40, np.uint8))
        cv2.imwrite(str(tmp_path / f"r_{k}.png"), np.full((h, w, 3), 200, np.uint8))
    done = []
    out = compose_split(
        tmp_path / "split.mp4",
        video,
        10,
        8,
        30000 / 1001,
        w,
        h,
        lambda k: tmp_path / f"l_{k}.png",
        lambda k: tmp_path / f"r_{k}.png",
        done=lambda i, t0: done.append(i),
    )
    frames = list(read_frames(out, 0, 8))
    assert done == list(range(1, 9)) and all(f is not None and f.shape == (h, 3 * w, 3) for f in frames)
    assert abs(int(np.median(frames[0][:, :w])) - 40) <= 3 and abs(int(np.median(frames[0][:, 2 * w :])) - 200) <= 3
    # Past the video's end the middle panel is black.
    short = compose_split(
        tmp_path / "short.mp4", video, 58, 4, 30.0, w, h, lambda k: tmp_path / "l_0.png", lambda k: tmp_path / "r_0.png"
    )
    last = list(read_frames(short, 0, 4))[-1]
    assert int(np.median(last[:, w : 2 * w])) <= 3

    clip = audio_clip(video, 10, 39, 30000 / 1001)
    assert clip.samples.shape[0] == 1 and clip.rate == rate
    assert clip.seconds == pytest.approx(30 * 1001 / 30000, abs=1e-3)
    assert np.abs(clip.samples).max() == pytest.approx(0.3, abs=0.05)

    joined = tmp_path / "joined.mp4"
    write_mp4([out, out], joined, clip)
    with av.open(str(joined)) as container:
        assert container.streams.video[0].frames == 16 or sum(1 for _ in container.decode(video=0)) == 16
    with av.open(str(joined)) as container:
        assert container.streams.audio and container.streams.audio[0].codec_context.name == "aac"


@pytest.mark.parametrize(("codec", "options"), [("libx264", {"bf": "2", "g": "10"}), ("mpeg4", {"g": "7"})])
def test_frames_at_seeks_to_the_frames_that_decoding_from_the_start_gives(tmp_path, codec, options):
    """Frames read by seeking (keyframes every 7 or 10 frames, B-frames with H.264) are the
    frames at the same index when the video is decoded from its start: stretches, single
    frames, a keyframe, the last frame, and indices past the end."""
    from hps_core.media.video import frames_at, video_pts
    from hps_core.stages.localize import video_frames

    path = tmp_path / f"clip_{codec}.mp4"
    rng = np.random.default_rng(0)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=30, options=options)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for i in range(57):
            image = np.full((48, 64, 3), (i * 4) % 256, np.uint8)
            image[: 1 + i % 40, : 1 + i % 60] = rng.integers(0, 255, 3)
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    sequential = {i: rgb for i, _, rgb in video_frames(path, lambda i: True)}
    assert len(sequential) == 57 and len(video_pts(path)) == 57
    wanted = [3, 4, 5, 10, 11, 30, 31, 32, 33, 50, 56, 57, 80]
    found = dict(frames_at(path, wanted, gap=5))
    assert sorted(found) == [i for i in wanted if i < 57]
    for i, rgb in found.items():
        assert np.array_equal(rgb, sequential[i]), i
    assert dict(frames_at(path, [])) == {}
