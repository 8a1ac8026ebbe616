"""The harsh world of ``hps synth --realism hard``: what a real capture does to the head
camera, the suit's clock and the two streams' coverage, drawn per seed.

``clean`` is the world the product was built on: sharp, evenly lit video, a suit that starts
before the video and runs to its end, one clap. ``hard`` makes what real footage makes hard
(the scene's blank and repeated surfaces are :mod:`hps_core.synth.scene.finishes`, the suit's
errors :class:`hps_core.synth.xsens_export.ImuErrors.hard`, the simulated localizer's
:meth:`hps_core.synth.localization.LocalizationErrors.hard`):

- **lighting**: every room has its own light level (0.35 to 1 of the scanner's), a window
  (the view towards it is up to 2.5 times brighter) and a colour cast (tungsten to
  daylight), with a lens vignette; the database photos keep the scanner's even light, so
  the video and the database never look the same;
- **exposure and gain**: an auto-exposure that chases each room's light with a lag
  (``ae_tau_s``), longer exposures first (up to 0.9 of a frame), then gain; frames over or
  under-exposed while it catches up;
- **motion blur**: the head's rotation during each frame's exposure, rendered as the mean
  of the pinhole view turned along the exposure (the rotation's homography ``K R0^T R(t)
  K^-1``; the translation's parallax over a few milliseconds is left out);
- **rolling shutter**: each row exposed at its own time, 10 to 25 ms from the first row to
  the last (an action camera's readout), so a turning head skews the frame; the true pose
  is the middle row's;
- **sensor noise**: shot noise and read noise, both amplified by the gain;
- **compression**: H.264 at CRF 23 to 28 (the clean world: 20);
- **clocks**: a 29.97 fps camera against the 60 Hz suit, with 10 to 50 ppm of crystal drift;
- **coverage**: the suit starts up to 3 s before or after the video and stops up to 3 s
  before or after it; one clap in a third of the captures, two (start and end) otherwise.

Everything drawn here, and what it made (per-frame blur, exposure, gain, brightness), goes
to ``gt/realism.json``.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import asdict, dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from hps_core.synth.headcam import distort

REALISMS = ("clean", "hard")


@dataclass(frozen=True)
class HeadcamEffects:
    """The head camera's photometric and motion errors (``hard``)."""

    room_light: tuple[float, ...]  # each room's light, relative to the scanner's
    window_yaw: tuple[float, ...]  # each room's window: the heading (radians) that looks into its light
    window_gain: float  # how much brighter the view towards the window is
    colour_cast: tuple[tuple[float, float, float], ...]  # each room's RGB gains
    base_exposure_ms: float  # the exposure at the scanner's light, gain 1
    max_exposure_fraction: float  # of the frame interval
    ae_tau_s: float  # the auto-exposure's time constant
    shot_noise: float  # variance per unit of signal (DN) at gain 1
    read_noise: float  # DN, at gain 1
    vignette: float  # brightness lost at the image corners
    crf: int  # the H.264 quality of the video
    readout_ms: float = 0.0  # the rolling shutter's time from the first row to the last

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Coverage:
    """When the suit records and the claps happen, in video seconds."""

    suit_start_s: float  # negative: the suit starts first
    suit_stop_s: float
    claps_s: tuple[float, ...]


def draw_headcam_effects(rng: np.random.Generator, rooms: int) -> HeadcamEffects:
    """The harsh head camera of one capture."""
    light = tuple(float(x) for x in rng.uniform(0.35, 1.0, rooms))
    kelvin = rng.uniform(2800, 6500, rooms)  # tungsten to daylight; the scanner's photos are 6500
    warm = (6500 - kelvin) / 3700  # 0 daylight .. 1 tungsten
    casts = tuple((float(1 + 0.12 * w), 1.0, float(1 - 0.3 * w)) for w in warm)
    return HeadcamEffects(
        room_light=light,
        window_yaw=tuple(float(x) for x in rng.uniform(-np.pi, np.pi, rooms)),
        window_gain=float(rng.uniform(0.5, 1.5)),
        colour_cast=casts,
        base_exposure_ms=float(rng.uniform(6.0, 12.0)),
        max_exposure_fraction=0.9,
        ae_tau_s=float(rng.uniform(0.4, 1.0)),
        shot_noise=float(rng.uniform(0.1, 0.3)),
        read_noise=float(rng.uniform(1.0, 2.0)),
        vignette=float(rng.uniform(0.2, 0.4)),
        crf=int(rng.integers(23, 29)),
        readout_ms=float(rng.uniform(10.0, 25.0)),
    )


def draw_coverage(rng: np.random.Generator, seconds: float, fps: float) -> Coverage:
    """The suit's start and stop and the claps of a ``seconds``-long video. The suit's start
    falls on a video frame when it is first, so the motion can be made from there."""
    start = float(rng.uniform(-3.0, 3.0))
    if start < 0:
        start = -round(-start * fps) / fps
    stop = seconds + float(rng.uniform(-3.0, 3.0))
    lo, hi = max(0.0, start), min(seconds, stop)
    first = lo + float(rng.uniform(0.5, 1.0))
    last = hi - float(rng.uniform(0.8, 1.2))
    two = rng.uniform() >= 1.0 / 3.0 and last - first > 2.0
    return Coverage(start, stop, (first, last) if two else (first,))


def draw_crystal_drift_ms_per_hour(rng: np.random.Generator) -> float:
    """10 to 50 ppm of crystal drift, either sign, in ms per hour (36 to 180)."""
    return float(rng.choice([-1.0, 1.0]) * rng.uniform(10.0, 50.0) * 3.6)


def room_index(layout, xy: np.ndarray) -> np.ndarray:
    """(T,) the room each (T, 2) point is in, or the nearest room (in a doorway)."""
    gaps = []
    for room in layout.rooms:
        (x0, y0), (x1, y1) = room.box
        dx = np.maximum(np.maximum(x0 - xy[:, 0], xy[:, 0] - x1), 0)
        dy = np.maximum(np.maximum(y0 - xy[:, 1], xy[:, 1] - y1), 0)
        gaps.append(np.hypot(dx, dy))
    return np.argmin(np.stack(gaps, 1), axis=1)


def exposure_schedule(light: np.ndarray, fps: float, fx: HeadcamEffects) -> dict[str, np.ndarray]:
    """The auto-exposure over a (T,) light level: ``exposure_ms``, ``gain`` and
    ``brightness`` (the frame's exposure against the one its light needs: 1 when settled)."""
    # The light changes over about 0.3 s as the camera passes a doorway.
    width = max(1, int(round(0.3 * fps)))
    padded = np.pad(np.asarray(light, float), (width, width), mode="edge")
    light = np.convolve(padded, np.ones(width) / width, mode="same")[width:-width]
    wanted = np.log(fx.base_exposure_ms / light)  # exposure x gain, in ms, that the light needs
    actual = np.empty_like(wanted)
    actual[0] = wanted[0]
    step = min(1.0, 1.0 / (fps * fx.ae_tau_s))
    for k in range(1, len(wanted)):  # a first-order lag: one pass over the frames
        actual[k] = actual[k - 1] + step * (wanted[k] - actual[k - 1])
    total = np.exp(actual)
    exposure = np.minimum(total, fx.max_exposure_fraction * 1000.0 / fps)
    return {
        "exposure_ms": exposure,
        "gain": total / exposure,
        "brightness": total * light / fx.base_exposure_ms,
        "light": light,
    }


class MotionBlur:
    """The head's rotation during each frame's exposure, and the rolling shutter's, on the
    pinhole render. The view at time ``t`` seen from the frame's pixel grid is the render
    turned by the rotation's homography ``K R0^T R(t) K^-1``; a rolling shutter exposes row
    ``y`` at ``(y / (H - 1) - 1/2) * readout`` from the frame's time (the true pose is the
    middle row's)."""

    def __init__(self, cam_to_world: np.ndarray, fps: float, K: np.ndarray):
        times = np.arange(len(cam_to_world)) / fps
        self.rotations = Rotation.from_matrix(cam_to_world[:, :3, :3])
        self.slerp = Slerp(times, self.rotations) if len(times) > 1 else None
        self.times = times
        self.K, self.K_inv = K, np.linalg.inv(K)
        self._rays: dict[tuple[int, int], np.ndarray] = {}

    def _at(self, t: np.ndarray) -> Rotation:
        if self.slerp is None:
            return self.rotations[[0] * len(t)]
        return self.slerp(np.clip(t, self.times[0], self.times[-1]))

    def _rotations(self, k: int, exposure_s: float, n: int) -> Rotation:
        return self._at(self.times[k] + exposure_s * (np.linspace(-0.5, 0.5, n) if n > 1 else np.zeros(1)))

    def length_px(self, k: int, exposure_s: float, focal: float) -> float:
        """How far the image centre moves during ``exposure_s`` (or the readout), in pixels at ``focal``."""
        axes = self._rotations(k, exposure_s, 2).as_matrix()[:, :, 2]
        return float(focal * np.arccos(np.clip(axes[0] @ axes[1], -1.0, 1.0)))

    def apply(self, image: np.ndarray, k: int, exposure_s: float, readout_s: float = 0.0) -> np.ndarray:
        """The pinhole ``image`` of frame ``k`` blurred by the rotation during ``exposure_s``,
        each row at its own time of a ``readout_s`` rolling shutter."""
        length = self.length_px(k, exposure_s, float(self.K[0, 0]))
        n = int(np.clip(np.ceil(length / 1.5), 1, 15))
        if n == 1 and readout_s <= 0:
            return image
        r0 = self.rotations[k].as_matrix()
        h, w = image.shape[:2]
        if readout_s <= 0:
            acc = np.zeros(image.shape, np.float32)
            for r in self._rotations(k, exposure_s, n).as_matrix():
                m = self.K @ r0.T @ r @ self.K_inv
                acc += cv2.warpPerspective(
                    image, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE
                )
            return (acc / n).round().astype(np.uint8)
        rays = self._rays.get((h, w))
        if rays is None:
            y, x = np.mgrid[0:h, 0:w].astype(np.float32)
            rays = np.stack([x, y, np.ones_like(x)], -1) @ self.K_inv.T.astype(np.float32)
            self._rays[(h, w)] = rays
        row_t = (np.arange(h) / max(h - 1, 1) - 0.5) * readout_s
        acc = np.zeros(image.shape, np.float32)
        for u in exposure_s * (np.linspace(-0.5, 0.5, n) if n > 1 else np.zeros(1)):
            rows = self._at(self.times[k] + u + row_t).as_matrix()  # (H, 3, 3)
            m = (self.K @ r0.T @ rows).astype(np.float32)  # (H, 3, 3): each row's homography
            p = np.einsum("hij,hwj->hwi", m, rays)
            acc += cv2.remap(
                image, p[..., 0] / p[..., 2], p[..., 1] / p[..., 2], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            )
        return (acc / n).round().astype(np.uint8)


@functools.lru_cache(maxsize=4)
def vignette_field(width: int, height: int, strength: float) -> np.ndarray:
    """(H, W) brightness falloff: 1 at the centre, ``1 - strength`` at the corners (cos^4-like).
    The same for every frame of a capture, so it is made once (and is read-only)."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((x - (width - 1) / 2) ** 2 + (y - (height - 1) / 2) ** 2) / (((width - 1) / 2) ** 2 + ((height - 1) / 2) ** 2)
    field = (1.0 - strength * r2).astype(np.float32)
    field.flags.writeable = False
    return field


def expose(
    image: np.ndarray,
    brightness: float,
    gain: float,
    cast: tuple[float, float, float],
    vignette: np.ndarray,
    fx: HeadcamEffects,
    rng: np.random.Generator,
) -> np.ndarray:
    """The sensor's picture of the scene's light in ``image`` (RGB uint8): the frame's
    brightness, the room's colour cast, the vignette, shot and read noise at ``gain``,
    clipped to 8 bits."""
    signal = image.astype(np.float32) * (brightness * np.asarray(cast, np.float32)) * vignette[..., None]
    signal = np.clip(signal, 0.0, 255.0)
    sigma = np.sqrt(fx.shot_noise * gain * signal + (fx.read_noise * gain) ** 2)
    noisy = signal + sigma * rng.standard_normal(signal.shape, dtype=np.float32)
    return np.clip(noisy, 0.0, 255.0).round().astype(np.uint8)


@dataclass
class HeadcamPlan:
    """A hard capture's head camera, frame by frame: the room each frame is in, the
    auto-exposure's schedule and the motion blur's length (in pixels of the video)."""

    effects: HeadcamEffects
    room: np.ndarray
    schedule: dict
    blur_px: np.ndarray
    cam_to_world: np.ndarray
    fps: float

    @classmethod
    def plan(cls, effects: HeadcamEffects, layout, camera, cam_to_world: np.ndarray, fps: float) -> HeadcamPlan:
        room = room_index(layout, cam_to_world[:, :2, 3])
        forward = cam_to_world[:, :3, 2]
        heading = np.arctan2(forward[:, 1], forward[:, 0])
        towards = np.maximum(np.cos(heading - np.asarray(effects.window_yaw)[room]), 0.0)
        light = (
            np.asarray(effects.room_light)[room] * (1.0 + effects.window_gain * towards) / (1.0 + effects.window_gain)
        )
        schedule = exposure_schedule(light, fps, effects)
        blur = MotionBlur(cam_to_world, fps, np.eye(3))  # the blur's length needs the rotations only
        lengths = np.array([blur.length_px(k, e / 1000.0, camera.focal) for k, e in enumerate(schedule["exposure_ms"])])
        readout = effects.readout_ms / 1000.0
        schedule["rolling_shutter_px"] = np.array([blur.length_px(k, readout, camera.focal) for k in range(len(room))])
        return cls(effects, room, schedule, lengths, cam_to_world, fps)

    @classmethod
    def from_report(cls, headcam: dict, cam_to_world: np.ndarray, fps: float) -> HeadcamPlan:
        """The plan that ``gt/realism.json``'s ``headcam`` holds."""
        effects = HeadcamEffects(**{f: headcam[f] for f in HeadcamEffects.__dataclass_fields__})
        effects = dataclasses.replace(
            effects, colour_cast=tuple(map(tuple, effects.colour_cast)), room_light=tuple(effects.room_light)
        )
        schedule = {
            k: np.asarray(headcam[k], float)
            for k in ("exposure_ms", "gain", "brightness", "light", "rolling_shutter_px")
            if k in headcam
        }
        return cls(effects, np.asarray(headcam["room"]), schedule, np.asarray(headcam["blur_px"]), cam_to_world, fps)

    def degrade(self, view: np.ndarray, k: int, maps, pinhole_K: np.ndarray, rng, blur=None) -> np.ndarray:
        """Frame ``k``'s pinhole render ``view``, blurred, distorted through ``maps`` and exposed."""
        blur = blur or MotionBlur(self.cam_to_world, self.fps, pinhole_K)
        exposure, readout = self.schedule["exposure_ms"][k] / 1000.0, self.effects.readout_ms / 1000.0
        image = distort(blur.apply(view, k, exposure, readout), maps)
        vignette = vignette_field(image.shape[1], image.shape[0], self.effects.vignette)
        cast = self.effects.colour_cast[int(self.room[k])]
        return expose(
            image, self.schedule["brightness"][k], self.schedule["gain"][k], cast, vignette, self.effects, rng
        )

    def frames(self, views, maps, pinhole, seed: int, bar):
        """The rendered pinhole ``views`` of every frame, degraded, one at a time."""
        blur = MotionBlur(self.cam_to_world, self.fps, pinhole.K)
        rng = np.random.default_rng([seed, 1])
        for k, view in enumerate(views):
            yield self.degrade(view, k, maps, pinhole.K, rng, blur)
            bar.update()

    def report(self) -> dict:
        digits = lambda a, d=3: [round(float(x), d) for x in a]  # noqa: E731
        return {
            **self.effects.to_dict(),
            "room": [int(r) for r in self.room],
            "light": digits(self.schedule["light"]),
            "exposure_ms": digits(self.schedule["exposure_ms"], 2),
            "gain": digits(self.schedule["gain"]),
            "brightness": digits(self.schedule["brightness"]),
            "blur_px": digits(self.blur_px, 2),
            "rolling_shutter_px": digits(self.schedule["rolling_shutter_px"], 2),
        }


def jpeg_quality(crf: int) -> int:
    """A JPEG quality that loses about what H.264 at ``crf`` does, for still query frames."""
    return int(np.clip(130 - 2.5 * crf, 40, 95))
