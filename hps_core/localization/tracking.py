"""Tracking between keyframes (``localize.track``): a full localization on a keyframe, then,
on each of the next frames, the previous frame's 2D-3D inliers followed into it by optical
flow and the pose solved again from them.

A full localization costs features, retrieval and matching against ``top_k`` database
photos; a tracked frame costs one pyramidal Lucas-Kanade flow of a few hundred points
(OpenCV, checked forward and backward) and one small LO-RANSAC (pycolmap). The 3D points
stay the database's, so the pose does not drift the way visual odometry does; it only
loses points as they leave the view or fail the flow check.

A tracked pose goes through the same acceptance as a full one (``min_inliers``, the
inliers' spread, the mapped scene) and, as a temporal check, may not jump more than
``MAX_STEP_M`` or ``MAX_STEP_DEG`` from the previous frame's. A frame whose tracking fails
is localized in full instead, and tracking resumes from it.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from hps_core.localization.features import to_gray
from hps_core.localization.localizer import Localizer

MAX_STEP_M = 0.5  # a head moves less than this between two frames
MAX_STEP_DEG = 20.0
FLOW_WINDOW = 21  # px, the Lucas-Kanade window
FLOW_LEVELS = 3
FLOW_BACK_PX = 1.0  # forward-backward flow check


def _turn_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


class FrameTracker:
    """Localizes consecutive frames: in full on a keyframe (or where tracking fails), by
    tracking otherwise. One tracker per run of consecutive frames."""

    def __init__(self, localizer: Localizer):
        self.localizer = localizer
        self.state = None  # (gray frame, (N, 2) inlier pixels, (N, 3) their points, pose)

    def localize(self, rgb: np.ndarray, keyframe: bool) -> tuple[np.ndarray | None, dict]:
        """(4, 4) camera-to-world pose (or None) of the next frame, and its stats."""
        if keyframe or self.state is None:
            return self._full(rgb)
        pose, stats = self._track(rgb)
        if pose is not None:
            return pose, stats
        pose, full = self._full(rgb)
        full["tracking_failed"] = stats.get("rejected", "")
        return pose, full

    def _full(self, rgb):
        pose, stats = self.localizer.localize(rgb)
        last = self.localizer.last_inliers
        self.state = None if pose is None or last is None else (to_gray(last[0]), last[1], last[2], pose)
        return pose, stats

    def _track(self, rgb):
        loc = self.localizer
        times = {}
        t = time.perf_counter()
        small, factor = loc.prepare(rgb)
        gray = to_gray(small)
        times["undistort"] = time.perf_counter() - t
        t = time.perf_counter()
        before, points, world, previous = self.state
        flow = {
            "winSize": (FLOW_WINDOW, FLOW_WINDOW),
            "maxLevel": FLOW_LEVELS,
            "criteria": (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01),
        }
        start = points.reshape(-1, 1, 2).astype(np.float32)
        ahead, ok, _ = cv2.calcOpticalFlowPyrLK(before, gray, start, None, **flow)
        back, ok_back, _ = cv2.calcOpticalFlowPyrLK(gray, before, ahead, None, **flow)
        ahead, back = ahead.reshape(-1, 2), back.reshape(-1, 2)
        h, w = gray.shape
        keep = (
            ok.ravel().astype(bool)
            & ok_back.ravel().astype(bool)
            & (np.linalg.norm(back - points, axis=1) < FLOW_BACK_PX)
            & (ahead >= 0).all(1)
            & (ahead < [w, h]).all(1)
        )
        times["tracking"] = time.perf_counter() - t
        stats = {"tracked": True, "tracked_points": int(keep.sum())}
        t = time.perf_counter()
        pose, inl = loc.solve(ahead[keep], world[keep], (h, w), factor, stats)
        if pose is not None:
            step = float(np.linalg.norm(pose[:3, 3] - previous[:3, 3]))
            turn = _turn_deg(pose, previous)
            if step > MAX_STEP_M or turn > MAX_STEP_DEG:
                stats["rejected"] = f"a jump of {step:.2f} m, {turn:.1f} deg from the previous frame"
                pose = None
        times["pose"] = time.perf_counter() - t
        stats["seconds"] = {k: round(v, 4) for k, v in times.items()}
        self.state = None if pose is None else (gray, ahead[keep][inl], world[keep][inl], pose)
        return pose, stats
