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
  displacement from the start (the step-length error of inertial dead reckoning);
- contact-flag errors: a fraction of the foot-contact flags flipped, in short runs;
- claps: at each clap time, a sharp opposite spike of both hands' accelerations.

Errors a real suit adds over minutes, all off in ``ImuErrors()`` (which therefore exports
exactly what it always has); :meth:`ImuErrors.hard` draws them at Xsens magnitudes. They take
their random numbers from a second generator, ``default_rng([seed, 1])``:

- magnetic disturbances: near steel the field the suit measures turns, and the fusion's
  heading follows it. Each disturbance pulls the whole body's heading off by a step of
  ``magnetic_step_deg`` within about a second (time constant 0.3 s) and then, as the
  magnetometers agree with the gyros again, settles back exponentially: down to 5 % of
  the step after ``magnetic_settle_s``. The body turns about its pelvis; the pelvis path is
  left to the translation-drift terms, which carry the suit's whole translation budget
  (1-5 % of the distance walked);
- height drift: the whole recording rises or sinks steadily (metres per minute);
- soft-tissue wobble: the sensors on the arms and legs ride on soft tissue, which rings at
  6-12 Hz (damped, quality factor 3) when the segment accelerates, e.g. at heel strikes:
  a small rotation of each limb segment about a fixed axis, its size following the
  segment's acceleration, ``wobble_deg`` at the strongest excitations;
- stream defects: dropped samples in bursts (whole frames missing: ``index`` has gaps and
  ``time`` jumps), jitter on the ``time`` attribute (ms; the sample counter stays exact),
  and now and then a segment's orientation written as the zero quaternion;
- path drift: dead reckoning's error that grows with the distance walked, whichever way
  (each step adds ``path_drift`` of its length along a slowly turning direction; its own
  generator, ``default_rng([seed, 4])``). A scale error alone stays within a few percent
  of the room's size however far the subject walks; real suits drift on.

Every channel a full MVN export carries is written, derived from the same motion:
``velocity`` and ``acceleration`` (first and second differences of ``position``),
``angularVelocity`` and ``angularAcceleration`` (global frame, rad/s and rad/s^2, from the
orientation track before its white noise), ``sensorOrientation`` (the segment's orientation
times a fixed mounting rotation per sensor), ``sensorFreeAcceleration`` (global frame,
gravity removed, the sensor taken at its segment's origin), ``sensorAcceleration`` (the
specific force in the sensor's frame: at rest +9.81 m/s^2 upwards), ``sensorAngularVelocity``
(the gyro, sensor frame: the body's rotation without the fusion's heading errors),
``sensorMagneticField`` (sensor frame, a.u., the Earth's field at 60 degrees inclination,
turned by the disturbances), ``jointAngle`` and ``jointAngleXZY`` (degrees, child relative to
parent, Euler ZXY and XZY about the ISB axes: X forward, Y up, Z right, written x y z) and
``centerOfMass`` (segment mass fractions after de Leva 1996).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import scipy.signal
import torch  # the export poses in torch  # noqa: TID253
from scipy.spatial.transform import Rotation

from hps_core.body.model import BodyModel
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.tpose import limb_pose, tpose_directions, tpose_pose
from hps_core.geometry.rotations import matrix_to_wxyz
from hps_core.imu.retarget import XSENS_SEGMENTS, global_joint_rotations
from hps_core.io.mvnx import STANDARD_JOINTS, MvnxPose, MvnxRecording
from hps_core.synth.runs import true_runs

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
    scale_error: float = 0.03  # fraction of the horizontal displacement from the start
    contact_flip_rate: float = 0.01  # fraction of flags flipped
    acceleration_noise: float = 0.2  # m/s^2
    # What a real suit adds over minutes; all off by default (see the module docstring).
    magnetic_disturbances_per_min: float = 0.0  # at least one when > 0
    magnetic_step_deg: tuple[float, float] = (5.0, 20.0)  # each step's size is drawn in this range
    magnetic_settle_s: tuple[float, float] = (10.0, 30.0)  # and its settling time in this one
    height_drift_m_per_min: float = 0.0  # a random sign
    wobble_deg: float = 0.0  # soft-tissue wobble of the limbs at the strongest excitation
    dropout_rate: float = 0.0  # fraction of samples missing from the file
    dropout_burst_max: int = 10  # bursts of 1..this many samples
    time_jitter_ms: float = 0.0  # standard deviation of the 'time' attribute's error
    zero_quaternion_rate: float = 0.0  # fraction of frames with one zero orientation quaternion
    path_drift: float = 0.0  # fraction of each metre walked, along a slowly turning direction

    @classmethod
    def none(cls) -> ImuErrors:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    @classmethod
    def hard(cls, rng: np.random.Generator) -> ImuErrors:
        """A suit at real Xsens magnitudes, each drawn from ``rng``: heading drift 0.2-1 deg/min,
        magnetic disturbances of 5-20 deg settling in 10-30 s, translation drift 1-5 % of the
        distance walked (a path drift of 1-4 % plus the random walk and the heading's share),
        height drift 0.05-0.2 m/min,
        wobble 1-3 deg, 0.2-1 % of the samples dropped in bursts, 1 ms time jitter and the
        odd zero quaternion."""
        return cls(
            orientation_noise_deg=0.5,
            heading_drift_deg_per_min=float(rng.uniform(0.2, 1.0)),
            translation_walk_m=0.004,
            scale_error=0.0,
            path_drift=float(rng.uniform(0.01, 0.04)),
            contact_flip_rate=0.01,
            acceleration_noise=0.2,
            magnetic_disturbances_per_min=float(rng.uniform(0.2, 0.5)),
            height_drift_m_per_min=float(rng.uniform(0.05, 0.2)),
            wobble_deg=float(rng.uniform(1.0, 3.0)),
            dropout_rate=float(rng.uniform(0.002, 0.01)),
            dropout_burst_max=10,
            time_jitter_ms=float(rng.uniform(0.8, 1.2)),
            zero_quaternion_rate=float(rng.uniform(0.0005, 0.002)),
        )


GRAVITY = 9.81  # m/s^2, MVN's
# Segment mass fractions (de Leva 1996, male), split over MVN's 23 segments; they sum to 1.
MASS_FRACTIONS = {
    "Pelvis": 0.1117,
    "L5": 0.0544,
    "L3": 0.0544,
    "T12": 0.0545,
    "T8": 0.1496,
    "Neck": 0.0194,
    "Head": 0.0500,
    **{f"{side}Shoulder": 0.005 for side in ("Right", "Left")},
    **{f"{side}UpperArm": 0.0271 for side in ("Right", "Left")},
    **{f"{side}ForeArm": 0.0162 for side in ("Right", "Left")},
    **{f"{side}Hand": 0.0061 for side in ("Right", "Left")},
    **{f"{side}UpperLeg": 0.1416 for side in ("Right", "Left")},
    **{f"{side}LowerLeg": 0.0433 for side in ("Right", "Left")},
    **{f"{side}Foot": 0.0120 for side in ("Right", "Left")},
    **{f"{side}Toe": 0.0017 for side in ("Right", "Left")},
}
# Where a segment's centre of mass lies: (the segment towards which it lies, the fraction of the way).
MASS_CENTRES = {
    "L5": ("L3", 0.5),
    "L3": ("T12", 0.5),
    "T12": ("T8", 0.5),
    "T8": ("Neck", 0.5),
    "Neck": ("Head", 0.5),
    **{
        f"{side}{seg}": (f"{side}{child}", frac)
        for side in ("Right", "Left")
        for seg, child, frac in (
            ("Shoulder", "UpperArm", 0.5),
            ("UpperArm", "ForeArm", 0.43),
            ("ForeArm", "Hand", 0.43),
            ("UpperLeg", "LowerLeg", 0.43),
            ("LowerLeg", "Foot", 0.43),
            ("Foot", "Toe", 0.5),
        )
    },
}
WOBBLE_SEGMENTS = ("RightUpperArm", "RightForeArm", "LeftUpperArm", "LeftForeArm") + (
    "RightUpperLeg",
    "RightLowerLeg",
    "LeftUpperLeg",
    "LeftLowerLeg",
)
# MVN segment axes (X forward, Y left, Z up) -> ISB joint axes (X forward, Y up, Z right): columns.
_ISB = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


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
    report: dict | None = None,
) -> MvnxRecording:
    """An MVNX recording (version 4, 23 segments) of a (T, 24, 3) ``pose`` and (T, 3)
    ``trans`` sampled at ``rate`` Hz on the suit's clock (sample k at k / rate seconds).

    foot_contacts: (T, 4) true flags (left heel, left toe, right heel, right toe).
    clap_times: suit-clock times of claps. The suit's world differs from the product's
    by a yaw (``suit_yaw_deg``, random by default) and an origin (``suit_origin``, the
    pelvis at the first sample by default, projected to the floor).
    report: when given, filled with what was made, measured against the truth where it can
    be (plain JSON types; see :func:`_measure`).
    """
    rng = np.random.default_rng(seed)
    extra = np.random.default_rng([seed, 1])  # every newer error draws here: the old draws stay
    n = len(pose)
    times = np.arange(n) / rate
    yaw = rng.uniform(-180, 180) if suit_yaw_deg is None else suit_yaw_deg
    # Product world -> suit world: an unknown heading and origin, gravity kept.
    to_suit = WORLD_TO_SUIT @ Rotation.from_euler("z", yaw, degrees=True).as_matrix()
    origin = np.array([trans[0, 0], trans[0, 1], 0.0]) if suit_origin is None else np.asarray(suit_origin, float)

    tpose = tpose_pose(model.rest_joints)
    g_t = global_joint_rotations(model, tpose[None])[0]
    glob = global_joint_rotations(model, pose)
    drift_deg = np.sign(rng.uniform(-1, 1)) * errors.heading_drift_deg_per_min * times / 60.0
    heading = Rotation.from_euler("z", drift_deg[:, None], degrees=True).as_matrix()

    orientation = np.empty((n, len(SEGMENTS), 3, 3))
    true_orientation = np.empty_like(orientation)  # without the heading errors, for the sensors
    for i, seg in enumerate(SEGMENTS):
        j = J[SEGMENT_ROTATION_JOINT[seg]]
        # The segment's world rotation since the T-pose, seen in the suit's world.
        orientation[:, i] = heading @ to_suit @ glob[:, j] @ g_t[j].T @ WORLD_TO_SUIT.T
        true_orientation[:, i] = to_suit @ glob[:, j] @ g_t[j].T @ WORLD_TO_SUIT.T
    noise = None
    if errors.orientation_noise_deg > 0:
        noise = Rotation.from_rotvec(
            np.radians(errors.orientation_noise_deg) * rng.normal(size=(n * len(SEGMENTS), 3))
        ).as_matrix()

    # Translation drift: a random walk plus a scale error along the path.
    drift = np.cumsum(rng.normal(0, errors.translation_walk_m / np.sqrt(rate), (n, 3)), axis=0)
    drift[:, 2] *= 0.2  # height is held by the floor constraint of inertial mocap
    horizontal = trans.copy()
    horizontal[:, 2] = trans[0, 2]
    drift += errors.scale_error * (horizontal - horizontal[0])
    # Its own generator: [seed, 2] and [seed, 3] are the sensors' mounting and the magnetic north.
    drift[:, :2] += _path_drift(horizontal[:, :2], rate, errors.path_drift, np.random.default_rng([seed, 4]))
    joints = _joints(model, pose, trans + drift)
    positions = (heading @ to_suit @ (segment_positions(joints) - origin).transpose(0, 2, 1)).transpose(0, 2, 1)

    # Magnetic disturbances turn the body about its pelvis; the height drifts.
    disturbances, magnetic_deg = _magnetic_disturbances(times, errors, extra)
    height = np.zeros(n)
    if errors.height_drift_m_per_min > 0:
        height = np.sign(extra.uniform(-1, 1)) * errors.height_drift_m_per_min * times / 60.0
        positions[..., 2] += height[:, None]
    if disturbances:
        turn = Rotation.from_euler("z", magnetic_deg[:, None], degrees=True).as_matrix()
        orientation = turn[:, None] @ orientation
        pelvis = positions[:, :1]
        positions = pelvis + np.einsum("tij,tsj->tsi", turn, positions - pelvis)

    acceleration = np.gradient(np.gradient(positions, times, axis=0), times, axis=0)
    hands = [SEGMENTS.index("LeftHand"), SEGMENTS.index("RightHand")]
    acceleration[:, hands] += clap_spikes(times, clap_times, rng)
    free_acceleration = acceleration.copy()  # what the body does, before the sensors' noise
    acceleration += rng.normal(0, errors.acceleration_noise, acceleration.shape)

    # Soft tissue rings on the limbs, excited by their accelerations.
    wobble = _wobble(free_acceleration, rate, errors.wobble_deg, extra)
    if wobble is not None:
        for k, seg in enumerate(WOBBLE_SEGMENTS):
            i = SEGMENTS.index(seg)
            orientation[:, i] = orientation[:, i] @ wobble[1][:, k]
            true_orientation[:, i] = true_orientation[:, i] @ wobble[1][:, k]
    smooth = orientation  # the fusion's track before its white noise: the derived channels' source
    if noise is not None:
        orientation = orientation @ noise.reshape(orientation.shape)

    channels = {
        "orientation": matrix_to_wxyz(orientation),
        "position": positions,
        "acceleration": acceleration,
    }
    if foot_contacts is not None:
        channels["footContacts"] = _flip_runs(np.asarray(foot_contacts, bool), errors.contact_flip_rate, rng)
    heading_rad = np.radians(drift_deg + magnetic_deg)
    channels.update(
        _derived_channels(
            times, smooth, orientation, positions, free_acceleration, heading_rad, drift_deg, errors, seed, extra
        )
    )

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
    channels = {k: np.round(v, 6) if v.dtype != bool else v for k, v in channels.items()}

    # Stream defects: jitter on 'time', dropped bursts, the odd zero quaternion.
    time_ms = times * 1000.0
    if errors.time_jitter_ms > 0:
        limit = 0.45 * 1000.0 / rate  # 'time' keeps its order
        jitter = np.clip(extra.normal(0, errors.time_jitter_ms, n), -limit, limit)
        time_ms = np.round(time_ms + jitter, 3)
    keep = _dropped_bursts(n, errors, extra)
    zeros = _zero_quaternions(keep, errors, extra)
    for t, i in zeros:
        channels["orientation"][t, i] = 0.0
    index = np.arange(n)
    if not keep.all():
        channels = {k: v[keep] for k, v in channels.items()}
        time_ms, index = time_ms[keep], index[keep]

    if report is not None:
        true_pelvis = to_suit @ (joints[:, J["pelvis"]] - drift - origin).T
        report.update(
            _measure(
                times=times,
                rate=rate,
                seed=seed,
                errors=errors,
                exported=orientation[:, 0],
                true_pelvis_rotation=true_orientation[:, 0],
                pelvis=positions[:, 0],
                true_pelvis=true_pelvis.T,
                disturbances=disturbances,
                magnetic_deg=magnetic_deg,
                wobble=None if wobble is None else wobble[0],
                keep=keep,
                zeros=zeros,
                time_ms=time_ms,
                index=index,
            )
        )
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
        time_ms=time_ms,
        timecode=[""] * len(index),
        index=index,
        channels=channels,
        comment="synthetic recording (hps synth)",
    )


def _log_rotations(m: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors of (..., 3, 3) rotations (angles below pi), in a few numpy passes."""
    v = 0.5 * np.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1)
    sin = np.linalg.norm(v, axis=-1)
    cos = 0.5 * (m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2] - 1.0)
    angle = np.arctan2(sin, cos)
    scale = np.where(sin > 1e-12, angle / np.maximum(sin, 1e-300), 1.0)
    return v * scale[..., None]


def angular_velocity(times: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """(T, ..., 3) global-frame angular velocities (rad/s) of a (T, ..., 3, 3) rotation track:
    central differences inside, one-sided at the ends (as ``numpy.gradient``)."""
    if len(times) < 2:
        return np.zeros(rotations.shape[:-1])
    out = np.empty(rotations.shape[:-1])
    step = np.swapaxes(rotations[:-1], -1, -2)
    delta = _log_rotations(rotations[1:] @ step)  # (T-1, ..., 3): R[k+1] R[k]^T
    dt = np.diff(times).reshape((-1,) + (1,) * (rotations.ndim - 2))
    out[0] = delta[0] / dt[0]
    out[-1] = delta[-1] / dt[-1]
    if len(times) > 2:
        wide = _log_rotations(rotations[2:] @ step[:-1])
        out[1:-1] = wide / (dt[1:] + dt[:-1])
    return out


def joint_angles(orientation: np.ndarray, sequence: str = "ZXY") -> np.ndarray:
    """(T, 22, 3) MVN joint angles in degrees, written x y z, of (T, 23, 3, 3) segment
    orientations: the child's rotation relative to its parent about the ISB axes, as Euler
    angles of ``sequence`` (intrinsic)."""
    pairs = [(SEGMENTS.index(p), SEGMENTS.index(c)) for p, c in STANDARD_JOINTS.values()]
    parent = orientation[:, [p for p, _ in pairs]]
    child = orientation[:, [c for _, c in pairs]]
    relative = _ISB.T @ np.swapaxes(parent, -1, -2) @ child @ _ISB
    euler = Rotation.from_matrix(relative.reshape(-1, 3, 3)).as_euler(sequence, degrees=True)
    return euler[:, [sequence.index(a) for a in "XYZ"]].reshape(relative.shape[:-1])


def center_of_mass(positions: np.ndarray) -> np.ndarray:
    """(T, 3) body centre of mass of (T, 23, 3) segment origins (:data:`MASS_FRACTIONS`)."""
    com = np.zeros(positions.shape[:1] + (3,))
    for i, seg in enumerate(SEGMENTS):
        centre = positions[:, i]
        if seg in MASS_CENTRES:
            towards, frac = MASS_CENTRES[seg]
            centre = centre + frac * (positions[:, SEGMENTS.index(towards)] - centre)
        com += MASS_FRACTIONS[seg] * centre
    return com


def sensor_mounting(seed: int) -> np.ndarray:
    """(17, 3, 3) the fixed rotation of each sensor on its segment (sensor frame -> segment frame)."""
    return Rotation.random(len(SENSORS), random_state=np.random.default_rng([seed, 2])).as_matrix()


def magnetic_field(times: np.ndarray, drift_deg: np.ndarray, seed: int) -> np.ndarray:
    """(T, 3) the Earth's field in the fusion's world (1 a.u., 60 degrees inclination, north at a
    fixed heading per seed), turned by the heading drift: the field the magnetometers would
    report with the fusion's orientation, apart from the disturbances' own turn."""
    north = np.random.default_rng([seed, 3]).uniform(-np.pi, np.pi)
    incl = np.radians(60.0)
    field = np.array([np.cos(incl) * np.cos(north), np.cos(incl) * np.sin(north), -np.sin(incl)])
    return Rotation.from_euler("z", drift_deg[:, None], degrees=True).apply(field) if len(times) else np.zeros((0, 3))


def _derived_channels(times, smooth, orientation, positions, free_acc, heading_rad, drift_deg, errors, seed, rng):
    """The channels MVN derives from the motion, from the smooth orientation track and the
    positions (see the module docstring); ``rng`` draws the sensors' noise."""
    n = len(times)
    sensors = [SEGMENTS.index(s) for s in SENSORS]
    velocity = np.gradient(positions, times, axis=0) if n > 1 else np.zeros_like(positions)
    omega = angular_velocity(times, smooth)
    alpha = np.gradient(omega, times, axis=0) if n > 1 else np.zeros_like(omega)
    mount = sensor_mounting(seed)
    sensor_rot = smooth[:, sensors] @ mount  # (T, 17, 3, 3) sensor -> world
    sensor_exported = orientation[:, sensors] @ mount
    to_sensor = np.swapaxes(sensor_rot, -1, -2)
    # The gyros see the body turn, not the fusion's heading errors.
    heading_rate = np.gradient(heading_rad, times) if n > 1 else np.zeros(n)
    body_omega = omega[:, sensors].copy()
    body_omega[..., 2] -= heading_rate[:, None]
    gyro = np.einsum("tsij,tsj->tsi", to_sensor, body_omega)
    free = free_acc[:, sensors]
    specific = free + np.array([0.0, 0.0, GRAVITY])
    accel = np.einsum("tsij,tsj->tsi", to_sensor, specific)
    mag = np.einsum("tsij,tj->tsi", to_sensor, magnetic_field(times, drift_deg, seed))
    if errors.acceleration_noise > 0:  # the sensors' own noise, only where the suit is noisy at all
        free = free + rng.normal(0, errors.acceleration_noise, free.shape)
        accel = accel + rng.normal(0, errors.acceleration_noise, accel.shape)
        gyro = gyro + rng.normal(0, 0.01, gyro.shape)
        mag = mag + rng.normal(0, 0.005, mag.shape)
    return {
        "velocity": velocity,
        "angularVelocity": omega,
        "angularAcceleration": alpha,
        "sensorFreeAcceleration": free,
        "sensorAcceleration": accel,
        "sensorAngularVelocity": gyro,
        "sensorMagneticField": mag,
        "sensorOrientation": matrix_to_wxyz(sensor_exported),
        "jointAngle": joint_angles(orientation, "ZXY"),
        "jointAngleXZY": joint_angles(orientation, "XZY"),
        "centerOfMass": center_of_mass(positions),
    }


def _magnetic_disturbances(times: np.ndarray, errors: ImuErrors, rng: np.random.Generator):
    """([(time s, size deg, settle s)], (T,) heading offset in degrees): each step rises with a
    0.3 s time constant and settles back to 5 % of itself after its settling time."""
    offset = np.zeros(len(times))
    if errors.magnetic_disturbances_per_min <= 0 or len(times) < 2:
        return [], offset
    duration = times[-1] - times[0]
    count = max(1, round(errors.magnetic_disturbances_per_min * duration / 60.0))
    steps = []
    for t0 in np.sort(rng.uniform(times[0] + 0.05 * duration, times[0] + 0.8 * duration, count)):
        size = float(rng.uniform(*errors.magnetic_step_deg) * rng.choice([-1.0, 1.0]))
        settle = float(rng.uniform(*errors.magnetic_settle_s))
        dt = np.maximum(times - t0, 0.0)
        offset += np.where(times >= t0, size * (1.0 - np.exp(-dt / 0.3)) * np.exp(-3.0 * dt / settle), 0.0)
        steps.append((float(t0), size, settle))
    return steps, offset


def _wobble(acceleration: np.ndarray, rate: float, amplitude_deg: float, rng: np.random.Generator):
    """None, or ((T, 8) wobble angle in degrees, (T, 8, 3, 3) rotations) of the limb segments:
    each rings at its own 6-12 Hz (a band-pass resonator, Q = 3) under the norm of its
    acceleration, about a fixed axis, scaled so the strongest excitations reach ``amplitude_deg``."""
    if amplitude_deg <= 0 or len(acceleration) < 4:
        return None
    idx = [SEGMENTS.index(s) for s in WOBBLE_SEGMENTS]
    drive = np.linalg.norm(acceleration[:, idx], axis=-1)  # (T, 8)
    freqs = rng.uniform(6.0, 12.0, len(idx))
    axes = rng.normal(size=(len(idx), 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    ring = np.empty_like(drive)
    for k, f in enumerate(freqs):
        b, a = scipy.signal.iirpeak(min(f, 0.4 * rate), 3.0, fs=rate)
        ring[:, k] = scipy.signal.lfilter(b, a, drive[:, k] - drive[0, k])
    scale = np.percentile(np.abs(ring), 99.9)
    angle = np.clip(ring * (amplitude_deg / scale if scale > 0 else 0.0), -amplitude_deg, amplitude_deg)
    rotations = Rotation.from_rotvec((np.radians(angle)[..., None] * axes).reshape(-1, 3)).as_matrix()
    return angle, rotations.reshape(angle.shape + (3, 3))


def _dropped_bursts(n: int, errors: ImuErrors, rng: np.random.Generator) -> np.ndarray:
    """(T,) bool, the samples that reach the file: bursts of 1..``dropout_burst_max`` samples
    dropped, about ``dropout_rate`` of them, never the first or the last sample."""
    keep = np.ones(n, bool)
    if errors.dropout_rate <= 0 or n < 4:
        return keep
    longest = max(1, min(int(errors.dropout_burst_max), n - 2))
    bursts = max(1, round(errors.dropout_rate * n / ((1 + longest) / 2)))
    for _ in range(bursts):
        length = int(rng.integers(1, longest + 1))
        start = int(rng.integers(1, max(2, n - 1 - length)))
        keep[start : min(start + length, n - 1)] = False
    return keep


def _zero_quaternions(keep: np.ndarray, errors: ImuErrors, rng: np.random.Generator) -> list[tuple[int, int]]:
    """[(sample, segment)]: about ``zero_quaternion_rate`` of the kept frames get one zero
    orientation quaternion (never the first or last frame)."""
    inner = np.flatnonzero(keep)[1:-1]
    if errors.zero_quaternion_rate <= 0 or len(inner) == 0:
        return []
    count = min(len(inner), max(1, round(errors.zero_quaternion_rate * keep.sum())))
    frames = np.sort(rng.choice(inner, count, replace=False))
    return [(int(t), int(rng.integers(0, len(SEGMENTS)))) for t in frames]


def _slope(x: np.ndarray, y: np.ndarray, through_origin: bool = False) -> float:
    if len(x) < 2:
        return 0.0
    if through_origin:
        den = float(x @ x)
        return float(x @ y) / den if den > 0 else 0.0
    return float(np.polyfit(x, y, 1)[0])


def _measure(
    *,
    times,
    rate,
    seed,
    errors,
    exported,
    true_pelvis_rotation,
    pelvis,
    true_pelvis,
    disturbances,
    magnetic_deg,
    wobble,
    keep,
    zeros,
    time_ms,
    index,
) -> dict:
    """What the export made, measured against the truth (the motion in the suit's world).

    heading: the pelvis's heading error (exported orientation against the true one); its
    drift rate is the slope of a line through zero fitted where no disturbance is above
    0.05 degrees. translation: the pelvis's horizontal error against the true path's length
    walked so far (a line through zero, in %; also the end's error). height: the slope of the
    pelvis's height error (m/min). wobble: the largest and the RMS wobble angle of the limbs."""
    relative = exported @ np.swapaxes(true_pelvis_rotation, -1, -2)
    heading_err = np.degrees(np.unwrap(np.arctan2(relative[:, 1, 0], relative[:, 0, 0])))
    quiet = np.abs(magnetic_deg) < 0.05
    if quiet.sum() < 2:
        quiet = np.ones(len(times), bool)
    minutes = times / 60.0
    error_xy = np.linalg.norm(pelvis[:, :2] - true_pelvis[:, :2], axis=1)
    steps = np.linalg.norm(np.diff(true_pelvis[:, :2], axis=0), axis=1)
    walked = np.concatenate(([0.0], np.cumsum(steps)))
    distance = float(walked[-1]) if len(walked) else 0.0
    kept_times = index / rate * 1000.0
    return {
        "seed": int(seed),
        "frame_rate": float(rate),
        "duration_s": float(times[-1] - times[0]) if len(times) else 0.0,
        "errors": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(errors).items()},
        "heading_drift_deg_per_min": _slope(minutes[quiet], heading_err[quiet], through_origin=True),
        "heading_error_max_deg": float(np.abs(heading_err).max()) if len(times) else 0.0,
        "magnetic_disturbances": [
            {"time_s": t0, "size_deg": size, "settle_s": settle} for t0, size, settle in disturbances
        ],
        "distance_walked_m": distance,
        "translation_drift_pct": 100.0 * _slope(walked, error_xy, through_origin=True),
        "translation_error_end_m": float(error_xy[-1]) if len(times) else 0.0,
        "translation_error_end_pct": 100.0 * float(error_xy[-1]) / distance if distance > 0 else 0.0,
        "height_drift_m_per_min": _slope(minutes, pelvis[:, 2] - true_pelvis[:, 2]),
        "wobble_amplitude_deg": 0.0 if wobble is None else float(np.abs(wobble).max()),
        "wobble_rms_deg": 0.0 if wobble is None else float(np.sqrt(np.mean(wobble**2))),
        "dropped_samples": int((~keep).sum()),
        "dropped_bursts": [[a, b - a] for a, b in true_runs(~keep)],  # [first sample, length]
        "zero_quaternions": len(zeros),
        "zero_quaternion_frames": [[t, SEGMENTS[i]] for t, i in zeros],
        "time_jitter_std_ms": float(np.std(time_ms - kept_times)) if len(index) else 0.0,
    }


def _path_drift(path_xy: np.ndarray, rate: float, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """(T, 2) dead-reckoning drift that grows with the distance walked: each step adds
    ``fraction`` of its length along a direction that turns slowly (a random walk of 30
    degrees per square-root minute from a random start), so walking back and forth does not
    undo it, unlike a scale error. Zeros when ``fraction`` is 0 (no draws are made)."""
    n = len(path_xy)
    if fraction <= 0 or n < 2:
        return np.zeros((n, 2))
    step = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    turn = rng.normal(0.0, np.radians(30.0) * np.sqrt(1.0 / (60.0 * rate)), n - 1)
    angle = rng.uniform(-np.pi, np.pi) + np.cumsum(turn)
    increments = fraction * step[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return np.concatenate([np.zeros((1, 2)), np.cumsum(increments, axis=0)])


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
