"""Video files without Blender: the head-camera frames, the audio clip under a frame
range, MP4s joined without re-encoding (the audio muxed in), and the split-screen
composition of rendered views beside the real, undistorted frames.

The renderer draws the views; everything it writes goes through here.
"""

from __future__ import annotations

import bisect
import itertools
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from hps_core.geometry.camera import Camera, remap_maps
from hps_core.media.audio import _origin_s, video_frame_times


def read_frames(video: Path, first: int, count: int):
    """Yield ``count`` RGB frames (H, W, 3) uint8 of ``video`` from frame ``first`` on,
    then None past its end."""
    import av  # PyAV: heavy, and only for reading  # noqa: PLC0415

    container = av.open(str(video))
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        index = 0
        for frame in container.decode(stream):
            if count == 0:
                return
            if index >= first:
                yield frame.to_ndarray(format="rgb24")
                count -= 1
            index += 1
    finally:
        container.close()
    for _ in range(count):
        yield None


def video_pts(video: Path) -> list[int] | None:
    """The presentation timestamps of the video stream's frames, sorted (frame index ->
    pts), from its packets without decoding; None when the packets carry none."""
    import av  # PyAV: heavy, and only for reading  # noqa: PLC0415

    with av.open(str(video)) as container:
        stream = container.streams.video[0]
        pts = [p.pts for p in container.demux(stream) if p.size > 0]
    return None if any(p is None for p in pts) else sorted(pts)


def frames_at(video: Path, indices, pts: list[int] | None = None, gap: int = 120) -> Iterator[tuple[int, np.ndarray]]:
    """(frame index, (H, W, 3) RGB uint8) of the frames at ``indices``, in index order, as
    the video decodes them from its start (``hps_core.stages.localize.video_frames``) but
    without decoding from the start: each stretch of wanted frames (wanted frames more
    than ``gap`` apart start a new one) is decoded from the keyframe at or before it, by a
    seek. ``pts``: ``video_pts(video)``, when the caller has it. A file whose packets carry
    no timestamps is decoded from its start. Indices past the end are not yielded."""
    import av  # PyAV: heavy, and only for reading  # noqa: PLC0415

    wanted = sorted({int(i) for i in indices})
    if not wanted:
        return
    pts = video_pts(video) if pts is None else pts
    with av.open(str(video)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        if pts is None:  # no timestamps to seek by: decode from the start
            todo = set(wanted)
            for i, frame in enumerate(container.decode(stream)):
                if i in todo:
                    yield i, frame.to_ndarray(format="rgb24")
                if i >= wanted[-1]:
                    return
            return

        def index_of(frame) -> int | None:
            i = bisect.bisect_left(pts, frame.pts) if frame.pts is not None else len(pts)
            return i if i < len(pts) and pts[i] == frame.pts else None

        pos = 0
        while pos < len(wanted) and wanted[pos] < len(pts):
            target, back = wanted[pos], 0
            while True:  # seek to the keyframe at or before the target (a container may land after it)
                container.seek(int(pts[max(0, target - back)]), stream=stream, backward=True, any_frame=False)
                frames = container.decode(stream)
                first = next(frames, None)
                landed = None if first is None else index_of(first)
                if target - back <= 0 or (landed is not None and landed <= target):
                    break
                back = max(1, 2 * back)
            if first is None:
                return
            for frame in itertools.chain([first], frames):
                i = index_of(frame)
                if i is None or i < wanted[pos]:
                    continue
                while pos < len(wanted) and wanted[pos] < i:  # not in the decoded stream
                    pos += 1
                if pos < len(wanted) and wanted[pos] == i:
                    yield i, frame.to_ndarray(format="rgb24")
                    pos += 1
                if pos == len(wanted) or wanted[pos] - i > gap:
                    break
            else:
                return  # the video ended


def undistort_maps(camera: Camera, size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """``cv2.remap`` maps that undistort a frame of ``camera`` onto the pinhole of the same
    focal lengths and principal point (the one a virtual view of it uses; the central focal
    length for OCAM), or None for a camera without distortion. ``size``: the frames'
    (width, height) when they differ from the calibration's (the pinhole is scaled to them).
    Where ``camera`` does not see a pinhole ray the maps point outside the frame."""
    if camera.model != "OCAM" and not np.any(camera.dist):
        return None
    w, h = size or (camera.width, camera.height)
    sx, sy = w / camera.width, h / camera.height
    fx, fy, cx, cy = (camera.focal, camera.focal, *camera.params[:2]) if camera.model == "OCAM" else camera.params[:4]
    pinhole = Camera("PINHOLE", w, h, np.array([fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5]))
    map_x, map_y = remap_maps(pinhole, camera)  # in the calibration's pixels
    return (map_x + 0.5) * sx - 0.5, (map_y + 0.5) * sy - 0.5


def compose_split(
    out: Path,
    video: Path,
    first: int,
    frames: int,
    fps: float,
    width: int,
    height: int,
    left: Callable[[int], Path],
    right: Callable[[int], Path],
    undistort: Camera | None = None,
    done: Callable[[int, float], None] = lambda i, t0: None,
) -> Path:
    """``out``: an H.264 video (no audio) of three ``width`` x ``height`` panels a frame:
    the image ``left(k)`` | frame k of ``video``, undistorted through ``undistort`` when
    given (black past the video's end) | the image ``right(k)``, for k in
    ``first..first + frames - 1``, labelled (:data:`SPLIT_LABELS`). ``done(i, t0)`` after
    each of them."""
    import av  # PyAV: heavy, and only for writing  # noqa: PLC0415

    maps = False  # not yet known
    t0 = time.perf_counter()
    container = av.open(str(out), mode="w")
    try:
        stream = container.add_stream("libx264", rate=fps_fraction(fps))
        stream.width, stream.height, stream.pix_fmt = 3 * width, height, "yuv420p"
        stream.options = {"preset": "veryfast", "crf": "20", "bf": "0"}
        canvas = np.zeros((height, 3 * width, 3), np.uint8)
        for i, real in enumerate(read_frames(video, first, frames)):
            k = first + i
            canvas[:, :width] = read_png(left(k), (width, height))
            if real is None:  # the video is shorter than the motion
                canvas[:, width : 2 * width] = 0
            else:
                if maps is False:
                    maps = None if undistort is None else undistort_maps(undistort, (real.shape[1], real.shape[0]))
                if maps is not None:
                    real = cv2.remap(real, maps[0], maps[1], cv2.INTER_LINEAR)
                canvas[:, width : 2 * width] = cv2.resize(real, (width, height), interpolation=cv2.INTER_AREA)
            canvas[:, 2 * width :] = read_png(right(k), (width, height))
            label_panels(canvas, width, height)
            for packet in stream.encode(av.VideoFrame.from_ndarray(canvas, format="rgb24")):
                container.mux(packet)
            done(i + 1, t0)
        for packet in stream.encode():
            container.mux(packet)
    finally:
        container.close()
    return out


SPLIT_LABELS = ("follow camera", "head camera (undistorted)", "scene from the estimated camera")


def label_panels(canvas: np.ndarray, width: int, height: int) -> None:
    """Name the three views in their top-left corners (panels under 200 px high stay bare)."""
    if height < 200:
        return
    scale = height / 720.0
    for i, text in enumerate(SPLIT_LABELS):
        org = (i * width + int(12 * scale) + 4, int(30 * scale) + 8)
        for colour, thick in (((0, 0, 0), 4), ((255, 255, 255), 1)):
            cv2.putText(canvas, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thick, cv2.LINE_AA)


def read_png(path: Path, size: tuple[int, int]) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise RuntimeError(f"Blender did not write {path}")
    if (image.shape[1], image.shape[0]) != size:
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def fps_fraction(fps: float):
    """A frame rate as a Fraction: 30000/1001 for 29.97..., 30 for 30.0."""
    for den in (1, 1001):
        num = fps * den
        if abs(num - round(num)) < 1e-3 * den:
            return Fraction(int(round(num)), den)
    return Fraction(fps).limit_denominator(100000)


# -- audio and the MP4 ---------------------------------------------------------------------


@dataclass
class AudioClip:
    """(C, N) float32 planar samples at ``rate`` Hz in the channel ``layout``."""

    samples: np.ndarray
    rate: int
    layout: str

    @property
    def seconds(self) -> float:
        return self.samples.shape[1] / self.rate


def audio_clip(video: Path, first: int, last: int, fps: float) -> AudioClip | None:
    """The sound of ``video`` under its frames ``first..last``, from the first frame's
    time to one frame past the last (silence where the track has none); None when the
    file has no audio stream."""
    import av  # PyAV: heavy, and only for reading  # noqa: PLC0415

    times, _ = video_frame_times(video)
    t0 = float(times[first]) if first < len(times) else first / fps
    t1 = t0 + (last - first + 1) / fps
    container = av.open(str(video))
    try:
        if not container.streams.audio:
            return None
        stream = container.streams.audio[0]
        rate = int(stream.codec_context.sample_rate or stream.rate)
        layout = stream.codec_context.layout.name
        resampler = av.AudioResampler(format="fltp", layout=layout, rate=rate)
        origin = _origin_s(container)
        chunks, start, count = [], None, 0
        for frame in container.decode(stream):
            if start is None:
                start = float(frame.time) - origin if frame.time is not None else 0.0
            if start + count / rate > t1 + 0.1:
                break
            frame.pts = None  # one continuous stream for the resampler
            for out in resampler.resample(frame):
                chunks.append(out.to_ndarray())
                count += chunks[-1].shape[1]
        for out in resampler.resample(None):
            chunks.append(out.to_ndarray())
    finally:
        container.close()
    if not chunks:
        return None
    samples = np.concatenate(chunks, axis=1).astype(np.float32)
    a, b = int(round((t0 - start) * rate)), int(round((t1 - start) * rate))
    clip = np.zeros((samples.shape[0], max(0, b - a)), np.float32)
    lo, hi = max(a, 0), min(b, samples.shape[1])
    if hi > lo:
        clip[:, lo - a : hi - a] = samples[:, lo:hi]
    return AudioClip(clip, rate, layout)


def write_mp4(segments: list[Path], out: Path, audio: AudioClip | None = None) -> None:
    """``out``: the video streams of the MP4 ``segments`` one after another (copied, not
    re-encoded; they share their codec settings and have no B-frames) and ``audio``
    encoded as AAC."""
    import av  # PyAV: heavy, and only for writing  # noqa: PLC0415

    dst = av.open(str(out), mode="w", format="mp4", options={"movflags": "+faststart"})
    try:
        with av.open(str(segments[0])) as src:  # every stream before the first packet
            vout = dst.add_stream_from_template(src.streams.video[0])
        aout = None
        if audio is not None and audio.samples.shape[1]:
            aout = dst.add_stream("aac", rate=audio.rate, layout=audio.layout)
        offset_s = 0.0
        for seg in segments:
            with av.open(str(seg)) as src:
                vin = src.streams.video[0]
                tb = vin.time_base
                shift = int(round(offset_s / tb))
                end = shift
                for packet in src.demux(vin):
                    if packet.dts is None:  # the demuxer's end-of-stream flush
                        continue
                    packet.pts += shift
                    packet.dts += shift
                    end = max(end, packet.pts + (packet.duration or 0))
                    packet.stream = vout
                    dst.mux(packet)
                offset_s = float(end * tb)
        if aout is not None:
            step = 1024
            for i in range(0, audio.samples.shape[1], step):
                frame = av.AudioFrame.from_ndarray(
                    np.ascontiguousarray(audio.samples[:, i : i + step]), format="fltp", layout=audio.layout
                )
                frame.sample_rate = audio.rate
                frame.pts, frame.time_base = i, Fraction(1, audio.rate)
                for packet in aout.encode(frame):
                    dst.mux(packet)
            for packet in aout.encode():
                dst.mux(packet)
    finally:
        dst.close()
