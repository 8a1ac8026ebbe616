"""The temporal check of a video's localization: a head cannot jump.

A wrong pose (a symmetric room seen from its other side, a repeated wall) is usually
metres and tens of degrees away from the right poses of the frames around it. The
localized frames are chained in time order: a frame continues a chain when the chain's
last frame, at most ``window_s`` earlier, agrees with it, their camera centres within
``speed_mps * dt + slack_m`` and their rotations within ``turn_dps * dt + slack_deg``
(it joins the one whose last frame is the most recent: an older chain's bounds have grown
with the time since, so it agrees more easily, also with a wrong pose). Chains that overlap in time, give or take
``window_s``, contradict each other; a chain with fewer frames than one it contradicts is
rejected. So a single wrong frame, or a short run of them (a wrong keyframe followed by
tracking), loses against the right chain around it, while a long gap (no frame within
``window_s``) lets the localization start afresh.

The bounds are generous for a walking head (2.5 m/s and 180 degrees/s, plus the slack)
and far below the jumps of the wrong poses seen on the benchmarks (2 to 6 m, 90 to 180
degrees).
"""

from __future__ import annotations

import numpy as np

from hps_core.geometry.pose_error import rotation_angle_deg


def temporal_outliers(
    times: np.ndarray,
    poses: np.ndarray,
    window_s: float = 2.0,
    speed_mps: float = 2.5,
    turn_dps: float = 180.0,
    slack_m: float = 0.25,
    slack_deg: float = 10.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) bool outliers of (N,) times in seconds and (N, 4, 4) camera-to-world poses, and
    each frame's chain (an index; chains numbered in order of their first frame)."""
    times, poses = np.asarray(times, float), np.asarray(poses, float)
    order = np.argsort(times, kind="stable")
    chain = np.full(len(times), -1, np.int64)
    last: list[int] = []  # per chain, its last frame (an index into times)
    size: list[int] = []
    open_chains: list[int] = []  # the chains whose last frame is within window_s of the current one
    for i in order:
        # Frames come in time order: a chain that ends too long ago can never be joined again.
        open_chains = [c for c in open_chains if times[i] - times[last[c]] <= window_s]
        best = -1
        for c in open_chains:
            j = last[c]
            dt = times[i] - times[j]
            dist = float(np.linalg.norm(poses[i, :3, 3] - poses[j, :3, 3]))
            turn = float(rotation_angle_deg(poses[i : i + 1, :3, :3], poses[j : j + 1, :3, :3])[0])
            # The agreeing chain whose last frame is the most recent: the tightest bound. (An
            # older chain agrees more easily, its bounds grown with the time since.)
            if dist <= speed_mps * dt + slack_m and turn <= turn_dps * dt + slack_deg:
                if best < 0 or times[j] > times[last[best]]:
                    best = c
        if best < 0:
            last.append(int(i))
            size.append(0)
            best = len(last) - 1
            open_chains.append(best)
        chain[i] = best
        last[best] = int(i)
        size[best] += 1
    if not len(times):
        return np.zeros(0, bool), chain
    start, end = np.full(len(size), np.inf), np.full(len(size), -np.inf)
    np.minimum.at(start, chain, times)
    np.maximum.at(end, chain, times)
    sizes = np.array(size)
    rejected = np.zeros(len(size), bool)
    for c in range(len(size)):
        overlap = (start <= end[c] + window_s) & (end >= start[c] - window_s)
        overlap[c] = False
        rejected[c] = bool((sizes[overlap] > sizes[c]).any())
    return rejected[chain], chain
