"""``hps sync``: the clock mapping between the head-camera video and the IMU suit,
from claps, written to ``work/sync.json``::

    {"mapping": "imu_time = offset_s + scale * video_time",
     "offset_s": ..., "scale": ..., "drift_ms_per_hour": ...,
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

from hps_core.body import load_body_model
from hps_core.capture import write_atomic
from hps_core.clap import detect_audio_claps, detect_imu_claps, fit_clock, manual_clap
from hps_core.config import Config
from hps_core.errors import InputError
from hps_core.imu_source import hand_accelerations, load_imu


def _strengths(claps) -> list[float | None]:
    return [None if math.isinf(c.strength) else round(c.strength, 2) for c in claps]


def run_sync(video_path: Path, imu_path: Path, out_path: Path, config: Config, log=print) -> dict:
    from hps_core.audio import read_audio

    sync = config.sync
    if sync.video_time >= 0:
        video_claps = [manual_clap(sync.video_time)]
        log(f"video clap given by hand at {sync.video_time:.3f} s")
    else:
        samples, rate = read_audio(video_path)
        log(f"listening for claps in {len(samples) / rate:.1f} s of audio from {video_path}")
        video_claps = detect_audio_claps(samples, rate, min_separation_s=sync.min_separation_s)
        log(f"{len(video_claps)} clap(s) in the audio")

    model = load_body_model(config.body)
    motion = load_imu(imu_path, model, fps=config.capture.fps, bvh_skeleton=config.imu.bvh_skeleton)
    if sync.imu_frame >= 0:
        if sync.imu_frame >= len(motion.times_s):
            raise InputError(f"--imu-frame {sync.imu_frame}", f"{imu_path} has only {len(motion.times_s)} frames")
        imu_claps = [manual_clap(motion.times_s[sync.imu_frame])]
        log(f"IMU clap given by hand at frame {sync.imu_frame}")
    else:
        hands = hand_accelerations(model, motion)
        imu_claps = detect_imu_claps(motion.times_s, hands, min_separation_s=sync.min_separation_s)
        log(f"{len(imu_claps)} clap(s) in the hand accelerations of {imu_path}")

    fit = fit_clock(video_claps, imu_claps, video_source=f"{video_path} (audio)", imu_source=f"{imu_path} (hands)")
    result = {
        "mapping": "imu_time = offset_s + scale * video_time",
        "offset_s": fit.offset_s, "scale": fit.scale, "drift_ms_per_hour": fit.drift_ms_per_hour,
        "video_claps_s": [c.time_s for c in video_claps], "video_clap_strength_db": _strengths(video_claps),
        "imu_claps_s": [c.time_s for c in imu_claps], "imu_clap_strength_db": _strengths(imu_claps),
        "pairs": [list(p) for p in fit.pairs], "residuals_ms": [r * 1000.0 for r in fit.residuals_s],
        "video": str(video_path), "imu": str(imu_path),
        "manual": {"video_time": sync.video_time if sync.video_time >= 0 else None,
                   "imu_frame": sync.imu_frame if sync.imu_frame >= 0 else None},
    }
    write_atomic(out_path, json.dumps(result, indent=2) + "\n")
    log(f"wrote {out_path}: offset {fit.offset_s:.4f} s, drift {fit.drift_ms_per_hour:.1f} ms/h, "
        f"{len(fit.pairs)} clap pair(s)")
    return result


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
