"""Algorithm 1 of the HPS supplementary: reject wrong camera localizations by comparing
the camera's speed with the IMU's, and fill the holes with the IMU's own motion.

The IMU's world has an unknown heading and origin, so the two trajectories are compared
through speeds, which no rotation or translation changes. The IMU's relative motion over
a fraction of a second is accurate to centimetres (its drift is a few percent of the
distance, plus about 1 deg/min of heading), while a wrong localization jumps by decimetres
to metres: a jump shows up as a pair of consecutive frames whose speeds disagree.

Filling uses a yaw only (about +Z): both worlds have Z along gravity, and a full
rotation would tilt the IMU's vertical.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hps_core.errors import InputError
from hps_core.fusion.alignment import best_yaw, rot_z

# Defaults, for head motion at 30 fps with ~2 cm (3-D RMS) of localization noise per frame.
# The noise of one speed difference is about sqrt(2) * 1.15 cm * 30 fps = 0.5 m/s per axis, so
# eta = 2 m/s sits 4 standard deviations out: a good frame is almost never rejected, while a
# 0.5 m jump is 15 m/s at 30 fps. The head moves at up to ~2 m/s when walking briskly; eps =
# 4 m/s leaves room for that plus the noise and rejects anything faster, even if the IMU agreed.
ETA_M_S = 2.0
EPS_M_S = 4.0
GAP_BASE_S = 0.25  # the longest time base of a speed difference (see _pair_error)


@dataclass
class FilterResult:
    """Output of :func:`filter_localization`.

    Attributes:
        t_f: (T, 3) filtered camera positions in the scene: the localization where it is
            kept, the IMU's motion integrated from a kept neighbour elsewhere.
        invalid: (T,) bool, True where the frame was not localized or was rejected.
        removed: (T,) bool, True where a localization was rejected (a subset of ``invalid``).
        iterations: rounds of rejection until every pair agreed.
    """

    t_f: np.ndarray
    invalid: np.ndarray
    removed: np.ndarray
    iterations: int


def _pair_error(
    cam: np.ndarray, imu: np.ndarray, frames: np.ndarray, lo: np.ndarray, hi: np.ndarray, fps: float
) -> tuple[np.ndarray, np.ndarray]:
    """|speed_cam - speed_imu| and speed_cam (m/s) between kept frames ``lo`` and ``hi``
    (indices into the kept-frame arrays, any shape; lo == hi gives zeros).

    Across a gap the difference of the two displacements is divided by at most
    GAP_BASE_S instead of the whole gap: a wrong localization after a gap of seconds is as
    wrong as one after a frame, and averaged over the gap it would pass. The IMU's drift
    over a few seconds (a few percent of the distance walked) stays well below eta so."""
    gap = np.maximum(frames[hi] - frames[lo], 1)
    dt = gap / fps
    d_cam, d_imu = cam[hi] - cam[lo], imu[hi] - imu[lo]
    dist_cam = np.linalg.norm(d_cam, axis=-1)
    # Consecutive frames: the speeds, as in the paper. Across a gap the displacements
    # themselves (``imu`` comes turned by the recording's yaw), since over seconds a wrong
    # place can lie at the right distance.
    diff = np.where(gap > 1, np.linalg.norm(d_cam - d_imu, axis=-1), np.abs(dist_cam - np.linalg.norm(d_imu, axis=-1)))
    base = np.minimum(dt, max(GAP_BASE_S, 1.0 / fps))
    return diff / base, dist_cam / dt


def _turned_imu(
    cam: np.ndarray, imu: np.ndarray, frames: np.ndarray, fps: float, eta: float, window_s: float = 2.0
) -> np.ndarray:
    """(T, 3) the IMU track with each step turned by the local yaw between the IMU and the
    camera, for comparing displacements across gaps (see :func:`_pair_error`). The yaw of
    step k is that of the sum, over the consecutive localized frames within ``window_s``
    whose speeds agree, of the camera steps against the IMU steps (2-D, as complex numbers),
    so that a drifting IMU heading is followed; where no such frames are near, the yaw of
    the whole recording."""
    n = len(cam)
    step_imu = np.diff(imu, axis=0)
    adjacent = frames[:-1][np.diff(frames) == 1]
    d_cam = cam[adjacent + 1] - cam[adjacent]
    d_imu = step_imu[adjacent]
    agree = np.abs(np.linalg.norm(d_cam, axis=1) - np.linalg.norm(d_imu, axis=1)) * fps < eta
    z = np.zeros(max(n - 1, 0), complex)
    z[adjacent[agree]] = np.conj(d_imu[agree, 0] + 1j * d_imu[agree, 1]) * (d_cam[agree, 0] + 1j * d_cam[agree, 1])
    total = z.sum()
    w = max(1, int(round(window_s * fps)))
    c = np.concatenate([[0], np.cumsum(z)])
    k = np.arange(n - 1)
    local = c[np.minimum(k + w + 1, n - 1)] - c[np.maximum(k - w, 0)]
    local = np.where(np.abs(local) > 0, local, total)
    turned = np.einsum("nij,nj->ni", rot_z(np.angle(local)), step_imu)
    return np.concatenate([imu[:1], imu[:1] + np.cumsum(turned, axis=0)])


def _agrees(bad: np.ndarray, pair: np.ndarray) -> np.ndarray:
    """Whether each pair index (any shape) is a consistent pair, or no pair at all."""
    return (pair < 0) | (pair > len(bad) - 1) | ~bad[np.clip(pair, 0, len(bad) - 1)]


def _reject_round(
    cam: np.ndarray, imu: np.ndarray, frames: np.ndarray, fps: float, eta: float, eps: float, max_run: int
) -> np.ndarray | None:
    """One round of Algorithm 1 over the n kept frames: (n,) bool of frames to reject, or
    None when every consecutive pair agrees.

    Each inconsistent pair (p, q) is explained by a run of frames next to it whose removal
    leaves a consistent pair (a "bridge") in its place: the last k frames up to p, or the first
    k from q, k <= max_run. A run costs its length k when its bridge agrees, the pair at its
    far edge disagrees too, and both frames of the bridge look right (their pairs outside the
    bridge agree, or they have none). A lone wrong frame, whose two pairs both disagree, is
    the k = 1 case; a burst of wrong frames goes whole, since only the bridge past its end
    agrees. Weaker explanations pay a penalty on top of k:

    - the run reaches the first or last kept frame, so no bridge can confirm it (at the
      sequence ends one pair suffices): + max_run / 4;
    - its far edge is a consistent pair, so the run cuts into frames that agree with their
      neighbour: + max_run / 4. This still finds a wrong frame next to a gap, whose pair across
      the gap is too long (too lax in m/s) to notice it, from its other pair; and a pair that
      only noise pushed over eta loses one frame;
    - a frame of its bridge does not look right: + 1.5 (less than 2, so that in "wrong, good,
      wrong" each wrong frame goes alone rather than the three together). The threshold is in
      m/s, so a long bridge is lax, and without this a long run could end on the next wrong
      frame and pass for a burst;
    - nothing within reach agrees: the frame of the pair whose removal leaves the smaller
      disagreement goes (a fallback, + 10 max_run, so that every round makes progress).

    Ties go to the bridge with the smaller error (< 0.5 added). Each pair takes its cheapest
    run, and the round applies it unless a cheaper run of another pair already removes one of
    the pair's frames: this is how the pairs inside a burst, which no short run explains, are
    left to the burst's own run.
    """
    n = len(frames)
    if n < 2:
        return None
    idx = np.arange(n - 1)
    err, speed = _pair_error(cam, imu, frames, idx, idx + 1, fps)
    bad = (err > eta) | (speed > eps)
    if not bad.any():
        return None
    i = np.flatnonzero(bad)[:, None]  # (B, 1): pair i joins kept frames i and i + 1
    k = np.arange(1, max_run + 1)[None, :]  # (1, K)
    shape = (len(i), max_run)
    # Left runs remove i-k+1 .. i and bridge i-k -> i+1; right runs remove i+1 .. i+k and bridge
    # i -> i+k+1. "far" is the pair between the run and the bridge's far frame, "near" and
    # "beyond" the pairs of the bridge's frames outside the bridge.
    sides = (
        dict(
            lo=i - k,
            hi=np.broadcast_to(i + 1, shape),
            first=i - k + 1,
            last=np.broadcast_to(i, shape),
            exists=i - k + 1 >= 0,
            far=i - k,
            near=i + 1,
            beyond=i - k - 1,
        ),
        dict(
            lo=np.broadcast_to(i, shape),
            hi=i + k + 1,
            first=np.broadcast_to(i + 1, shape),
            last=i + k,
            exists=i + k <= n - 1,
            far=i + k,
            near=i - 1,
            beyond=i + k + 1,
        ),
    )
    costs, firsts, lasts = [], [], []
    for side in sides:
        exists = side["exists"]
        end = exists & ((side["lo"] < 0) | (side["hi"] > n - 1))
        real = exists & ~end
        e, s = _pair_error(cam, imu, frames, np.clip(side["lo"], 0, n - 1), np.clip(side["hi"], 0, n - 1), fps)
        consistent = real & (e <= eta) & (s <= eps)
        cutting = consistent & _agrees(bad, side["far"])
        untrusted = ~(_agrees(bad, side["near"]) & (end | _agrees(bad, side["beyond"])))
        cost = (
            k + np.where(end, 0.5, 0.5 * np.minimum(e / eta, 1.0)) + 0.25 * max_run * (end | cutting) + 1.5 * untrusted
        )
        fallback = real & ~consistent & (k == 1)
        cost = np.where(consistent | end, cost, np.where(fallback, 10.0 * max_run + np.minimum(e / eta, 1e3), np.inf))
        costs.append(cost)
        firsts.append(np.broadcast_to(side["first"], shape))
        lasts.append(np.broadcast_to(side["last"], shape))
    cost = np.concatenate(costs, axis=1)
    # Every pair has a finite candidate: its frame p is either the first kept frame (an end
    # run) or has a neighbour to bridge from (a consistent or a fallback run).
    rows, best = np.arange(len(i)), np.argmin(cost, axis=1)
    cost = cost[rows, best]
    first = np.concatenate(firsts, axis=1)[rows, best]
    last = np.concatenate(lasts, axis=1)[rows, best]
    # A pair that a cheaper run already explains (the run removes one of its frames) keeps
    # its own run back: inside a burst, no short run explains a pair, and the long one it
    # would take instead could reach into good frames. A run reaches at most max_run frames
    # from its pair, so only the nearest 2 max_run + 2 inconsistent pairs on each side can
    # cover a pair.
    reach = min(len(i) - 1, 2 * max_run + 2)
    other = rows[:, None] + np.arange(-reach, reach + 1)[None, :]
    inside = (other >= 0) & (other < len(i))
    other = np.clip(other, 0, len(i) - 1)
    pair = i  # (B, 1)
    covered = inside & (first[other] <= pair + 1) & (last[other] >= pair) & (cost[other] < cost[:, None])
    apply = ~covered.any(axis=1)
    first, last = first[apply], last[apply]
    marks = np.zeros(n + 1, dtype=np.int64)
    np.add.at(marks, first, 1)
    np.add.at(marks, last + 1, -1)
    return np.cumsum(marks)[:n] > 0


def filter_localization(
    cam_pos: np.ndarray,
    imu_pos: np.ndarray,
    fps: float,
    eta: float = ETA_M_S,
    eps: float = EPS_M_S,
    max_outlier_run_s: float = 1.0,
    min_baseline_m: float = 0.2,
    max_iterations: int = 100,
    close_gaps: bool = True,
) -> FilterResult:
    """Algorithm 1: the camera trajectory with wrong localizations removed and every hole
    filled from the IMU.

    Args:
        cam_pos: (T, 3) localized head-camera positions in the scene, NaN where a frame was
            not localized.
        imu_pos: (T, 3) the head-camera positions the IMU predicts, in the IMU's own world
            (finite at every frame).
        fps: frame rate.
        eta: largest |speed_cam - speed_imu| (m/s) of a consistent pair of consecutive kept frames.
        eps: largest camera speed (m/s) of a consistent pair.
        max_outlier_run_s: the longest run of wrong localizations looked for in one piece.
        min_baseline_m: a hole whose neighbours are closer than this horizontally (in either
            trajectory) takes the global yaw instead: the direction of a short displacement
            is mostly localization noise.
        max_iterations: a bound on the rounds of rejection.
    Returns:
        FilterResult (t_f (T, 3), invalid (T,), removed (T,), iterations).

    Rejection: pairs of consecutive kept frames whose speeds disagree by more than eta, or
    whose camera speed exceeds eps, are inconsistent; the frames responsible are removed (see
    :func:`_reject_round`) and the speeds recomputed over the remaining consecutive frames,
    until every pair is consistent. Filling: a hole a..b between kept frames a-1 and b+1
    follows the IMU from a-1, t_f[j] = t_f[a-1] + R (imu_pos[j] - imu_pos[a-1]), with R the
    yaw that turns the horizontal direction of imu_pos[b+1] - imu_pos[a-1] onto that of
    cam_pos[b+1] - cam_pos[a-1]. A hole at either end of the sequence has one kept neighbour;
    it follows the IMU from there with the yaw fitted to all kept frames (2-D Procrustes of
    the consecutive displacements; none with a single kept frame, which keeps the IMU's own
    heading). The paper integrates a hole from its start only, which leaves what the IMU
    drifted over the hole as a step at b+1; with ``close_gaps`` (the default, beyond the
    paper) that miss is spread linearly over the hole, so that the bridge meets both
    neighbours. Over a gap of seconds the miss is decimetres, and the fit has no camera
    there to correct it.
    """
    cam_pos = np.asarray(cam_pos, dtype=np.float64)
    imu_pos = np.asarray(imu_pos, dtype=np.float64)
    n_frames = len(cam_pos)
    if cam_pos.shape != (n_frames, 3) or imu_pos.shape != (n_frames, 3):
        raise ValueError(f"cam_pos and imu_pos must both be (T, 3), got {cam_pos.shape} and {imu_pos.shape}")
    if fps <= 0 or eta <= 0 or eps <= 0:
        raise ValueError("fps, eta and eps must be positive")
    if not np.isfinite(imu_pos).all():
        raise InputError("imu", "the IMU head positions are not finite at every frame")
    localized = np.isfinite(cam_pos).all(axis=1)
    if not localized.any():
        raise InputError("localization", "no frame was localized, so the IMU cannot be placed in the scene")

    frames = np.flatnonzero(localized)
    max_run = max(1, int(round(max_outlier_run_s * fps)))
    imu_turned = _turned_imu(cam_pos, imu_pos, frames, fps, eta)
    iterations = 0
    while iterations < max_iterations:
        reject = _reject_round(cam_pos[frames], imu_turned[frames], frames, fps, eta, eps, max_run)
        if reject is None or reject.all():
            break
        frames = frames[~reject]
        iterations += 1

    kept = np.zeros(n_frames, dtype=bool)
    kept[frames] = True
    t_f = np.where(kept[:, None], cam_pos, np.nan)
    invalid = ~kept
    if invalid.any():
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
    return FilterResult(t_f=t_f, invalid=invalid, removed=localized & invalid, iterations=iterations)
