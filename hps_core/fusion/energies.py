"""The energy terms of the HPS joint optimization (main paper sec. 3.4, supplementary
eqs. 2-7), as torch functions of one window of T frames.

Every term returns ``(value, per_frame)``: the scalar that the optimizer minimizes, and a
(T,) tensor of each frame's share, which the fit stores in ``result.npz`` so that a user
can see where a term is high. ``value == per_frame.sum()`` for every term, so the
normalizations of the paper (1/T, 1/(5T), 1/|B_k|) live in ``per_frame``.
"""

from __future__ import annotations

import torch  # the energies are torch  # noqa: TID253


def huber(r: torch.Tensor, delta: float) -> torch.Tensor:
    """Robust penalty of non-negative residuals ``r``: r²/2 below ``delta``, linear above it
    (so a residual outlier pulls with a bounded force), divided by ``delta`` so that the
    penalty is in the units of ``r``."""
    return torch.where(r < delta, 0.5 * r * r / delta, r - 0.5 * delta)


def rotation_angle(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """(...) geodesic angle in radians between rotation matrices (..., 3, 3). Computed with
    atan2 from the trace and the skew part, which is accurate at 0 and π, and with ``eps`` under
    the root so that its gradient is finite when the rotations coincide."""
    m = a.transpose(-1, -2) @ b
    cos = 0.5 * (m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2] - 1.0)
    skew = torch.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1)
    sin = 0.5 * torch.sqrt((skew * skew).sum(-1) + eps)
    return torch.atan2(sin, cos)


def self_localization(
    cam_pos: torch.Tensor,
    cam_rot: torch.Tensor,
    loc_pos: torch.Tensor,
    loc_rot: torch.Tensor,
    weight: torch.Tensor,
    delta_m: float = 0.05,
    delta_rad: float = 0.05,
    rot_weight: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """E_self: the head camera the body predicts against the localized camera.

    Args:
        cam_pos (T, 3), cam_rot (T, 3, 3): predicted by the body (head joint and mount).
        loc_pos (T, 3), loc_rot (T, 3, 3): localized (anything where ``weight`` is 0).
        weight (T,): 1 for valid localizations, 0 for frames the filter marked invalid.
    Returns:
        value, per_frame (T,): the Huber penalty of the position error (m) plus
        ``rot_weight`` times that of the angle (rad), averaged over the valid frames.
    """
    pos = torch.linalg.vector_norm(cam_pos - torch.where(weight[:, None] > 0, loc_pos, cam_pos.detach()), dim=-1)
    safe_rot = torch.where(weight[:, None, None] > 0, loc_rot, cam_rot.detach())
    ang = rotation_angle(cam_rot, safe_rot)
    per_frame = weight * (huber(pos, delta_m) + rot_weight * huber(ang, delta_rad)) / weight.sum().clamp(min=1.0)
    return per_frame.sum(), per_frame


def _set_means(sq: torch.Tensor, set_index: torch.Tensor, n_sets: int) -> torch.Tensor:
    """(T, K) mean over each set's vertices of ``sq`` (T, N): the 1/|B_k| Σ_{n∈B_k}."""
    sums = sq.new_zeros(sq.shape[0], n_sets).index_add_(1, set_index, sq)
    counts = torch.bincount(set_index, minlength=n_sets).to(sq.dtype).clamp(min=1.0)
    return sums / counts


NORMS = ("l2", "squared")


def _penalty(d: torch.Tensor, norm: str, eps: float) -> torch.Tensor:
    """Per-vertex penalty of the difference vectors ``d`` (..., 3): the L2 norm ||d|| (the
    paper's), rounded off below ``eps`` metres as sqrt(||d||² + ε²) - ε so that a vertex at
    its target has a zero gradient, or its square."""
    sq = (d * d).sum(-1)
    if norm == "squared":
        return sq
    if norm != "l2":
        raise ValueError(f"unknown norm {norm!r} (known: {', '.join(NORMS)})")
    return torch.sqrt(sq + eps * eps) - eps


def contact(
    vertices: torch.Tensor,
    targets: torch.Tensor,
    labels: torch.Tensor,
    set_index: torch.Tensor,
    norm: str = "l2",
    eps: float = 1e-3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """E_contact (supplementary eq. 2): labelled contact vertices onto the scene.

    E = 1/(KT) Σ_k Σ_j c_j^k 1/|B_k| Σ_{n∈B_k} ||v_j(n) - v̄_j(n)||  (``norm="l2"``, the
    paper's; ``"squared"`` squares the distance, which pulls about 1/(2·distance) times as
    hard: 100 times weaker at 5 mm). The L2 norm is rounded off below ``eps`` metres.

    Args:
        vertices (T, N, 3): the posed vertices of the K contact sets, concatenated.
        targets (T, N, 3): v̄, the nearest scene point of each (a constant).
        labels (T, K) float: c_j^k (K = 5 sets in the modified algorithm, 2 in the main).
        set_index (N,) long: which set each vertex belongs to.
    """
    n_frames, n_sets = labels.shape
    per_frame = (labels * _set_means(_penalty(vertices - targets, norm, eps), set_index, n_sets)).sum(-1) / (
        n_sets * n_frames
    )
    return per_frame.sum(), per_frame


def slide(
    vertices: torch.Tensor,
    labels: torch.Tensor,
    set_index: torch.Tensor,
    prev_vertices: torch.Tensor | None = None,
    prev_labels: torch.Tensor | None = None,
    norm: str = "l2",
    eps: float = 1e-3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """E_slide (supplementary eq. 3): a set in contact in consecutive frames stays put.

    E = 1/(KT) Σ_k Σ_j c_j^k c_{j+1}^k 1/|B_k| Σ_{n∈B_k} ||v_{j+1}(n) - v_j(n)||  (``norm`` as
    and ``eps`` as in :func:`contact`)

    ``prev_vertices`` (N, 3) and ``prev_labels`` (K,) are the last frame of the previous
    window, so that a contact that spans two windows does not slide at the seam. The share of
    pair (j, j+1) is credited to frame j+1.
    """
    n_frames, n_sets = labels.shape
    if prev_vertices is not None:
        vertices = torch.cat([prev_vertices[None], vertices])
        labels_all = torch.cat([prev_labels[None], labels])
    else:
        labels_all = labels
    both = labels_all[1:] * labels_all[:-1]
    pen = _penalty(vertices[1:] - vertices[:-1], norm, eps)
    pair = (both * _set_means(pen, set_index, n_sets)).sum(-1) / (n_sets * n_frames)
    per_frame = pair if prev_vertices is not None else torch.cat([pair.new_zeros(1), pair])
    return per_frame.sum(), per_frame


def prior(pose: torch.Tensor, imu_pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """E_prior: the body joints (1..23, not the global orientation) stay close to the IMU's,
    (1/T) Σ_j ||θ_j - θ^I_j||² over the axis-angle parameters. pose, imu_pose: (T, 24, 3)."""
    per_frame = ((pose[:, 1:] - imu_pose[:, 1:]) ** 2).sum((-1, -2)) / pose.shape[0]
    return per_frame.sum(), per_frame


def smoothness(
    trans: torch.Tensor,
    imu_trans: torch.Tensor,
    root_rot: torch.Tensor,
    imu_root_rot: torch.Tensor,
    rot_weight: float = 1.0,
    prev: tuple[torch.Tensor, torch.Tensor] | None = None,
    prev_imu: tuple[torch.Tensor, torch.Tensor] | None = None,
    accel_weight: float = 0.0,
    rot_form: str = "relative",
) -> tuple[torch.Tensor, torch.Tensor]:
    """E_sm: the translation hinge of eq. 5 and a global-orientation geodesic (E_G).

    - translation: max(||t_j - t_{j+1}|| - ||t^I_j - t^I_{j+1}||, 0): the body may not move
      faster between two frames than the IMU says it did (in any direction, since the IMU's
      step lengths are good and its heading is not);
    - orientation, ``rot_form="relative"`` (the default, beyond the paper): the squared
      geodesic angle between the frame-to-frame turn of the global orientation and the IMU's
      turn, d(R_j^T R_{j+1}, R^I_j^T R^I_{j+1})², so that the optimization adds no turning the
      suit did not feel, yet the suit's slow heading drift is not pulled in;
      ``rot_form="absolute"`` is eq. 6 as the paper states it, the orientation against the
      IMU's frame by frame, d(R_j, R^I_j)², for which ``imu_root_rot`` must be the IMU's
      turned into the scene. The head orientation is not smoothed: it follows the camera.

    Beyond the paper (``accel_weight`` > 0, 0 is the paper's term): the squared difference of
    the translation's second differences from the IMU's, ||Δ²t_j - Δ²t^I_j||² (m per frame²),
    so that between the camera's corrections the body moves as the suit felt it; the suit's
    drift is slow, so its second differences are good while its positions are not.

    Args:
        trans, imu_trans (T, 3): the IMU's turned into the scene (for the second differences);
            root_rot, imu_root_rot (T, 3, 3).
        prev, prev_imu: the (trans (3,), root_rot (3, 3)) of the previous window's last frame,
            optimized and IMU, which ties this window to it.
    Returns:
        value, per_frame (T,): (1/T) Σ over the pairs, credited to the later frame.
    """
    if rot_form not in ("relative", "absolute"):
        raise ValueError(f"unknown rot_form {rot_form!r} (known: relative, absolute)")
    n = trans.shape[0]
    frame_geo = rotation_angle(root_rot, imu_root_rot) ** 2 if rot_form == "absolute" else None
    if prev is not None:
        trans = torch.cat([prev[0][None], trans])
        root_rot = torch.cat([prev[1][None], root_rot])
        imu_trans = torch.cat([prev_imu[0][None], imu_trans])
        imu_root_rot = torch.cat([prev_imu[1][None], imu_root_rot])
    step = torch.linalg.vector_norm(trans[1:] - trans[:-1], dim=-1)
    imu_step = torch.linalg.vector_norm(imu_trans[1:] - imu_trans[:-1], dim=-1)
    pair = torch.clamp(step - imu_step, min=0.0)
    if frame_geo is None:
        turn = root_rot[:-1].transpose(-1, -2) @ root_rot[1:]
        imu_turn = imu_root_rot[:-1].transpose(-1, -2) @ imu_root_rot[1:]
        pair = pair + rot_weight * rotation_angle(turn, imu_turn) ** 2
    pair = pair / n
    if accel_weight > 0 and len(trans) > 2:
        d2 = (trans[2:] - 2 * trans[1:-1] + trans[:-2]) - (imu_trans[2:] - 2 * imu_trans[1:-1] + imu_trans[:-2])
        pair = pair + accel_weight * torch.cat([pair.new_zeros(1), (d2 * d2).sum(-1)]) / n
    per_frame = pair if prev is not None else torch.cat([pair.new_zeros(1), pair])
    if frame_geo is not None:
        per_frame = per_frame + rot_weight * frame_geo / n
    return per_frame.sum(), per_frame


def interpenetration(inside_points: torch.Tensor, occupancy) -> tuple[torch.Tensor, torch.Tensor]:
    """E_int (supplementary eq. 7): the scene's occupancy S at points inside the body.

    Args:
        inside_points (T, M, 3): face centroids pushed inward along their normals.
        occupancy: S, a function (..., 3) -> (...) in [0, 1], differentiable in its input.
    Returns:
        value, per_frame (T,): the mean of S over the points and frames.
    """
    s = occupancy(inside_points)
    per_frame = s.mean(-1) / s.shape[0]
    return per_frame.sum(), per_frame


def inside_points(triangles: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """(T, M, 3) the centroid of each face moved ``depth`` (M,) metres against its outward
    normal. triangles (T, M, 3, 3): each face's three vertices, counter-clockwise seen from
    outside (``vertices[:, faces]``, or the fit's skinned face vertices as they come, three
    by three, without a gather)."""
    a, b, c = triangles.unbind(-2)
    n = torch.linalg.cross(b - a, c - a)
    n = n / torch.linalg.vector_norm(n, dim=-1, keepdim=True).clamp(min=1e-12)
    return (a + b + c) / 3.0 - depth[None, :, None] * n
