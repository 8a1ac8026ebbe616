"""The real walk that synthetic motion is built from, shipped with the package.

The walk is CMU Graphics Lab motion capture (mocap.cs.cmu.edu; the database was created
with funding from NSF EIA-0196217), in the cgspeed BVH conversion: ``walk.bvh``, 344
frames at 120 Hz. CMU allows its use and redistribution with that acknowledgement, which
the README and ``NOTICE`` carry.

It ships as ``hps_core/synth/data/cmu_walk.npz``: the retargeting source of the BVH, so
that any body model can be fitted to it as if the BVH were read, and no file outside the
package is needed. It keeps the joints that the CMU joint map drives:

- ``names`` (S,), ``root`` (the pelvis joint's name), ``joint_map`` (JSON: SMPL joint ->
  BVH joint);
- ``rotations`` (T, S, 4) float32 world orientations as w, x, y, z quaternions;
- ``root_positions`` (T, 3) float32 and ``rest_positions`` (S, 3), in the BVH's units;
- ``up`` (3,) the BVH's up axis, ``frame_time`` seconds per frame;
- ``source`` (the BVH's name) and ``source_sha256``, and ``format``.

:func:`clip_from_bvh` makes it from the BVH (``scripts/make_walk_clip.py`` writes it, and
a test rebuilds it from the real recording and compares). :func:`load_walk` retargets a
clip or a BVH onto a body model.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from hps_core.atomic import atomic_path
from hps_core.errors import InputError
from hps_core.geometry.rotations import matrix_to_wxyz
from hps_core.imu.retarget import SourceMotion, retarget
from hps_core.imu.source import ImuMotion, bvh_source, load_bvh

CLIP_FORMAT = 1
SHIPPED_WALK = Path(__file__).resolve().parent / "data" / "cmu_walk.npz"
_KEYS = (
    "format",
    "names",
    "root",
    "joint_map",
    "rotations",
    "root_positions",
    "rest_positions",
    "up",
    "frame_time",
    "source",
    "source_sha256",
)


def clip_from_bvh(bvh_path: Path) -> dict[str, np.ndarray]:
    """The clip arrays (module doc) of a BVH with a CMU or Xsens joint naming."""

    bvh_path = Path(bvh_path)
    source, joint_map, motion = bvh_source(bvh_path)
    used = set(joint_map.values())
    keep = [i for i, n in enumerate(source.names) if n in used]
    return {
        "format": np.array(CLIP_FORMAT),
        "names": np.array([source.names[i] for i in keep]),
        "root": np.array(source.root),
        "joint_map": np.array(json.dumps({j: b for j, b in joint_map.items() if b in used}, sort_keys=True)),
        "rotations": matrix_to_wxyz(source.rotations[:, keep]).astype(np.float32),
        "root_positions": source.root_positions.astype(np.float32),
        "rest_positions": source.calib_positions[keep].astype(np.float64),
        "up": np.asarray(source.up, np.float64),
        "frame_time": np.array(float(motion.frame_time)),
        "source": np.array(bvh_path.name),
        "source_sha256": np.array(hashlib.sha256(bvh_path.read_bytes()).hexdigest()),
    }


def write_clip(bvh_path: Path, out: Path) -> Path:

    arrays = clip_from_bvh(bvh_path)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        np.savez_compressed(tmp, **arrays)
    return out


def read_clip(path: Path) -> dict[str, np.ndarray]:
    """The checked arrays of a clip file."""

    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise InputError(path, "the walk clip does not exist") from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a readable walk clip (.npz): {exc}") from None
    missing = [k for k in _KEYS if k not in arrays]
    if missing:
        raise InputError(path, f"not a walk clip: missing {', '.join(missing)}")
    if int(arrays["format"]) != CLIP_FORMAT:
        raise InputError(path, f"walk clip format {int(arrays['format'])}, expected {CLIP_FORMAT}")
    frames, joints = arrays["rotations"].shape[:2]
    if (
        arrays["rotations"].shape != (frames, joints, 4)
        or arrays["root_positions"].shape != (frames, 3)
        or arrays["rest_positions"].shape != (joints, 3)
        or len(arrays["names"]) != joints
        or frames < 2
    ):
        raise InputError(path, "inconsistent walk clip shapes")
    return arrays


def default_walk() -> Path:
    """``$HPS_MOTION_LIBRARY/walk.bvh`` where that is set and holds one, else the shipped clip."""
    lib = os.environ.get("HPS_MOTION_LIBRARY")
    if lib:
        candidate = Path(lib).expanduser() / "walk.bvh"
        if candidate.is_file():
            return candidate
    return SHIPPED_WALK


def load_walk(model, path: Path | None = None):
    """A walk retargeted onto ``model``, as an :class:`hps_core.imu.source.ImuMotion`: from a
    BVH, or from a clip file (default: :func:`default_walk`)."""

    path = Path(path) if path is not None else default_walk()
    if path.suffix.lower() == ".bvh":
        return load_bvh(path, model)
    z = read_clip(path)
    joints = len(z["names"])
    source = SourceMotion(
        names=[str(n) for n in z["names"]],
        rotations=z["rotations"].astype(np.float64),
        root_positions=z["root_positions"].astype(np.float64),
        calib_rotations=np.tile(np.eye(3), (joints, 1, 1)),
        calib_positions=z["rest_positions"],
        up=z["up"],
        root=str(z["root"]),
        units_to_m=None,
        floor="motion",
    )
    try:
        out = retarget(source, json.loads(str(z["joint_map"])), model)
    except ValueError as exc:
        raise InputError(path, str(exc)) from None
    frame_time = float(z["frame_time"])
    return ImuMotion(
        path=path,
        format="walk-clip",
        times_s=np.arange(len(source.rotations)) * frame_time,
        pose=out.pose,
        trans=out.trans,
        meta={"frame_rate": 1.0 / frame_time, "source": str(z["source"]), "scale_m_per_unit": out.scale},
    )
