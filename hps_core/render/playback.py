"""What a Blender playback or a result video shows, as arrays: a capture's motion (the fit,
a baseline or the ground truth), its head camera and its trajectories.

Blender's side (the add-on's animation module) turns a :class:`Playback` into keyframes; this
module reads and checks the files and does the forward pass, so it runs without bpy.

Motion sources, all under the capture folder:

- ``fit``: ``work/result.npz`` (``hps fit``), its camera mount included;
- ``imu_only``: ``work/init.npz`` ``imu_only_pose`` / ``imu_only_trans`` (the suit aligned once);
- ``camera_only``: ``work/init.npz`` ``pose`` / ``trans`` (eq. 11's initialization);
- ``gt``: ``gt/motion.npz`` and ``gt/headcam_poses.json`` (synthetic captures, RGB-D rigs).

Frame ``k`` of every array is video frame ``k``, the master clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hps_core.body.skeleton import JOINT_INDEX, NUM_JOINTS, VERTEX_SET_NAMES
from hps_core.errors import InputError
from hps_core.outputs import SOURCE_FILES, load_ground_truth, read_localization, work_file

SOURCES = ("fit", "imu_only", "camera_only", "gt")

_MAKER = {"fit": "hps fit", "imu_only": "hps fit", "camera_only": "hps fit", "gt": "hps synth"}


@dataclass
class Playback:
    """A motion of T frames ready to show.

    pose (T, 24, 3) axis-angle and trans (T, 3) pelvis positions (the result format);
    joints (T, 24, 3) and rotations (T, 24, 3, 3) world joint positions and rotations from
    the body model; cam_poses (T, 4, 4) head-camera-to-world (OpenCV camera axes) or None
    when the file has no camera mount; contacts (T, 5) bool in VERTEX_SET_NAMES order or
    None; contact_points (T, 5, 3) the mean of each contact set's vertices; first_frame the
    video frame of row 0 (result.npz ``first_frame``; 0 when the file has none).
    """

    source: str
    path: Path
    body_model: str
    fps: float
    frame_times: np.ndarray
    pose: np.ndarray
    trans: np.ndarray
    joints: np.ndarray
    rotations: np.ndarray
    cam_poses: np.ndarray | None
    contacts: np.ndarray | None
    contact_points: np.ndarray
    first_frame: int = 0  # the video frame of row 0 (a fit covers only what the suit recorded)

    @property
    def frames(self) -> int:
        return len(self.pose)


def _load(path: Path, source: str) -> dict:
    if not path.exists():
        raise InputError(path, f"no {source} motion here (run `{_MAKER.get(source, 'hps fit')}` first)")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (ValueError, OSError) as exc:
        raise InputError(path, f"not a readable .npz: {exc}") from None


def read_motion(path: Path, pose_key: str = "pose", trans_key: str = "trans", source: str = "fit") -> dict:
    """The checked arrays of a motion file: pose (T, 24, 3), trans (T, 3) as float32 and
    everything else the file holds."""
    z = _load(Path(path), source)
    for key in (pose_key, trans_key):
        if key not in z:
            raise InputError(path, f"has no {key!r} array (holds: {', '.join(sorted(z))})")
    pose, trans = z[pose_key], z[trans_key]
    frames = len(pose)
    if pose.shape != (frames, NUM_JOINTS, 3) or trans.shape != (frames, 3) or frames == 0:
        raise InputError(
            path, f"{pose_key} {pose.shape} and {trans_key} {trans.shape} are not (T, 24, 3) and (T, 3) with T > 0"
        )
    if not (np.isfinite(pose).all() and np.isfinite(trans).all()):
        raise InputError(path, f"{pose_key} / {trans_key} hold NaN or infinite values")
    z[pose_key], z[trans_key] = pose.astype(np.float32), trans.astype(np.float32)
    return z


def _fps(z: dict, path: Path, frames: int) -> tuple[float, np.ndarray]:
    if "fps" not in z:
        raise InputError(path, "has no fps")
    fps = float(z["fps"])
    if not fps > 0:
        raise InputError(path, f"fps must be positive, got {fps}")
    times = z.get("frame_times")
    if times is None or np.shape(times) != (frames,):
        times = np.arange(frames) / fps
    return fps, np.asarray(times, np.float64)


def mounted_camera(
    head_pos: np.ndarray, head_rot: np.ndarray, offset_rotation: np.ndarray, offset_translation: np.ndarray
) -> np.ndarray:
    """(T, 4, 4) camera-to-world poses of a head camera on its mount: R_C = R_head R_off,
    p_C = J_head + R_head p_off, from the head joint's positions (T, 3) and world
    rotations (T, 3, 3)."""
    head_rot = np.asarray(head_rot, np.float64)
    poses = np.tile(np.eye(4), (len(head_rot), 1, 1))
    poses[:, :3, :3] = head_rot @ np.asarray(offset_rotation, np.float64)
    poses[:, :3, 3] = np.asarray(head_pos, np.float64) + head_rot @ np.asarray(offset_translation, np.float64)
    return poses


def load_playback(capture_dir: str | Path, model, source: str = "fit", path: str | Path | None = None) -> Playback:
    """The ``source`` motion of a capture (or the result file ``path``), posed with ``model``
    (a :class:`hps_core.body.BodyModel`, the one the motion was made for)."""
    capture_dir = Path(capture_dir)
    if source not in SOURCES:
        raise InputError("source", f"unknown motion source {source!r} (known: {', '.join(SOURCES)})")
    rel, pose_key, trans_key = SOURCE_FILES[source]
    file = Path(path) if path else capture_dir / rel
    z = read_motion(file, pose_key, trans_key, source)
    pose, trans = z[pose_key], z[trans_key]
    frames = len(pose)
    fps, times = _fps(z, file, frames)
    first = int(z["first_frame"]) if "first_frame" in z else 0
    body_model = str(z.get("body_model", ""))
    if body_model and body_model != model.name:
        raise InputError(file, f"made for body model {body_model!r}, not {model.name!r} (set body.model)")
    ids = model.vertex_set_ids()
    joints, rotations, verts = model.posed(pose, trans, ids)
    sizes = np.cumsum([0] + [len(model.vertex_sets[n]) for n in VERTEX_SET_NAMES])
    contact_points = np.stack([verts[:, a:b].mean(axis=1) for a, b in zip(sizes[:-1], sizes[1:])], axis=1)

    cam_poses = None
    if source == "gt":
        gt = load_ground_truth(file.parent)
        cam_poses, contacts = gt.cam_poses, None
        if "contacts" in z and np.shape(z["contacts"]) == (frames, len(VERTEX_SET_NAMES)):
            contacts = z["contacts"].astype(bool)
    else:
        if "camera_offset_rotation" in z and "camera_offset_translation" in z:
            head = JOINT_INDEX["head"]
            cam_poses = mounted_camera(
                joints[:, head], rotations[:, head], z["camera_offset_rotation"], z["camera_offset_translation"]
            )
        contacts = None
        imu = work_file(capture_dir, "imu.npz")
        if imu.exists():
            with np.load(imu) as zi:
                labels = zi["contacts"][first:] if "contacts" in zi.files else None
                if labels is not None and labels.shape == (frames, len(VERTEX_SET_NAMES)):
                    contacts = labels.astype(bool)
    return Playback(
        source=source,
        path=file,
        body_model=model.name,
        fps=fps,
        frame_times=times,
        pose=pose,
        trans=trans,
        joints=joints,
        rotations=rotations,
        cam_poses=cam_poses,
        contacts=contacts,
        first_frame=first,
        contact_points=contact_points.astype(np.float64),
    )


def trajectories(capture_dir: str | Path, frames: int, first_frame: int = 0) -> dict[str, np.ndarray]:
    """(T, 3) tracks to draw beside a playback of ``frames`` frames from video frame
    ``first_frame``, NaN where a frame has none, for those the capture has: ``imu`` (the
    IMU-only pelvis), ``camera`` (the head camera's localizations) and ``fit`` (the fitted
    pelvis)."""
    capture_dir = Path(capture_dir)
    tracks: dict[str, np.ndarray] = {}
    init = work_file(capture_dir, "init.npz")
    if init.exists():
        z = read_motion(init, "imu_only_pose", "imu_only_trans", "imu_only")
        tracks["imu"] = _fit_length(z["imu_only_trans"], frames)
    loc = work_file(capture_dir, "localization.json")
    if loc.exists():
        try:
            _, pos = read_localization(loc, first_frame + frames)
        except InputError as exc:
            if "no frame is localized" not in exc.problem:
                raise
            pos = np.full((first_frame + frames, 3), np.nan)
        tracks["camera"] = pos[first_frame:]
    result = work_file(capture_dir, "result.npz")
    if result.exists():
        tracks["fit"] = _fit_length(read_motion(result)["trans"], frames)
    return tracks


def body_facing(rotations: np.ndarray) -> np.ndarray:
    """(T, 2) horizontal facing direction of the pelvis (the body faces -Y at rest) from
    world joint rotations (T, 24, 3, 3); not normalised."""
    return -np.asarray(rotations)[:, 0, :2, 1]


def _fit_length(track: np.ndarray, frames: int) -> np.ndarray:
    out = np.full((frames, 3), np.nan)
    n = min(frames, len(track))
    out[:n] = track[:n]
    return out


def follow_camera(
    trans: np.ndarray,
    fps: float,
    distance: float = 3.5,
    height: float = 1.6,
    smooth_s: float = 1.5,
    look_height: float = 0.1,
    facing: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """A third-person camera that follows a (T, 3) pelvis track: (T, 3) eye positions and
    (T, 3) look-at targets. The target is the track smoothed over ``smooth_s`` seconds (a
    steady picture, no jitter); the eye stays ``distance`` metres behind the smoothed
    direction of travel and ``height`` above the pelvis, turning slowly. Before the person
    first moves, the eye is behind the first of the (T, 2) horizontal ``facing``
    directions (default +Y)."""
    from scipy.ndimage import gaussian_filter1d  # Blender's side imports this module: numpy only  # noqa: PLC0415

    trans = np.asarray(trans, np.float64)
    sigma = max(1.0, smooth_s * fps / 2.0)
    target = gaussian_filter1d(trans, sigma, axis=0, mode="nearest")
    heading = np.gradient(target[:, :2], axis=0) * fps
    # A still or slow person: keep the last direction of travel (and +Y before any).
    speed = np.linalg.norm(heading, axis=1)
    last_moving = np.maximum.accumulate(np.where(speed > 0.15, np.arange(len(speed)), -1))
    start = np.array([0.0, 1.0])
    if facing is not None and np.linalg.norm(facing[0]) > 1e-6:
        start = np.asarray(facing[0], np.float64) / np.linalg.norm(facing[0])
    direction = np.where(
        (last_moving >= 0)[:, None], heading[last_moving] / np.maximum(speed[last_moving], 1e-9)[:, None], start
    )
    direction = gaussian_filter1d(direction, 4 * sigma, axis=0, mode="nearest")
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
    eye = target.copy()
    eye[:, :2] -= distance * direction
    eye[:, 2] += height
    target = target + np.array([0.0, 0.0, look_height])
    return eye, target
