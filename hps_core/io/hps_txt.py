"""The HPS dataset's IMU-derived poses as text: ``*_pose.txt`` and ``*_trans.txt``.

File layout (one frame per line, numbers separated by whitespace):

- ``*_pose.txt``: 75 numbers, 25 Euler triplets ``(x, y, z)`` in degrees, one
  per joint, in Unity's left-handed, Y-up frame. Triplet 1 is unused (read and
  ignored; written as zeros). Dropping it leaves 24 triplets ``u[0..23]``, and
  SMPL joint ``j`` is ``u[ORDER[j]]`` (numpy: ``smpl = u[:, ORDER]``). That is,
  the file lists the joints depth first, as in :data:`TRIPLET_JOINTS`: pelvis,
  the left leg, the right leg, the spine, the left arm, neck and head, the
  right arm.
- ``*_trans.txt``: 3 numbers, the root position in metres, same Unity frame.

Conversion to this product's convention ((T, 24, 3) axis-angle in SMPL joint
order, Z up, right-handed; trans (T, 3)), for each triplet:

1. Unity's Euler order: Unity rotates about Z, then X, then Y, all about the
   fixed (parent) axes, so the matrix is ``M = Ry(y) @ Rx(x) @ Rz(z)`` with the
   usual matrix formulas (``Rx(a) = [[1,0,0],[0,cos a,-sin a],[0,sin a,cos a]]``
   and so on) applied to Unity's left-handed coordinates. In scipy terms this
   is ``Rotation.from_euler("YXZ", [y, x, z], degrees=True)`` (intrinsic).
2. Left-handed to right-handed by mirroring X: with ``S = diag(-1, 1, 1)`` a
   rotation ``M`` becomes ``S @ M @ S`` and a point ``(x, y, z)`` becomes
   ``(-x, y, z)``. (Equivalently the Y and Z angles change sign.) The result is
   a right-handed, Y-up frame, SMPL's native one: the body faces +Z with its
   left side towards +X.
3. Y up to Z up with ``C = Y_TO_Z`` from :mod:`hps_core.body.smpl_model`:
   rotations become ``C @ M @ C.T`` (so rotation vectors and translations
   rotate, ``v_z = C @ v_y``), and the body faces -Y with its left side towards
   +X, as everywhere in this product.

Step 2 and 3 are changes of basis, valid alike for rotations relative to a
parent and for global ones, because every SMPL rest joint frame is aligned with
the world axes. A translation ``(x, y, z)`` in the file therefore ends up as
``(-x, -z, y)``.

Writing is the exact inverse (Euler angles come from the rotation matrix, so a
pose reads back as the same rotations, not necessarily the same angles).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hps_core.atomic import atomic_path
from hps_core.body.skeleton import JOINT_NAMES, NUM_JOINTS
from hps_core.body.smpl_model import Y_TO_Z
from hps_core.errors import InputError
from hps_core.io.text_table import format_rows, parse_rows, read_input_bytes

# SMPL joint j is triplet ORDER[j] once the unused triplet 1 is dropped.
ORDER = (0, 1, 5, 9, 2, 6, 10, 3, 7, 11, 4, 8, 17, 12, 19, 18, 13, 20, 14, 21, 15, 22, 16, 23)
_TRIPLET_TO_SMPL = np.argsort(ORDER)  # triplet k (unused one dropped) holds SMPL joint _TRIPLET_TO_SMPL[k]
# The SMPL joint of each of the 25 file triplets, None for the unused one.
TRIPLET_JOINTS: tuple[str | None, ...] = (JOINT_NAMES[_TRIPLET_TO_SMPL[0]], None) + tuple(
    JOINT_NAMES[j] for j in _TRIPLET_TO_SMPL[1:]
)
UNUSED_TRIPLET = 1
POSE_VALUES = 75
_MIRROR = np.array([-1.0, 1.0, 1.0])  # S = diag(-1, 1, 1)
_MIRROR_CONJ = np.outer(_MIRROR, _MIRROR)  # S @ M @ S == M * _MIRROR_CONJ


def _read(path: str | Path, width: int, note: str) -> np.ndarray:
    path = Path(path)
    raw = read_input_bytes(path)
    values, _ = parse_rows(raw, width, path, row_name="frame", width_note=note)
    if len(values) == 0:
        raise InputError(path, "file is empty")
    return values


def unity_to_pose(values: np.ndarray) -> np.ndarray:
    """File rows (T, 75) of Unity Euler degrees -> pose (T, 24, 3), axis-angle,
    SMPL order, Z up."""
    triplets = np.delete(values.reshape(-1, 25, 3), UNUSED_TRIPLET, axis=1)[:, list(ORDER)]  # (T, 24, 3) SMPL order
    x, y, z = np.moveaxis(triplets.reshape(-1, 3), -1, 0)
    left = Rotation.from_euler("YXZ", np.stack([y, x, z], axis=-1), degrees=True).as_matrix()
    right_y_up = left * _MIRROR_CONJ
    z_up = Y_TO_Z @ right_y_up @ Y_TO_Z.T
    return Rotation.from_matrix(z_up).as_rotvec().reshape(-1, NUM_JOINTS, 3)


def pose_to_unity(pose: np.ndarray) -> np.ndarray:
    """Pose (T, 24, 3), axis-angle, SMPL order, Z up -> file rows (T, 75)."""
    T = len(pose)
    z_up = Rotation.from_rotvec(pose.reshape(-1, 3)).as_matrix()
    left = (Y_TO_Z.T @ z_up @ Y_TO_Z) * _MIRROR_CONJ
    with warnings.catch_warnings():
        # At x = +-90 degrees Y and Z share an axis; scipy then picks z = 0 and
        # warns, but the angles still give back the same matrix.
        warnings.filterwarnings("ignore", message="Gimbal lock detected")
        y, x, z = np.moveaxis(Rotation.from_matrix(left).as_euler("YXZ", degrees=True), -1, 0)
    smpl_order = np.stack([x, y, z], axis=-1).reshape(T, NUM_JOINTS, 3)
    triplets = np.empty_like(smpl_order)
    triplets[:, list(ORDER)] = smpl_order
    return np.insert(triplets, UNUSED_TRIPLET, 0.0, axis=1).reshape(T, POSE_VALUES)


def read_hps_pose(path: str | Path) -> np.ndarray:
    """An HPS ``*_pose.txt`` as (T, 24, 3) axis-angle, SMPL joint order, Z up."""
    return unity_to_pose(_read(path, POSE_VALUES, " (25 Euler triplets)"))


def read_hps_trans(path: str | Path) -> np.ndarray:
    """An HPS ``*_trans.txt`` as (T, 3) metres, Z up."""
    return (_read(path, 3, " (x y z)") * _MIRROR) @ Y_TO_Z.T


def _check(array, shape: tuple, what: str) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.ndim != len(shape) or any(s is not None and a != s for a, s in zip(array.shape, shape)):
        wanted = ", ".join("T" if s is None else str(s) for s in shape)
        raise ValueError(f"{what} must have shape ({wanted}), got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{what} must be finite")
    if len(array) == 0:
        raise ValueError(f"{what} has no frames (the file would read back as empty)")
    return array


def write_hps_pose(path: str | Path, pose: np.ndarray) -> None:
    """Write pose (T, 24, 3) (axis-angle, SMPL order, Z up) as an HPS
    ``*_pose.txt``, atomically; the exact inverse of :func:`read_hps_pose`."""
    rows = pose_to_unity(_check(pose, (None, NUM_JOINTS, 3), "pose"))
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(format_rows(rows), encoding="utf-8")


def write_hps_trans(path: str | Path, trans: np.ndarray) -> None:
    """Write trans (T, 3) (metres, Z up) as an HPS ``*_trans.txt``, atomically."""
    rows = (_check(trans, (None, 3), "trans") @ Y_TO_Z) * _MIRROR
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(format_rows(rows), encoding="utf-8")
