"""One entry point for every IMU recording format: read it and retarget it onto a
body model, on the recording's own clock.

Formats, by file name:

- ``*.mvnx``: an Xsens MVN export (versions 3 and 4, full or upper body). The
  segments' world orientations are retargeted through the calibration frame
  (``tpose`` preferred, then ``npose``, ``tpose-isb``, ``identity``). Positions
  are metres, and the floor is z = 0 of the calibration frame. ``footContacts``,
  where exported, become the foot contact labels, and the hands' segment
  accelerations serve the clap sync.
- ``*.bvh``: any BVH with a CMU (cgspeed) or Xsens MVN joint naming, chosen by the
  joint names. The rest pose is the calibration pose; the units are scaled so the
  legs match the body model's, and the floor is where the feet are lowest.
- ``*_pose.txt`` (with ``*_trans.txt`` beside it): the HPS dataset's poses,
  already in SMPL semantics, one line per video frame; their rate is the
  capture's fps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hps_core.body.model import BodyModel
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.errors import InputError
from hps_core.geometry.rotations import wxyz_to_matrix
from hps_core.imu.retarget import BVH_JOINT_MAPS, XSENS_SEGMENTS, SourceMotion, retarget
from hps_core.io.bvh import read_bvh
from hps_core.io.hps_txt import read_hps_pose, read_hps_trans
from hps_core.io.mvnx import read_mvnx

CALIBRATION_PREFERENCE = ("tpose", "npose", "tpose-isb", "identity")


@dataclass
class ImuMotion:
    """A recording retargeted onto a body model, at its own sample times.

    times_s: (T,) seconds on the IMU clock. pose: (T, 24, 3). trans: (T, 3).
    foot_contacts: (T, 4) for left heel, left toe, right heel, right toe, or None.
    hand_acceleration: (T, 2, 3) left and right hand, m/s^2, or None when the format
    carries none (then the sync differentiates hand positions).
    """

    path: Path
    format: str
    times_s: np.ndarray
    pose: np.ndarray
    trans: np.ndarray
    foot_contacts: np.ndarray | None = None
    hand_acceleration: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    @property
    def rate(self) -> float:
        return float((len(self.times_s) - 1) / (self.times_s[-1] - self.times_s[0])) if len(self.times_s) > 1 else 0.0


MAX_BAD_FRAMES = 0.10  # above this fraction of motion frames with a bad orientation, the file is refused


def load_mvnx(path: Path, model: BodyModel) -> ImuMotion:
    """An MVNX export retargeted onto ``model``, robust to a real suit's stream defects.

    Sample times are ``index / frameRate`` when the indices strictly increase (the sample
    counter is exact: dropped samples stay gaps, jitter on ``time`` is ignored), else the
    ``time`` attribute, else the frames counted at the frame rate. Frames with a zero (or
    non-finite) orientation quaternion are dropped, so that resampling interpolates across
    them; ``meta["bad_orientation_frames"]`` counts them and ``meta["missing_samples"]`` the
    gaps in the counter. More than 10 % bad frames, or a bad calibration frame, is an error.
    """
    rec = read_mvnx(path, channels=("orientation", "position", "acceleration", "footContacts"))
    if rec.num_frames < 2:
        raise InputError(path, f"has {rec.num_frames} motion frames; at least 2 are needed")
    for needed in ("orientation", "position"):
        if needed not in rec.channels:
            raise InputError(path, f"has no <{needed}> data in its frames")
    kind = next((k for k in CALIBRATION_PREFERENCE if k in rec.calibration), None)
    if kind is None:
        raise InputError(
            path,
            "has no calibration frame (tpose, npose, tpose-isb or identity); "
            "re-export it from MVN with the calibration poses included",
        )
    cal = rec.calibration[kind]
    quats = rec.channels["orientation"]
    bad_cal = ~(np.linalg.norm(cal.orientation, axis=-1) >= 1e-6)  # zero or non-finite
    if bad_cal.any():
        s = int(np.flatnonzero(bad_cal)[0])
        raise InputError(
            path, f"zero orientation quaternion in {kind} calibration frame, segment {rec.segment_names[s]}"
        )
    bad = ~(np.einsum("tsk,tsk->ts", quats, quats) >= 1e-12)  # zero or non-finite, per frame and segment
    bad_frames = bad.any(axis=1)
    n_bad = int(bad_frames.sum())
    if n_bad > MAX_BAD_FRAMES * rec.num_frames or rec.num_frames - n_bad < 2:
        t, s = np.argwhere(bad)[0]
        raise InputError(
            path,
            f"{n_bad} of {rec.num_frames} motion frames ({100.0 * n_bad / rec.num_frames:.1f} %) have a zero "
            f"orientation quaternion (the first: frame index {rec.index[t]}, segment {rec.segment_names[s]}); "
            f"at most {100 * MAX_BAD_FRAMES:.0f} % can be bridged",
        )
    good = ~bad_frames if n_bad else slice(None)
    calib_rotations = wxyz_to_matrix(cal.orientation)
    names = list(rec.segment_names)
    if "Pelvis" not in names:
        raise InputError(path, "has no Pelvis segment")
    source = SourceMotion(
        names=names,
        rotations=quats[good],
        root_positions=rec.channels["position"][good, names.index("Pelvis")],
        calib_rotations=calib_rotations,
        calib_positions=cal.position,
        up=np.array([0.0, 0.0, 1.0]),
        root="Pelvis",
        units_to_m=1.0,
        floor="calibration",
    )
    try:
        out = retarget(source, XSENS_SEGMENTS, model)
    except ValueError as exc:
        raise InputError(path, str(exc)) from None
    hands = None
    if "acceleration" in rec.channels and {"LeftHand", "RightHand"} <= set(names):
        acc = rec.channels["acceleration"][good][:, [names.index("LeftHand"), names.index("RightHand")]]
        hands = acc @ out.axes.T
    contacts = rec.channels.get("footContacts")
    steps = np.diff(rec.index)
    if np.all(steps > 0):
        # The sample counter is exact; 'time' may jitter, or be rounded to whole milliseconds.
        times = rec.index / rec.frame_rate
        missing = int((steps - 1).sum())
    else:
        times = rec.time_ms / 1000.0
        if np.any(np.diff(times) <= 0):
            times = (rec.index - rec.index[0]) / rec.frame_rate
            if np.any(np.diff(times) <= 0):
                times = np.arange(rec.num_frames) / rec.frame_rate
        missing = 0
    return ImuMotion(
        path=Path(path),
        format="mvnx",
        times_s=times[good],
        pose=out.pose,
        trans=out.trans,
        foot_contacts=None if contacts is None else contacts[good].astype(bool),
        hand_acceleration=hands,
        meta={
            "calibration": kind,
            "configuration": rec.configuration,
            "version": rec.version,
            "frame_rate": rec.frame_rate,
            "joint_sources": out.joint_sources,
            "bad_orientation_frames": n_bad,
            "missing_samples": missing,
        },
    )


def bvh_joint_map(names: list[str], path: Path, skeleton: str = "auto") -> dict[str, str]:
    if skeleton != "auto":
        if skeleton not in BVH_JOINT_MAPS:
            raise InputError(
                f"imu.bvh_skeleton = {skeleton!r}", f"unknown skeleton (known: auto, {', '.join(BVH_JOINT_MAPS)})"
            )
        return BVH_JOINT_MAPS[skeleton]
    scores = {k: sum(v in names for v in m.values()) for k, m in BVH_JOINT_MAPS.items()}
    best = max(scores, key=scores.get)
    needed = {BVH_JOINT_MAPS[best][j] for j in ("pelvis", "left_hip", "right_hip", "left_knee", "right_knee")}
    if not needed <= set(names):
        raise InputError(
            path,
            "joint names match neither the CMU nor the Xsens BVH skeleton "
            f"(need e.g. {', '.join(sorted(BVH_JOINT_MAPS['cmu'].values())[:6])}...)",
        )
    return BVH_JOINT_MAPS[best]


def bvh_source(path: Path, skeleton: str = "auto"):
    """The BVH at ``path`` as a retargeting source: (:class:`SourceMotion`, the joint map
    chosen by the joint names, the :class:`hps_core.io.bvh.BvhMotion`). The rest pose is
    the calibration pose; the units are scaled to the body model's legs, and the floor is
    where the feet are lowest."""

    motion = read_bvh(path)
    if motion.num_frames < 2:
        raise InputError(path, f"has {motion.num_frames} frames; at least 2 are needed")
    joint_map = bvh_joint_map(motion.joint_names, Path(path), skeleton)
    rot, pos = motion.global_transforms()
    rest = motion.rest_positions()
    root = motion.joint_names.index(joint_map["pelvis"])
    head = motion.joint_names.index(joint_map["head"]) if joint_map["head"] in motion.joint_names else None
    up = np.zeros(3)
    if head is not None:
        axis = int(np.argmax(np.abs(rest[head] - rest[root])))
        up[axis] = np.sign((rest[head] - rest[root])[axis])
    else:
        up[1] = 1.0  # BVH's usual Y up
    source = SourceMotion(
        names=list(motion.joint_names),
        rotations=rot,
        root_positions=pos[:, root],
        calib_rotations=np.tile(np.eye(3), (len(motion.joint_names), 1, 1)),
        calib_positions=rest,
        up=up,
        root=joint_map["pelvis"],
        units_to_m=None,
        floor="motion",
    )
    return source, joint_map, motion


def load_bvh(path: Path, model: BodyModel, skeleton: str = "auto") -> ImuMotion:
    source, joint_map, motion = bvh_source(path, skeleton)
    try:
        out = retarget(source, joint_map, model)
    except ValueError as exc:
        raise InputError(path, str(exc)) from None
    times = np.arange(motion.num_frames) * motion.frame_time
    return ImuMotion(
        path=Path(path),
        format="bvh",
        times_s=times,
        pose=out.pose,
        trans=out.trans,
        meta={"frame_rate": motion.frame_rate, "scale_m_per_unit": out.scale, "joint_sources": out.joint_sources},
    )


def load_hps_txt(pose_path: Path, fps: float) -> ImuMotion:

    pose_path = Path(pose_path)
    trans_path = pose_path.with_name(pose_path.name[: -len("_pose.txt")] + "_trans.txt")
    if not trans_path.exists():
        raise InputError(trans_path, f"missing: {pose_path.name} needs its translations beside it")
    pose = read_hps_pose(pose_path)
    trans = read_hps_trans(trans_path)
    if len(pose) != len(trans):
        raise InputError(trans_path, f"has {len(trans)} frames but {pose_path.name} has {len(pose)}")
    if len(pose) < 2:
        raise InputError(pose_path, "at least 2 frames are needed")
    return ImuMotion(
        path=pose_path,
        format="hps_txt",
        times_s=np.arange(len(pose)) / fps,
        pose=pose,
        trans=trans,
        meta={"frame_rate": fps},
    )


def load_imu(path: Path, model: BodyModel, fps: float = 30.0, bvh_skeleton: str = "auto") -> ImuMotion:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "IMU recording does not exist")
    name = path.name.lower()
    if name.endswith(".mvnx"):
        return load_mvnx(path, model)
    if name.endswith(".bvh"):
        return load_bvh(path, model, bvh_skeleton)
    if name.endswith("_pose.txt"):
        return load_hps_txt(path, fps)
    raise InputError(path, "unknown IMU format (expected .mvnx, .bvh or *_pose.txt)")


def hand_positions(model: BodyModel, motion: ImuMotion) -> np.ndarray:
    """(T, 2, 3) world positions of the left and right hand joints."""
    import torch  # torch: heavy, only where the fit optimizes  # noqa: PLC0415

    with torch.no_grad():
        out = model.forward(
            torch.as_tensor(motion.pose, dtype=torch.float32), torch.as_tensor(motion.trans, dtype=torch.float32)
        )
    return out.joints[:, [J["left_hand"], J["right_hand"]]].numpy().astype(np.float64)


def hand_accelerations(model: BodyModel, motion: ImuMotion) -> np.ndarray:
    """(T, 2, 3) hand accelerations: the recording's own, else the second difference
    of the hand joints' positions."""
    if motion.hand_acceleration is not None:
        return motion.hand_acceleration
    pos = hand_positions(model, motion)
    t = motion.times_s
    return np.gradient(np.gradient(pos, t, axis=0), t, axis=0)
