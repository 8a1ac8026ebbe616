"""A video file's sound and frame times, decoded with PyAV (which bundles ffmpeg).

The clap sync needs the head camera's audio track and, to put a clap on the master
clock (the video frame index), the presentation time of every video frame.

Time 0, for both functions here, is the file's start: ffmpeg's format ``start_time``,
the earliest start of any of its streams (0 for nearly every MP4 or MOV from a camera;
an MPEG-TS may start anywhere). Audio sample ``i`` returned by :func:`read_audio` is at
``i / rate`` seconds on that clock, and frame ``k`` of :func:`video_frame_times` at
``times[k]``, so an audio time and a frame time compare directly.

PyAV is imported inside the functions, so that ``hps_core`` imports without it.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from hps_core.errors import InputError, require_file

# Forward jumps in the audio timestamps larger than this are gaps (a dropped packet), and
# are filled with silence so that later samples keep their time. Smaller ones are the
# rounding of coarse time bases (Matroska counts milliseconds).
AUDIO_GAP_S = 0.002

# Silence in each of ffmpeg's sample formats, by the name of its packed form.
_SAMPLE_DTYPES = {
    "u8": (np.uint8, 128),
    "s16": (np.int16, 0),
    "s32": (np.int32, 0),
    "s64": (np.int64, 0),
    "flt": (np.float32, 0.0),
    "dbl": (np.float64, 0.0),
}


def open_media(path: str | os.PathLike):
    """The PyAV container of a video or audio file; an input error naming it otherwise."""
    import av  # PyAV: heavy  # noqa: PLC0415

    path = Path(path)
    require_file(path)
    try:
        return av.open(str(path))
    except (av.FFmpegError, OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot be opened as a video: {exc}") from None


def _origin_s(container) -> float:
    """The file's start time in seconds (see the module docstring)."""
    import av  # PyAV: heavy  # noqa: PLC0415

    start = container.start_time
    return float(Fraction(start, av.time_base)) if start is not None else 0.0


def _silence_like(frame, samples: int):
    """An audio frame of ``samples`` samples of silence in ``frame``'s format, layout and rate."""
    import av  # PyAV: heavy  # noqa: PLC0415

    fmt = frame.format
    dtype, zero = _SAMPLE_DTYPES[fmt.packed.name]
    channels = len(frame.layout.channels)
    shape = (channels, samples) if fmt.is_planar else (1, samples * channels)
    silent = av.AudioFrame.from_ndarray(np.full(shape, zero, dtype=dtype), format=fmt.name, layout=frame.layout.name)
    silent.sample_rate = frame.sample_rate
    return silent


def read_audio(path: str | os.PathLike, target_rate: int | None = None) -> tuple[np.ndarray, float]:
    """The audio track of a video, mixed to mono.

    Returns samples (N,) float32 in [-1, 1] and their rate in Hz (``target_rate`` when
    given, else the stream's own). Sample ``i`` is at ``i / rate`` seconds after the
    file's start (see the module docstring): an audio track that starts later than the
    file is preceded by silence, samples before the file's start are dropped, and gaps
    in the track's timestamps are filled with silence.

    InputError naming the file when it does not exist, cannot be opened or decoded, or
    has no audio stream.
    """
    import av  # PyAV: heavy  # noqa: PLC0415

    path = Path(path)
    container = open_media(path)
    try:
        if not container.streams.audio:
            raise InputError(path, "has no audio stream (the clap sync needs the head camera's sound)")
        stream = container.streams.best("audio") or container.streams.audio[0]
        in_rate = stream.codec_context.sample_rate or stream.rate
        if not in_rate:
            raise InputError(path, "the audio stream has no sample rate")
        rate = int(target_rate) if target_rate else int(in_rate)
        if rate <= 0:
            raise ValueError(f"target_rate must be positive, got {target_rate}")
        origin = _origin_s(container)
        resampler = av.AudioResampler(format="flt", layout="mono", rate=rate)

        chunks: list[np.ndarray] = []
        start_s: float | None = None  # time of the first input sample, file clock
        fed_s = 0.0  # duration fed to the resampler so far, silence included
        try:
            for frame in container.decode(stream):
                if frame.samples == 0:
                    continue
                frame_rate = frame.sample_rate or in_rate
                t = float(frame.time) - origin if frame.time is not None else None
                if start_s is None:
                    if t is None and stream.start_time is not None:
                        t = float(stream.start_time * stream.time_base) - origin
                    start_s = 0.0 if t is None else t
                elif t is not None and t - (start_s + fed_s) > AUDIO_GAP_S:
                    # Through the resampler, so that its buffered samples stay in order.
                    gap = int(round((t - start_s - fed_s) * frame_rate))
                    for out in resampler.resample(_silence_like(frame, gap)):
                        chunks.append(out.to_ndarray().reshape(-1))
                    fed_s += gap / frame_rate
                fed_s += frame.samples / frame_rate
                # The resampler sees one continuous stream: the timestamps are accounted
                # for above, and stamped frames mixed with unstamped silence would upset
                # its own bookkeeping.
                frame.pts = None
                for out in resampler.resample(frame):
                    chunks.append(out.to_ndarray().reshape(-1))
            for out in resampler.resample(None):
                chunks.append(out.to_ndarray().reshape(-1))
        except av.FFmpegError as exc:
            raise InputError(path, f"the audio cannot be decoded: {exc}") from None
    finally:
        container.close()

    if not chunks or start_s is None:
        raise InputError(path, "the audio stream holds no samples")
    samples = np.concatenate(chunks).astype(np.float32, copy=False)
    lead = int(round(start_s * rate))
    if lead > 0:
        samples = np.concatenate([np.zeros(lead, dtype=np.float32), samples])
    elif lead < 0:
        samples = samples[-lead:]
    np.clip(samples, -1.0, 1.0, out=samples)
    return samples, float(rate)


def video_frame_times(path: str | os.PathLike) -> tuple[np.ndarray, float]:
    """Presentation times of the video frames, and the stream's nominal frame rate.

    Returns times (F,) in seconds after the file's start (see the module docstring), in
    presentation order (index = frame index, the product's master clock), and the
    nominal rate in frames per second (29.97002997 for 30000/1001).

    The times are ``pts * time_base`` of the packets, so no frame is decoded. A coarse
    time base (Matroska's 1 ms) rounds a 30000/1001 stream's times by up to half a
    tick; when every frame lies within one tick of a constant-rate grid at the nominal
    rate, the grid's times are returned instead, which is what the rounding hid.

    InputError naming the file when it does not exist, cannot be opened or read, or has
    no video stream or no frames.
    """
    import av  # PyAV: heavy  # noqa: PLC0415

    path = Path(path)
    container = open_media(path)
    try:
        if not container.streams.video:
            raise InputError(path, "has no video stream")
        stream = container.streams.best("video") or container.streams.video[0]
        time_base = stream.time_base
        origin = _origin_s(container)
        nominal = stream.average_rate or stream.guessed_rate or stream.base_rate
        try:
            packets = [p for p in container.demux(stream) if p.size > 0]
            pts = [p.pts for p in packets]
            if any(p is None for p in pts):
                # Raw streams without timestamps in the container: decode for them.
                container.seek(0)
                pts = [f.pts if f.pts is not None else f.best_effort_timestamp for f in container.decode(stream)]
                if any(p is None for p in pts):
                    raise InputError(path, "the video frames carry no timestamps")
        except av.FFmpegError as exc:
            raise InputError(path, f"the video cannot be read: {exc}") from None
    finally:
        container.close()

    if not pts or time_base is None:
        raise InputError(path, "the video stream holds no frames")
    ticks = np.sort(np.array(pts, dtype=np.int64))
    times = ticks * float(time_base) - origin
    fps = float(nominal) if nominal else (1.0 / float(np.median(np.diff(times))) if len(times) > 1 else 0.0)
    if fps > 0 and len(times) > 1:
        index = np.round((times - times[0]) * fps)
        grid_offset = float(np.mean(times - index / fps))
        grid = grid_offset + index / fps
        error = np.abs(times - grid).max()
        if len(np.unique(index)) == len(index) and 1e-9 < error <= float(time_base) + 1e-9:
            times = grid
    return times, fps
