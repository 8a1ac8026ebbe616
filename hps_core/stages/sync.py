"""``hps sync``: the clock mapping between the head-camera video and the IMU suit,
from claps, written to ``work/sync.json``::

    {"mapping": "imu_time = offset_s + scale * video_time",
     "offset_s": ..., "scale": ..., "drift_ms_per_hour": ...,
     "drift_assumed": true | false,   # one clap pair: sync.drift_ms_per_hour was used
     "video_claps_s": [...], "imu_claps_s": [...],      # every clap found in each stream
     "pairs": [[video_s, imu_s], ...], "residuals_ms": [...],
     "video": "...", "imu": "...", "manual": {"video_time": null | s, "imu_frame": null | n}}

Times are seconds on each stream's own clock: the video file's start for the video,
the recording's first motion frame for the IMU.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from hps_core.atomic import write_atomic
from hps_core.body import load_body_model
from hps_core.config import Config
from hps_core.errors import InputError, read_json
from hps_core.imu.source import hand_accelerations, load_imu
from hps_core.media.audio import read_audio
from hps_core.sync import drift
from hps_core.sync.clap import detect_audio_claps, detect_imu_claps, fit_clock, manual_clap


def _strengths(claps) -> list[float | None]:
    return [None if math.isinf(c.strength) else round(c.strength, 2) for c in claps]


def run_sync(video_path: Path, imu_path: Path, out_path: Path, config: Config, log=print) -> dict:

    sync = config.sync
    if sync.video_time >= 0:
        video_claps = [manual_clap(sync.video_time)]
        log(f"video clap given by hand at {sync.video_time:.3f} s")
    else:
        samples, rate = read_audio(video_path)
        log(f"listening for claps in {len(samples) / rate:.1f} s of audio from {video_path}")
        video_claps = detect_audio_claps(samples, rate, min_separation_s=sync.min_separation_s)
        log(f"{len(video_claps)} clap(s) in the audio")

    if Path(imu_path).suffix.lower() == ".npz":
        times_s, hands = read_hand_accelerations(Path(imu_path))
    else:
        model = load_body_model(config.body)
        motion = load_imu(imu_path, model, fps=config.capture.fps, bvh_skeleton=config.imu.bvh_skeleton)
        times_s, hands = motion.times_s, None
    if sync.imu_frame >= 0:
        if sync.imu_frame >= len(times_s):
            raise InputError(f"--imu-frame {sync.imu_frame}", f"{imu_path} has only {len(times_s)} frames")
        imu_claps = [manual_clap(times_s[sync.imu_frame])]
        log(f"IMU clap given by hand at frame {sync.imu_frame}")
    else:
        if hands is None:
            hands = hand_accelerations(model, motion)
        imu_claps = detect_imu_claps(times_s, hands, min_separation_s=sync.min_separation_s)
        log(f"{len(imu_claps)} clap(s) in the hand accelerations of {imu_path}")

    fit = fit_clock(
        video_claps,
        imu_claps,
        drift_ms_per_hour=sync.drift_ms_per_hour,
        video_source=f"{video_path} (audio)",
        imu_source=f"{imu_path} (hands)",
    )
    drift_assumed = len(fit.pairs) == 1
    if drift_assumed:
        log(
            f"one clap pair: the drift cannot be measured, so the expected {sync.drift_ms_per_hour:g} ms/h "
            "(sync.drift_ms_per_hour) is used; clap again near the end for a measured one"
        )
    result = {
        "mapping": "imu_time = offset_s + scale * video_time",
        "offset_s": fit.offset_s,
        "scale": fit.scale,
        "drift_ms_per_hour": fit.drift_ms_per_hour,
        "drift_assumed": drift_assumed,
        "video_claps_s": [c.time_s for c in video_claps],
        "video_clap_strength_db": _strengths(video_claps),
        "imu_claps_s": [c.time_s for c in imu_claps],
        "imu_clap_strength_db": _strengths(imu_claps),
        "pairs": [list(p) for p in fit.pairs],
        "residuals_ms": [r * 1000.0 for r in fit.residuals_s],
        "video": str(video_path),
        "imu": str(imu_path),
        "manual": {
            "video_time": sync.video_time if sync.video_time >= 0 else None,
            "imu_frame": sync.imu_frame if sync.imu_frame >= 0 else None,
        },
    }
    write_atomic(out_path, json.dumps(result, indent=2) + "\n")
    log(
        f"wrote {out_path}: offset {fit.offset_s:.4f} s, drift {fit.drift_ms_per_hour:.1f} ms/h, "
        f"{len(fit.pairs)} clap pair(s)"
    )
    return result


def read_hand_accelerations(path: Path):
    """(T,) IMU times and (T, H, 3) hand accelerations (m/s^2, world frame) of a
    hand-acceleration NPZ: ``times_s`` and ``hand_acceleration``, the IMU reduced to what
    the clap sync uses (for recordings whose suit export is elsewhere, and for tests)."""

    try:
        with np.load(path, allow_pickle=False) as z:
            times, hands = np.asarray(z["times_s"], np.float64), np.asarray(z["hand_acceleration"], np.float64)
    except FileNotFoundError:
        raise InputError(path, "IMU file does not exist") from None
    except KeyError as exc:
        raise InputError(path, f"a hand-acceleration NPZ needs times_s and hand_acceleration ({exc})") from None
    except (ValueError, OSError) as exc:
        raise InputError(path, f"not a readable .npz: {exc}") from None
    if times.ndim != 1 or hands.shape[:1] != times.shape or hands.ndim != 3 or hands.shape[2] != 3 or len(times) < 2:
        raise InputError(path, f"times_s {times.shape} and hand_acceleration {hands.shape} are not (T,) and (T, H, 3)")
    if not (np.all(np.diff(times) > 0) and np.isfinite(hands).all()):
        raise InputError(path, "times_s must increase and hand_acceleration be finite")
    return times, hands


def write_drift_report(sync_path: Path, log=print) -> Path:
    """``drift_report.json`` and ``.png`` beside ``sync_path``, from its matched claps
    (:mod:`hps_core.sync.drift`): the drift after a sync on the first clap, and its rate."""

    data = read_json(sync_path, "sync")
    pairs = data.get("pairs") if isinstance(data, dict) else None
    if not isinstance(pairs, list):
        raise InputError(sync_path, "has no clap pairs (not a sync.json from `hps sync`)")
    report = drift.drift_report(pairs, source=str(sync_path))
    out, png = drift.write_drift_report(
        report,
        Path(sync_path).with_name("drift_report.json"),
        title=f"clock drift over {report.duration_min:.0f} min, {len(pairs)} claps",
    )
    log(
        f"wrote {out} and {png.name}: {report.drift_ms_per_hour:.1f} ms/h after a sync on the first clap "
        f"({report.max_drift_ms:.1f} ms at most, {report.residual_ms:.2f} ms RMS about the line)"
    )
    return out


def run_capture(capture, log=print) -> Path:
    video = capture.input("headcam")
    imu = capture.input("imu")
    out = capture.output("sync")
    digest = capture.config.digest("capture", "body", "imu", "sync")
    if capture.is_up_to_date(out, [video, imu], digest):
        log(f"{out} is up to date")
        return out
    run_sync(video, imu, out, capture.config, log=log)
    capture.mark_done(out, digest)
    return out
