"""Simulated head-camera localization, for benchmarking the fit on captures without a
video (the ``bench`` preset) and for fast tests.

The errors follow what a feature-based localizer does on real recordings: every
localized frame has Gaussian position and orientation noise; some frames are not localized
at all, in runs (motion blur, a blank wall); and some are *wrong*, alone or in short bursts
(a repeated texture, a symmetric room), by metres and tens of degrees. The defaults are
harsher than our own localizer on synthetic renders (median 0.2 cm, see the README), so
that the filter and the fit are exercised.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hps_core.atomic import write_atomic
from hps_core.outputs import pose_from_json, pose_to_json


@dataclass(frozen=True)
class LocalizationErrors:
    position_sigma_m: float = 0.01  # per axis
    rotation_sigma_deg: float = 0.5  # per axis
    missing_share: float = 0.10  # frames without a pose
    missing_run_frames: float = 8.0  # mean length of a run of missing frames
    outlier_share: float = 0.03  # frames with a wrong pose
    outlier_run_frames: float = 2.0  # mean length of a burst of wrong poses
    outlier_jump_m: tuple[float, float] = (0.3, 4.0)
    outlier_rotation_deg: tuple[float, float] = (5.0, 90.0)


def _runs(n: int, share: float, mean_run: float, rng: np.random.Generator) -> np.ndarray:
    """(n,) bool: runs of geometric length with mean ``mean_run`` covering about ``share``."""
    mask = np.zeros(n, bool)
    if share <= 0:
        return mask
    n_runs = max(1, int(round(share * n / mean_run)))
    starts = rng.integers(0, n, n_runs)
    lengths = rng.geometric(1.0 / mean_run, n_runs)
    for s, length in zip(starts, lengths):  # a few hundred runs at most
        mask[s : s + length] = True
    return mask


def simulate_localization(
    cam_poses: np.ndarray, seed: int, errors: LocalizationErrors = LocalizationErrors()
) -> tuple[dict, dict]:
    """A localization.json dict ({frame: pose or null}) of the true (F, 4, 4) camera-to-world
    poses, and a report of what was done (which frames are missing and wrong)."""
    rng = np.random.default_rng(seed)
    n = len(cam_poses)
    out = cam_poses.copy()
    out[:, :3, 3] += rng.normal(0.0, errors.position_sigma_m, (n, 3))
    noise = Rotation.from_rotvec(rng.normal(0.0, np.radians(errors.rotation_sigma_deg), (n, 3)))
    out[:, :3, :3] = (Rotation.from_matrix(cam_poses[:, :3, :3]) * noise).as_matrix()
    missing = _runs(n, errors.missing_share, errors.missing_run_frames, rng)
    wrong = _runs(n, errors.outlier_share, errors.outlier_run_frames, rng) & ~missing
    k = int(wrong.sum())
    direction = rng.normal(size=(k, 3))
    direction[:, 2] *= 0.3
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    out[wrong, :3, 3] += direction * rng.uniform(*errors.outlier_jump_m, (k, 1))
    axis = rng.normal(size=(k, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.radians(rng.uniform(*errors.outlier_rotation_deg, (k, 1)))
    out[wrong, :3, :3] = (Rotation.from_rotvec(axis * angle) * Rotation.from_matrix(out[wrong, :3, :3])).as_matrix()
    loc = {str(j): (None if missing[j] else pose_to_json(out[j], digits=6)) for j in range(n)}
    report = {
        "frames": n,
        "missing": int(missing.sum()),
        "wrong": k,
        "seed": seed,
        "errors": {f: getattr(errors, f) for f in errors.__dataclass_fields__},
    }
    return loc, report


def simulate_capture_localization(
    capture_root, seed: int = 0, errors: LocalizationErrors = LocalizationErrors()
) -> dict:
    """Give a synthetic capture the files a working sync and localizer would have written:
    ``work/sync.json`` (the true clock mapping) and ``work/localization.json`` (simulated
    from ``gt/headcam_poses.json``). Returns the simulation report, also written to
    ``work/localization_simulated.json``."""

    root = Path(capture_root)
    (root / "work").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(root / "gt" / "sync.json", root / "work" / "sync.json")
    gt = json.loads((root / "gt" / "headcam_poses.json").read_text())
    poses = np.stack([pose_from_json(gt[str(j)]) for j in range(len(gt))])
    loc, report = simulate_localization(poses, seed, errors)
    write_atomic(root / "work" / "localization.json", json.dumps(loc) + "\n")
    write_atomic(root / "work" / "localization_simulated.json", json.dumps(report, indent=2) + "\n")
    return report
