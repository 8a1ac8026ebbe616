"""The head camera's images: a distorted camera rendered as a wide pinhole view and
remapped through the camera model, and the H.264 video with its audio track.

Blender renders pinhole images only. :func:`covering_pinhole` picks the pinhole
camera, with the same centre of projection and axes, whose view covers every ray of
the distorted camera at no less than its central sampling density;
:func:`distortion_maps` then gives, for each pixel of the distorted image, where to
sample the pinhole render (``cv2.remap``). Any model of :mod:`hps_core.geometry.camera` works
this way, fisheye included, up to a 170-degree field of view.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from hps_core.atomic import atomic_path
from hps_core.geometry.camera import Camera, remap_maps


@dataclass
class Pinhole:
    width: int
    height: int
    f: float  # focal length in pixels; the principal point is the image centre

    @property
    def K(self) -> np.ndarray:
        return self.camera.K

    @property
    def camera(self) -> Camera:
        return Camera("PINHOLE", self.width, self.height, [self.f, self.f, (self.width - 1) / 2, (self.height - 1) / 2])


def covering_pinhole(camera: Camera, oversample: float = 1.0, max_side: int = 4096) -> Pinhole:
    """The centred pinhole whose view holds every pixel ray of ``camera``."""
    w, h = camera.width, camera.height
    border = np.concatenate(
        [
            np.stack([np.linspace(0, w - 1, 64), np.zeros(64)], 1),
            np.stack([np.linspace(0, w - 1, 64), np.full(64, h - 1)], 1),
            np.stack([np.zeros(64), np.linspace(0, h - 1, 64)], 1),
            np.stack([np.full(64, w - 1), np.linspace(0, h - 1, 64)], 1),
        ]
    )
    rays = camera.pixel_rays(border)
    if (rays[:, 2] <= np.cos(np.radians(85))).any():
        raise ValueError("the camera sees beyond 170 degrees; a pinhole render cannot cover it")
    xy = np.abs(rays[:, :2] / rays[:, 2:3]).max(axis=0) * 1.01
    f = camera.focal * oversample  # the distorted camera's central density
    width = int(np.ceil(2 * xy[0] * f)) | 1
    height = int(np.ceil(2 * xy[1] * f)) | 1
    scale = min(1.0, max_side / max(width, height))
    return Pinhole(int(width * scale) | 1, int(height * scale) | 1, f * scale)


def distortion_maps(camera: Camera, pinhole: Pinhole) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 maps for ``cv2.remap``: the pinhole pixel each camera pixel sees
    (the inverse direction is :func:`hps_core.geometry.splat.undistortion_maps`)."""
    return remap_maps(camera, pinhole.camera)


def distort(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The distorted camera's image from a pinhole render (bilinear; area-averaged when
    the pinhole render is denser than the camera)."""
    return cv2.remap(image, maps[0], maps[1], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def write_video(
    path: Path, frames, fps: Fraction, audio: np.ndarray | None = None, audio_rate: int = 48000, crf: int = 20
) -> int:
    """Write (H, W, 3) uint8 RGB ``frames`` (an iterable) as H.264 in an MP4, with an AAC
    mono ``audio`` track (N,) in [-1, 1] starting at time 0. Atomic. Returns the frame count."""
    import av  # PyAV: heavy  # noqa: PLC0415

    count = 0
    with atomic_path(Path(path)) as tmp:
        out = av.open(str(tmp), "w", format="mp4")
        try:
            stream = None
            for frame in frames:
                if stream is None:
                    stream = out.add_stream("libx264", rate=fps)
                    stream.height, stream.width = frame.shape[:2]
                    stream.pix_fmt = "yuv420p"
                    stream.options = {"crf": str(crf), "preset": "veryfast"}
                    sound = None
                    if audio is not None:
                        sound = out.add_stream("aac", rate=audio_rate, layout="mono")
                        sound.bit_rate = 192000
                vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
                vf.pts = count
                out.mux(stream.encode(vf))
                count += 1
            if stream is None:
                raise ValueError("no frames to write")
            out.mux(stream.encode())
            if audio is not None:
                samples = np.asarray(audio, dtype=np.float32)
                for k in range(0, len(samples), 1024):
                    af = av.AudioFrame.from_ndarray(samples[None, k : k + 1024], format="fltp", layout="mono")
                    af.sample_rate, af.pts, af.time_base = audio_rate, k, Fraction(1, audio_rate)
                    out.mux(sound.encode(af))
                out.mux(sound.encode())
        finally:
            out.close()
    return count
