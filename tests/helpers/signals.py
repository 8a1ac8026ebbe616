"""Generated signals for the sync tests: claps in noise and speech, walking hands, and
small videos with an audio track (written with PyAV)."""

from fractions import Fraction

import av
import numpy as np
from scipy import signal


def clap_burst(rng, rate, t0, n, rms, tau=0.004, attack=0.0003, length=0.02):
    """A clap starting at t0 seconds (anywhere between samples): band-limited noise under
    a 0.3 ms raised-cosine attack and an exponential decay; ``rms`` over its first 5 ms. (n,)"""
    t = np.arange(n) / rate - t0
    ramp = 0.5 - 0.5 * np.cos(np.pi * np.clip(t, 0.0, attack) / attack)
    decay = np.exp(-np.clip(t - attack, 0.0, None) / tau)
    envelope = np.where((t < 0) | (t > length), 0.0, np.where(t < attack, ramp, decay))
    band = signal.butter(2, [600.0, min(8000.0, 0.45 * rate)], btype="bandpass", fs=rate, output="sos")
    x = signal.sosfilt(band, rng.standard_normal(n)) * envelope
    head = (t >= 0) & (t < 0.005)
    return x * (rms / np.sqrt(np.mean(x[head] ** 2)))


def white_noise(rng, n):
    return rng.standard_normal(n)


def pink_noise(rng, n):
    f = np.fft.rfftfreq(n)
    spectrum = rng.standard_normal(len(f)) + 1j * rng.standard_normal(len(f))
    spectrum[1:] /= np.sqrt(f[1:])
    spectrum[0] = 0.0
    x = np.fft.irfft(spectrum, n)
    return x / x.std()


def speech(rng, rate, n):
    """Speech-like audio, unit RMS where it is not silent: phrases of voiced syllables
    (harmonics of a 100-250 Hz pitch in cosine phase, so each glottal period is a sharp
    pulse) under a 3.5-5.5 Hz syllable envelope, with fricative noise bursts, between pauses."""
    t = np.arange(n) / rate
    out = np.zeros(n)
    high = signal.butter(4, min(3000.0, 0.4 * rate), btype="highpass", fs=rate, output="sos")
    pos, duration = 0.2, n / rate
    while pos < duration - 0.5:
        length = rng.uniform(0.8, 2.0)
        inside = (t >= pos) & (t < min(pos + length, duration))
        ts = t[inside] - pos
        f0 = rng.uniform(100.0, 250.0) * (1 + 0.1 * np.sin(2 * np.pi * rng.uniform(0.5, 2.0) * ts))
        phase = 2 * np.pi * np.cumsum(f0) / rate
        voiced = sum(np.cos(k * phase) / k for k in range(1, int(4000 / f0.max()) + 1))
        syllables = (0.5 - 0.5 * np.cos(2 * np.pi * rng.uniform(3.5, 5.5) * ts)) ** 1.5
        out[inside] += voiced * syllables * (0.5 - 0.5 * np.cos(2 * np.pi * ts / length))
        for _ in range(rng.integers(1, 4)):
            onset = pos + rng.uniform(0, length)
            fric = (t >= onset) & (t < min(onset + rng.uniform(0.05, 0.15), pos + length))
            if fric.sum() > 10:
                out[fric] += 0.3 * signal.sosfilt(high, rng.standard_normal(fric.sum())) * np.hanning(fric.sum())
        pos += length + rng.uniform(0.2, 0.8)
    return out / np.sqrt(np.mean(out[out != 0] ** 2))


def rms(x):
    return float(np.sqrt(np.mean(x[x != 0] ** 2)))


def half_sine(t, center, duration):
    x = (t - center) / duration + 0.5
    return np.where((x > 0) & (x < 1), np.sin(np.pi * np.clip(x, 0, 1)), 0.0)


def walking_hands(rng, rate, duration, claps=(), start=0.0, noise=0.3):
    """Hand accelerations (T, 2, 3) in m/s^2 at ``rate`` Hz while walking: arms swinging
    in anti-phase at ~1 Hz (2-5 m/s^2), a vertical bounce at the step rate, heel-strike
    shocks through both hands, sensor noise; and claps at the given times, each an
    approach of the hands then a 20-40 ms stop of 30-80 m/s^2, the hands opposite."""
    t = start + np.arange(int(duration * rate)) / rate
    acc = np.zeros((len(t), 2, 3))
    f = rng.uniform(0.85, 1.1)
    swing = rng.uniform(2, 5) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    acc[:, 0, 0] += swing
    acc[:, 1, 0] -= swing
    acc[:, :, 2] += (rng.uniform(0.5, 1.5) * np.sin(4 * np.pi * f * t + rng.uniform(0, 6)))[:, None]
    for step in np.arange(start + 0.3, start + duration, 0.5 / f):
        acc[:, :, 2] += (rng.uniform(1, 4) * half_sine(t, step + rng.uniform(-0.01, 0.01), 0.03))[:, None]
    acc += rng.normal(0, noise, acc.shape)
    for tc in claps:
        d = rng.normal(size=3)
        d[1] += 3
        d /= np.linalg.norm(d)
        amp, stop = rng.uniform(30, 80, 2), rng.uniform(0.02, 0.04)
        approach = 6 * half_sine(t, tc - 0.12, 0.2)[:, None] * d
        acc[:, 0] += amp[0] * half_sine(t, tc, stop)[:, None] * d - approach
        acc[:, 1] += -amp[1] * half_sine(t, tc, stop)[:, None] * d + approach
    return t, acc


def write_video(
    path,
    audio,
    audio_rate,
    *,
    acodec="aac",
    bit_rate=192000,
    frames=90,
    rate=Fraction(30000, 1001),
    audio_start=0,
    drop=(),
):
    """A 64x48 mpeg4 video at ``rate`` with a mono audio track ``audio`` (N,) in [-1, 1]
    (none when None), starting ``audio_start`` samples late, without the 1024-sample
    blocks whose start lies in ``drop`` (a range of sample indices).

    AAC is written at a camera's bit rate: at ffmpeg's default (about 69 kbit/s for
    mono) its encoder smears pre-echo up to one short block (2.7 ms) ahead of a clap,
    which moves the onset found by up to 3 ms."""
    out = av.open(str(path), "w")
    video = out.add_stream("mpeg4", rate=rate)
    video.width, video.height, video.pix_fmt = 64, 48, "yuv420p"
    sound = out.add_stream(acodec, rate=audio_rate, layout="mono") if audio is not None else None
    if sound is not None and acodec == "aac":
        sound.bit_rate = bit_rate
    for i in range(frames):
        frame = av.VideoFrame.from_ndarray(np.full((48, 64, 3), 3 * i % 256, np.uint8), format="rgb24")
        frame.pts = i
        out.mux(video.encode(frame))
    out.mux(video.encode())
    if sound is not None:
        planar = sound.codec_context.format.name == "fltp"
        for k in range(0, len(audio), 1024):
            if k in drop:
                continue
            block = audio[k : k + 1024]
            frame = (
                av.AudioFrame.from_ndarray(block.astype(np.float32)[None], format="fltp", layout="mono")
                if planar
                else av.AudioFrame.from_ndarray((block * 32767).astype(np.int16)[None], format="s16", layout="mono")
            )
            frame.sample_rate, frame.pts, frame.time_base = audio_rate, audio_start + k, Fraction(1, audio_rate)
            out.mux(sound.encode(frame))
        out.mux(sound.encode())
    out.close()
