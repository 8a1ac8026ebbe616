"""The rigid map from the IMU's world into the scene, the head camera's mount on the
head, and the camera-only initialization of HPS (main paper, eq. 11).

Model. The IMU suit reports the body in its own world: Z up (it measures gravity), but
with an arbitrary heading and origin. The scene is reached by a yaw and a translation,

    x_scene = R_yaw x_imu + tau,

and the camera is rigidly mounted on the head joint:

    R_C = R_yaw R_head R_off,        p_C = R_yaw (J_head + R_head p_off) + tau,

with ``R_head``, ``J_head`` the head joint's world rotation and position in the IMU world
and ``R_off`` (3, 3), ``p_off`` (3,) the mount in the head joint's frame.

Only a yaw (about +Z) is estimated, never a full rotation: both worlds have their Z axis
along gravity, and a tilt would bend the recovered motion off the vertical.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from hps_core.errors import InputError
from hps_core.geometry.pose_error import rotation_angle_deg

# Floors for the robust scale, so that noise-free data keep every frame (their residuals are
# rounding noise, and a scale relative to that would reject frames at random).
_POS_FLOOR_M = 0.01
_ROT_FLOOR_DEG = 0.5


@dataclass
class Alignment:
    """IMU world -> scene: ``x_scene = rotation @ x_imu + translation``; the camera mount.

    Attributes:
        yaw: the rotation about +Z, radians.
        rotation: (3, 3) the same rotation as a matrix.
        translation: (3,) tau.
        offset_rotation: (3, 3) R_off, camera rotation in the head joint's frame.
        offset_translation: (3,) p_off, camera position in the head joint's frame (metres).
        rms_position_m: RMS camera-position residual over the frames the fit kept.
        rms_rotation_deg: RMS camera-rotation residual over the same frames.
    """

    yaw: float
    rotation: np.ndarray
    translation: np.ndarray
    offset_rotation: np.ndarray
    offset_translation: np.ndarray
    rms_position_m: float
    rms_rotation_deg: float


# -- small rotation helpers (yaw only; scipy for everything else) ---------------------


def rot_z(yaw) -> np.ndarray:
    """(..., 3, 3) rotations about +Z by ``yaw`` (...,) radians."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros(yaw.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def yaw_of(matrix: np.ndarray):
    """The yaw (...,) of the rotation about +Z nearest (chordal) to each (..., 3, 3) ``matrix``:
    it maximizes trace(R_z(yaw)^T M), which only sees the upper-left 2x2 block."""
    m = np.asarray(matrix, dtype=np.float64)
    return np.arctan2(m[..., 1, 0] - m[..., 0, 1], m[..., 0, 0] + m[..., 1, 1])


def best_yaw(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> float:
    """The yaw that best turns the horizontal parts of ``src`` onto ``dst`` (N, >=2), in the
    weighted least-squares sense (2-D Procrustes without translation); 0 when undefined."""
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    a, b = np.asarray(src, dtype=np.float64)[:, :2], np.asarray(dst, dtype=np.float64)[:, :2]
    cross = np.sum(w * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    dot = np.sum(w * (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    return float(np.arctan2(cross, dot)) if (cross or dot) else 0.0


def fit_yaw(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """Yaw and translation (3,) of ``dst ~ R_z(yaw) src + t`` for points (N, 3): Umeyama
    restricted to a yaw; the vertical translation is the weighted mean height difference."""
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    src_c, dst_c = w @ src, w @ dst
    yaw = best_yaw(src - src_c, dst - dst_c, w)
    return yaw, dst_c - rot_z(yaw) @ src_c


def project_rotation(m: np.ndarray) -> np.ndarray:
    """The rotation nearest (Frobenius) to a (3, 3) matrix: the chordal L2 mean when ``m``
    is a weighted sum of rotations."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _robust_weights(residual: np.ndarray, floor: float) -> np.ndarray:
    """Huber weights with a median-based scale, and gross outliers (over 4 scales) dropped:
    the localization still holds a few percent of wrong frames, and a 3 m jump must not pull
    the fit the way a Huber weight alone would let it."""
    c = max(2.5 * float(np.median(residual)), floor)
    w = np.minimum(1.0, c / np.maximum(residual, 1e-300))
    w[residual > 4.0 * c] = 0.0
    return w


def _observations(cam_rot, cam_pos, head_rot, head_pos, valid) -> tuple[np.ndarray, ...]:
    cam_rot, cam_pos = np.asarray(cam_rot, np.float64), np.asarray(cam_pos, np.float64)
    head_rot, head_pos = np.asarray(head_rot, np.float64), np.asarray(head_pos, np.float64)
    n = len(cam_pos)
    if (
        cam_rot.shape != (n, 3, 3)
        or head_rot.shape != (n, 3, 3)
        or cam_pos.shape != (n, 3)
        or head_pos.shape != (n, 3)
        or np.shape(valid) != (n,)
    ):
        raise ValueError("expected cam_rot, head_rot (T, 3, 3), cam_pos, head_pos (T, 3), valid (T,)")
    keep = np.asarray(valid, bool).copy()
    for a in (cam_rot, cam_pos, head_rot, head_pos):
        keep &= np.isfinite(a.reshape(n, -1)).all(axis=1)
    return cam_rot[keep], cam_pos[keep], head_rot[keep], head_pos[keep]


def _position_step(yaw, tau, p_off, p_prior, w, head_rot, head_pos, cam_pos, fix_yaw: bool = False, steps: int = 8):
    """Weighted Gauss-Newton on the camera positions over (yaw, tau, p_off).

    The model is linear in tau and p_off and only the yaw is not, so a few steps converge to
    machine precision. A ridge (relative 1e-9) ties p_off to its prior only along directions
    the data cannot see: with head rotations that only yaw, the vertical of p_off and of tau
    add up, and the whole of it goes to tau. ``fix_yaw`` keeps the yaw as given.
    """
    ridge = 1e-9 * w.sum()
    ez = np.array([0.0, 0.0, 1.0])
    for _ in range(steps):
        r_yaw = rot_z(yaw)
        q = head_pos + head_rot @ p_off  # (N, 3) camera positions, IMU world
        rq = q @ r_yaw.T
        res = rq + tau - cam_pos
        jac = np.zeros((len(q), 3, 7))
        jac[:, :, 0] = 0.0 if fix_yaw else np.cross(ez, rq)  # d(R_z(yaw) q)/d yaw = e_z x (R q)
        jac[:, :, 1:4] = np.eye(3)
        jac[:, :, 4:7] = r_yaw @ head_rot
        hess = np.einsum("n,nai,naj->ij", w, jac, jac)
        grad = np.einsum("n,nai,na->i", w, jac, res)
        hess[0, 0] += 1.0 if fix_yaw else 1e-12 * w.sum()
        hess[4:, 4:] += ridge * np.eye(3)
        grad[4:] += ridge * (p_off - p_prior)
        delta = -np.linalg.solve(hess, grad)
        yaw, tau, p_off = yaw + delta[0], tau + delta[1:4], p_off + delta[4:]
        if np.abs(delta).max() < 1e-13:
            break
    return float(np.arctan2(np.sin(yaw), np.cos(yaw))), tau, p_off


def align_imu_to_scene(
    cam_rot: np.ndarray,
    cam_pos: np.ndarray,
    head_rot: np.ndarray,
    head_pos: np.ndarray,
    valid: np.ndarray,
    offset_guess: tuple[np.ndarray, np.ndarray] | None = None,
    iterations: int = 6,
) -> Alignment:
    """Fit the IMU-to-scene yaw and translation and the camera mount over a whole recording.

    Args:
        cam_rot: (T, 3, 3) localized camera-to-world rotations (scene).
        cam_pos: (T, 3) localized camera positions (scene).
        head_rot: (T, 3, 3) world rotation of the head joint in the IMU world.
        head_pos: (T, 3) head joint position in the IMU world.
        valid: (T,) frames to use (localized and kept by the filter).
        offset_guess: optional (R_off (3, 3), p_off (3,)): p_off seeds the fit and fills the
            directions the motion cannot determine; R_off is used only to read the yaw from
            the orientations when the trajectory has no horizontal extent to read it from.
        iterations: alternations of (yaw, tau, p_off) | R_off | robust weights.
    Returns:
        the Alignment. The IMU translation drifts (a few percent of scale, a random walk)
        and its heading drifts about 1 deg/min, so over a long recording this is the best
        compromise, not an exact fit.

    The yaw comes from the trajectories: when the head only turns about the vertical, the
    orientations cannot tell a world yaw from the mount's yaw (R_z(yaw + d) R_head R_z(-d) R_off
    equals R_z(yaw) R_head R_off when R_head is a yaw), but the positions of the head joint
    can. Standing still (under 0.2 m of horizontal spread) with a mount guess, the yaw is read
    from the orientations through the guessed R_off instead, and held.
    """
    c_rot, c_pos, h_rot, h_pos = _observations(cam_rot, cam_pos, head_rot, head_pos, valid)
    if len(c_pos) < 3:
        raise InputError(
            "localization", f"only {len(c_pos)} usable localized frames; the IMU-to-scene alignment needs at least 3"
        )
    p_prior = np.zeros(3) if offset_guess is None else np.asarray(offset_guess[1], np.float64)
    w = np.ones(len(c_pos))
    q = h_pos + h_rot @ p_prior
    yaw, tau = fit_yaw(q, c_pos, w)
    spread = np.sqrt(np.sum(np.var(c_pos[:, :2], axis=0)))
    fix_yaw = offset_guess is not None and spread < 0.2
    if fix_yaw:
        # Standing still: the positions cannot fix the yaw, the orientations can through R_off.
        r_off_guess = np.asarray(offset_guess[0], np.float64)
        yaw = float(yaw_of(np.sum(c_rot @ r_off_guess.T @ np.swapaxes(h_rot, 1, 2), axis=0)))
        tau = np.mean(c_pos - q @ rot_z(yaw).T, axis=0)
    p_off = p_prior.copy()
    r_off = np.eye(3)
    for _ in range(max(1, iterations)):
        yaw, tau, p_off = _position_step(yaw, tau, p_off, p_prior, w, h_rot, h_pos, c_pos, fix_yaw)
        r_yaw = rot_z(yaw)
        # Chordal L2 mean of the per-frame mounts R_head^T R_yaw^T R_C.
        r_off = project_rotation(np.einsum("n,nij->ij", w, np.swapaxes(h_rot, 1, 2) @ r_yaw.T @ c_rot))
        pos_res = np.linalg.norm((h_pos + h_rot @ p_off) @ r_yaw.T + tau - c_pos, axis=1)
        rot_res = rotation_angle_deg(r_yaw @ h_rot @ r_off, c_rot)
        w = _robust_weights(pos_res, _POS_FLOOR_M) * _robust_weights(rot_res, _ROT_FLOOR_DEG)
        if w.sum() < 3:
            w = np.ones(len(c_pos))
    kept = w > 0
    return Alignment(
        yaw=yaw,
        rotation=rot_z(yaw),
        translation=tau,
        offset_rotation=r_off,
        offset_translation=p_off,
        rms_position_m=float(np.sqrt(np.mean(pos_res[kept] ** 2))),
        rms_rotation_deg=float(np.sqrt(np.mean(rot_res[kept] ** 2))),
    )


def start_alignment(
    cam_rot: np.ndarray,
    cam_pos: np.ndarray,
    head_rot: np.ndarray,
    head_pos: np.ndarray,
    valid: np.ndarray,
    offset_rotation: np.ndarray,
    offset_translation: np.ndarray,
    fps: float,
    seconds: float = 1.0,
) -> Alignment:
    """The yaw and translation fixed at the start of the recording only (for the IMU-only
    baseline: dead reckoning from a known start), given the camera mount.

    Uses the valid frames within ``seconds`` of the first valid one (at least one frame).
    Each frame gives a world yaw from its orientation, R_yaw = R_C R_off^T R_head^T, and a
    translation tau = p_C - R_yaw (J_head + R_head p_off); medians (about the chordal mean
    for the yaw) keep a stray localization in the window from setting the start.

    Args: as :func:`align_imu_to_scene`, plus the known mount (R_off (3, 3), p_off (3,)) and the
    frame rate. Returns: the Alignment, its residuals measured over the window.
    """
    n = len(np.asarray(cam_pos))
    finite = np.asarray(valid, bool).copy()
    for a in (cam_rot, cam_pos, head_rot, head_pos):
        finite &= np.isfinite(np.asarray(a, np.float64).reshape(n, -1)).all(axis=1)
    frames = np.flatnonzero(finite)
    if len(frames) == 0:
        raise InputError("localization", "no localized frame to anchor the IMU-only motion at the start")
    window = frames[frames <= frames[0] + max(seconds, 0.0) * fps]
    c_rot, c_pos, h_rot, h_pos = (np.asarray(a, np.float64)[window] for a in (cam_rot, cam_pos, head_rot, head_pos))
    r_off, p_off = np.asarray(offset_rotation, np.float64), np.asarray(offset_translation, np.float64)
    per_frame = c_rot @ r_off.T @ np.swapaxes(h_rot, 1, 2)  # (W, 3, 3) estimates of R_yaw
    centre = float(yaw_of(per_frame.sum(axis=0)))
    spread = np.arctan2(np.sin(yaw_of(per_frame) - centre), np.cos(yaw_of(per_frame) - centre))
    yaw = float(np.arctan2(np.sin(centre + np.median(spread)), np.cos(centre + np.median(spread))))
    r_yaw = rot_z(yaw)
    q = h_pos + h_rot @ p_off
    tau = np.median(c_pos - q @ r_yaw.T, axis=0)
    pos_res = np.linalg.norm(q @ r_yaw.T + tau - c_pos, axis=1)
    rot_res = rotation_angle_deg(r_yaw @ h_rot @ r_off, c_rot)
    return Alignment(
        yaw=yaw,
        rotation=r_yaw,
        translation=tau,
        offset_rotation=r_off,
        offset_translation=p_off,
        rms_position_m=float(np.sqrt(np.mean(pos_res**2))),
        rms_rotation_deg=float(np.sqrt(np.mean(rot_res**2))),
    )


def _rotate_root(pose: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(T, 24, 3) pose with the global orientation (joint 0) turned by ``rotation``: R_root' = R R_root."""
    out = np.array(pose, copy=True)
    out[:, 0] = (Rotation.from_matrix(rotation) * Rotation.from_rotvec(np.asarray(pose[:, 0], np.float64))).as_rotvec()
    return out


def initial_motion(
    imu_pose: np.ndarray,
    imu_trans: np.ndarray,
    head_rot: np.ndarray,
    head_pos: np.ndarray,
    alignment: Alignment,
    t_f: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The camera-only initialization (main paper, eq. 11): the IMU's body pose, its global
    orientation turned into the scene, and the translation that puts the head camera at t_f.

    Args:
        imu_pose: (T, 24, 3) axis-angle pose in the IMU world.
        imu_trans: (T, 3) pelvis positions in the IMU world.
        head_rot: (T, 3, 3), head_pos (T, 3): the head joint of that motion (IMU world).
        alignment: the IMU-to-scene alignment and camera mount.
        t_f: (T, 3) filtered camera positions in the scene (Algorithm 1).
    Returns:
        pose (T, 24, 3), trans (T, 3). Turning the root by R_yaw rotates the body rigidly about
        the pelvis, so the head moves to R_yaw (head_pos - imu_trans) from the pelvis, and
        trans = t_f - R_yaw (head_pos - imu_trans + head_rot p_off).
    """
    r_yaw = alignment.rotation
    cam_from_pelvis = (
        np.asarray(head_pos, np.float64)
        - np.asarray(imu_trans, np.float64)
        + np.asarray(head_rot, np.float64) @ alignment.offset_translation
    )
    trans = np.asarray(t_f, np.float64) - cam_from_pelvis @ r_yaw.T
    return _rotate_root(imu_pose, r_yaw).astype(np.result_type(imu_pose, np.float32)), trans.astype(
        np.result_type(imu_trans, np.float32)
    )


def apply_alignment(imu_pose: np.ndarray, imu_trans: np.ndarray, alignment: Alignment) -> tuple[np.ndarray, np.ndarray]:
    """The whole IMU motion moved rigidly into the scene (the IMU-only baseline).

    Args: imu_pose (T, 24, 3), imu_trans (T, 3) in the IMU world. Returns: pose (T, 24, 3) with
    R_root' = R_yaw R_root, and trans (T, 3) = R_yaw imu_trans + tau.
    """
    trans = np.asarray(imu_trans, np.float64) @ alignment.rotation.T + alignment.translation
    return _rotate_root(imu_pose, alignment.rotation).astype(np.result_type(imu_pose, np.float32)), trans.astype(
        np.result_type(imu_trans, np.float32)
    )


def refine_mount(
    cam_pos: np.ndarray,
    head_rot: np.ndarray,
    head_pos: np.ndarray,
    valid: np.ndarray,
    alignment: Alignment,
    fps: float,
    segment_s: float = 5.0,
    iterations: int = 5,
) -> np.ndarray:
    """The mount's translation p_off (3,) again, with a yaw and translation of its own for each
    ``segment_s`` of the recording instead of one for the whole of it.

    The IMU's translation drifts (a random walk and a scale error of the distance walked) and
    its heading drifts, so over minutes one rigid alignment leaves residuals of decimetres,
    and a least-squares p_off absorbs part of them. Within a few seconds the drift is small,
    while the head still turns; with a free alignment per segment only the head's turns inform
    p_off, which is what they measure. Args as :func:`align_imu_to_scene`; the frame rate sets
    the segment length. Returns p_off; its component along the head's mean vertical stays
    poorly determined when the head stays upright (see the fit's floor correction)."""
    c_pos, h_rot, h_pos = (np.asarray(a, np.float64) for a in (cam_pos, head_rot, head_pos))
    frames = np.flatnonzero(np.asarray(valid, bool))
    seg = (frames // max(1, int(round(segment_s * fps)))).astype(int)
    labels, seg = np.unique(seg, return_inverse=True)
    counts = np.bincount(seg)
    keep = counts[seg] >= 10  # too few frames cannot fix a segment's own yaw
    frames, seg = frames[keep], np.unique(seg[keep], return_inverse=True)[1]
    if len(frames) < 10:
        return alignment.offset_translation
    c, hr, hp = c_pos[frames], h_rot[frames], h_pos[frames]
    p_off = np.asarray(alignment.offset_translation, np.float64).copy()
    n_seg = seg.max() + 1
    for _ in range(iterations):
        q = hp + hr @ p_off
        yaws = np.empty(n_seg)
        taus = np.empty((n_seg, 3))
        for s in range(n_seg):  # a loop over segments (tens), each vectorized over its frames
            m = seg == s
            yaws[s], taus[s] = fit_yaw(q[m], c[m])
        r = rot_z(yaws)[seg]  # (N, 3, 3)
        # c - R_s h_pos - tau_s = R_s R_head p_off, with tau_s eliminated by centring per segment.
        lhs = r @ hr  # (N, 3, 3)
        rhs = c - np.einsum("nij,nj->ni", r, hp)
        lhs_c = (
            lhs
            - (
                np.stack([np.bincount(seg, lhs[:, i, j]) for i in range(3) for j in range(3)], 1).reshape(n_seg, 3, 3)
                / np.bincount(seg)[:, None, None]
            )[seg]
        )
        rhs_c = rhs - (np.stack([np.bincount(seg, rhs[:, i]) for i in range(3)], 1) / np.bincount(seg)[:, None])[seg]
        a = lhs_c.reshape(-1, 3)
        # A small ridge towards the current value for the directions the turns do not show.
        ata = a.T @ a + 1e-3 * len(frames) * 1e-2 * np.eye(3)
        p_off = np.linalg.solve(ata, a.T @ rhs_c.reshape(-1) + 1e-3 * len(frames) * 1e-2 * p_off)
    return p_off
