"""Readers of the files that stages leave in a capture's ``work/`` and ``gt/`` folders, for
the stages that read them and for Blender's side (numpy only: no torch, OpenCV or scipy here).
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hps_core.body.skeleton import NUM_JOINTS, VERTEX_SET_NAMES
from hps_core.errors import InputError, read_json
from hps_core.geometry.rotations import matrix_to_wxyz, wxyz_to_matrix

# One output file per stage, all under work/.
STAGE_OUTPUTS: dict[str, str] = {
    "calibrate": "camera.json",
    "map": "database.h5",
    "localize": "localization.json",
    "sync": "sync.json",
    "imu": "imu.npz",
    "filter": "filter.npz",
    "init": "init.npz",
    "fit": "result.npz",
}

FOOT_SETS = VERTEX_SET_NAMES[:4]

# method -> (file under work/, pose key, trans key)
METHODS: dict[str, tuple[str, str, str]] = {
    "imu_only": ("init.npz", "imu_only_pose", "imu_only_trans"),
    "camera_only": ("init.npz", "pose", "trans"),
    "hps_main": ("fit/main/result.npz", "pose", "trans"),
    "hps_modified": ("fit/modified/result.npz", "pose", "trans"),
}


def read_localization(path: Path, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3, 3) rotations and (F, 3) positions (NaN where null) of a localization.json."""

    data = read_json(path, "localization")
    if not isinstance(data, dict):
        raise InputError(path, "expected {frame: pose or null}")
    rot = np.tile(np.eye(3), (n_frames, 1, 1))
    pos = np.full((n_frames, 3), np.nan)
    for key, pose in data.items():
        try:
            frame = int(key)
        except ValueError:
            raise InputError(path, f"frame key {key!r} is not an integer") from None
        if pose is None or not 0 <= frame < n_frames:
            continue
        try:
            m = pose_from_json(pose)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(path, f"frame {key}: not a pose ({exc})") from None
        if not np.all(np.isfinite(m)):
            raise InputError(path, f"frame {key}: the pose is not finite")
        rot[frame], pos[frame] = m[:3, :3], m[:3, 3]
    if not np.isfinite(pos[:, 0]).any():
        raise InputError(path, "no frame is localized: the fit needs the head camera in the scene")
    return rot, pos


@dataclass
class GroundTruth:
    pose: np.ndarray  # (F, 24, 3)
    trans: np.ndarray  # (F, 3)
    contacts: np.ndarray  # (F, 4) bool, the foot sets
    fps: float
    times: np.ndarray  # (F,) seconds
    body_model: str
    cam_poses: np.ndarray  # (F, 4, 4) camera-to-world


@dataclass
class MethodMotion:
    path: Path
    pose: np.ndarray  # (F, 24, 3)
    trans: np.ndarray  # (F, 3)
    offset_rotation: np.ndarray  # (3, 3) R_off: head joint <- camera
    offset_translation: np.ndarray  # (3,) p_off, in the head joint's frame
    first: int = 0  # the ground-truth frame of row 0 (a fit covers only what the suit recorded)


def load_npz(path: Path, keys: tuple[str, ...], optional: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """The named arrays of ``path`` (and those of ``optional`` it has); an input error
    naming the file when it is unreadable or lacks one of ``keys``."""
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in keys if k not in z.files]
            if missing:
                raise InputError(path, f"missing array(s) {', '.join(missing)}")
            return {k: z[k] for k in (*keys, *optional) if k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a readable .npz file: {exc}") from None


def check_shape(path: Path, name: str, array: np.ndarray, shape: tuple) -> np.ndarray:
    if array.shape != shape:
        raise InputError(path, f"{name} has shape {array.shape}, expected {shape}")
    if array.dtype.kind in "fc" and not np.isfinite(array).all():
        raise InputError(path, f"{name} has non-finite values")
    return array


def load_ground_truth(gt_dir: Path) -> GroundTruth:
    motion_path, cams_path = gt_dir / "motion.npz", gt_dir / "headcam_poses.json"
    if not motion_path.exists():
        raise InputError(
            motion_path,
            "no ground truth: hps evaluate needs gt/motion.npz and gt/headcam_poses.json "
            "(synthetic captures have them)",
        )
    z = load_npz(motion_path, ("pose", "trans", "contacts", "fps", "body_model"), optional=("frame_times",))
    frames = len(z["trans"])
    pose = check_shape(motion_path, "pose", z["pose"], (frames, NUM_JOINTS, 3))
    trans = check_shape(motion_path, "trans", z["trans"], (frames, 3))
    contacts = z["contacts"]
    if contacts.ndim != 2 or contacts.shape[0] != frames or contacts.shape[1] < len(FOOT_SETS):
        raise InputError(motion_path, f"contacts has shape {contacts.shape}, expected ({frames}, 5)")
    fps = float(z["fps"])
    if not fps > 0:
        raise InputError(motion_path, f"fps must be positive, got {fps}")
    times = z.get("frame_times")
    if times is None or times.shape != (frames,):
        times = np.arange(frames) / fps

    data = read_json(cams_path, "ground-truth head-camera poses")
    if not isinstance(data, dict):
        raise InputError(cams_path, 'expected {"<frame>": pose}')
    absent = [k for k in range(frames) if not isinstance(data.get(str(k)), dict)]
    if absent:
        raise InputError(cams_path, f"no pose for {len(absent)} of the {frames} frames (first: {absent[0]})")
    try:
        positions = np.array([data[str(k)]["position"] for k in range(frames)], dtype=np.float64)
        quats = np.array([data[str(k)]["quaternion"] for k in range(frames)], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(cams_path, f"not an HPS pose file (position, quaternion per frame): {exc}") from None
    if positions.shape != (frames, 3) or quats.shape != (frames, 4):
        raise InputError(cams_path, "every pose needs a 3-vector position and a w, x, y, z quaternion")
    cam_poses = np.tile(np.eye(4), (frames, 1, 1))
    cam_poses[:, :3, :3] = wxyz_to_matrix(quats)
    cam_poses[:, :3, 3] = positions
    return GroundTruth(
        pose=pose,
        trans=trans,
        contacts=contacts[:, : len(FOOT_SETS)].astype(bool),
        fps=fps,
        times=np.asarray(times, np.float64),
        body_model=str(z["body_model"]),
        cam_poses=cam_poses,
    )


def load_method(
    path: Path, pose_key: str, trans_key: str, gt_times: np.ndarray, fps: float, body_model: str
) -> MethodMotion:
    """One method's motion; an input error naming ``path`` unless it was made with
    ``body_model`` and has the ground truth's frames (F = len(gt_times)).

    A result may stop short of the ground truth when its ``frame_times`` are the ground
    truth's first ones (within 1% of a frame): the IMU recording of a capture without
    video ends a little before the ground truth's last frame, so ``hps imu`` makes fewer
    frames. It may also run past it when its first ``frame_times`` are the ground truth's
    (the suit of such a capture recorded on after it): it is cut to the ground truth's
    frames. And it may start later, at its ``first_frame`` (a fit covers only the frames
    the suit recorded), its ``frame_times`` then the ground truth's from there. Any other
    count is an error."""
    z = load_npz(
        path,
        (pose_key, trans_key, "body_model", "camera_offset_rotation", "camera_offset_translation"),
        optional=("frame_times", "first_frame"),
    )
    if str(z["body_model"]) != body_model:
        raise InputError(
            path,
            f"made with body model {str(z['body_model'])!r}, but this capture's is "
            f"{body_model!r} (capture.toml [body] model)",
        )
    first = int(z["first_frame"]) if "first_frame" in z else 0
    frames, total = len(z[trans_key]), len(gt_times)
    if not 0 <= first < total:
        raise InputError(path, f"first_frame {first} is outside the ground truth's {total} frames")
    if first or frames != total:
        times = z.get("frame_times")
        common = min(frames, total - first)
        prefix = (
            times is not None
            and common > 0
            and times.shape == (frames,)
            and np.allclose(times[:common], gt_times[first : first + common], rtol=0.0, atol=0.01 / fps)
        )
        if not prefix:
            why = "" if times is None else f" and its frame_times are not the ground truth's from frame {first}"
            raise InputError(path, f"{frames} frames, but the ground truth has {total}{why}")
    pose = check_shape(path, pose_key, z[pose_key], (frames, NUM_JOINTS, 3))
    trans = check_shape(path, trans_key, z[trans_key], (frames, 3))
    keep = min(frames, total - first)
    return MethodMotion(
        path=path,
        pose=pose[:keep],
        trans=trans[:keep],
        offset_rotation=check_shape(path, "camera_offset_rotation", z["camera_offset_rotation"], (3, 3)),
        offset_translation=check_shape(path, "camera_offset_translation", z["camera_offset_translation"], (3,)),
        first=first,
    )


def method_paths(work: Path) -> dict[str, Path]:
    return {name: Path(work) / rel for name, (rel, _, _) in METHODS.items()}


# ---------------------------------------------------------------- where things are
# Every path under a capture's work/ and gt/ that more than one module builds.
# (STAGE_OUTPUTS above names each stage's one output; Capture.output() is its API.)


def work_file(capture_dir: str | os.PathLike, name: str) -> Path:
    """``CAPTURE/work/<name>``."""
    return Path(capture_dir) / "work" / name


def log_file(capture_dir: str | os.PathLike, name: str) -> Path:
    """``CAPTURE/work/logs/<name>.log``: a stage's or a background job's log."""
    return Path(capture_dir) / "work" / "logs" / f"{name}.log"


def fit_result(capture_dir: str | os.PathLike, algorithm: str) -> Path:
    """``CAPTURE/work/fit/<algorithm>/result.npz``: one algorithm's fit (``hps fit --algorithm``)."""
    return Path(capture_dir) / "work" / "fit" / algorithm / "result.npz"


def render_output(capture_dir: str | os.PathLike, source: str) -> Path:
    """``CAPTURE/work/render_<source>.mp4``: the default result video of ``hps render``."""
    return work_file(capture_dir, f"render_{source}.mp4")


# source -> (file under the capture, pose key, trans key): the motions a capture can play back
SOURCE_FILES: dict[str, tuple[str, str, str]] = {
    "fit": ("work/result.npz", "pose", "trans"),
    "imu_only": ("work/init.npz", "imu_only_pose", "imu_only_trans"),
    "camera_only": ("work/init.npz", "pose", "trans"),
    "gt": ("gt/motion.npz", "pose", "trans"),
}

CAMERA_FILES = ("work/camera.json", "gt/camera.json")  # the calibrated head camera, else the ground truth's


def capture_camera(capture_dir: str | os.PathLike) -> tuple[dict | None, Path | None]:
    """The head camera's camera.json entry and its path: ``work/camera.json`` (from ``hps
    calibrate``), else ``gt/camera.json``; (None, None) when there is neither."""
    for rel in CAMERA_FILES:
        path = Path(capture_dir) / rel
        if path.exists():
            return read_json(path, "camera"), path
    return None, None


def check_mp4(out_mp4: str | os.PathLike) -> Path:
    """``out_mp4`` as a path, checked to name an .mp4 file."""
    out = Path(out_mp4).expanduser()
    if out.suffix.lower() != ".mp4":
        raise InputError(out, f"the output must be an .mp4 file, not {out.suffix or 'a name without a suffix'!r}")
    if out.is_dir():
        raise InputError(out, "the output is a folder, not an .mp4 file")
    return out


# ---------------------------------------------------------------- poses


def pose_to_json(cam_to_world: np.ndarray, digits: int | None = None) -> dict:
    """A (4, 4) camera-to-world pose as ``{"position": [x, y, z], "quaternion": [w, x, y, z]}``,
    the HPS pose format of localization.json and the pose files, numbers rounded to ``digits`` decimals when given."""

    values = {"position": cam_to_world[:3, 3], "quaternion": matrix_to_wxyz(cam_to_world[:3, :3])}
    return {k: [float(v) if digits is None else round(float(v), digits) for v in vec] for k, vec in values.items()}


def pose_from_json(pose: dict) -> np.ndarray:
    """The (4, 4) camera-to-world matrix of a :func:`pose_to_json` pose."""

    m = np.eye(4)
    m[:3, :3] = wxyz_to_matrix(np.asarray(pose["quaternion"], dtype=np.float64))
    m[:3, 3] = pose["position"]
    return m
