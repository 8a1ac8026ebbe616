"""Clock sync between the head-camera video and the IMU suit by claps (HPS, Sec. 3.4).

The subject claps in front of the camera. In the video's audio track a clap is a
broadband transient whose attack takes well under a millisecond; in the IMU recording
it is a short deceleration spike of both hands at once, in opposite directions. One clap
found in each stream gives the offset between the two clocks. With several claps spread
over a recording (HPS claps every few minutes over an hour) a line through the pairs
also measures the drift between the clocks (the paper reports 87 ms per hour)::

    imu_time = offset_s + scale * video_time        scale = 1 + drift

What a clap's time means in each stream: in the audio, the start of the sound (the
palms meeting); in the IMU, the peak of the hands' deceleration, which follows the first
contact by a few milliseconds. That difference is far below a 30 fps video frame (the
master clock), and being the same for every clap it only moves the offset.

Arrays in, dataclasses out. Reading a video's audio lives in ``hps_core.media.audio``; files
and the CLI in the sync stage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, signal

from hps_core.errors import InputError


class SyncError(InputError):
    """Clap sync failed on the data: no clap in a stream, or claps that cannot be matched.

    ``source`` names the stream ("video audio", "IMU hands", or the file the caller
    passes in) or "clap matching"; ``problem`` says what went wrong and what to do.
    """


@dataclass
class Clap:
    """One clap in one stream.

    ``time_s``: the clap's time in that stream's own clock, seconds, sub-sample precise.
    ``strength``: the detection SNR in dB, how far the detector's envelope rose above
    the stream's robust local noise level (``inf`` for a clap the user placed by hand).
    """

    time_s: float
    strength: float


def manual_clap(time_s: float) -> Clap:
    """A clap the user located by hand (``--video-time``, or ``--imu-frame`` divided by
    the IMU rate): taken as exact, so its strength is infinite."""
    time_s = float(time_s)
    if not math.isfinite(time_s):
        raise ValueError(f"clap time must be finite, got {time_s}")
    return Clap(time_s=time_s, strength=math.inf)


# --------------------------------------------------------------------------- shared


def _parabolic_offset(y_prev: float, y_mid: float, y_next: float) -> float:
    """Vertex of the parabola through three equally spaced samples, in samples from the
    middle one; 0 unless the middle one is a maximum."""
    denom = y_prev - 2.0 * y_mid + y_next
    if not denom < 0.0:
        return 0.0
    return float(np.clip(0.5 * (y_prev - y_next) / denom, -0.5, 0.5))


def _block_level(x: np.ndarray, block: int, blocks: int, percentile: float = 50.0) -> np.ndarray:
    """A slowly varying robust level of ``x`` (K,): the ``percentile`` of each ``block``
    samples, then a running median over ``blocks`` blocks, held over each block, (K,).

    A clap is a few samples in a block, so it never moves this level; a change of scene
    (a quiet room, then a street; standing, then walking) does, within a few blocks. Far
    cheaper than a sliding median over thousands of samples.
    """
    k = len(x)
    n_blocks = max(1, -(-k // block))
    padded = np.concatenate([x, np.full(n_blocks * block - k, np.nan)])
    level = np.nanpercentile(padded.reshape(n_blocks, block), percentile, axis=1)
    level = ndimage.median_filter(level, size=min(blocks, n_blocks), mode="nearest")
    return np.repeat(level, block)[:k]


# --------------------------------------------------------------------------- audio

# The onset envelope works on band energies in 1 ms hops: fine enough that a clap's
# attack falls within a hop or two, coarse enough that an hour is a few million hops.
AUDIO_HOP_S = 0.001
# Octave bands from 1 kHz up to at most 8 kHz. Speech and footsteps put most of their
# energy below 1 kHz, a clap is broadband; averaging the rise over the bands in dB asks
# for a rise in all of them, which voiced speech (glottal pulses, sharp but with little
# energy above 4 kHz) and fricatives (high, but with slow onsets) do not give. Camera
# AAC often cuts above 12-16 kHz, so no band relies on that range.
AUDIO_BANDS_HZ = (1000.0, 2000.0, 4000.0, 8000.0)
# "After" the candidate onset: the first milliseconds of a clap hold most of its energy.
AUDIO_POST_S = 0.003
# "Before": the background the onset must rise above, kept clear of the attack by a short
# gap. Its loudest hop is the reference, not its mean, so a pulse train (voiced speech:
# a glottal pulse every 4 to 10 ms) or a rough noise does not look like a rise.
AUDIO_GAP_S = 0.002
AUDIO_PRE_S = 0.040
# The background is at least the recording's loud level around that time (the 90th
# percentile of the 3 ms energies of each second, then the median over 9 s), so that a
# word starting out of a pause is measured against the speech around it, not against
# the silence just before it. A few claps are far less than a tenth of a second.
AUDIO_LEVEL_BLOCK_S = 1.0
AUDIO_LEVEL_BLOCKS = 9
AUDIO_LEVEL_PERCENTILE = 90.0
# Envelope processing block (seconds of audio), so an hour of audio never sits in
# float64 all at once.
AUDIO_BLOCK_S = 30.0
# The sample-precise onset is searched from this long before the envelope's peak hop to
# this long after, on the signal above AUDIO_REFINE_HZ (the sharpest part of the attack,
# and the least of any speech under it), as the rise through a level between the
# background and the peak (see _threshold_onset).
AUDIO_REFINE_BEFORE_S = 0.015
AUDIO_REFINE_AFTER_S = 0.004
AUDIO_REFINE_HZ = 4000.0
# See _threshold_onset: the energy smoothed over a quarter and over one millisecond,
# the onset level's floor under the clap's level, and the quiet stretch before it.
AUDIO_REFINE_FINE_S = 0.00025
AUDIO_REFINE_COARSE_S = 0.001
AUDIO_REFINE_FLOOR_DB = 10.0
AUDIO_REFINE_QUIET_S = 0.0005
# Default detection threshold, dB of rise over the background, on average over the
# bands. A clap near the head camera rises 20-50 dB; the voiced pulse trains, syllable
# onsets and fricatives of speech stay under about 5 dB, stationary noise under 2 dB.
AUDIO_THRESHOLD_DB = 12.0


def _band_sos(sample_rate: float) -> list[np.ndarray]:
    """Band-pass filters for the octave bands that fit below Nyquist (the last one ends
    at 0.45 of the sample rate)."""
    top = 0.45 * sample_rate
    bands = []
    for lo, hi in zip(AUDIO_BANDS_HZ[:-1], AUDIO_BANDS_HZ[1:]):
        if lo >= 0.8 * top:
            break
        bands.append(signal.butter(2, [lo, min(hi, top)], btype="bandpass", fs=sample_rate, output="sos"))
    if not bands:  # a telephone-rate recording: whatever lies above 1/4 of the rate
        bands.append(signal.butter(4, 0.25 * sample_rate, btype="highpass", fs=sample_rate, output="sos"))
    return bands


def _band_hop_energy(samples: np.ndarray, sample_rate: float, hop: int) -> np.ndarray:
    """Mean energy per band and hop, (B, N // hop). The filter states carry across
    blocks, so blocking changes only the memory."""
    bands = _band_sos(sample_rate)
    n_hops = len(samples) // hop
    block = max(1, int(AUDIO_BLOCK_S * sample_rate) // hop) * hop
    out = np.empty((len(bands), n_hops))
    states = [np.zeros((sos.shape[0], 2)) for sos in bands]
    for start in range(0, n_hops * hop, block):
        chunk = np.asarray(samples[start : min(start + block, n_hops * hop)], dtype=np.float64)
        h0 = start // hop
        for b, sos in enumerate(bands):
            y, states[b] = signal.sosfilt(sos, chunk, zi=states[b])
            out[b, h0 : h0 + len(chunk) // hop] = (y * y).reshape(-1, hop).mean(axis=1)
    return out


def _audio_onset_envelope(energy: np.ndarray, hop_s: float) -> np.ndarray:
    """The onset envelope, (K,) from band energies (B, K): per band, the rise in dB of
    the mean energy over the next AUDIO_POST_S above the background just before (the
    loudest such window in the preceding AUDIO_PRE_S, and no less than the recording's
    loud level then), averaged over the bands."""
    _, k = energy.shape
    post = max(1, round(AUDIO_POST_S / hop_s))
    gap = max(1, round(AUDIO_GAP_S / hop_s))
    pre = max(1, round(AUDIO_PRE_S / hop_s))
    level_block = max(1, round(AUDIO_LEVEL_BLOCK_S / hop_s))
    idx = np.arange(k)
    hi = np.minimum(idx + post, k)
    rises = np.empty_like(energy)
    for b, e in enumerate(energy):
        e = np.maximum(e, 1e-12 * float(e.max()) + 1e-300)  # digital silence: a finite log
        csum = np.concatenate([[0.0], np.cumsum(e)])
        after = (csum[hi] - csum[idx]) / (hi - idx)
        # The loudest window of the same length that ends at least ``gap`` hops before
        # hop i and starts within ``pre`` hops: like compared with like, so the noise
        # of single hops does not inflate the background.
        trailing = ndimage.maximum_filter1d(after, size=pre, origin=(pre - 1) // 2, mode="nearest")
        shift = gap + post
        before = np.concatenate([np.full(min(shift, k), after[0]), trailing[: max(0, k - shift)]])
        before = np.maximum(before, _block_level(after, level_block, AUDIO_LEVEL_BLOCKS, AUDIO_LEVEL_PERCENTILE))
        rises[b] = 10.0 * np.log10(after / before)
    return rises.mean(axis=0)


def _threshold_onset(fine: np.ndarray, coarse: np.ndarray, n_background: int, quiet: int) -> float | None:
    """The start of a clap in an excerpt, in samples from its first one, sub-sample; None
    when the excerpt shows no clear rise.

    ``fine`` (n,) is the excerpt's energy smoothed over a fraction of a millisecond,
    ``coarse`` (n,) the same over a millisecond or so. The clap's level is the largest
    ``coarse`` value: it is the clap's loud first milliseconds, where the largest
    ``fine`` value would only be the highest flicker of a noise-like burst. The onset
    level lies halfway in dB between the background (the median of the first
    ``n_background`` fine values) and the clap, and no lower than AUDIO_REFINE_FLOOR_DB
    under the clap. From where ``fine`` first reaches the clap's level, the onset is
    the last rise through the onset level out of a quiet stretch (``quiet`` samples all
    below it), interpolated in dB.

    Why so: low enough a level catches the first fraction of a millisecond of the
    attack; high enough skips an AAC encoder's pre-echo, the quantisation noise smeared
    ahead of a transient over up to one short block (2.7 ms), often only 10-20 dB under
    the clap; asking for a quiet stretch, not one sample, keeps a dip in the burst itself
    from passing for its start.
    """
    clap = float(coarse.max())
    background = float(np.median(fine[:n_background]))
    if not clap > 0.0:
        return None
    level = max(math.sqrt(max(background, 1e-300) * clap), clap * 10 ** (-AUDIO_REFINE_FLOOR_DB / 10))
    reached = np.flatnonzero(fine >= clap)
    reach = int(reached[0]) if len(reached) else int(np.argmax(fine))
    if reach < quiet:
        return None
    below_back = (fine[:reach] < level)[::-1].astype(np.int64)
    runs = np.flatnonzero(np.convolve(below_back, np.ones(quiet, dtype=np.int64), mode="valid") == quiet)
    if len(runs) == 0:
        return None
    i = reach - 1 - int(runs[0])
    lo, hi = math.log(max(float(fine[i]), 1e-300)), math.log(float(fine[i + 1]))
    return i + float(np.clip((math.log(level) - lo) / (hi - lo), 0.0, 1.0)) if hi > lo else float(i)


def _refine_audio_onset(samples: np.ndarray, sample_rate: float, coarse: int) -> float:
    """The sample-precise onset, in samples, near sample ``coarse``."""
    before = int(round(AUDIO_REFINE_BEFORE_S * sample_rate))
    after = int(round(AUDIO_REFINE_AFTER_S * sample_rate))
    pad = int(round(0.010 * sample_rate))  # room for the zero-phase filter's edges
    lo = max(0, coarse - before - pad)
    hi = min(len(samples), coarse + after + pad)
    cutoff = min(AUDIO_REFINE_HZ, 0.25 * sample_rate)
    sos = signal.butter(4, cutoff, btype="highpass", fs=sample_rate, output="sos")
    excerpt = np.asarray(samples[lo:hi], dtype=np.float64)
    a = max(0, coarse - before) - lo
    b = min(len(samples), coarse + after) - lo
    if b - a < 16 or len(excerpt) <= 3 * 2 * sos.shape[0] + 1:
        return float(coarse)
    # Zero phase, so that the filter delays the attack by nothing.
    power = signal.sosfiltfilt(sos, excerpt) ** 2
    fine = ndimage.uniform_filter1d(power, max(1, int(round(AUDIO_REFINE_FINE_S * sample_rate))), mode="nearest")
    coarse_e = ndimage.uniform_filter1d(power, max(1, int(round(AUDIO_REFINE_COARSE_S * sample_rate))), mode="nearest")
    onset = _threshold_onset(
        fine[a:b],
        coarse_e[a:b],
        n_background=max(4, (coarse - lo - a) // 2),
        quiet=max(2, int(round(AUDIO_REFINE_QUIET_S * sample_rate))),
    )
    return float(coarse) if onset is None else lo + a + onset


def detect_audio_claps(
    samples: np.ndarray, sample_rate: float, min_separation_s: float = 1.0, threshold: float = AUDIO_THRESHOLD_DB
) -> list[Clap]:
    """Claps in a mono audio signal.

    samples: (N,) float, any scale; sample i is at time ``i / sample_rate``.
    Returns the claps in time order. ``time_s`` is the start of the clap's attack,
    sub-sample precise; ``strength`` is the onset envelope's peak in dB: how far the
    energy of the next 3 ms rose, on average over octave bands from 1 to 8 kHz, above
    the local background (the loudest 3 ms of the 40 ms before, and no less than the
    loud level of the surrounding ~10 s). A clap is kept above ``threshold`` dB, and at
    least ``min_separation_s`` away from a stronger one (its echoes).

    The background is local, not one median and MAD for the whole recording: over an
    hour the scene changes (a quiet room, a street, talking), and a global spread would
    be set by whichever dominates.
    """
    samples = np.asarray(samples)
    if samples.ndim != 1:
        raise ValueError(f"samples must be (N,), got shape {samples.shape}")
    if not sample_rate > 0:
        raise ValueError(f"sample_rate must be positive, got {sample_rate}")
    hop = max(1, int(round(AUDIO_HOP_S * sample_rate)))
    hop_s = hop / sample_rate
    if len(samples) < int(4 * (AUDIO_PRE_S + AUDIO_POST_S) * sample_rate):
        return []
    if not np.isfinite(samples).all():
        raise SyncError("video audio", "the audio contains non-finite samples")

    envelope = _audio_onset_envelope(_band_hop_energy(samples, sample_rate, hop), hop_s)
    peaks, _ = signal.find_peaks(envelope, height=threshold, distance=max(1, round(min_separation_s / hop_s)))
    claps = []
    for p in peaks:
        onset = _refine_audio_onset(samples, sample_rate, int(p) * hop)
        claps.append(Clap(time_s=onset / sample_rate, strength=float(envelope[p])))
    return claps


# --------------------------------------------------------------------------- IMU

# The hands' slow motion (arm swing ~1 Hz, reaching, gravity where it was not removed)
# is taken out by a running median this long: the median ignores a 20-40 ms clap spike
# entirely, and leaves a fraction of a m/s^2 of a walking arm swing.
IMU_DETREND_S = 0.25
# The local noise level is the median of the detector over ~5 s, so walking, standing
# and running each set their own floor.
IMU_LEVEL_BLOCK_S = 1.0
IMU_LEVEL_BLOCKS = 5
# Below this the noise level is a sensor at rest (MEMS accelerometer noise is a few
# hundredths of a m/s^2) or synthetic data, and does not shrink further.
IMU_NOISE_FLOOR = 0.1
# A clap decelerates each hand from about 1 m/s within tens of milliseconds: tens of
# m/s^2. Both hands must spike this much, whatever the SNR.
IMU_MIN_PEAK = 10.0
# Default threshold, dB of the weaker hand's spike above the local noise level.
IMU_THRESHOLD_DB = 20.0


def detect_imu_claps(
    times_s: np.ndarray,
    hand_acceleration: np.ndarray,
    min_separation_s: float = 1.0,
    threshold: float = IMU_THRESHOLD_DB,
) -> list[Clap]:
    """Claps in the hands' accelerations.

    times_s: (T,) increasing, seconds in the IMU clock. hand_acceleration: (T, H, 3) for
    H hands (normally 2), m/s^2, all hands in one frame (segment accelerations in the
    world frame). Returns the claps in time order: ``time_s`` is the peak of the hands'
    deceleration, sub-sample precise (a parabola through the summed spike magnitude);
    ``strength`` is 20 log10 of the weaker hand's spike over the local noise level, dB.

    A clap is a spike in every hand at the same sample, above ``threshold`` dB and at
    least IMU_MIN_PEAK m/s^2, with the two hands accelerating in opposite directions
    (they stop each other). Walking, arm swing and footstep shocks fail one of these.
    """
    times_s = np.asarray(times_s, dtype=np.float64)
    acc = np.asarray(hand_acceleration, dtype=np.float64)
    if acc.ndim != 3 or acc.shape[2] != 3 or acc.shape[0] != len(times_s) or times_s.ndim != 1:
        raise ValueError(f"expected times (T,) and accelerations (T, H, 3), got {times_s.shape} and {acc.shape}")
    n, hands, _ = acc.shape
    if hands < 1:
        raise ValueError("no hands given")
    if n < 5:
        return []
    if not (np.isfinite(times_s).all() and np.isfinite(acc).all()):
        raise SyncError("IMU hands", "the hand accelerations or their times contain non-finite values")
    dt = np.diff(times_s)
    if not (dt > 0).all():
        raise SyncError("IMU hands", "the IMU sample times are not strictly increasing")
    step = float(np.median(dt))

    width = max(3, int(round(IMU_DETREND_S / step)) | 1)
    residual = acc - ndimage.median_filter(acc, size=(width, 1, 1), mode="nearest")
    magnitude = np.linalg.norm(residual, axis=2)  # (T, H)
    weakest = magnitude.min(axis=1)
    noise = np.maximum(
        _block_level(weakest, max(1, int(round(IMU_LEVEL_BLOCK_S / step))), IMU_LEVEL_BLOCKS), IMU_NOISE_FLOOR
    )
    snr_db = 20.0 * np.log10(np.maximum(weakest, 1e-12) / noise)
    ok = weakest >= IMU_MIN_PEAK
    if hands == 2:
        # The hands stop each other: their spikes point against each other. A shock
        # through the body (a footstep, a jump) moves both the same way.
        ok &= np.einsum("ti,ti->t", residual[:, 0], residual[:, 1]) < 0.0
    score = np.where(ok, snr_db, -np.inf)
    peaks, _ = signal.find_peaks(
        np.where(np.isfinite(score), score, -1e9),
        height=threshold,
        distance=max(1, int(round(min_separation_s / step))),
    )
    total = magnitude.sum(axis=1)
    claps = []
    for p in peaks:
        # The weaker hand picks the sample; both hands' summed spike times it, which is
        # smooth across the peak where the minimum of the two is not.
        i = p - 1 + int(np.argmax(total[p - 1 : p + 2])) if 0 < p < n - 1 else p
        t = times_s[i]
        if 0 < i < n - 1:
            frac = _parabolic_offset(total[i - 1], total[i], total[i + 1])
            t += frac * (times_s[i + 1] - times_s[i] if frac > 0 else times_s[i] - times_s[i - 1])
        claps.append(Clap(time_s=float(t), strength=float(snr_db[p])))
    return claps


# --------------------------------------------------------------------------- fit

# Two claps are the same clap when they are this close after the streams are aligned.
MATCH_TOL_S = 0.1
# Before the drift is known, the tolerance widens with the distance from the anchoring
# clap by this much (200 ppm, 0.72 s an hour: several times the worst consumer clocks).
MATCH_MAX_DRIFT = 2e-4
# The line through the pairs has a prior on the drift: 50 ppm (180 ms an hour) about the
# expected drift (``sync.drift_ms_per_hour``, the paper's 87 ms an hour by default),
# against a timing noise per pair of 5 ms. Claps over an hour pin the drift far better than
# the prior, so it changes nothing there; a few claps a few seconds apart do not, and the
# prior keeps their timing noise from posing as a drift of seconds per hour. One clap
# pair cannot measure a drift at all: the line takes the expected one.
DRIFT_PRIOR_SIGMA = 50e-6
PAIR_TIMING_SIGMA_S = 0.005
# Alignments are anchored on at most this many of the strongest claps of each stream
# (all claps still count in the matching): a real clap is among the strongest, and a
# recording full of small transients (footsteps on a hard floor) stays cheap to match.
MAX_ANCHORS = 30


@dataclass
class ClockFit:
    """``imu_time = offset_s + scale * video_time``.

    ``pairs``: the matched claps as (video_time, imu_time), in video order.
    ``residuals_s``: imu_time minus the line, per pair.
    """

    offset_s: float
    scale: float
    drift_ms_per_hour: float
    pairs: list[tuple[float, float]]
    residuals_s: list[float]

    def imu_time(self, video_time):
        """IMU clock time of video time(s), same shape."""
        return self.offset_s + self.scale * np.asarray(video_time, dtype=np.float64)

    def video_time(self, imu_time):
        """Video clock time of IMU time(s), same shape."""
        return (np.asarray(imu_time, dtype=np.float64) - self.offset_s) / self.scale


def _fit_line(v: np.ndarray, u: np.ndarray, expected_drift: float = 0.0) -> tuple[float, float]:
    """(offset, scale) of u = offset + scale v (v, u (P,)): least squares with the drift
    prior, i.e. the minimum of sum(r^2) / PAIR_TIMING_SIGMA_S^2 + (drift - expected_drift)^2
    / DRIFT_PRIOR_SIGMA^2 (drift = scale - 1). One pair gives scale 1 + expected_drift."""
    v_mean, u_mean = float(v.mean()), float(u.mean())
    w = v - v_mean
    data = float(w @ w) / PAIR_TIMING_SIGMA_S**2
    prior = 1.0 / DRIFT_PRIOR_SIGMA**2
    drift = (float(w @ (u - u_mean - w)) / PAIR_TIMING_SIGMA_S**2 + prior * expected_drift) / (data + prior)
    scale = 1.0 + drift
    return u_mean - scale * v_mean, scale


def _match(v: np.ndarray, u: np.ndarray, offset: float, scale: float, tol: np.ndarray) -> list[tuple[int, int]]:
    """One-to-one pairs (i, j) of video clap i and IMU clap j within ``tol`` (per video
    clap) of the line. v, u sorted."""
    pred = offset + scale * v
    j = np.clip(np.searchsorted(u, pred), 1, len(u) - 1) if len(u) > 1 else np.zeros(len(v), dtype=int)
    if len(u) > 1:
        left_closer = np.abs(u[j - 1] - pred) <= np.abs(u[j] - pred)
        j = np.where(left_closer, j - 1, j)
    err = np.abs(u[j] - pred)
    best: dict[int, tuple[float, int]] = {}
    for i in np.flatnonzero(err <= tol):
        if int(j[i]) not in best or err[i] < best[int(j[i])][0]:
            best[int(j[i])] = (float(err[i]), int(i))
    return sorted((i, jj) for jj, (_, i) in best.items())


def _solve_from_anchor(v: np.ndarray, u: np.ndarray, i0: int, j0: int) -> tuple[list[tuple[int, int]], float, float]:
    """Grow the match from the pairing of video clap i0 with IMU clap j0."""
    offset, scale = float(u[j0] - v[i0]), 1.0
    pairs = _match(v, u, offset, scale, MATCH_TOL_S + MATCH_MAX_DRIFT * np.abs(v - v[i0]))
    for _ in range(10):
        if not pairs:
            break
        ii, jj = np.array(pairs).T
        offset, scale = _fit_line(v[ii], u[jj])
        new = _match(v, u, offset, scale, np.full(len(v), MATCH_TOL_S))
        if new == pairs:
            break
        pairs = new
    if pairs:
        ii, jj = np.array(pairs).T
        offset, scale = _fit_line(v[ii], u[jj])
    return pairs, offset, scale


def _times_and_anchors(claps: list[Clap]) -> tuple[np.ndarray, list[int]]:
    """Sorted clap times (C,), and the indices of the strongest MAX_ANCHORS of them."""
    order = np.argsort([c.time_s for c in claps], kind="stable")
    times = np.array([claps[k].time_s for k in order], dtype=np.float64)
    if not np.isfinite(times).all():
        raise ValueError("clap times must be finite")
    strength = np.array([claps[k].strength for k in order], dtype=np.float64)
    strongest = np.argsort(-strength, kind="stable")[:MAX_ANCHORS]
    return times, sorted(int(i) for i in strongest)


def fit_clock(
    video_claps: list[Clap],
    imu_claps: list[Clap],
    max_offset_s: float | None = None,
    *,
    drift_ms_per_hour: float = 0.0,
    video_source: str = "video audio",
    imu_source: str = "IMU hands",
) -> ClockFit:
    """Match the claps of the two streams and fit ``imu_time = offset_s + scale * video_time``.

    video_claps, imu_claps: the claps of each stream, in its own clock, any order.
    The streams start at unrelated times, so the offset may be anything. Every pairing
    of a video clap with an IMU clap (of the MAX_ANCHORS strongest in each stream)
    anchors a candidate alignment; each grows by matching the other claps within
    MATCH_TOL_S (wider far from the anchor until the drift is fitted) and refitting the
    line. The alignment that matches the most claps wins; spurious or missing claps in
    either stream only cost their own pair. One
    matched pair gives ``scale = 1 + drift_ms_per_hour / 3.6e6`` (the expected drift: one
    pair cannot measure it); more give the least-squares line (with a weak prior about
    ``drift_ms_per_hour``, see DRIFT_PRIOR_SIGMA). ``max_offset_s`` bounds ``|imu - video|`` at the
    anchor, to settle a recording with one clap in one stream and several in the other.

    Raises SyncError when a stream has no clap (its source is ``video_source`` or
    ``imu_source``, so the stage can name the file), when no pairing is allowed, or when
    two different alignments match equally many claps (source "clap matching").
    """
    by_hand = "or give the clap by hand (--video-time / --imu-frame)"
    if not video_claps:
        raise SyncError(
            video_source,
            "no clap found in the audio (no sharp broadband transient rose above the "
            f"detection threshold); clap loudly near the camera, {by_hand}",
        )
    if not imu_claps:
        raise SyncError(
            imu_source,
            "no clap found in the hand accelerations (no simultaneous, opposite spike of "
            f"both hands); clap firmly with both hands, {by_hand}",
        )
    v, v_anchor = _times_and_anchors(video_claps)
    u, u_anchor = _times_and_anchors(imu_claps)
    anchors = [(i, j) for i in v_anchor for j in u_anchor if max_offset_s is None or abs(u[j] - v[i]) <= max_offset_s]
    if not anchors:
        raise SyncError(
            "clap matching",
            f"no video clap and IMU clap lie within max_offset_s = {max_offset_s} s "
            f"of each other ({len(v)} video, {len(u)} IMU claps)",
        )
    solutions = []
    for i0, j0 in anchors:
        pairs, offset, scale = _solve_from_anchor(v, u, i0, j0)
        if max_offset_s is not None and not any(abs(u[j] - v[i]) <= max_offset_s for i, j in pairs):
            continue
        solutions.append((pairs, offset, scale))
    if not solutions:
        raise SyncError("clap matching", f"no consistent matching within max_offset_s = {max_offset_s} s")

    most = max(len(pairs) for pairs, _, _ in solutions)
    best = [sol for sol in solutions if len(sol[0]) == most]
    # Anchors that grew into the same alignment agree on where the middle of the video
    # claps lands; different alignments disagree by more than the tolerance.
    mid = float(np.median(v))
    distinct = [best[0]]
    for sol in best[1:]:
        if all(abs(sol[1] + sol[2] * mid - (o + k * mid)) > MATCH_TOL_S for _, o, k in distinct):
            distinct.append(sol)
    if len(distinct) > 1 and most == 1 and len(v) > 1 and len(u) > 1:
        raise SyncError(
            "clap matching",
            f"no two claps are spaced alike in both streams ({len(v)} video claps, {len(u)} IMU claps, "
            f"none of their intervals agree within {MATCH_TOL_S} s), so no pairing can be trusted; "
            f"check that both recordings cover the claps, {by_hand}",
        )
    if len(distinct) > 1:
        offsets = ", ".join(f"{o + (k - 1) * mid:+.3f} s" for _, o, k in distinct[:4])
        raise SyncError(
            "clap matching",
            f"ambiguous: {len(distinct)} alignments each match {most} of the {len(v)} video and "
            f"{len(u)} IMU claps (IMU minus video offsets {offsets}); "
            f"bound the offset (max_offset_s), {by_hand}",
        )

    pairs, _, _ = min(best, key=lambda sol: _rms(v, u, sol))
    ii, jj = np.array(pairs).T
    offset, scale = _fit_line(v[ii], u[jj], drift_ms_per_hour / 3.6e6)
    residuals = u[jj] - (offset + scale * v[ii])
    return ClockFit(
        offset_s=float(offset),
        scale=float(scale),
        drift_ms_per_hour=float((scale - 1.0) * 3.6e6),
        pairs=[(float(v[i]), float(u[j])) for i, j in pairs],
        residuals_s=[float(r) for r in residuals],
    )


def _rms(v: np.ndarray, u: np.ndarray, solution) -> float:
    pairs, offset, scale = solution
    ii, jj = np.array(pairs).T
    return float(np.sqrt(np.mean((u[jj] - offset - scale * v[ii]) ** 2)))
