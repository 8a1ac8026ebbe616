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

``realism="hard"`` (:mod:`hps_core.synth.realism`) makes every step harsh: blank and repeated
surfaces in the scene, a 29.97 fps camera with rooms of their own light, auto-exposure,
motion blur, noise and compression, a suit at Xsens' error magnitudes with stream defects,
10 to 50 ppm of crystal drift, a suit that starts and stops apart from the video, one or two
claps. What it made is in ``gt/realism.json`` (and ``gt/surfaces.npz``).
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
from hps_core.synth.kinect import Caster, write_kinects
from hps_core.synth.motion import GtMotion, make_motion
from hps_core.synth.realism import (
    REALISMS,
    Coverage,
    HeadcamEffects,
    HeadcamPlan,
    draw_coverage,
    draw_crystal_drift_ms_per_hour,
    draw_headcam_effects,
)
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


def clap_sound(rate: int, seconds: float, clap_s, rng: np.random.Generator) -> np.ndarray:
    """(N,) room tone with a clap at ``clap_s`` (seconds, or a list of them): a band-limited
    burst, 0.3 ms attack, 5 ms decay."""

    n = int(round(seconds * rate))
    attack, tau = 0.0003, 0.005
    envelope = np.zeros(n)
    for at in np.atleast_1d(clap_s):
        t = np.arange(n) / rate - at
        one = np.where(t < 0, 0.0, np.where(t < attack, t / attack, np.exp(-np.maximum(t - attack, 0.0) / tau)))
        one[t > 0.05] = 0.0
        envelope += one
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


def _preset(preset: str, scan_spacing: float | None, drift_ms_per_hour: float | None, realism: str) -> SynthPreset:
    """The preset ``preset`` with the options that override it, checked (a hard capture's
    camera runs at 29.97 fps)."""
    p = PRESETS[preset]
    if realism == "hard":
        p = dataclasses.replace(p, fps=Fraction(30000, 1001))
    if scan_spacing is not None:
        if not 0.005 <= scan_spacing <= 0.02:
            raise InputError("--scan-spacing", f"{scan_spacing} m is outside 0.005 to 0.02")
        p = dataclasses.replace(p, scan_spacing=scan_spacing)
    if drift_ms_per_hour is not None:
        if abs(drift_ms_per_hour) > 3600.0:
            raise InputError("--drift-ms-per-hour", f"{drift_ms_per_hour} is not a plausible clock drift")
        p = dataclasses.replace(p, drift_ms_per_hour=drift_ms_per_hour)
    return p


@dataclass(frozen=True)
class _HardWorld:
    """What a hard capture draws from its ``realism`` seed, in this order."""

    drift_ms_per_hour: float
    coverage: Coverage
    imu_errors: ImuErrors
    headcam: HeadcamEffects

    @classmethod
    def draw(cls, seed: int, p: SynthPreset, rooms: int, drift_given: float | None) -> _HardWorld:
        rng = np.random.default_rng(seed)
        drift = draw_crystal_drift_ms_per_hour(rng)
        return cls(
            drift_ms_per_hour=drift if drift_given is None else drift_given,
            coverage=draw_coverage(rng, p.seconds, float(p.fps)),
            imu_errors=ImuErrors.hard(rng),
            headcam=draw_headcam_effects(rng, rooms),
        )


def _step_seeds(seed: int, kinects: bool, realism: str = "clean") -> dict[str, int]:
    """The seed of every random draw, each derived from ``seed`` and its place in the list
    (``gt/seeds.json``); a hard capture adds ``realism``."""
    names = ("scene", "database", "motion", "imu", "clock", "audio", "calibration", *(("kinects",) if kinects else ()))
    seeds = {name: int(np.random.SeedSequence([seed, k]).generate_state(1)[0]) for k, name in enumerate(names)}
    if realism == "hard":
        seeds["realism"] = int(np.random.SeedSequence([seed, 100]).generate_state(1)[0])
    return seeds


def _write_scene(out: Path, seed: int, preset: str, spacing: float, realism: str) -> tuple[SceneLayout, Path, dict]:
    """Step **scene**: the procedural scene; returns its layout, ``scene/mesh.glb`` and
    :func:`write_scene`'s summary (a hard scene's finishes and scan errors)."""
    summary = write_scene(out, seed, preset, spacing=spacing, realism=realism)
    layout = SceneLayout.from_json((out / "gt" / "scene.json").read_text())
    return layout, out / "scene" / "mesh.glb", summary


def _cut_motion(motion: GtMotion, start: int, count: int) -> GtMotion:
    """Frames ``start`` to ``start + count`` of ``motion``, its segments cut and renumbered."""
    segments = []
    for sg in motion.segments:
        a, e = max(sg["start"] - start, 0), min(sg["end"] - start, count)
        if e <= a:
            continue
        sg = dict(sg, start=a, end=e)
        if "seated" in sg:
            sg["seated"] = [min(max(x - start, 0), count) for x in sg["seated"]]
        segments.append(sg)
    sl = slice(start, start + count)
    return GtMotion(motion.pose[sl], motion.trans[sl], motion.contacts[sl], motion.fps, segments, motion.report)


def _make_motion(layout: SceneLayout, p: SynthPreset, seed: int, coverage: Coverage | None = None):
    """Step **motion**: the configured body model, the subject's ground-truth motion at the
    video rate over the suit's recording and the video (``coverage``: when the suit records;
    None: the video only), the video's part of it, and the (T,) video times of the whole."""
    model = load_body_model(load_config().body)
    fps = float(p.fps)
    n_video = int(round(p.seconds * fps))
    lead = 0 if coverage is None else int(round(max(0.0, -coverage.suit_start_s) * fps))
    tail = 0 if coverage is None else max(0.0, coverage.suit_stop_s - p.seconds)
    seconds = p.seconds if coverage is None else (lead + n_video) / fps + tail
    whole = make_motion(model, layout, seconds, seed, fps=fps)
    motion_times = (np.arange(len(whole.pose)) - lead) / fps
    motion = whole if coverage is None else _cut_motion(whole, lead, n_video)
    return model, whole, motion_times, motion, np.arange(len(motion.pose)) / fps


def _write_imu(
    out: Path,
    model,
    motion,
    motion_times: np.ndarray,
    p: SynthPreset,
    seeds: dict,
    hard: _HardWorld | None,
    report: dict | None = None,
) -> _SuitClock:
    """Step **imu**: draw the suit's clock, resample the motion (at video times
    ``motion_times``) at 60 Hz on it and write the Xsens export with its errors and the claps
    (``sensors/imu.mvnx``, validated); returns the clock. ``report`` receives what the
    export's errors made (a hard capture)."""
    rng = np.random.default_rng(seeds["clock"])
    offset = float(rng.uniform(1.0, 3.0))  # the suit starts first
    drift = p.drift_ms_per_hour if hard is None else hard.drift_ms_per_hour
    scale = 1.0 + drift / 3.6e6
    if hard is None:
        clock = _SuitClock(offset, scale, drift)
        stop, claps = clock.imu_time(motion_times[-1]), [CLAP_VIDEO_S]
    else:
        cov = hard.coverage
        clock = _SuitClock(-scale * cov.suit_start_s, scale, drift)
        stop, claps = clock.imu_time(cov.suit_stop_s), list(cov.claps_s)
    imu_times = np.arange(int(stop * IMU_RATE) + 1) / IMU_RATE
    res = resample_motion(motion_times, motion.pose, motion.trans, clock.video_time(imu_times), motion.contacts[:, :4])
    recording = export_xsens(
        model,
        res.pose,
        res.trans,
        IMU_RATE,
        foot_contacts=res.flags,
        clap_times=[clock.imu_time(c) for c in claps],
        errors=ImuErrors() if hard is None else hard.imu_errors,
        seed=seeds["imu"],
        report=report,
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
    out: Path,
    glb: Path,
    camera,
    cam_poses: np.ndarray,
    p: SynthPreset,
    renderer: Renderer,
    seeds: dict,
    log,
    claps_s,
    plan: HeadcamPlan | None = None,
) -> None:
    """Step **headcam**: render the forehead camera's views of the mesh with ``renderer``,
    distort them through the lens and encode them with the claps in the audio
    (``sensors/headcam.mp4``); a hard capture's frames are blurred and exposed as ``plan`` says."""
    pinhole = covering_pinhole(camera, oversample=p.render_oversample)
    maps = distortion_maps(camera, pinhole)
    views = renderer.pinhole_views(
        glb, cam_poses, pinhole.width, pinhole.height, pinhole.f, log_path=log_file(out, "synth_blender")
    )
    seconds = len(cam_poses) / float(p.fps)
    audio = clap_sound(AUDIO_RATE, seconds, claps_s, np.random.default_rng(seeds["audio"]))
    with Progress("synth headcam", total=len(cam_poses), unit="frame", log=log) as bar:
        if plan is None:
            write_video(out / "sensors" / "headcam.mp4", _distorted_frames(views, maps, bar), p.fps, audio, AUDIO_RATE)
        else:
            frames = plan.frames(views, maps, pinhole, seeds["realism"], bar)
            write_video(out / "sensors" / "headcam.mp4", frames, p.fps, audio, AUDIO_RATE, crf=plan.effects.crf)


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
    out: Path,
    model,
    motion,
    frame_times: np.ndarray,
    fps: float,
    cam_poses: np.ndarray,
    camera,
    clock: _SuitClock,
    claps_s=(CLAP_VIDEO_S,),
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
                "clap_video_time_s": claps_s[0],
                "clap_imu_time_s": clock.imu_time(claps_s[0]),
                **(
                    {}
                    if len(claps_s) == 1 and claps_s[0] == CLAP_VIDEO_S
                    else {
                        "clap_video_times_s": list(claps_s),
                        "clap_imu_times_s": [clock.imu_time(c) for c in claps_s],
                    }
                ),
            },
            indent=2,
        )
        + "\n",
    )


def view_finish_shares(surfaces: dict, camera, cam_to_world: np.ndarray, grid: tuple[int, int] = (16, 9)) -> dict:
    """The share of each frame's view that falls on each finish (unique, repeated, blank): rays
    through a ``grid`` of pixels of ``camera`` from each (T, 4, 4) pose, cast against the
    scene's faces (``gt/surfaces.npz``: ``vertices``, ``faces``, ``finish``, ``names``)."""
    caster = Caster(surfaces["vertices"], surfaces["faces"])
    names = [str(n) for n in surfaces["names"]]
    u = (np.arange(grid[0]) + 0.5) * camera.width / grid[0] - 0.5
    v = (np.arange(grid[1]) + 0.5) * camera.height / grid[1] - 0.5
    pixels = np.stack(np.meshgrid(u, v), -1).reshape(-1, 2)
    rays = camera.pixel_rays(pixels)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    shares = {name: np.zeros(len(cam_to_world)) for name in names}
    for k, pose in enumerate(cam_to_world):
        _, tri = caster.cast(pose[:3, 3], rays @ pose[:3, :3].T)
        hit = tri >= 0
        if hit.any():
            counts = np.bincount(surfaces["finish"][tri[hit]], minlength=len(names))
            for i, name in enumerate(names):
                shares[name][k] = counts[i] / hit.sum()
    return shares


def _write_realism(
    out: Path,
    hard: _HardWorld,
    plan: HeadcamPlan,
    layout: SceneLayout,
    views: dict,
    imu_report: dict,
    clock: _SuitClock,
    p: SynthPreset,
    scene_summary: dict,
) -> None:
    """Step **gt** (a hard capture): ``gt/realism.json``, what the capture made hard."""
    digits = lambda a: [round(float(x), 3) for x in a]  # noqa: E731
    cov = hard.coverage
    posters = [q["texture"] for q in layout.posters]
    report = {
        "realism": "hard",
        "scene": {
            "finishes": layout.finishes,
            "finish_area_m2": scene_summary["finish_area_m2"],
            "scan_error": scene_summary["scan_error"],
            "repeated_posters": sorted({t for t in posters if posters.count(t) > 1}),
            "identical_seats": len(layout.seats),
        },
        "headcam": {
            **plan.report(),
            "frames": len(plan.room),
            "video": p.video is not None,
            "view_share": {name: digits(v) for name, v in views.items()},
        },
        "imu": imu_report,
        "clock": {
            "camera_fps": float(p.fps),
            "suit_hz": IMU_RATE,
            "crystal_drift_ppm": clock.drift_ms_per_hour / 3.6,
            "drift_ms_per_hour": clock.drift_ms_per_hour,
            "offset_s": clock.offset_s,
            "scale": clock.scale,
        },
        "coverage": {
            "video_s": [0.0, p.seconds],
            "suit_s": [cov.suit_start_s, cov.suit_stop_s],
            "claps_s": list(cov.claps_s),
        },
    }
    write_atomic(out / "gt" / "realism.json", json.dumps(report, indent=1) + "\n")


def _write_capture_files(
    out: Path, preset: str, seed: int, seeds: dict, fps: float, model_name: str, p: SynthPreset, headcam: bool
) -> None:
    """Step **gt** (the capture's own files): ``gt/seeds.json`` and ``capture.toml``
    (``headcam``: the video was written)."""
    write_atomic(out / "gt" / "seeds.json", json.dumps({"seed": seed, "preset": preset, **seeds}, indent=2) + "\n")
    realism = " --realism hard" if "realism" in seeds else ""
    write_atomic(
        out / "capture.toml",
        f"# hps synth --preset {preset} --seed {seed}{realism}\n[capture]\nfps = {fps!r}\n"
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
    realism: str = "clean",
) -> dict:
    """Write a synthetic capture into ``out``; returns the seconds each step took.
    ``render=False`` skips the Blender renders (database photos and head-camera video).
    ``kinects=True`` adds three synthetic RGB-D cameras as a last step (their colour is
    rendered, so it needs ``render``). ``renderer`` draws the views (default:
    :func:`find_renderer`, only when ``render``). ``realism``: ``clean`` or ``hard``
    (:mod:`hps_core.synth.realism`)."""

    if kinects and not render:
        raise InputError("--kinects", "the Kinects' colour is rendered with Blender: it cannot go with --no-render")
    if preset not in PRESETS:
        raise InputError("--preset", f"unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    if realism not in REALISMS:
        raise InputError("--realism", f"unknown realism {realism!r} (known: {', '.join(REALISMS)})")
    if render:
        renderer = renderer or find_renderer()
    p = _preset(preset, scan_spacing, drift_ms_per_hour, realism)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = _step_seeds(seed, kinects, realism)
    timings: dict[str, float] = {}
    steps = 8 if kinects else 7

    def step(name):
        timings[name] = time.perf_counter()
        log(f"[{len(timings)}/{steps}] {name}")

    def done(name):
        timings[name] = time.perf_counter() - timings[name]

    step("scene")
    layout, glb, scene_summary = _write_scene(out, seeds["scene"], preset, p.scan_spacing, realism)
    hard = None
    if realism == "hard":
        hard = _HardWorld.draw(seeds["realism"], p, len(layout.rooms), drift_ms_per_hour)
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
    model, whole, motion_times, motion, frame_times = _make_motion(
        layout, p, seeds["motion"], None if hard is None else hard.coverage
    )
    done("motion")

    step("imu")
    imu_report: dict = {}
    clock = _write_imu(out, model, whole, motion_times, p, seeds, hard, None if hard is None else imu_report)
    done("imu")

    camera = gopro_like(*(p.video or (640, 360)))
    cam_poses = headcam_poses(model, motion.pose, motion.trans)
    claps = (CLAP_VIDEO_S,) if hard is None else hard.coverage.claps_s
    plan = None if hard is None else HeadcamPlan.plan(hard.headcam, layout, camera, cam_poses, float(p.fps))
    step("headcam")
    if p.video is not None and render:
        _write_headcam(out, glb, camera, cam_poses, p, renderer, seeds, log, claps, plan)
    done("headcam")

    step("calibration")
    _write_calibration(out, camera, p.calibration_photos, seeds["calibration"])
    done("calibration")

    step("gt")
    fps = float(p.fps)
    _write_ground_truth(out, model, motion, frame_times, fps, cam_poses, camera, clock, claps)
    if hard is not None:
        with np.load(out / "gt" / "surfaces.npz") as surfaces:
            views = view_finish_shares(dict(surfaces), camera, cam_poses)
        _write_realism(out, hard, plan, layout, views, imu_report, clock, p, scene_summary)
    _write_capture_files(out, preset, seed, seeds, fps, model.name, p, headcam=bool(p.video and render))
    done("gt")

    if kinects:
        step("kinects")
        write_kinects(out, seeds["kinects"], model=model, log=log, renderer=renderer)
        done("kinects")
    return timings
