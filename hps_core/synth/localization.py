"""Simulated head-camera localization, for benchmarking the fit on captures without a
video (the ``bench`` preset) and for fast tests.

The errors follow what a feature-based localizer does on real recordings: every
localized frame has Gaussian position and orientation noise; some frames are not localized
at all, in runs (motion blur, a blank wall); and some are *wrong*, alone or in short bursts
(a repeated texture, a symmetric room), by metres and tens of degrees. The defaults (the
clean world) are harsher than our own localizer on synthetic renders (median 0.2 cm, see the
README), so that the filter and the fit are exercised.

:meth:`LocalizationErrors.hard` (``--realism hard``) adds what real recordings do on top:

- per-axis noise of 2 to 6 cm, 1.6 times that in height, and 0.5 to 2 degrees;
- a slowly varying bias of a few centimetres (a smooth random process, ``bias_period_s``);
- missing runs of about 1.5 s on average (geometric, so some of several seconds), and rare
  runs of 10 to 30 s placed where the camera faces blank walls the longest;
- persistent wrong bursts of 1 to 10 s: the true path moved rigidly by one of a few *false
  places* (an offset of 0.2 to 3 m and a yaw of 5 to 30 degrees), so every frame of a
  burst, and every burst that picks the same place, lands on the same wrong copy;
- isolated outliers;
- a texture-poor zone, the frames whose view is at least half blank wall
  (``gt/realism.json``, ``headcam.view_share.blank``), at the rates published for indoor
  localization (InLoc with SuperPoint and SuperGlue): of its localized frames, half are off
  by more than 25 cm and a fifth by more than 1 m.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hps_core.atomic import write_atomic
from hps_core.outputs import pose_from_json, pose_to_json
from hps_core.synth.runs import true_runs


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
    # What a hard capture adds (off in the clean world):
    height_factor: float = 1.0  # the height's noise against the other axes'
    bias_m: float = 0.0  # per-axis RMS of the slowly varying bias
    bias_period_s: float = 30.0  # its time scale
    blank_runs: int = 0  # long missing runs in front of blank walls
    blank_run_s: tuple[float, float] = (10.0, 30.0)
    burst_share: float = 0.0  # frames in persistent wrong bursts
    burst_s: tuple[float, float] = (1.0, 10.0)
    burst_offset_m: tuple[float, float] = (0.2, 3.0)
    burst_yaw_deg: tuple[float, float] = (5.0, 30.0)
    false_places: int = 2  # the wrong copies that bursts land on
    zone_min_blank: float = 0.5  # a frame is in the texture-poor zone from this blank share of its view
    zone_rates: tuple[float, float] = (0.0, 0.0)  # shares of its localized frames off by > 0.25 m, > 1 m

    @classmethod
    def hard(cls, rng: np.random.Generator, fps: float = 30.0, seconds: float = 180.0) -> LocalizationErrors:
        """A harsh localizer, drawn from ``rng`` (see the module docstring); ``seconds``
        long captures get a long blank-wall run per three minutes, at least one."""
        return cls(
            position_sigma_m=float(rng.uniform(0.02, 0.06)),
            rotation_sigma_deg=float(rng.uniform(0.5, 2.0)),
            missing_share=0.10,
            missing_run_frames=1.5 * fps,
            outlier_share=0.01,
            outlier_run_frames=1.0,
            height_factor=1.6,
            bias_m=float(rng.uniform(0.02, 0.05)),
            blank_runs=max(1, int(round(seconds / 180.0))),
            burst_share=float(rng.uniform(0.04, 0.08)),
            zone_rates=(0.5, 0.2),
        )

    @property
    def is_hard(self) -> bool:
        return self != dataclasses.replace(LocalizationErrors(), **_base_fields(self))


_BASE_FIELDS = (
    "position_sigma_m",
    "rotation_sigma_deg",
    "missing_share",
    "missing_run_frames",
    "outlier_share",
    "outlier_run_frames",
    "outlier_jump_m",
    "outlier_rotation_deg",
)


def _base_fields(errors: LocalizationErrors) -> dict:
    return {f: getattr(errors, f) for f in _BASE_FIELDS}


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
    cam_poses: np.ndarray,
    seed: int,
    errors: LocalizationErrors = LocalizationErrors(),
    fps: float = 30.0,
    blank_share: np.ndarray | None = None,
) -> tuple[dict, dict]:
    """A localization.json dict ({frame: pose or null}) of the true (F, 4, 4) camera-to-world
    poses, and a report of what was done (which frames are missing and wrong). ``fps`` and
    ``blank_share`` (F,) (each frame's share of blank wall in view) serve a hard ``errors``."""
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
    hard = {}
    if errors.is_hard:
        hard = _harden(out, cam_poses, missing, wrong, errors, fps, blank_share, np.random.default_rng([seed, 1]))
    loc = {str(j): (None if missing[j] else pose_to_json(out[j], digits=6)) for j in range(n)}
    report = {
        "frames": n,
        "missing": int(missing.sum()),
        "wrong": k if not hard else hard.pop("wrong"),
        "seed": seed,
        "errors": {f: getattr(errors, f) for f in errors.__dataclass_fields__},
        **hard,
    }
    return loc, report


def _yaw(deg: float) -> np.ndarray:
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def _rms(x: np.ndarray) -> np.ndarray:
    """The root mean square of ``x`` over its first axis."""
    return np.sqrt(np.mean(np.square(x), axis=0))


def _harden(out, truth, missing, wrong, errors: LocalizationErrors, fps: float, blank_share, rng) -> dict:
    """Apply a hard ``errors``' additions to ``out`` and ``missing`` in place (see the module
    docstring); returns what was done, measured against ``truth``."""
    from scipy.ndimage import gaussian_filter1d  # noqa: PLC0415  # scipy.ndimage: only for a hard world

    n = len(out)
    # The height is worse: more noise on z.
    extra = errors.position_sigma_m * np.sqrt(max(errors.height_factor**2 - 1.0, 0.0))
    out[:, 2, 3] += rng.normal(0.0, extra, n)
    # A slowly varying bias.
    # Scaled to an RMS (not a standard deviation) of bias_m per axis: in a capture shorter
    # than the period the smoothed noise is nearly constant, and scaling its tiny spread
    # would blow that constant up to metres.
    bias = gaussian_filter1d(rng.normal(size=(n, 3)), sigma=errors.bias_period_s * fps / 4, axis=0, mode="reflect")
    bias *= errors.bias_m / np.maximum(_rms(bias), 1e-12)
    out[:, :3, 3] += bias
    # Long runs in front of blank walls, where the view is the blankest for longest.
    score = np.zeros(n) if blank_share is None else np.asarray(blank_share, float)
    blank_runs = []
    free = np.ones(n, bool)
    for _ in range(errors.blank_runs):
        length = int(min(rng.uniform(*errors.blank_run_s) * fps, 0.4 * n))
        if length < 1:
            break
        window = np.convolve(np.where(free, score, -1e3), np.ones(length), mode="valid")
        window += rng.uniform(0, 1e-6, len(window))  # ties broken at random
        start = int(np.argmax(window))
        missing[start : start + length] = True
        free[max(0, start - length) : start + 2 * length] = False
        blank_runs.append([start, start + length])
    # Persistent wrong bursts onto a few false places.
    places = []
    for _ in range(errors.false_places):
        angle = rng.uniform(-np.pi, np.pi)
        offset = rng.uniform(*errors.burst_offset_m) * np.array([np.cos(angle), np.sin(angle), 0.0])
        offset[2] = rng.normal(0.0, 0.05)
        places.append((offset, float(rng.choice([-1.0, 1.0]) * rng.uniform(*errors.burst_yaw_deg))))
    burst = np.zeros(n, bool)
    bursts = []
    mean_len = np.mean(errors.burst_s) * fps
    for _ in range(int(round(errors.burst_share * n / mean_len)) if errors.burst_share > 0 else 0):
        length = int(max(1, min(rng.uniform(*errors.burst_s) * fps, 0.2 * n)))
        # Where the localizer works: of a few random starts, the one with the fewest missing frames.
        starts = rng.integers(0, max(1, n - length), 8)
        start = int(min(starts, key=lambda a: missing[a : a + length].sum() + burst[a : a + length].sum()))
        place = int(rng.integers(len(places)))
        offset, yaw = places[place]
        frames = np.arange(start, start + length)
        frames = frames[~missing[frames] & ~wrong[frames] & ~burst[frames]]  # an isolated outlier stays one
        pivot = truth[start, :3, 3]
        rz = _yaw(yaw)
        noise = out[frames, :3, 3] - truth[frames, :3, 3]
        out[frames, :3, 3] = pivot + (truth[frames, :3, 3] - pivot) @ rz.T + offset + noise
        out[frames, :3, :3] = rz @ out[frames, :3, :3]
        burst[frames] = True
        bursts.append({"frames": [start, start + length], "place": place})
    # The texture-poor zone, in short runs of one kind each.
    in_zone = np.zeros(n, bool) if blank_share is None else (np.asarray(blank_share) >= errors.zone_min_blank)
    zone = in_zone & ~missing & ~burst & ~wrong
    zone_kind = np.zeros(n, np.int8)  # 0 fine, 1 off by 0.25-1 m, 2 off by more than 1 m
    for a, b in true_runs(zone):
        for s0 in range(a, b, 5):
            u = rng.uniform()
            kind = 2 if u < errors.zone_rates[1] else (1 if u < errors.zone_rates[0] else 0)
            if kind == 0:
                continue
            frames = np.arange(s0, min(s0 + 5, b))
            jump = rng.uniform(1.0, 3.0) if kind == 2 else rng.uniform(0.3, 0.9)
            angle = rng.uniform(-np.pi, np.pi)
            out[frames, :3, 3] += jump * np.array([np.cos(angle), np.sin(angle), 0.1 * rng.normal()])
            axis = rng.normal(size=3)
            turn = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.radians(rng.uniform(2, 10) * kind))
            out[frames, :3, :3] = turn.as_matrix() @ out[frames, :3, :3]
            zone_kind[frames] = kind
    localized = ~missing
    err = np.linalg.norm(out[:, :3, 3] - truth[:, :3, 3], axis=1)
    zone_loc = zone & localized

    def share(mask, threshold):
        return round(float((err[mask] > threshold).mean()), 4) if mask.any() else None

    return {
        "wrong": int(((err > 0.5) & localized).sum()),
        "position_error_m": {
            "median": round(float(np.median(err[localized])), 4) if localized.any() else None,
            "p95": round(float(np.percentile(err[localized], 95)), 4) if localized.any() else None,
            "over_25cm": share(localized, 0.25),
            "over_1m": share(localized, 1.0),
        },
        "bias_m": [round(float(x), 4) for x in _rms(bias)],
        "blank_runs": blank_runs,
        "false_places": [{"offset_m": [round(float(x), 3) for x in o], "yaw_deg": round(y, 2)} for o, y in places],
        "bursts": bursts,
        "burst_frames": int(burst.sum()),
        "outlier_frames": int(wrong.sum()),
        "missing_runs": [list(r) for r in true_runs(missing)],
        "zone": {
            "frames": int(in_zone.sum()),
            "localized": int(zone_loc.sum()),
            "over_25cm": share(zone_loc, 0.25),
            "over_1m": share(zone_loc, 1.0),
        },
    }


def simulate_capture_localization(capture_root, seed: int = 0, errors: LocalizationErrors | None = None) -> dict:
    """Give a synthetic capture the files a working sync and localizer would have written:
    ``work/sync.json`` (the true clock mapping) and ``work/localization.json`` (simulated
    from ``gt/headcam_poses.json``). ``errors`` default: the clean world's, or a hard
    capture's (``gt/realism.json``) :meth:`LocalizationErrors.hard`, drawn from ``seed``,
    with its blank-wall zone. Returns the simulation report, also written to
    ``work/localization_simulated.json``."""

    root = Path(capture_root)
    (root / "work").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(root / "gt" / "sync.json", root / "work" / "sync.json")
    gt = json.loads((root / "gt" / "headcam_poses.json").read_text())
    poses = np.stack([pose_from_json(gt[str(j)]) for j in range(len(gt))])
    realism_file = root / "gt" / "realism.json"
    fps, blank = 30.0, None
    if realism_file.exists():
        realism = json.loads(realism_file.read_text())
        fps = float(realism["clock"]["camera_fps"])
        blank = np.asarray(realism["headcam"]["view_share"]["blank"], float)
        if errors is None:
            errors = LocalizationErrors.hard(np.random.default_rng([seed, 2]), fps, len(poses) / fps)
    loc, report = simulate_localization(poses, seed, errors or LocalizationErrors(), fps, blank)
    write_atomic(root / "work" / "localization.json", json.dumps(loc) + "\n")
    write_atomic(root / "work" / "localization_simulated.json", json.dumps(report, indent=2) + "\n")
    return report
