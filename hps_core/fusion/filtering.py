"""Algorithm 1 of the HPS supplementary: reject wrong camera localizations by comparing
the camera's motion with the IMU's, and fill the holes with the IMU's own motion.

The IMU's world has an unknown heading and origin, and its heading drifts, so the two
trajectories are compared through their motion: the IMU's steps, turned by the local yaw
between the two, are integrated into a track whose *residual* against the localizations,
``r = cam - turned IMU``, is the sum of the localization's noise (white, centimetres), slow
terms (the localizer's bias, the suit's drift of a few per cent of the distance walked) and
the localizer's mistakes, which are abrupt: a lone wrong frame, or a run of seconds snapped
onto a repeated structure, whose residual steps away and back.

The filter works in two stages:

1. **Runs** (beyond the paper, which finds only jumps between consecutive frames). The noise
   is measured from the data (the spread of the residual's frame-to-frame steps). A frame
   whose residual leaves its neighbours' median is a lone outlier. The residual's means
   over half a second on either side of each frame pair show its steps; the steps, found
   one neighbourhood at a time and measured again within the pieces (a binary segmentation),
   cut the localized frames into segments. A segment longer than ``max_run_s`` is right (wrong
   runs are shorter); the others, longest first, are kept when they agree with the nearest
   kept segment on either side (within the noise and the drift that the IMU may gather
   across the link: a gap, or the frames skipped). Segments with no kept one within
   LOOKBACK_S wait until the decisions around them bring one in reach; only a stretch that
   stays cut off is decided on its own. So a run shorter than ``max_run_s`` that steps away
   and back goes, while a real disagreement between long stretches (a suit that jumped) keeps
   both and is reported. The whole stage runs twice, the second time with the yaw read from
   the first's kept frames only, since a wrong run's own turn would bend the yaw around it;
   the yaw leans on its value over a minute where the subject stands still or nothing is
   localized.
2. **Algorithm 1 as the supplementary states it.** The holes are filled from the IMU, the
   speeds are computed on the filled track, and a pair of frames where the camera is faster
   than ``eta`` times the IMU (plus the speed noise of the measured localization noise) or
   faster than ``eps`` (plus the same noise) loses its kept frame; this repeats, refilling
   each round, until the camera's top speed is within bounds. What stage 1 leaves the
   paper's test to find is rare; what neither can resolve is reported, never dropped.

Filling uses a yaw only (about +Z): both worlds have Z along gravity, and a full
rotation would tilt the IMU's vertical.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from hps_core.errors import InputError
from hps_core.fusion.alignment import best_yaw, rot_z

ETA = 1.5  # Algorithm 1's ratio: the camera may be this much faster than the IMU, plus the noise
EPS_M_S = 4.0  # the camera's top speed, plus the speed noise of the measured localization noise
SIGMAS = 5.0  # thresholds in standard deviations of the measured noise (3-D: P(chi_3 > 5) ~ 1e-5)
NOISE_FLOOR_M = 0.003  # the least localization noise assumed per axis
MEDIAN_HALF = 7  # a lone outlier leaves the median of the 2 * 7 + 1 localized frames around it
STEP_WINDOW_S = 0.5  # the residual's means that show a step
YAW_WINDOW_S = 5.0  # the local yaw between the IMU and the camera
# ... leaning on the yaw over YAW_WIDE_S as much as on this many square metres of displacement
# products (about half a second of walking), so that it holds where the subject stands still
# or nothing is localized, and a gap is bridged with it, not with a yaw read from a few frames.
YAW_PRIOR_M2, YAW_WIDE_S = 1.0, 60.0
YAW_BASE_S = 0.5  # ... read from displacements over this long, well above the noise
SLOPE_WINDOW_S = 4.0  # the residual's slow trend, which is extrapolated over no longer than this
LOOKBACK_S = 20.0  # links between segments further apart than this are not checked
# What the IMU's track may drift across a link, on top of the noise: the suit's translation
# drift (1-4 % of the distance walked) and the yaw's error, and the localizer's bias changing.
DRIFT_M, DRIFT_SHARE, DRIFT_M_S = 0.03, 0.06, 0.01


@dataclass
class FilterResult:
    """Output of :func:`filter_localization`.

    Attributes:
        t_f: (T, 3) filtered camera positions in the scene: the localization where it is
            kept, the IMU's motion integrated from a kept neighbour elsewhere.
        invalid: (T,) bool, True where the frame was not localized or was rejected.
        removed: (T,) bool, True where a localization was rejected (a subset of ``invalid``).
        iterations: rounds of Algorithm 1's speed test (stage 2) until every pair agreed.
        stats: what was measured and done: ``sigma_m`` (per-axis noise), ``outliers`` (lone
            frames), ``runs`` (rejected segments, ``[first, last + 1]`` frames), ``speed_rejected``
            (stage 2), ``unresolved`` (kept links that disagree, and pairs stage 2 could not
            fix: ``{"frame", "kind", "size_m"|"speed_m_s"}``), ``capped`` (stage 2 hit its cap).
    """

    t_f: np.ndarray
    invalid: np.ndarray
    removed: np.ndarray
    iterations: int
    stats: dict = field(default_factory=dict)


def _yaw_sums(
    cam: np.ndarray, imu: np.ndarray, frames: np.ndarray, fps: float, window_s: float = YAW_WINDOW_S
) -> np.ndarray:
    """(T - 1,) complex: for each IMU step, the sum over the displacements between frames of
    ``frames`` about YAW_BASE_S apart within ``window_s`` of it of the camera's against the
    IMU's (2-D, as complex numbers, so that long displacements weigh most); its angle is the
    local yaw from the IMU to the camera, 0 where no such displacement is near."""
    n = len(cam)
    z = np.zeros(n, complex)
    base = max(1, int(round(YAW_BASE_S * fps)))
    if len(frames) >= 2:
        # Each frame with the first frame of ``frames`` at least ``base`` frames later (within 2 base).
        j = np.searchsorted(frames, frames + base)
        ok = j < len(frames)
        a, b = frames[ok], frames[j[ok]]
        ok = b - a <= 2 * base
        a, b = a[ok], b[ok]
        d_cam, d_imu = cam[b] - cam[a], imu[b] - imu[a]
        np.add.at(z, (a + b) // 2, np.conj(d_imu[:, 0] + 1j * d_imu[:, 1]) * (d_cam[:, 0] + 1j * d_cam[:, 1]))
    w = max(1, int(round(window_s * fps / 2)))
    c = np.concatenate([[0], np.cumsum(z)])
    k = np.arange(n - 1)
    return c[np.minimum(k + w + 1, n)] - c[np.maximum(k - w, 0)]


def _turned_imu(cam: np.ndarray, imu: np.ndarray, trusted: np.ndarray, fps: float) -> np.ndarray:
    """(T, 3) the IMU track with each step turned by the local yaw between the IMU and the
    camera (:func:`_yaw_sums`) read from the ``trusted`` frames, pulled towards the yaw over
    YAW_WIDE_S by YAW_PRIOR_M2; where none is near, the yaw interpolated between the nearest
    steps that have one (the heading drifts slowly; the localizations there may be a wrong
    run, whose own turn would bend the track)."""
    if len(cam) < 2:
        return imu.copy()
    local = _yaw_sums(cam, imu, trusted, fps)
    wide = _yaw_sums(cam, imu, trusted, fps, YAW_WIDE_S)
    local = local + YAW_PRIOR_M2 * wide / np.maximum(np.abs(wide), 1e-12)
    has = np.abs(local) > 0
    k = np.arange(len(local))
    yaw = np.interp(k, k[has], np.unwrap(np.angle(local[has]))) if has.any() else np.zeros(len(local))
    turned = np.einsum("nij,nj->ni", rot_z(yaw), np.diff(imu, axis=0))
    return np.concatenate([imu[:1], imu[:1] + np.cumsum(turned, axis=0)])


def _noise(r: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(3,) per-axis localization noise: the robust spread (MAD) of the residual's steps
    between consecutive localized frames, over sqrt(2); at least NOISE_FLOOR_M."""
    adjacent = np.diff(frames) == 1
    if adjacent.sum() < 10:
        adjacent = np.ones(len(frames) - 1, bool)
    d = np.diff(r, axis=0)[adjacent]
    if len(d) == 0:
        return np.full(3, NOISE_FLOOR_M)
    mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0)
    return np.maximum(1.4826 * mad / np.sqrt(2.0), NOISE_FLOOR_M)


def _step_scores(
    r: np.ndarray,
    f: np.ndarray,
    fps: float,
    w: int,
    sigma: np.ndarray,
    slope: np.ndarray,
    path: np.ndarray,
    cuts: np.ndarray,
) -> np.ndarray:
    """(m,) the step of the residual ``r`` (m, 3) at frames ``f`` before each row, in noise
    units: the difference of its means over up to ``w`` rows on either side, within the segment
    that holds the row (segments start at row 0 and at each of ``cuts``), less the slow trend
    (the local ``slope`` times the time between the two windows' middles) and less the drift
    that the IMU may gather between their middles (a window may reach across a gap). 0 where a
    segment starts. Means, not medians: their difference peaks where a step is, where the
    medians' is flat for half a window around it."""
    m = len(r)
    idx = np.arange(m)
    bounds = np.concatenate([[0], cuts, [m]])
    seg = np.searchsorted(bounds, idx, side="right") - 1
    lo, hi = np.maximum(idx - w, bounds[seg]), np.minimum(idx + w, bounds[seg + 1])
    n_left, n_right = idx - lo, hi - idx
    nl = np.maximum(n_left, 1)
    c = np.concatenate([np.zeros((1, 3)), np.cumsum(r, axis=0)])
    ct = np.concatenate([[0.0], np.cumsum(f / fps)])
    left, right = (c[idx] - c[lo]) / nl[:, None], (c[hi] - c[idx]) / n_right[:, None]
    t_left, t_right = (ct[idx] - ct[lo]) / nl, (ct[hi] - ct[idx]) / n_right
    mid_left, mid_right = f[np.maximum(idx - (n_left + 1) // 2, 0)], f[np.minimum(idx + n_right // 2, m - 1)]
    scale = sigma * np.sqrt(1.0 / nl + 1.0 / n_right)[:, None]
    delta = right - left - slope * (t_right - t_left)[:, None]
    z = _excess(delta, _allowance(path, fps, mid_left, mid_right), scale)
    z[n_left == 0] = 0.0
    return z


def _slope(r: np.ndarray, f: np.ndarray, fps: float, base: int) -> np.ndarray:
    """(m, 3) the local slope (m/s) of the residual ``r`` (m, 3) at frames ``f``: the median,
    over the SLOPE_WINDOW_S around each frame, of its differences ``base`` rows apart (those
    that span no long gap) over their time. A median: a step of a wrong run sits in few of them."""
    m = len(r)
    if m <= base:
        return np.zeros((m, 3))
    dt = (f[base:] - f[:-base]) / fps
    d = (r[base:] - r[:-base]) / dt[:, None]
    d[dt > 3 * base / fps] = np.nan
    half = max(base, int(round(SLOPE_WINDOW_S * fps / 2)))
    d = np.concatenate([np.full((base // 2, 3), np.nan), d, np.full((base - base // 2, 3), np.nan)])  # row t: centred
    padded = np.concatenate([np.full((half, 3), np.nan), d, np.full((half, 3), np.nan)])
    view = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1, axis=0)[:m]
    with warnings.catch_warnings():  # rows with no difference at all (long gaps) give NaN: 0
        warnings.simplefilter("ignore", RuntimeWarning)
        out = np.nanmedian(view, axis=2)
    return np.nan_to_num(out)


def _allowance(path: np.ndarray, fps: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(m) what the turned IMU track may drift between frames ``lo`` and ``hi`` (any shape):
    DRIFT_M plus DRIFT_SHARE of the IMU's horizontal path between them plus DRIFT_M_S per second."""
    return DRIFT_M + DRIFT_SHARE * (path[hi] - path[lo]) + DRIFT_M_S * (hi - lo) / fps


def _excess(delta: np.ndarray, allow: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """The norm, in noise units ``scale`` (..., 3), of a residual difference ``delta`` (..., 3)
    shrunk by ``allow`` (...) metres."""
    size = np.linalg.norm(delta, axis=-1)
    shrunk = delta * (np.maximum(size - allow, 0.0) / np.maximum(size, 1e-12))[..., None]
    return np.linalg.norm(shrunk / scale, axis=-1)


def _runs_stage(
    cam: np.ndarray, imu: np.ndarray, localized: np.ndarray, trusted: np.ndarray, fps: float, max_run_s: float
) -> tuple[np.ndarray, dict]:
    """Stage 1 (see the module docstring) with the yaw read from the ``trusted`` frames:
    (T,) bool of the frames kept, and what was found."""
    n = len(cam)
    frames = np.flatnonzero(localized)
    turned = _turned_imu(cam, imu, np.flatnonzero(trusted), fps)
    r = cam[frames] - turned[frames]
    sigma = _noise(r, frames)
    path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(imu[:, :2], axis=0), axis=1))])
    # Lone outliers: off the median of the frames around them.
    half = MEDIAN_HALF
    padded = np.concatenate([np.full((half, 3), np.nan), r, np.full((half, 3), np.nan)])
    around = np.nanmedian(np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1, axis=0), axis=2)
    lone = np.linalg.norm((r - around) / (sigma * np.sqrt(1.0 + 1.571 / (2 * half + 1))), axis=1) > SIGMAS
    good = ~lone
    f, rg = frames[good], r[good]
    m = len(f)
    if m == 0:
        return np.zeros(n, bool), {"sigma_m": sigma, "outliers": int(lone.sum()), "runs": [], "unresolved": []}
    # Steps of the residual, found as a binary segmentation does: the strongest step of each
    # neighbourhood is cut, and the steps are measured again within the pieces, until none is
    # left. Two steps closer than a window (a wrong run, a moment's right poses, another wrong
    # run) are both found: the stronger one would hide the other from a single pass.
    w = max(2, int(round(STEP_WINDOW_S * fps)))
    # The residual's slow trend (the drift, and what the yaw misses times the speed) is taken out.
    slope = _slope(rg, f, fps, w)
    cuts = np.zeros(0, int)
    while True:
        z = _step_scores(rg, f, fps, w, sigma, slope, path, cuts)
        # A step shows at its place and, weaker, up to a window around it: keep the local maxima.
        zp = np.concatenate([np.zeros(w), z, np.zeros(w)])
        local_max = z >= np.max(np.lib.stride_tricks.sliding_window_view(zp, 2 * w + 1), axis=1)
        new = np.flatnonzero((z > SIGMAS) & local_max)
        if not len(new):
            break
        cuts = np.union1d(cuts, new)
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [m]])
    # Each segment's residual at its two ends: medians of up to w frames.
    head = np.array([np.median(rg[a : min(b, a + w)], axis=0) for a, b in zip(starts, ends)])
    tail = np.array([np.median(rg[max(a, b - w) : b], axis=0) for a, b in zip(starts, ends)])
    count = ends - starts
    n_head, n_tail = np.minimum(count, w), np.minimum(count, w)
    # Each segment's own trend at its ends, from its own frames only (a wrong run next to it turns).
    reach = int(round(SLOPE_WINDOW_S * fps))
    slope_head = np.array(
        [_slope(rg[a : min(b, a + reach)], f[a : min(b, a + reach)], fps, w).mean(0) for a, b in zip(starts, ends)]
    )
    slope_tail = np.array(
        [_slope(rg[max(a, b - reach) : b], f[max(a, b - reach) : b], fps, w).mean(0) for a, b in zip(starts, ends)]
    )
    longest = max_run_s * fps

    def near(j: int, k: int) -> bool:
        """Whether segment j (before k) ends within LOOKBACK_S of k's start."""
        return bool(f[ends[j] - 1] >= f[starts[k]] - LOOKBACK_S * fps)

    def disagree(lo: np.ndarray, k: int) -> np.ndarray:
        """Whether segments ``lo`` (before k) and ``k`` disagree."""
        sc = sigma * 1.2533 * np.sqrt(1.0 / n_tail[lo] + 1.0 / n_head[k])[:, None]
        span = (f[starts[k]] - f[ends[lo] - 1])[:, None] / fps
        # Not extrapolated beyond the span it was measured over: the allowance covers the rest.
        trend = 0.5 * (slope_tail[lo] + slope_head[k]) * np.minimum(span, SLOPE_WINDOW_S)
        allow = _allowance(path, fps, f[ends[lo] - 1], np.full(len(lo), f[starts[k]]))
        return _excess(head[k] - tail[lo] - trend, allow, sc) > SIGMAS

    # Segments longer than max_run_s are right (a wrong run is not); without one, the
    # longest is. The others, longest first, are kept when they agree with the nearest kept
    # segment on either side. Those with a kept segment within LOOKBACK_S are decided first,
    # each decision bringing others within reach; the rest (a stretch that a long gap cuts off
    # from every kept segment) last, each kept when nothing near disagrees with it. Deciding
    # such a stretch's longest segment first, by default, would keep a long wrong run there
    # and let it reject the right segments around it.
    on = count > longest
    if not on.any():
        on[int(np.argmax(count))] = True
    order = np.argsort(-count, kind="stable")
    decided = on.copy()

    def votes(k: int) -> list[bool]:
        """Whether k agrees with the nearest kept segment on each side that is near."""
        before, after = np.flatnonzero(on[:k]), k + 1 + np.flatnonzero(on[k + 1 :])
        out = []
        if len(before) and near(int(before[-1]), k):
            out.append(not disagree(before[-1:], k)[0])
        if len(after) and near(k, int(after[0])):
            out.append(not disagree(np.array([k]), int(after[0]))[0])
        return out

    changed = True
    while changed:
        changed = False
        for k in order:
            if not decided[k] and (v := votes(int(k))):
                on[k], decided[k], changed = any(v), True, True
    for k in order:
        if not decided[k]:
            v = votes(int(k))
            on[k] = any(v) if v else True
    # A kept segment that both its kept neighbours disagree with, while they agree with each
    # other across it, was let in before they were: it goes (a wrong run decided first).
    changed = True
    while changed:
        changed = False
        chain = np.flatnonzero(on)
        for prev, k, nxt in zip(chain[:-2], chain[1:-1], chain[2:]):
            if count[k] > longest or not (near(int(prev), int(k)) and near(int(k), int(nxt))):
                continue
            if (
                disagree(np.array([prev]), int(k))[0]
                and disagree(np.array([k]), int(nxt))[0]
                and not disagree(np.array([prev]), int(nxt))[0]
            ):
                on[k], changed = False, True
                break
    chain = np.flatnonzero(on)
    kept = np.zeros(n, bool)
    kept[f[np.repeat(on, count)]] = True
    runs = [[int(f[a]), int(f[b - 1]) + 1] for a, b, o in zip(starts, ends, on) if not o]
    unresolved = [
        {
            "frame": int(f[starts[k]]),
            "kind": "disagreeing link kept",
            "size_m": round(float(np.linalg.norm(head[k] - tail[j])), 3),
        }
        for j, k in zip(chain[:-1], chain[1:])
        if near(int(j), int(k)) and disagree(np.array([j]), int(k))[0]
    ]
    return kept, {"sigma_m": sigma, "outliers": int(lone.sum()), "runs": runs, "unresolved": unresolved}


def _fill(
    cam_pos: np.ndarray, imu_pos: np.ndarray, kept: np.ndarray, min_baseline_m: float, close_gaps: bool
) -> np.ndarray:
    """(T, 3) the kept localizations, every hole bridged by the IMU (see :func:`filter_localization`)."""
    n_frames = len(cam_pos)
    frames = np.flatnonzero(kept)
    t_f = np.where(kept[:, None], cam_pos, np.nan)
    invalid = ~kept
    if not invalid.any():
        return t_f
    disp_cam, disp_imu = np.diff(cam_pos[frames], axis=0), np.diff(imu_pos[frames], axis=0)
    global_yaw = best_yaw(disp_imu, disp_cam)
    starts = np.flatnonzero(invalid & ~np.r_[False, invalid[:-1]])
    ends = np.flatnonzero(invalid & ~np.r_[invalid[1:], False])
    before, after = starts - 1, ends + 1
    inner = (before >= 0) & (after < n_frames)
    lo, hi = np.where(inner, before, 0), np.where(inner, after, 0)  # both kept where inner
    d_cam, d_imu = (cam_pos[hi] - cam_pos[lo])[:, :2], (imu_pos[hi] - imu_pos[lo])[:, :2]
    local_yaw = np.arctan2(d_cam[:, 1], d_cam[:, 0]) - np.arctan2(d_imu[:, 1], d_imu[:, 0])
    long_enough = np.minimum(np.linalg.norm(d_cam, axis=1), np.linalg.norm(d_imu, axis=1)) >= min_baseline_m
    yaw = np.where(inner & long_enough, local_yaw, global_yaw)
    anchor = np.where(before >= 0, before, after)  # one kept neighbour at the sequence ends
    block = np.cumsum(invalid & ~np.r_[False, invalid[:-1]]) - 1  # hole index of each frame
    holes = np.flatnonzero(invalid)
    hb = block[holes]
    step = imu_pos[holes] - imu_pos[anchor[hb]]
    t_f[holes] = cam_pos[anchor[hb]] + np.einsum("nij,nj->ni", rot_z(yaw[hb]), step)
    if close_gaps:
        # What the turned IMU track misses the far neighbour by, spread linearly over the hole.
        miss = cam_pos[hi] - (cam_pos[lo] + np.einsum("nij,nj->ni", rot_z(yaw), imu_pos[hi] - imu_pos[lo]))
        share = (holes - lo[hb]) / np.maximum(hi[hb] - lo[hb], 1)
        t_f[holes] += np.where(inner[hb, None], share[:, None] * miss[hb], 0.0)
    return t_f


def _pair_limit(
    limit: np.ndarray, kept: np.ndarray, v_imu: np.ndarray, eta: float, speed_noise: float, close_gaps: bool
) -> np.ndarray:
    """(T - 1,) stage 2's speed limit of each pair of the filled track. A pair with a filled
    frame moves as the IMU does, so the IMU's own speed (times eta) is allowed there too.
    Without ``close_gaps`` the pair where a hole's bridge meets the next kept frame carries
    what the IMU drifted over the hole; it is not tested (inf), or the paper's test would eat
    into the good frames after every hole, one per round."""
    filled = ~kept
    out = np.where(filled[:-1] | filled[1:], np.maximum(limit, eta * v_imu + speed_noise), limit)
    if not close_gaps:
        out = np.where(filled[:-1] & kept[1:], np.inf, out)
    return out


def filter_localization(
    cam_pos: np.ndarray,
    imu_pos: np.ndarray,
    fps: float,
    eta: float = ETA,
    eps: float = EPS_M_S,
    max_run_s: float = 10.0,
    min_baseline_m: float = 0.2,
    max_iterations: int = 100,
    close_gaps: bool = True,
) -> FilterResult:
    """Algorithm 1: the camera trajectory with wrong localizations removed and every hole
    filled from the IMU (see the module docstring for the two stages).

    Args:
        cam_pos: (T, 3) localized head-camera positions in the scene, NaN where a frame was
            not localized.
        imu_pos: (T, 3) the head-camera positions the IMU predicts, in the IMU's own world
            (finite at every frame).
        fps: frame rate.
        eta: Algorithm 1's ratio: on the filled track the camera may be at most this much
            faster than the IMU, plus SIGMAS times the speed noise of the measured noise.
        eps: the camera's top speed (m/s) on the filled track, plus the same noise.
        max_run_s: a run of localizations that steps away from its neighbours and back is
            rejected when not longer than this; a longer one is taken as right.
        min_baseline_m: a hole whose neighbours are closer than this horizontally (in either
            trajectory) takes the global yaw instead: the direction of a short displacement
            is mostly localization noise.
        max_iterations: a bound on Algorithm 1's rounds (stage 2); reaching it is reported.
        close_gaps: spread what the IMU drifted over a hole linearly over it (beyond the paper).
    Returns:
        FilterResult.

    Filling: a hole a..b between kept frames a-1 and b+1 follows the IMU from a-1,
    t_f[j] = t_f[a-1] + R (imu_pos[j] - imu_pos[a-1]), with R the yaw that turns the
    horizontal direction of imu_pos[b+1] - imu_pos[a-1] onto that of cam_pos[b+1] -
    cam_pos[a-1]. A hole at either end of the sequence has one kept neighbour; it follows the
    IMU from there with the yaw fitted to all kept frames (2-D Procrustes of the consecutive
    displacements; none with a single kept frame, which keeps the IMU's own heading). The paper
    integrates a hole from its start only, which leaves what the IMU drifted over the hole as a
    step at b+1; with ``close_gaps`` (the default) that miss is spread linearly over the hole,
    so that the bridge meets both neighbours. Over a gap of seconds the miss is decimetres, and
    the fit has no camera there to correct it.
    """
    cam_pos = np.asarray(cam_pos, dtype=np.float64)
    imu_pos = np.asarray(imu_pos, dtype=np.float64)
    n_frames = len(cam_pos)
    if cam_pos.shape != (n_frames, 3) or imu_pos.shape != (n_frames, 3):
        raise ValueError(f"cam_pos and imu_pos must both be (T, 3), got {cam_pos.shape} and {imu_pos.shape}")
    if fps <= 0 or eta <= 0 or eps <= 0 or max_run_s <= 0:
        raise ValueError("fps, eta, eps and max_run_s must be positive")
    if not np.isfinite(imu_pos).all():
        raise InputError("imu", "the IMU head positions are not finite at every frame")
    localized = np.isfinite(cam_pos).all(axis=1)
    if not localized.any():
        raise InputError("localization", "no frame was localized, so the IMU cannot be placed in the scene")

    # Stage 1, twice: the second pass reads the yaw from the first's kept frames only.
    kept, found = _runs_stage(cam_pos, imu_pos, localized, localized, fps, max_run_s)
    if kept.sum() >= 2:
        kept, found = _runs_stage(cam_pos, imu_pos, localized, kept, fps, max_run_s)
    if not kept.any():  # nothing agrees with anything: keep the localizations, stage 2 decides
        kept = localized.copy()
    sigma = found["sigma_m"]
    # Stage 2: Algorithm 1 on the filled track.
    speed_noise = SIGMAS * np.sqrt(2.0) * float(np.linalg.norm(sigma)) * fps
    v_imu = np.linalg.norm(np.diff(imu_pos, axis=0), axis=1) * fps
    limit = np.minimum(eta * v_imu, eps) + speed_noise
    stage1 = kept.copy()
    iterations, capped = 0, False
    unresolved = list(found["unresolved"])
    while True:
        t_f = _fill(cam_pos, imu_pos, kept, min_baseline_m, close_gaps)
        v_cam = np.linalg.norm(np.diff(t_f, axis=0), axis=1) * fps
        pair_limit = _pair_limit(limit, kept, v_imu, eta, speed_noise, close_gaps)
        fast = v_cam > pair_limit
        # A kept frame goes when both its pairs are too fast, or its one such pair has no other
        # kept frame (or is at the sequence's end); of a too-fast pair of two kept frames whose
        # other pairs are fine, the one the IMU disagrees with more (its other pair) goes.
        f_left = np.r_[False, fast]  # the pair before the frame
        f_right = np.r_[fast, False]
        drop = kept & f_left & f_right
        single = fast & ~(drop[:-1] | drop[1:])
        a, b = np.flatnonzero(single), np.flatnonzero(single) + 1
        excess_a = np.r_[0.0, v_cam - pair_limit][a]  # how fast a's other pair is (<= 0: fine)
        excess_b = np.r_[v_cam - pair_limit, 0.0][b]
        pick_a = kept[a] & (~kept[b] | (excess_a >= excess_b))
        drop[a[pick_a]] = True
        drop[b[~pick_a & kept[b]]] = True
        drop &= kept
        if not drop.any() or kept.sum() - drop.sum() < 1:
            break
        if iterations >= max_iterations:
            capped = True
            break
        kept &= ~drop
        iterations += 1
    # Every exit leaves ``kept`` as the last round filled and tested it.
    for i in np.flatnonzero(fast)[:20]:
        unresolved.append(
            {"frame": int(i), "kind": "camera faster than the IMU allows", "speed_m_s": round(float(v_cam[i]), 2)}
        )
    invalid = ~kept
    stats = {
        "sigma_m": [round(float(x), 4) for x in sigma],
        "outliers": found["outliers"],
        "runs": found["runs"],
        "speed_rejected": int((stage1 & ~kept).sum()),
        "unresolved": unresolved,
        "capped": capped,
    }
    return FilterResult(t_f=t_f, invalid=invalid, removed=localized & invalid, iterations=iterations, stats=stats)
