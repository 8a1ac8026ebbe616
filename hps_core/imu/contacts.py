"""Foot contacts and sitting, from the body model's motion.

Foot contacts (when the recording has none of its own): a contact set (heel or
toe of either foot) touches the ground in a frame when its lowest vertex is
within ``height_tol`` of the lowest sole point of that frame, and its centre moves
slower than ``speed_tol``. The lowest sole point stands for the ground, so the
rule holds on stairs and slopes, but it assumes one foot is down at any time; in
the flight phase of a run the fast-moving feet fail the speed test instead.

Sitting (HPS supplementary): with ``d(θ, t) = ||M(θ, t)_α − t||`` the distance
from the pelvis to a heel vertex α, frame j is sitting when
``d(θ_j, t_j) < δ1 · d(0, t_j)`` (the legs are folded) and
``||t_j − t_{j−1}|| < δ2`` (the pelvis is still), with δ1 = 0.66 and δ2 = 0.001
per frame. The distance averages both heels' lowest rest vertices.

Labels are smoothed with a median filter over ``smooth`` frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch  # contact detection runs in torch  # noqa: TID253
from scipy.ndimage import median_filter

from hps_core.body.model import BodyModel
from hps_core.body.skeleton import VERTEX_SET_NAMES

FOOT_SETS = ("left_heel", "left_toe", "right_heel", "right_toe")


@dataclass
class ContactConfig:
    height_tol: float = 0.03  # metres above the lowest sole point
    speed_tol: float = 0.25  # metres per second
    sit_delta1: float = 0.66
    sit_delta2: float = 0.001  # metres per frame
    smooth: int = 5  # frames, odd


def map_posed_vertices(
    model: BodyModel, pose: np.ndarray, trans: np.ndarray, ids: np.ndarray, fn, chunk: int = 4096
) -> np.ndarray:
    """``fn`` applied to the (t, N, 3) positions of vertices ``ids`` over a (T, 24, 3)
    motion, chunk by chunk of frames, concatenated along frames. An hour of frames never
    holds all its vertices at once."""
    parts = []
    with torch.no_grad():
        for start in range(0, len(pose), chunk):
            sl = slice(start, start + chunk)
            res = model.forward(
                torch.as_tensor(pose[sl], dtype=torch.float32), torch.as_tensor(trans[sl], dtype=torch.float32), ids
            )
            parts.append(fn(res.vertices.numpy()))
    return np.concatenate(parts) if parts else np.zeros((0,))


def posed_vertices(model: BodyModel, pose: np.ndarray, trans: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(T, N, 3) positions of vertices ``ids`` over a (T, 24, 3) motion."""
    return map_posed_vertices(model, pose, trans, ids, lambda v: v)


def _smooth(labels: np.ndarray, frames: int) -> np.ndarray:
    if frames <= 1 or len(labels) == 0:
        return labels.astype(bool)
    frames = frames | 1
    size = (frames,) + (1,) * (labels.ndim - 1)
    return median_filter(labels.astype(np.uint8), size=size, mode="nearest").astype(bool)


def detect_foot_contacts(
    model: BodyModel, pose: np.ndarray, trans: np.ndarray, fps: float, config: ContactConfig = ContactConfig()
) -> np.ndarray:
    """(T, 4) contact labels for FOOT_SETS."""
    ids = [model.vertex_sets[n] for n in FOOT_SETS]
    bounds = np.cumsum([0] + [len(i) for i in ids])

    def stats(v):  # (t, N, 3) -> (t, 4, 4): each set's lowest z, then its centre
        low = np.stack([v[:, a:b, 2].min(axis=1) for a, b in zip(bounds[:-1], bounds[1:])], axis=1)
        mid = np.stack([v[:, a:b].mean(axis=1) for a, b in zip(bounds[:-1], bounds[1:])], axis=1)
        return np.concatenate([low[..., None], mid], axis=-1)

    per_frame = map_posed_vertices(model, pose, trans, np.concatenate(ids), stats)
    heights, centres = per_frame[..., 0], per_frame[..., 1:]
    speed = np.zeros(heights.shape)
    if len(pose) > 1:
        step = np.linalg.norm(np.diff(centres, axis=0), axis=-1) * fps
        speed[1:] = step
        speed[0] = step[0]
    ground = heights.min(axis=1, keepdims=True)
    contact = (heights - ground < config.height_tol) & (speed < config.speed_tol)
    return _smooth(contact, config.smooth)


def heel_reference_ids(model: BodyModel) -> np.ndarray:
    """The lowest rest vertex of each heel set: the α of the sitting rule."""
    return np.array(
        [
            model.vertex_sets[n][np.argmin(model.rest_vertices[model.vertex_sets[n], 2])]
            for n in ("left_heel", "right_heel")
        ]
    )


def detect_sitting(
    model: BodyModel, pose: np.ndarray, trans: np.ndarray, config: ContactConfig = ContactConfig()
) -> np.ndarray:
    """(T,) sitting labels."""
    alpha = heel_reference_ids(model)
    heels = posed_vertices(model, pose, trans, alpha)
    d = np.linalg.norm(heels - trans[:, None, :], axis=-1).mean(axis=1)
    d_rest = np.linalg.norm(model.rest_vertices[alpha] - model.rest_joints[0], axis=-1).mean()
    still = np.ones(len(trans), dtype=bool)
    if len(trans) > 1:
        step = np.linalg.norm(np.diff(trans, axis=0), axis=-1)
        still[1:] = step < config.sit_delta2
        still[0] = still[1]
    return _smooth((d < config.sit_delta1 * d_rest) & still, config.smooth)


def contact_labels(foot: np.ndarray, sitting: np.ndarray) -> np.ndarray:
    """(T, 5) labels in VERTEX_SET_NAMES order: the four foot sets, then hips (= sitting)."""
    assert VERTEX_SET_NAMES == FOOT_SETS + ("hips",)
    return np.concatenate([foot.astype(bool), sitting.astype(bool)[:, None]], axis=1)
