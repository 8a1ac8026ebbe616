"""A video file's summary for ``hps inspect``: container, codec, size, rate, frames, audio.

Nothing is decoded. The frame count is the stream's own count where the container keeps one
(MP4, MOV, AVI), else the number of video packets (one per frame, e.g. Matroska). The
duration is the video stream's: from its header, else from the packets' timestamps (first
presentation time to the end of the last frame), else frames / fps. The rate is the nominal
one (29.97002997 for 30000/1001), as :func:`hps_core.media.audio.video_frame_times` gives it.

PyAV is imported inside the functions, so that ``hps_core`` imports without it.
"""

from __future__ import annotations

import os
from pathlib import Path

from hps_core.errors import InputError
from hps_core.media.audio import open_media

VIDEO_SUFFIXES = (".mp4", ".mov", ".mkv", ".avi")


def _container_name(format_name: str, suffix: str) -> str:
    """ffmpeg's name for the container: the one that matches the suffix ("mp4" out of
    "mov,mp4,m4a,3gp,3g2,mj2"), else its first."""
    names = [n for n in format_name.split(",") if n]
    ext = suffix.lower().lstrip(".")
    return ext if ext in names else (names[0] if names else "?")


def _count_packets(container, stream) -> tuple[int, float | None]:
    """Frames (video packets with data) of ``stream`` and the span of their presentation
    times in seconds, end of the last frame included (None without timestamps)."""
    frames = 0
    first = end = None
    for packet in container.demux(stream):
        if packet.size == 0:
            continue  # the demuxer's flush packet
        frames += 1
        if packet.pts is None:
            continue
        stop = packet.pts + (packet.duration or 0)
        first = packet.pts if first is None else min(first, packet.pts)
        end = stop if end is None else max(end, stop)
    if first is None or stream.time_base is None or end <= first:
        return frames, None
    return frames, float((end - first) * stream.time_base)


def summarize_video(path: str | os.PathLike) -> dict:
    """The container, video stream and audio stream of a video file.

    Returns {"file", "format": "video", "container", "codec", "width", "height", "fps",
    "frames", "duration_s", "audio", "audio_codec", "audio_rate", "audio_channels"}; the
    audio fields are None when there is no audio stream. InputError naming the file when it
    does not exist, is empty, is not a video ffmpeg can open, or has no video stream.
    """
    import av  # PyAV: heavy  # noqa: PLC0415

    path = Path(path)
    container = open_media(path)
    try:
        if not container.streams.video:
            raise InputError(path, "has no video stream")
        stream = container.streams.best("video") or container.streams.video[0]
        ctx = stream.codec_context
        nominal = stream.average_rate or stream.guessed_rate or stream.base_rate
        fps = float(nominal) if nominal else None
        frames = int(stream.frames or 0)
        duration = None
        if stream.duration is not None and stream.time_base is not None and stream.duration > 0:
            duration = float(stream.duration * stream.time_base)
        if frames <= 0 or duration is None:
            try:
                counted, span = _count_packets(container, stream)
            except av.FFmpegError as exc:
                raise InputError(path, f"the video cannot be read: {exc}") from None
            if frames <= 0:
                frames = counted
            if duration is None:
                duration = span
        if duration is None and fps:
            duration = frames / fps
        if frames <= 0:
            raise InputError(path, "the video stream holds no frames")

        audio = container.streams.best("audio") or (container.streams.audio[0] if container.streams.audio else None)
        audio_ctx = audio.codec_context if audio is not None else None
        audio_rate = int(audio_ctx.sample_rate or audio.rate or 0) if audio_ctx is not None else 0
        summary = {
            "file": str(path),
            "format": "video",
            "container": _container_name(container.format.name or "", path.suffix),
            "codec": ctx.name,
            "width": int(ctx.width),
            "height": int(ctx.height),
            "fps": fps,
            "frames": frames,
            "duration_s": duration,
            "audio": audio is not None,
            "audio_codec": audio_ctx.name if audio_ctx is not None else None,
            "audio_rate": audio_rate or None,
            "audio_channels": _channels(audio_ctx) if audio_ctx is not None else None,
        }
    finally:
        container.close()
    return summary


def _channels(ctx) -> int | None:
    layout = getattr(ctx, "layout", None)
    count = getattr(layout, "nb_channels", None) if layout is not None else None
    if not count:
        count = getattr(ctx, "channels", None)
    return int(count) if count else None


def format_video_summary(summary: dict) -> str:
    fps = f"{summary['fps']:.3f} fps" if summary["fps"] else "unknown rate"
    duration = f"{summary['duration_s']:.3f} s" if summary["duration_s"] is not None else "unknown duration"
    if summary["audio"]:
        channels = summary["audio_channels"]
        layout = {1: "mono", 2: "stereo"}.get(channels, f"{channels} channels" if channels else "? channels")
        rate = f"{summary['audio_rate']:,} Hz" if summary["audio_rate"] else "? Hz"
        audio = f"{summary['audio_codec']}, {rate}, {layout}"
    else:
        audio = "none"
    lines = [
        f"{summary['file']}",
        f"  format:   video ({summary['container']}, {summary['codec']})",
        f"  size:     {summary['width']} x {summary['height']}",
        f"  frames:   {summary['frames']:,} at {fps} ({duration})",
        f"  audio:    {audio}",
    ]
    return "\n".join(lines)
