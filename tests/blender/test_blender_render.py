"""Result videos (hps_blender.video, `hps render`, the Render video operator), rendered with
the bpy module from the tiny capture's ground truth, which needs no fit."""

import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import run_hps

pytest.importorskip("bpy")


def test_blender_output_goes_to_its_log_and_python_output_to_the_terminal(tmp_path, capfd, monkeypatch):
    import os

    from hps_blender.render import BlenderOutput

    monkeypatch.delenv("HPS_BLENDER_VERBOSE", raising=False)
    log = tmp_path / "logs" / "render_blender.log"
    with BlenderOutput(log):
        os.write(1, b"EGL Error (0x3009): from C on stdout\n")
        os.write(2, b"Saved: from C on stderr\n")
        print("render: frame 3/10")
        print("a progress bar", file=sys.stderr)
        with BlenderOutput(log):  # nested: the outer one holds
            print("inner python line")
        with BlenderOutput.python_to_log():  # what an add-on prints during an import
            print("glTF import finished")
    print("after")
    seen = capfd.readouterr()
    assert seen.out.splitlines() == ["render: frame 3/10", "inner python line", "after"]
    assert seen.err.splitlines() == ["a progress bar"]
    assert log.read_text().splitlines() == [
        "EGL Error (0x3009): from C on stdout",
        "Saved: from C on stderr",
        "glTF import finished",
    ]
    monkeypatch.setenv("HPS_BLENDER_VERBOSE", "1")
    with BlenderOutput(log):
        os.write(2, b"EGL kept\n")
    assert "EGL kept" in capfd.readouterr().err


FRAMES = (10, 21)  # 12 frames around the clap (about 0.6 s into the tiny capture's video)


def _probe(path: Path) -> dict:
    import av

    with av.open(str(path)) as c:
        v = c.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(v)]
        info = {
            "codec": v.codec_context.name,
            "pix_fmt": v.codec_context.pix_fmt,
            "width": v.codec_context.width,
            "height": v.codec_context.height,
            "frames": frames,
            "rate": float(v.average_rate),
            "audio": bool(c.streams.audio),
        }
    if info["audio"]:
        from hps_core.media.audio import read_audio

        info["samples"], info["sample_rate"] = read_audio(path)
    return info


def _edges(image: np.ndarray) -> np.ndarray:
    import cv2

    g = cv2.GaussianBlur(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32), (0, 0), 1.5)
    m = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
    return (m - m.mean()) / m.std()


def _similarity(a: np.ndarray, b: np.ndarray) -> float:
    """Correlation of two images' edge strengths: about 0.8 for the same view, under 0.4 otherwise."""
    return float((_edges(a) * _edges(b)).mean())


@pytest.fixture(scope="module")
def renders(tiny_capture, tmp_path_factory):
    """The ground truth rendered three ways: plain with audio, without audio, split screen."""
    from hps_blender.video import render_capture_video

    out = tmp_path_factory.mktemp("render")
    lines: list[str] = []
    paths = {
        "audio": render_capture_video(
            tiny_capture,
            out / "gt.mp4",
            source="gt",
            width=160,
            height=96,
            first=FRAMES[0],
            last=FRAMES[1],
            log=lines.append,
            progress_every=5,
        ),
        "silent": render_capture_video(
            tiny_capture,
            out / "gt_silent.mp4",
            source="gt",
            width=160,
            height=96,
            first=FRAMES[0],
            last=FRAMES[1],
            audio=False,
            log=lines.append,
        ),
        "split": render_capture_video(
            tiny_capture,
            out / "gt_split.mp4",
            source="gt",
            width=160,
            height=90,
            first=FRAMES[0],
            last=FRAMES[1],
            split=True,
            log=lines.append,
        ),
    }
    return {name: _probe(path) for name, path in paths.items()}, lines, out


def test_mp4_has_the_frames_size_and_codec(renders):
    videos, lines, out = renders
    for name, (width, height) in (("audio", (160, 96)), ("silent", (160, 96)), ("split", (3 * 160, 90))):
        v = videos[name]
        assert len(v["frames"]) == FRAMES[1] - FRAMES[0] + 1, name
        assert (v["width"], v["height"]) == (width, height), name
        assert v["frames"][0].shape == (height, width, 3)
        assert (v["codec"], v["pix_fmt"]) == ("h264", "yuv420p")
        assert v["rate"] == pytest.approx(30000 / 1001, rel=1e-6)
    # Progress every 5 frames, and nothing left beside the outputs.
    assert any("follow frame 5/12" in line for line in lines) and any("100%" in line for line in lines)
    assert sorted(p.name for p in out.iterdir()) == ["gt.mp4", "gt_silent.mp4", "gt_split.mp4"]


def test_audio_is_the_source_sound_under_the_rendered_frames(renders, tiny_capture):
    from hps_core.media.audio import read_audio, video_frame_times

    videos, _, _ = renders
    assert not videos["silent"]["audio"]
    v = videos["audio"]
    assert v["audio"]
    rate = v["sample_rate"]
    assert len(v["samples"]) / rate == pytest.approx(12 / (30000 / 1001), abs=0.03)
    # The clap sits where it was under the same frames: source time minus the first frame's.
    source, source_rate = read_audio(tiny_capture / "sensors" / "headcam.mp4")
    times, _ = video_frame_times(tiny_capture / "sensors" / "headcam.mp4")
    clap_s = np.argmax(np.abs(source)) / source_rate
    assert times[FRAMES[0]] < clap_s < times[FRAMES[1]]
    assert np.argmax(np.abs(v["samples"])) / rate == pytest.approx(clap_s - times[FRAMES[0]], abs=0.025)


def test_split_screen_real_frame_lines_up_with_the_virtual_view(renders, tiny_capture):
    import av
    import cv2

    v = renders[0]["split"]
    with av.open(str(tiny_capture / "sensors" / "headcam.mp4")) as c:
        raw = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)][FRAMES[0] : FRAMES[1] + 1]
    for i in (0, 6, 11):
        frame = v["frames"][i]
        follow, real, virtual = frame[:, :160], frame[:, 160:320], frame[:, 320:]
        # The undistorted real frame matches the scene seen from the ground-truth camera ...
        assert _similarity(real, virtual) > 0.65
        # ... far better than the frame as the lens recorded it, or another view.
        distorted = cv2.resize(raw[i], (160, 90), interpolation=cv2.INTER_AREA)
        assert _similarity(distorted, virtual) < _similarity(real, virtual) - 0.2
        assert _similarity(real, virtual[:, ::-1]) < 0.4 and _similarity(real, follow) < 0.4


def test_follow_camera_keeps_the_body_in_view(blender, tiny_capture):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    from hps_blender.video import build_render_scene

    rs = build_render_scene(tiny_capture, "gt", log=lambda line: None)
    scene, cam = rs.scene, rs.follow_cam
    assert scene.camera == cam and (scene.frame_start, scene.frame_end) == (0, rs.playback.frames - 1)
    for k in (0, 80, 150, 220, 299):
        scene.frame_set(k)
        pelvis = rs.body.matrix_world @ rs.body.pose.bones["pelvis"].head
        assert np.allclose(pelvis, rs.playback.joints[k, 0], atol=1e-3)
        x, y, depth = world_to_camera_view(scene, cam, pelvis)
        assert 0.2 < x < 0.8 and 0.2 < y < 0.8, (k, x, y)
        # The near plane cuts walls in front of the body, never the body itself.
        mesh = rs.body_mesh.evaluated_get(blender.context.evaluated_depsgraph_get()).to_mesh()
        co = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
        rs.body_mesh.evaluated_get(blender.context.evaluated_depsgraph_get()).to_mesh_clear()
        world = np.asarray(rs.body_mesh.matrix_world) @ np.c_[co.reshape(-1, 3), np.ones(len(co) // 3)].T
        view = np.asarray(cam.matrix_world.inverted()) @ world
        assert (-view[2]).min() > cam.data.clip_start, k
        views = np.array([world_to_camera_view(scene, cam, Vector(p)) for p in world[:3].T[::200]])
        assert ((views[:, :2] > 0) & (views[:, :2] < 1)).all(), k


def test_scan_only_capture_renders_coloured_splats(blender, tiny_capture, tmp_path):
    from hps_blender.scene_import import even_indices, linear_rgba
    from hps_blender.video import SCAN_MAX_POINTS, build_render_scene, configure_engine, render_capture_video
    from hps_core.geometry.scene_field import read_ply_vertices

    cap = tmp_path / "scan_only"
    (cap / "scene").mkdir(parents=True)
    for part in ("capture.toml", "gt", "sensors", "scene/scan.ply"):
        (cap / part).symlink_to(tiny_capture / part)
    rs = build_render_scene(cap, "gt", log=lambda line: None)
    configure_engine(rs.scene, "BLENDER_WORKBENCH", 64, 48)
    assert rs.scene.display.shading.color_type == "VERTEX"  # Workbench shows the splats' colours
    splats = blender.data.objects["HPS_scan"]
    props = read_ply_vertices(cap / "scene" / "scan.ply")
    n = splats["hps_points"]
    assert n == min(SCAN_MAX_POINTS, len(props["x"])) and len(splats.data.vertices) == 3 * n
    index = even_indices(len(props["x"]), n)
    rows = np.arange(0, n, 9973)
    col = np.empty(len(splats.data.vertices) * 4, np.float32)
    splats.data.color_attributes["Col"].data.foreach_get("color", col)
    srgb = np.stack([props[k][index[rows]] for k in ("red", "green", "blue")], axis=1)
    assert np.allclose(col.reshape(-1, 3, 4)[rows, 0], linear_rgba(srgb, len(rows)), atol=1e-6)
    # Each triangle lies around its point, in the surface's plane.
    co = np.empty(len(splats.data.vertices) * 3, np.float32)
    splats.data.vertices.foreach_get("co", co)
    tri = co.reshape(-1, 3, 3)[rows]
    points = np.stack([props[k][index[rows]] for k in "xyz"], axis=1)
    normals = np.stack([props[k][index[rows]] for k in ("nx", "ny", "nz")], axis=1)
    assert np.allclose(tri.mean(axis=1), points, atol=1e-4)
    assert np.abs(np.einsum("rki,ri->rk", tri - points[:, None], normals)).max() < 1e-4

    render_capture_video(
        cap,
        tmp_path / "scan.mp4",
        source="gt",
        width=160,
        height=90,
        split=True,
        first=FRAMES[0],
        last=FRAMES[0] + 2,
        audio=False,
        log=lambda line: None,
    )
    frame = _probe(tmp_path / "scan.mp4")["frames"][1]
    assert _similarity(frame[:, 160:320], frame[:, 320:]) > 0.5  # the real frame and the scan line up


def test_bad_input_raises_and_writes_nothing(blender, tiny_capture, tmp_path):
    from hps_blender.video import render_capture_video
    from hps_core.errors import InputError

    out = tmp_path / "out.mp4"
    with pytest.raises(InputError, match="unknown motion source"):
        render_capture_video(tiny_capture, out, source="nope")
    with pytest.raises(InputError, match="result.npz"):  # the tiny capture has no fit
        render_capture_video(tiny_capture, out, source="fit")
    with pytest.raises(InputError, match=r"\.mp4"):
        render_capture_video(tiny_capture, tmp_path / "out.avi", source="gt")
    with pytest.raises(InputError, match="engine"):
        render_capture_video(tiny_capture, out, source="gt", engine="povray")
    with pytest.raises(InputError, match="frame range"):
        render_capture_video(tiny_capture, out, source="gt", first=200, last=100)
    no_scene = tmp_path / "no_scene"
    for part in ("capture.toml", "gt", "sensors"):
        (no_scene / part).parent.mkdir(parents=True, exist_ok=True)
        (no_scene / part).symlink_to(tiny_capture / part)
    with pytest.raises(InputError, match="no scene"):
        render_capture_video(no_scene, out, source="gt")
    assert list(tmp_path.glob("*.mp4")) == [] and list(tmp_path.glob(".*")) == []


def test_a_failure_mid_render_leaves_no_file(blender, tiny_capture, tmp_path, monkeypatch):
    import hps_core.media.video
    from hps_blender import video

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(hps_core.media.video, "write_mp4", broken)  # the MP4 writer Blender's side calls
    with pytest.raises(OSError, match="disk full"):
        video.render_capture_video(
            tiny_capture, tmp_path / "out.mp4", source="gt", width=64, height=48, last=3, log=lambda line: None
        )
    assert list(tmp_path.iterdir()) == []


def test_cli_render_exit_status(tiny_capture, tmp_path):
    bad = run_hps("render", str(tiny_capture), "--source", "fit", "--out", str(tmp_path / "x.mp4"))
    assert bad.returncode == 2, bad.stderr
    assert "result.npz" in bad.stderr and bad.stderr.strip().startswith("hps: error:")
    bad = run_hps("render", str(tiny_capture), "--source", "gt", "--out", str(tmp_path / "x.mov"))
    assert bad.returncode == 2 and "x.mov" in bad.stderr
    good = run_hps(
        "render",
        str(tiny_capture),
        "--source",
        "gt",
        "--out",
        str(tmp_path / "x.mp4"),
        "--width",
        "64",
        "--height",
        "48",
        "--first",
        "3",
        "--last",
        "7",
        "--no-audio",
    )
    assert good.returncode == 0, good.stderr
    v = _probe(tmp_path / "x.mp4")
    assert len(v["frames"]) == 5 and (v["width"], v["height"]) == (64, 48) and not v["audio"]
    assert list(tmp_path.iterdir()) == [tmp_path / "x.mp4"]


@pytest.fixture
def gt_as_fit(tiny_capture, tmp_path):
    """A capture whose work/result.npz is the tiny capture's ground truth (inputs linked)."""
    cap = tmp_path / "capture"
    (cap / "work").mkdir(parents=True)
    for part in ("capture.toml", "scene", "sensors", "gt"):
        (cap / part).symlink_to(tiny_capture / part)
    with np.load(tiny_capture / "gt" / "motion.npz") as z:
        np.savez(
            cap / "work" / "result.npz",
            pose=z["pose"],
            trans=z["trans"],
            fps=z["fps"],
            body_model=z["body_model"],
            frame_times=z["frame_times"],
        )
    return cap


def _poll_until_done(ops_render, timeout_s: float = 180.0):
    deadline = time.monotonic() + timeout_s
    while ops_render.poll_render_job() is not None:
        assert time.monotonic() < deadline, "the background render did not finish"
        time.sleep(0.2)


def test_operator_renders_in_the_background(blender, gt_as_fit, tmp_path):
    from hps_blender import ops_render

    s = blender.context.scene.hps
    s.capture_dir, s.result_source = str(gt_as_fit), "fit"
    s.render_out = str(tmp_path / "op.mp4")
    s.render_width, s.render_height, s.render_first, s.render_last = 64, 48, 0, 5
    assert blender.ops.hps.render_video() == {"FINISHED"}
    job = ops_render.current_job()
    assert job is not None and job.status == "running"
    with pytest.raises(RuntimeError, match="already running"):  # one render at a time
        blender.ops.hps.render_video()
    _poll_until_done(ops_render)
    assert job.status == "done", job.message
    assert job.log_path == gt_as_fit / "work" / "logs" / "render_fit.log" and "100%" in job.log_path.read_text()
    v = _probe(tmp_path / "op.mp4")
    assert len(v["frames"]) == 6 and (v["width"], v["height"]) == (64, 48) and v["audio"]
    # Nothing was added to the open file: the renderer ran in its own process.
    assert len(blender.data.objects) == 0


def test_operator_reports_bad_input(blender, tiny_capture, gt_as_fit, tmp_path):
    from hps_blender import ops_render

    assert "UNDO" in blender.types.HPS_OT_render_video.bl_options
    s = blender.context.scene.hps
    with pytest.raises(RuntimeError, match="no capture folder"):
        blender.ops.hps.render_video()
    s.capture_dir = str(tmp_path / "missing")
    with pytest.raises(RuntimeError, match="capture folder does not exist"):
        blender.ops.hps.render_video()
    s.capture_dir = str(tiny_capture)  # no fit
    with pytest.raises(RuntimeError, match="result.npz"):
        blender.ops.hps.render_video()
    s.result_source = "imu_only"
    with pytest.raises(RuntimeError, match="init.npz"):
        blender.ops.hps.render_video()
    s.capture_dir, s.result_source = str(gt_as_fit), "fit"
    s.render_out = str(tmp_path / "video.gif")
    with pytest.raises(RuntimeError, match="video.gif.*mp4"):
        blender.ops.hps.render_video()
    s.render_out, s.render_width = str(tmp_path / "video.mp4"), 101
    with pytest.raises(RuntimeError, match="even"):
        blender.ops.hps.render_video()
    assert ops_render.current_job() is None and not (tmp_path / "video.mp4").exists()


def test_render_job_failure_and_cancel(gt_as_fit, tmp_path):
    from hps_blender.jobs import RenderJob

    cli = [sys.executable, "-m", "hps_core.cli"]
    job = RenderJob(
        [*cli, "render", str(tmp_path / "missing"), "--out", str(tmp_path / "m.mp4")], tmp_path / "fail.log"
    ).start()
    deadline = time.monotonic() + 60
    while job.poll() == "running":
        assert time.monotonic() < deadline
        time.sleep(0.1)
    assert job.status == "failed" and job.returncode == 2
    assert job.message == f"{tmp_path / 'missing'}: capture folder does not exist"

    out = tmp_path / "c.mp4"
    job = RenderJob(
        [*cli, "render", str(gt_as_fit), "--out", str(out), "--width", "64", "--height", "48"],
        tmp_path / "cancel.log",
        out,
    ).start()
    deadline = time.monotonic() + 90
    while job.progress == 0.0:  # rendering has begun
        assert job.poll() == "running", job.message
        assert time.monotonic() < deadline
        time.sleep(0.1)
    job.cancel(wait=True)
    assert job.status == "cancelled" and job.returncode is not None
    assert not out.exists() and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
