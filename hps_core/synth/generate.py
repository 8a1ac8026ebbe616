"""``hps synth``: a complete synthetic capture with ground truth, deterministic per seed.

Steps (each writes its files atomically; ``scripts/bench_synth.py`` times them):

1. **scene**: the procedural scene (:mod:`hps_core.synth.scene`): ``scene/mesh.glb``,
   ``scene/scan.ply`` and ``gt/scene.json``.
2. **database**: the scanner's photos (:mod:`hps_core.synth.database`).
3. **motion**: the subject's ground-truth motion at the video rate
   (:mod:`hps_core.synth.motion`).
4. **imu**: the Xsens export at 60 Hz on the suit's own clock, with its errors and a clap
   (:mod:`hps_core.synth.xsens_export`): ``sensors/imu.mvnx``. The suit's clock runs
   ``imu_time = offset_s + scale * video_time``, with ``scale = 1 + drift``.
5. **headcam**: the forehead camera's video, rendered from the mesh through the lens
   distortion, with the clap in its audio: ``sensors/headcam.mp4``.
6. **calibration**: checkerboard photos taken with the same camera:
   ``sensors/calibration/board_NN.png``.
7. **gt**: ``gt/motion.npz`` (pose, trans, contacts, frame times, segments),
   ``gt/headcam_poses.json`` (HPS format: frame -> camera-to-world pose), ``gt/camera.json``
   (the true intrinsics), ``gt/sync.json`` (the true clock mapping), ``gt/seeds.json``
   (the seed of every random draw); and ``capture.toml``.
8. **kinects** (``kinects=True`` only): three synthetic Azure Kinects around the subject
   (:mod:`hps_core.synth.kinect`): ``sensors/rgbd/`` and ``gt/rgbd.json``, ``gt/rgbd/``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np
from scipy import signal
from scipy.spatial.transform import Rotation

from hps_core.atomic import atomic_path, write_atomic
from hps_core.body import load_body_model
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.skeleton import VERTEX_SET_NAMES
from hps_core.config import load_config
from hps_core.errors import InputError
from hps_core.geometry.camera import gopro_like
from hps_core.imu.resample import resample_motion
from hps_core.io.mvnx import write_mvnx
from hps_core.io.mvnx_schema import validate_mvnx
from hps_core.outputs import log_file, pose_to_json
from hps_core.progress import Progress
from hps_core.render.renderer import Renderer, find_renderer
from hps_core.synth.checkerboard import random_board_poses, render_checkerboard
from hps_core.synth.database import write_database
from hps_core.synth.headcam import covering_pinhole, distort, distortion_maps, write_video
from hps_core.synth.kinect import write_kinects
from hps_core.synth.motion import make_motion
from hps_core.synth.scene import SceneLayout, write_scene
from hps_core.synth.xsens_export import ImuErrors, export_xsens


@dataclass(frozen=True)
class SynthPreset:
    seconds: float
    video: tuple[int, int] | None  # (width, height), None for no video
    fps: Fraction
    scan_spacing: float
    database_width: int
    database_stations: int | None
    calibration_photos: int
    drift_ms_per_hour: float = 87.0
    # Pinhole render density relative to the lens centre's: below 1 the video is a little
    # softer (like a compressed action-camera video) and renders faster.
    render_oversample: float = 1.0
    # Written into capture.toml as [localize] top_k when set: database images retrieved per frame.
    localize_top_k: int | None = None


PRESETS = {
    # tiny: the first 16 stations of the scanner's walk from the first room reach the second
    # room too (8 would not: its Kinects could not be localized).
    "tiny": SynthPreset(10.0, (320, 180), Fraction(30000, 1001), 0.01, 320, 16, 12),
    # demo: every station (44 for seed 0); its first 20 were mostly in a room the subject never enters.
    # 30 s: a walk to a seat, sitting down and standing up, the walk into the other room and
    # up the stairs to the landing. Of its 132 database photos, the 10 that retrieval ranks
    # first localize a frame as well as the paper's 40, 2.3 times as fast; rendering at 0.6
    # of the lens centre's density takes 0.81 of the time of 0.75, with the same accuracy
    # (README, the demo).
    "demo": SynthPreset(
        30.0, (640, 360), Fraction(30000, 1001), 0.01, 480, None, 15, render_oversample=0.6, localize_top_k=10
    ),
    "bench": SynthPreset(180.0, None, Fraction(30, 1), 0.01, 480, None, 15),
}

# Where the head camera sits on the head joint, in the head's rest frame (facing -Y, Z up):
# 9 cm ahead and 10 cm above the joint, looking ahead and 12 degrees down.
MOUNT_OFFSET = np.array([0.0, -0.09, 0.10])
MOUNT_PITCH_DEG = 12.0


def mount_rotation() -> np.ndarray:
    """(3, 3) head rest frame <- OpenCV camera axes (x right, y down, z forward)."""
    forward, right, down = np.array([0.0, -1, 0]), np.array([-1.0, 0, 0]), np.array([0.0, 0, -1])
    base = np.stack([right, down, forward], axis=1)
    return Rotation.from_rotvec(np.radians(-MOUNT_PITCH_DEG) * right).as_matrix() @ base


def headcam_poses(model, pose: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(T, 4, 4) camera-to-world poses of the forehead camera over a motion."""
    import torch  # torch: heavy, only where the fit optimizes  # noqa: PLC0415

    with torch.no_grad():
        out = model.forward(torch.as_tensor(pose, dtype=torch.float64), torch.as_tensor(trans, dtype=torch.float64))
    head_rot = out.rotations[:, J["head"]].numpy()
    head_pos = out.joints[:, J["head"]].numpy()
    poses = np.tile(np.eye(4), (len(pose), 1, 1))
    poses[:, :3, :3] = head_rot @ mount_rotation()
    poses[:, :3, 3] = head_pos + head_rot @ MOUNT_OFFSET
    return poses


def clap_sound(rate: int, seconds: float, clap_s: float, rng: np.random.Generator) -> np.ndarray:
    """(N,) room tone with a clap at ``clap_s``: a band-limited burst, 0.3 ms attack, 5 ms decay."""

    n = int(round(seconds * rate))
    t = np.arange(n) / rate - clap_s
    attack, tau = 0.0003, 0.005
    envelope = np.where(t < 0, 0.0, np.where(t < attack, t / attack, np.exp(-(t - attack) / tau)))
    envelope[t > 0.05] = 0.0
    band = signal.butter(2, [600.0, min(8000.0, 0.45 * rate)], btype="bandpass", fs=rate, output="sos")
    burst = signal.sosfilt(band, rng.standard_normal(n)) * envelope
    burst *= 0.5 / max(np.abs(burst).max(), 1e-9)
    tone = signal.sosfilt(signal.butter(2, 400.0, fs=rate, output="sos"), rng.standard_normal(n)) * 0.01
    return (burst + tone).astype(np.float32)


CLAP_VIDEO_S = 0.6  # the clap, in seconds into the video
IMU_RATE = 60.0  # Hz, the Xsens export's
AUDIO_RATE = 48000  # Hz, the head-camera video's sound


@dataclass(frozen=True)
class _SuitClock:
    """The suit's clock against the video's: ``imu_time = offset_s + scale * video_time``."""

    offset_s: float
    scale: float
    drift_ms_per_hour: float

    def imu_time(self, video_time):
        return self.offset_s + self.scale * video_time

    def video_time(self, imu_time):
        return (imu_time - self.offset_s) / self.scale


def _preset(preset: str, scan_spacing: float | None, drift_ms_per_hour: float | None) -> SynthPreset:
    """The preset ``preset`` with the options that override it, checked."""
    p = PRESETS[preset]
    if scan_spacing is not None:
        if not 0.005 <= scan_spacing <= 0.02:
            raise InputError("--scan-spacing", f"{scan_spacing} m is outside 0.005 to 0.02")
        p = dataclasses.replace(p, scan_spacing=scan_spacing)
    if drift_ms_per_hour is not None:
        if abs(drift_ms_per_hour) > 3600.0:
            raise InputError("--drift-ms-per-hour", f"{drift_ms_per_hour} is not a plausible clock drift")
        p = dataclasses.replace(p, drift_ms_per_hour=drift_ms_per_hour)
    return p


def _step_seeds(seed: int, kinects: bool) -> dict[str, int]:
    """The seed of every random draw, each derived from ``seed`` and its place in the list
    (``gt/seeds.json``)."""
    names = ("scene", "database", "motion", "imu", "clock", "audio", "calibration", *(("kinects",) if kinects else ()))
    return {name: int(np.random.SeedSequence([seed, k]).generate_state(1)[0]) for k, name in enumerate(names)}


def _write_scene(out: Path, seed: int, preset: str, spacing: float) -> tuple[SceneLayout, Path]:
    """Step **scene**: the procedural scene; returns its layout and ``scene/mesh.glb``."""
    write_scene(out, seed, preset, spacing=spacing)
    return SceneLayout.from_json((out / "gt" / "scene.json").read_text()), out / "scene" / "mesh.glb"


def _make_motion(layout: SceneLayout, p: SynthPreset, seed: int):
    """Step **motion**: the configured body model, the subject's ground-truth motion at the
    video rate, and its (T,) frame times."""
    model = load_body_model(load_config().body)
    fps = float(p.fps)
    motion = make_motion(model, layout, p.seconds, seed, fps=fps)
    return model, motion, np.arange(len(motion.pose)) / fps


def _write_imu(out: Path, model, motion, frame_times: np.ndarray, p: SynthPreset, seeds: dict) -> _SuitClock:
    """Step **imu**: draw the suit's clock, resample the motion at 60 Hz on it and write the
    Xsens export with its errors and the clap (``sensors/imu.mvnx``, validated); returns the
    clock."""
    rng = np.random.default_rng(seeds["clock"])
    offset = float(rng.uniform(1.0, 3.0))  # the suit starts first
    clock = _SuitClock(offset, 1.0 + p.drift_ms_per_hour / 3.6e6, p.drift_ms_per_hour)
    imu_times = np.arange(int(clock.imu_time(frame_times[-1]) * IMU_RATE) + 1) / IMU_RATE
    res = resample_motion(frame_times, motion.pose, motion.trans, clock.video_time(imu_times), motion.contacts[:, :4])
    recording = export_xsens(
        model,
        res.pose,
        res.trans,
        IMU_RATE,
        foot_contacts=res.flags,
        clap_times=[clock.imu_time(CLAP_VIDEO_S)],
        errors=ImuErrors(),
        seed=seeds["imu"],
    )
    mvnx = out / "sensors" / "imu.mvnx"
    mvnx.parent.mkdir(parents=True, exist_ok=True)
    write_mvnx(mvnx, recording, version="4")
    validate_mvnx(mvnx)
    return clock


def _distorted_frames(views, maps, bar: Progress):
    """The rendered pinhole ``views`` through the lens distortion, one frame at a time."""
    for view in views:
        yield distort(view, maps)
        bar.update()


def _write_headcam(
    out: Path, glb: Path, camera, cam_poses: np.ndarray, p: SynthPreset, renderer: Renderer, audio_seed: int, log
) -> None:
    """Step **headcam**: render the forehead camera's views of the mesh with ``renderer``,
    distort them through the lens and encode them with the clap in the audio
    (``sensors/headcam.mp4``)."""
    pinhole = covering_pinhole(camera, oversample=p.render_oversample)
    maps = distortion_maps(camera, pinhole)
    views = renderer.pinhole_views(
        glb, cam_poses, pinhole.width, pinhole.height, pinhole.f, log_path=log_file(out, "synth_blender")
    )
    seconds = len(cam_poses) / float(p.fps)
    audio = clap_sound(AUDIO_RATE, seconds, CLAP_VIDEO_S, np.random.default_rng(audio_seed))
    with Progress("synth headcam", total=len(cam_poses), unit="frame", log=log) as bar:
        write_video(out / "sensors" / "headcam.mp4", _distorted_frames(views, maps, bar), p.fps, audio, AUDIO_RATE)


def _write_calibration(out: Path, camera, photos: int, seed: int) -> None:
    """Step **calibration**: ``photos`` checkerboard photos taken with the head camera
    (``sensors/calibration/board_NN.png``)."""
    crng = np.random.default_rng(seed)
    calib = out / "sensors" / "calibration"
    calib.mkdir(parents=True, exist_ok=True)
    # Boards held close, as one does for a wide lens: they fill much of the frame.
    boards = random_board_poses(camera, 9, 6, 0.04, photos, crng, distance=(0.8, 1.4), max_tilt_deg=30)
    for k, (rvec, tvec) in enumerate(boards):
        image = render_checkerboard(camera, rvec, tvec, 9, 6, 0.04, rng=crng)
        ok, png = cv2.imencode(".png", image)
        write_atomic(calib / f"board_{k:02d}.png", png.tobytes())


def _write_ground_truth(
    out: Path, model, motion, frame_times: np.ndarray, fps: float, cam_poses: np.ndarray, camera, clock: _SuitClock
) -> None:
    """Step **gt** (the truth): ``gt/motion.npz``, ``gt/headcam_poses.json``,
    ``gt/camera.json`` and ``gt/sync.json``."""
    with atomic_path(out / "gt" / "motion.npz") as tmp:
        np.savez_compressed(
            tmp,
            pose=motion.pose.astype(np.float32),
            trans=motion.trans.astype(np.float32),
            contacts=motion.contacts,
            frame_times=frame_times,
            fps=np.float64(fps),
            body_model=np.array(model.name),
            contact_sets=np.array(VERTEX_SET_NAMES),
            segments=np.array(json.dumps(motion.segments)),
        )
    write_atomic(
        out / "gt" / "headcam_poses.json",
        json.dumps({str(k): pose_to_json(m, digits=8) for k, m in enumerate(cam_poses)}) + "\n",
    )
    camera.save(out / "gt" / "camera.json")
    write_atomic(
        out / "gt" / "sync.json",
        json.dumps(
            {
                "mapping": "imu_time = offset_s + scale * video_time",
                "offset_s": clock.offset_s,
                "scale": clock.scale,
                "drift_ms_per_hour": clock.drift_ms_per_hour,
                "clap_video_time_s": CLAP_VIDEO_S,
                "clap_imu_time_s": clock.imu_time(CLAP_VIDEO_S),
            },
            indent=2,
        )
        + "\n",
    )


def _write_capture_files(
    out: Path, preset: str, seed: int, seeds: dict, fps: float, model_name: str, p: SynthPreset, headcam: bool
) -> None:
    """Step **gt** (the capture's own files): ``gt/seeds.json`` and ``capture.toml``
    (``headcam``: the video was written)."""
    write_atomic(out / "gt" / "seeds.json", json.dumps({"seed": seed, "preset": preset, **seeds}, indent=2) + "\n")
    write_atomic(
        out / "capture.toml",
        f"# hps synth --preset {preset} --seed {seed}\n[capture]\nfps = {fps!r}\n"
        f'subject = "synthetic-{seed}"\n\n[body]\nmodel = "{model_name}"\n\n'
        '[inputs]\nimu = "sensors/imu.mvnx"\n'
        + ('headcam = "sensors/headcam.mp4"\n' if headcam else "")
        + 'calibration = "sensors/calibration"\n'
        + (f"\n[localize]\ntop_k = {p.localize_top_k}\n" if p.localize_top_k else ""),
    )


def synthesize(
    out: Path,
    preset: str = "tiny",
    seed: int = 0,
    render: bool = True,
    scan_spacing: float | None = None,
    drift_ms_per_hour: float | None = None,
    kinects: bool = False,
    log=print,
    renderer: Renderer | None = None,
) -> dict:
    """Write a synthetic capture into ``out``; returns the seconds each step took.
    ``render=False`` skips the Blender renders (database photos and head-camera video).
    ``kinects=True`` adds three synthetic RGB-D cameras as a last step (their colour is
    rendered, so it needs ``render``). ``renderer`` draws the views (default:
    :func:`find_renderer`, only when ``render``)."""

    if kinects and not render:
        raise InputError("--kinects", "the Kinects' colour is rendered with Blender: it cannot go with --no-render")
    if preset not in PRESETS:
        raise InputError("--preset", f"unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    if render:
        renderer = renderer or find_renderer()
    p = _preset(preset, scan_spacing, drift_ms_per_hour)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = _step_seeds(seed, kinects)
    timings: dict[str, float] = {}
    steps = 8 if kinects else 7

    def step(name):
        timings[name] = time.perf_counter()
        log(f"[{len(timings)}/{steps}] {name}")

    def done(name):
        timings[name] = time.perf_counter() - timings[name]

    step("scene")
    layout, glb = _write_scene(out, seeds["scene"], preset, p.scan_spacing)
    done("scene")

    step("database")
    if render:
        write_database(
            out,
            glb,
            layout,
            seed=seeds["database"],
            width=p.database_width,
            max_stations=p.database_stations,
            log=log,
            renderer=renderer,
        )
    done("database")

    step("motion")
    model, motion, frame_times = _make_motion(layout, p, seeds["motion"])
    done("motion")

    step("imu")
    clock = _write_imu(out, model, motion, frame_times, p, seeds)
    done("imu")

    camera = gopro_like(*(p.video or (640, 360)))
    cam_poses = headcam_poses(model, motion.pose, motion.trans)
    step("headcam")
    if p.video is not None and render:
        _write_headcam(out, glb, camera, cam_poses, p, renderer, seeds["audio"], log)
    done("headcam")

    step("calibration")
    _write_calibration(out, camera, p.calibration_photos, seeds["calibration"])
    done("calibration")

    step("gt")
    fps = float(p.fps)
    _write_ground_truth(out, model, motion, frame_times, fps, cam_poses, camera, clock)
    _write_capture_files(out, preset, seed, seeds, fps, model.name, p, headcam=bool(p.video and render))
    done("gt")

    if kinects:
        step("kinects")
        write_kinects(out, seeds["kinects"], model=model, log=log, renderer=renderer)
        done("kinects")
    return timings
