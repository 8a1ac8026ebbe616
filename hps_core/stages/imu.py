"""``hps imu``: the IMU recording as body-model poses on the video clock, with
contact and sitting labels, written to ``work/imu.npz``.

The output holds:

- ``pose`` (F, 24, 3) and ``trans`` (F, 3): the motion at every video frame;
- ``contacts`` (F, 5) bool, for the vertex sets in VERTEX_SET_NAMES order (left heel,
  left toe, right heel, right toe, hips), the hips set being the sitting label;
- ``sitting`` (F,) bool;
- ``frame_times`` (F,) video times in seconds and ``imu_times`` (F,) the IMU times
  they map to (``imu_time = offset_s + scale * video_time``, from ``sync.json``);
- ``valid`` (F,) whether the IMU recording covers the frame;
- ``body_model``, ``source``, ``contact_source`` and ``fps``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hps_core.atomic import atomic_path
from hps_core.body import load_body_model
from hps_core.config import Config
from hps_core.errors import InputError, read_json
from hps_core.imu.contacts import ContactConfig, contact_labels, detect_foot_contacts, detect_sitting
from hps_core.imu.resample import resample_motion
from hps_core.imu.source import load_imu
from hps_core.media.audio import video_frame_times


def read_sync(path: Path | None) -> tuple[float, float]:
    """(offset_s, scale) of ``imu_time = offset_s + scale * video_time``; (0, 1) without a file."""
    if path is None:
        return 0.0, 1.0
    data = read_json(path, "sync")
    try:
        offset, scale = float(data["offset_s"]), float(data["scale"])
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(path, f"not a sync file (needs offset_s and scale): {exc}") from None
    if not (np.isfinite(offset) and np.isfinite(scale) and 0.9 < scale < 1.1):
        raise InputError(path, f"implausible clock mapping offset_s={offset}, scale={scale}")
    return offset, scale


def video_times(
    video: Path | None, fps: float, imu_span: tuple[float, float], offset: float, scale: float
) -> tuple[np.ndarray, float]:
    """(F,) video frame times and the frame rate: the video's own frames when there is
    a video, else frames at ``fps`` over the part of the IMU recording after video time 0."""
    if video is not None:
        return video_frame_times(video)
    end = (imu_span[1] - offset) / scale
    if end <= 0:
        raise InputError("sync", "the IMU recording ends before video time 0")
    return np.arange(int(np.floor(end * fps)) + 1) / fps, fps


def run_imu(
    imu_path: Path,
    out_path: Path,
    config: Config,
    sync_path: Path | None = None,
    video_path: Path | None = None,
    log=print,
) -> dict:
    model = load_body_model(config.body)
    log(f"reading and retargeting {imu_path} onto {model.name}")
    motion = load_imu(imu_path, model, fps=config.capture.fps, bvh_skeleton=config.imu.bvh_skeleton)
    offset, scale = read_sync(sync_path)
    if sync_path is None:
        log("no sync.json: assuming the IMU and the video start together (run `hps sync` first)")
    frame_times, fps = video_times(
        video_path, config.capture.fps, (motion.times_s[0], motion.times_s[-1]), offset, scale
    )
    imu_times = offset + scale * frame_times
    log(
        f"resampling {len(motion.times_s)} IMU samples at {motion.rate:.2f} Hz onto {len(frame_times)} frames "
        f"at {fps:.3f} fps"
    )
    res = resample_motion(motion.times_s, motion.pose, motion.trans, imu_times, motion.foot_contacts)
    if not res.valid.any():
        raise InputError(imu_path, "the recording does not overlap the video at all with this sync")
    cc = ContactConfig(
        height_tol=config.imu.contact_height,
        speed_tol=config.imu.contact_speed,
        sit_delta1=config.imu.sit_delta1,
        sit_delta2=config.imu.sit_delta2,
        smooth=config.imu.smooth_frames,
    )
    if res.flags is not None:
        foot, contact_source = res.flags, "recording"
    else:
        foot, contact_source = detect_foot_contacts(model, res.pose, res.trans, fps, cc), "detector"
    sitting = detect_sitting(model, res.pose, res.trans, cc)
    result = dict(
        pose=res.pose.astype(np.float32),
        trans=res.trans.astype(np.float32),
        contacts=contact_labels(foot, sitting),
        sitting=sitting,
        frame_times=frame_times,
        imu_times=imu_times,
        valid=res.valid,
        fps=np.float64(fps),
        body_model=np.array(model.name),
        source=np.array(str(imu_path)),
        source_format=np.array(motion.format),
        contact_source=np.array(contact_source),
    )
    with atomic_path(out_path) as tmp:
        np.savez_compressed(tmp, **result)
    log(
        f"wrote {out_path}: {len(frame_times)} frames, {int(res.valid.sum())} covered by the IMU, "
        f"contacts from the {contact_source}, {int(sitting.sum())} sitting frames"
    )
    return result


def run_capture(capture, log=print) -> Path:
    """The capture-folder form: inputs from the capture, output ``work/imu.npz``, skipped
    when it is up to date."""
    imu_path = capture.input("imu")
    video = capture.find_input("headcam")
    sync = capture.output("sync")
    sync = sync if sync.exists() else None
    out = capture.output("imu")
    inputs = [p for p in (imu_path, video, sync) if p is not None]
    if imu_path.name.endswith("_pose.txt"):
        inputs.append(imu_path.with_name(imu_path.name[: -len("_pose.txt")] + "_trans.txt"))
    digest = capture.config.digest("capture", "body", "imu")
    if capture.is_up_to_date(out, inputs, digest):
        log(f"{out} is up to date")
        return out
    run_imu(imu_path, out, capture.config, sync_path=sync, video_path=video, log=log)
    capture.mark_done(out, digest)
    return out
