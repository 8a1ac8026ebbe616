"""A body-model motion as an Xsens MVN recording, with the errors a real suit makes.

The inverse of :mod:`hps_core.imu.retarget`. Given a motion sampled on the IMU's own
clock, it produces what MVN would export: world orientations and positions of
the 23 segments, their accelerations, foot contacts and the calibration frames,
in the suit's own world frame (Z up; the subject faces +X with its left towards
+Y at calibration, as MVN resets heading there).

Segment axes: each segment's frame is aligned with the world in the T-pose
calibration, so a segment's orientation is the world rotation of its bone since
the T-pose. The N-pose frame shows the arms hanging down.

Errors (:class:`ImuErrors`), all seeded:

- orientation noise: a small random rotation per sample and segment;
- heading drift: the whole recording turns slowly about the vertical, as a
  magnetometer-free suit's heading does (degrees per minute, a random sign);
- translation drift: a random walk, plus a scale error of a few percent of the
  distance walked (the step-length error of inertial dead reckoning);
- contact-flag errors: a fraction of the foot-contact flags flipped, in short runs;
- claps: at each clap time, a sharp opposite spike of both hands' accelerations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch  # the export poses in torch  # noqa: TID253
from scipy.spatial.transform import Rotation

from hps_core.body.model import BodyModel
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.tpose import limb_pose, tpose_directions, tpose_pose
from hps_core.geometry.rotations import matrix_to_wxyz
from hps_core.imu.retarget import XSENS_SEGMENTS, global_joint_rotations
from hps_core.io.mvnx import STANDARD_JOINTS, MvnxPose, MvnxRecording

SEGMENTS = (
    "Pelvis",
    "L5",
    "L3",
    "T12",
    "T8",
    "Neck",
    "Head",
    "RightShoulder",
    "RightUpperArm",
    "RightForeArm",
    "RightHand",
    "LeftShoulder",
    "LeftUpperArm",
    "LeftForeArm",
    "LeftHand",
    "RightUpperLeg",
    "RightLowerLeg",
    "RightFoot",
    "RightToe",
    "LeftUpperLeg",
    "LeftLowerLeg",
    "LeftFoot",
    "LeftToe",
)
SENSORS = (
    "Pelvis",
    "T8",
    "Head",
    "RightShoulder",
    "RightUpperArm",
    "RightForeArm",
    "RightHand",
    "LeftShoulder",
    "LeftUpperArm",
    "LeftForeArm",
    "LeftHand",
    "RightUpperLeg",
    "RightLowerLeg",
    "RightFoot",
    "LeftUpperLeg",
    "LeftLowerLeg",
    "LeftFoot",
)
# The joint whose world rotation a segment carries (L5 moves with the pelvis here).
SEGMENT_ROTATION_JOINT = {**{s: j for j, s in XSENS_SEGMENTS.items()}, "L5": "pelvis"}
# Xsens' world at calibration: the subject faces +X, left +Y. Product world -> suit world.
WORLD_TO_SUIT = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class ImuErrors:
    orientation_noise_deg: float = 0.5
    heading_drift_deg_per_min: float = 1.0
    translation_walk_m: float = 0.004  # random-walk step deviation per sqrt(second)
    scale_error: float = 0.03  # fraction of the horizontal distance travelled
    contact_flip_rate: float = 0.01  # fraction of flags flipped
    acceleration_noise: float = 0.2  # m/s^2

    @classmethod
    def none(cls) -> ImuErrors:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def segment_positions(joints: np.ndarray) -> np.ndarray:
    """(T, 23, 3) segment origins from (T, 24, 3) joint positions (L5 halfway up to spine1)."""
    out = np.empty(joints.shape[:-2] + (len(SEGMENTS), 3))
    for i, seg in enumerate(SEGMENTS):
        if seg == "L5":
            out[..., i, :] = 0.5 * (joints[..., J["pelvis"], :] + joints[..., J["spine1"], :])
        else:
            out[..., i, :] = joints[..., J[XSENS_SEGMENTS_INV[seg]], :]
    return out


XSENS_SEGMENTS_INV = {s: j for j, s in XSENS_SEGMENTS.items()}


def _joints(model: BodyModel, pose: np.ndarray, trans: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return model.forward(
            torch.as_tensor(pose, dtype=torch.float64), torch.as_tensor(trans, dtype=torch.float64)
        ).joints.numpy()


def _flip_runs(flags: np.ndarray, rate: float, rng: np.random.Generator, run: int = 3) -> np.ndarray:
    """Flip about ``rate`` of the flags, in runs of ``run`` samples."""
    out = flags.copy()
    if rate <= 0 or len(flags) == 0:
        return out
    n_runs = rng.binomial(out.size // run, rate)
    for _ in range(n_runs):
        t = rng.integers(0, max(1, len(out) - run))
        k = rng.integers(0, out.shape[1])
        out[t : t + run, k] = ~out[t : t + run, k]
    return out


def clap_spikes(times_s: np.ndarray, clap_times, rng: np.random.Generator) -> np.ndarray:
    """(T, 2, 3) hand accelerations of claps: the hands approach, then stop each other in
    20-40 ms at 30-80 m/s^2, in opposite directions."""
    acc = np.zeros((len(times_s), 2, 3))
    for tc in clap_times:
        d = np.array([0.3, 1.0, 0.1]) + rng.normal(0, 0.1, 3)
        d /= np.linalg.norm(d)
        amp, stop = rng.uniform(30, 80, 2), rng.uniform(0.02, 0.04)
        x = (times_s - tc) / stop + 0.5
        pulse = np.where((x > 0) & (x < 1), np.sin(np.pi * np.clip(x, 0, 1)), 0.0)
        xa = (times_s - (tc - 0.12)) / 0.2 + 0.5
        approach = 6 * np.where((xa > 0) & (xa < 1), np.sin(np.pi * np.clip(xa, 0, 1)), 0.0)
        acc[:, 0] += (amp[0] * pulse - approach)[:, None] * d
        acc[:, 1] += (-amp[1] * pulse + approach)[:, None] * d
    return acc


def export_xsens(
    model: BodyModel,
    pose: np.ndarray,
    trans: np.ndarray,
    rate: float,
    foot_contacts: np.ndarray | None = None,
    clap_times=(),
    errors: ImuErrors = ImuErrors(),
    seed: int = 0,
    suit_yaw_deg: float | None = None,
    suit_origin=None,
) -> MvnxRecording:
    """An MVNX recording (version 4, 23 segments) of a (T, 24, 3) ``pose`` and (T, 3)
    ``trans`` sampled at ``rate`` Hz on the suit's clock (sample k at k / rate seconds).

    foot_contacts: (T, 4) true flags (left heel, left toe, right heel, right toe).
    clap_times: suit-clock times of claps. The suit's world differs from the product's
    by a yaw (``suit_yaw_deg``, random by default) and an origin (``suit_origin``, the
    pelvis at the first sample by default, projected to the floor).
    """
    rng = np.random.default_rng(seed)
    n = len(pose)
    times = np.arange(n) / rate
    yaw = rng.uniform(-180, 180) if suit_yaw_deg is None else suit_yaw_deg
    # Product world -> suit world: an unknown heading and origin, gravity kept.
    to_suit = WORLD_TO_SUIT @ Rotation.from_euler("z", yaw, degrees=True).as_matrix()
    origin = np.array([trans[0, 0], trans[0, 1], 0.0]) if suit_origin is None else np.asarray(suit_origin, float)

    tpose = tpose_pose(model.rest_joints)
    g_t = global_joint_rotations(model, tpose[None])[0]
    glob = global_joint_rotations(model, pose)
    heading = Rotation.from_euler(
        "z", (np.sign(rng.uniform(-1, 1)) * errors.heading_drift_deg_per_min * times / 60.0)[:, None], degrees=True
    ).as_matrix()

    orientation = np.empty((n, len(SEGMENTS), 3, 3))
    for i, seg in enumerate(SEGMENTS):
        j = J[SEGMENT_ROTATION_JOINT[seg]]
        # The segment's world rotation since the T-pose, seen in the suit's world.
        orientation[:, i] = heading @ to_suit @ glob[:, j] @ g_t[j].T @ WORLD_TO_SUIT.T
    if errors.orientation_noise_deg > 0:
        noise = Rotation.from_rotvec(
            np.radians(errors.orientation_noise_deg) * rng.normal(size=(n * len(SEGMENTS), 3))
        ).as_matrix()
        orientation = orientation @ noise.reshape(orientation.shape)

    # Translation drift: a random walk plus a scale error along the path.
    drift = np.cumsum(rng.normal(0, errors.translation_walk_m / np.sqrt(rate), (n, 3)), axis=0)
    drift[:, 2] *= 0.2  # height is held by the floor constraint of inertial mocap
    horizontal = trans.copy()
    horizontal[:, 2] = trans[0, 2]
    drift += errors.scale_error * (horizontal - horizontal[0])
    joints = _joints(model, pose, trans + drift)
    positions = (heading @ to_suit @ (segment_positions(joints) - origin).transpose(0, 2, 1)).transpose(0, 2, 1)

    acceleration = np.gradient(np.gradient(positions, times, axis=0), times, axis=0)
    hands = [SEGMENTS.index("LeftHand"), SEGMENTS.index("RightHand")]
    acceleration[:, hands] += clap_spikes(times, clap_times, rng)
    acceleration += rng.normal(0, errors.acceleration_noise, acceleration.shape)

    channels = {
        "orientation": matrix_to_wxyz(orientation),
        "position": positions,
        "acceleration": acceleration,
    }
    if foot_contacts is not None:
        channels["footContacts"] = _flip_runs(np.asarray(foot_contacts, bool), errors.contact_flip_rate, rng)

    calibration = {}
    for kind, cal_pose in (("npose", _npose(model)), ("tpose", tpose)):
        g_c = global_joint_rotations(model, cal_pose[None])[0]
        cal_joints = _joints(model, cal_pose[None], np.array([[0.0, 0.0, 0.0]]))[0]
        lowest = _lowest_sole(model, cal_pose)
        cal_joints[:, 2] -= lowest  # standing on the suit's floor, z = 0
        cal_joints[:, :2] -= cal_joints[J["pelvis"], :2]
        rot = np.stack(
            [
                WORLD_TO_SUIT
                @ g_c[J[SEGMENT_ROTATION_JOINT[s]]]
                @ g_t[J[SEGMENT_ROTATION_JOINT[s]]].T
                @ WORLD_TO_SUIT.T
                for s in SEGMENTS
            ]
        )
        calibration[kind] = MvnxPose(kind, matrix_to_wxyz(rot), segment_positions(cal_joints) @ WORLD_TO_SUIT.T)

    tpose_pos = calibration["tpose"].position
    points = {seg: {} for seg in SEGMENTS}
    for joint, (parent, child) in STANDARD_JOINTS.items():
        if parent in points and child in points:
            offset = tpose_pos[SEGMENTS.index(child)] - tpose_pos[SEGMENTS.index(parent)]
            points[parent][joint] = np.round(offset, 6)
            points[child][joint] = np.zeros(3)
    return MvnxRecording(
        path=None,
        version="4",
        mvn_version="2022.2.0",
        configuration="FullBody",
        frame_rate=float(rate),
        segment_names=list(SEGMENTS),
        sensor_names=list(SENSORS),
        joint_names=list(STANDARD_JOINTS),
        points=points,
        calibration=calibration,
        time_ms=times * 1000.0,
        timecode=[""] * n,
        index=np.arange(n),
        channels={k: np.round(v, 6) if v.dtype != bool else v for k, v in channels.items()},
        comment="synthetic recording (hps synth)",
    )


def _npose(model: BodyModel) -> np.ndarray:
    """The N-pose: the T-pose with the arms hanging straight down."""
    directions = tpose_directions()
    for a, b in directions:
        if a.split("_", 1)[1] in ("shoulder", "elbow", "wrist"):
            directions[(a, b)] = np.array([0.0, 0.0, -1.0])
    return limb_pose(model.rest_joints, directions)


def _lowest_sole(model: BodyModel, pose: np.ndarray) -> float:
    ids = model.vertex_set_ids(("left_heel", "left_toe", "right_heel", "right_toe"))
    with torch.no_grad():
        v = model.forward(torch.as_tensor(pose[None]), torch.zeros(1, 3, dtype=torch.float64), ids).vertices
    return float(v[0, :, 2].min())
