"""``hps fit``: the HPS joint optimization. Fuses the IMU motion (``work/imu.npz``), the
head-camera localizations (``work/localization.json``) and the scene (``scene/scan.ply``)
into one body motion in the scan.

1. **Filter** (Algorithm 1 of the supplementary, :mod:`hps_core.fusion.filtering`): localizations
   whose speed disagrees with the IMU's are dropped, and every gap is bridged with the
   IMU's displacement turned onto the direction between its valid neighbours:
   ``work/filter.npz``.
2. **Initialize** (:mod:`hps_core.fusion.alignment`): the yaw and translation that bring the IMU
   into the scene and the camera's mount on the head (rotation and translation), then the
   main paper's eq. 11: the IMU's body pose, the aligned global orientation, and the
   translation that puts the head camera on the filtered track: ``work/init.npz``. The same
   file holds the IMU-only motion (aligned once, at the start) for the evaluation.
3. **Fit** windows of ``fit.window`` frames with Adam over pose θ and translation t
   (:mod:`hps_core.fusion.energies`): E_self + E_scene (contact, slide) + E_prior + E_sm. The
   main algorithm (the paper's) pulls the two feet in contact onto the scene; the modified one
   (the supplementary's) the heels, toes and hips (sitting), and adds E_int. Consecutive
   windows share a frame: the first frame of a window is tied to the previous window's
   result (translation, global orientation and the contact vertices). Each window is checkpointed in ``work/fit/<algorithm>/``; a
   killed run resumes at the first missing window, and because each window draws its
   random numbers from its own seed, the result is identical to an uninterrupted run.
   ``fit.schedule = "batched"`` instead fits every window on its own, on several processes
   at once, and settles the seams by a cross-fade over the windows' ``fit.overlap`` frames.

Output: ``work/fit/<algorithm>/result.npz`` (and the same at ``work/result.npz``) with
pose, trans, the body model name, the per-frame term values, the mount and the config,
and a ``result.json`` summary beside each.

The interpenetration term samples ``fit.int_faces`` faces per step (a fresh random subset
each step) and, per face, a depth in [0, ``fit.int_depth_m``], capped at 90 % of the body's
thickness under that face (measured once in the rest pose), so that a point on a thin part
(a foot's instep, a finger) stays inside the body instead of coming out the other side.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import filecmp
import hashlib
import json
import multiprocessing
import os
import shutil
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import roma  # the fit optimizes in torch  # noqa: TID253
import torch  # the fit optimizes in torch  # noqa: TID253
import trimesh
from scipy.signal import savgol_filter
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from hps_core.atomic import atomic_path, write_atomic
from hps_core.body import load_body_model
from hps_core.body.model import BodyModel
from hps_core.body.skeleton import JOINT_INDEX, VERTEX_SET_NAMES
from hps_core.config import Config, FitSection
from hps_core.errors import InputError
from hps_core.fusion import energies as E
from hps_core.fusion.alignment import (
    Alignment,
    align_imu_to_scene,
    apply_alignment,
    initial_motion,
    refine_mount,
    start_alignment,
)
from hps_core.fusion.filtering import filter_localization
from hps_core.geometry.scene_field import scene_field_for
from hps_core.imu.contacts import posed_vertices
from hps_core.outputs import read_localization
from hps_core.progress import Progress

FILTER_ROUNDS = 100  # Algorithm 1's rounds of rejection at most

ALGORITHMS = ("main", "modified")
TERMS = ("self", "contact", "slide", "prior", "smooth", "interpenetration")
HEAD = JOINT_INDEX["head"]
REPORT_FACES = 4096  # faces in the reported per-frame interpenetration values
# Bump when the meaning of a checkpoint changes, so that old ones are not resumed.
CHECKPOINT_FORMAT = 3


# ----------------------------------------------------------------------------- inputs


@dataclass
class FitInputs:
    """Everything the fit reads, on the video clock (F frames)."""

    imu_pose: np.ndarray  # (F, 24, 3)
    imu_trans: np.ndarray  # (F, 3), the IMU's own world
    contacts: np.ndarray  # (F, 5) bool, VERTEX_SET_NAMES order
    fps: float
    frame_times: np.ndarray  # (F,)
    loc_rot: np.ndarray  # (F, 3, 3), identity where not localized
    loc_pos: np.ndarray  # (F, 3), NaN where not localized
    body_model: str
    first_frame: int = 0  # the video frame of row 0: the fit covers what the suit recorded
    video_frames: int = 0  # the video's frames in all (F where the suit covers them all)


def read_inputs(imu_path: Path, localization_path: Path, log=print) -> FitInputs:
    """The fit's inputs, cut to the video frames the suit's recording covers (imu.npz
    ``valid``, first to last): where the suit recorded nothing there is no body motion to
    fit, and holding the body still there would be wrong. Those frames are left out of every
    output; ``first_frame`` (in result.npz) says where the fitted ones start."""
    try:
        imu = np.load(imu_path)
        pose, trans, contacts = imu["pose"], imu["trans"], imu["contacts"]
        fps, times, body = float(imu["fps"]), imu["frame_times"], str(imu["body_model"])
        covered = np.asarray(imu["valid"], bool) if "valid" in imu.files else np.ones(len(pose), bool)
    except FileNotFoundError:
        raise InputError(imu_path, "imu file does not exist (run `hps imu` first)") from None
    except (KeyError, ValueError, OSError) as exc:
        raise InputError(imu_path, f"not an imu.npz from `hps imu`: {exc}") from None
    n = len(pose)
    if pose.shape != (n, 24, 3) or trans.shape != (n, 3) or contacts.shape != (n, len(VERTEX_SET_NAMES)):
        raise InputError(
            imu_path, f"inconsistent shapes pose {pose.shape}, trans {trans.shape}, contacts {contacts.shape}"
        )
    rot, pos = read_localization(localization_path, n)
    if covered.shape != (n,) or not covered.any():
        raise InputError(imu_path, "its valid mask does not mark any frame as covered by the suit")
    a, b = int(np.argmax(covered)), int(n - np.argmax(covered[::-1]))
    if (a, b) != (0, n):
        log(
            f"the suit covers video frames {a}-{b - 1} of {n} ({times[a]:.2f}-{times[b - 1]:.2f} s): "
            f"only those are fitted; the {n - (b - a)} others are left out of the result (first_frame {a})"
        )
    cut = slice(a, b)
    return FitInputs(
        pose[cut].astype(np.float64),
        trans[cut].astype(np.float64),
        contacts[cut].astype(bool),
        fps,
        np.asarray(times[cut], float),
        rot[cut],
        pos[cut],
        body,
        first_frame=a,
        video_frames=n,
    )


def smooth_pose(pose: np.ndarray, window: int) -> np.ndarray:
    """(T, J, 3) axis-angle ``pose`` smoothed in time: each joint's rotation track, as unit
    quaternions kept on one hemisphere from frame to frame, through a quadratic
    Savitzky-Golay filter of ``window`` frames (odd; the ends held), renormalized. A suit's
    per-sample orientation noise is white and jitter (the third difference) is mostly that
    noise: 7 frames take it to a fifth, while a local quadratic keeps a motion's swings (a
    Gaussian low-pass of the same effect flattens a 1.5 Hz arm swing by 5 %). A window
    under 3 returns ``pose`` as it is."""
    pose = np.asarray(pose)
    if window < 3 or len(pose) < window:
        return pose
    t, j = pose.shape[:2]
    q = Rotation.from_rotvec(pose.reshape(-1, 3).astype(np.float64)).as_quat().reshape(t, j, 4)
    sign = np.where(np.sum(q[1:] * q[:-1], axis=-1) < 0, -1.0, 1.0)
    q[1:] *= np.cumprod(sign, axis=0)[..., None]
    q = savgol_filter(q, window, 2, axis=0, mode="nearest")
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return Rotation.from_quat(q.reshape(-1, 4)).as_rotvec().reshape(t, j, 3).astype(pose.dtype)


def head_track(model: BodyModel, pose: np.ndarray, trans: np.ndarray, chunk: int = 4096):
    """(F, 3, 3) world rotations and (F, 3) positions of the head joint over a motion."""
    joints, rotations, _ = model.posed(pose, trans, chunk=chunk)
    return rotations[:, HEAD], joints[:, HEAD]


# ----------------------------------------------------------------------- filter + init


def floor_gap(
    model: BodyModel, pose: np.ndarray, trans: np.ndarray, contacts: np.ndarray, field, max_frames: int = 2000
) -> float:
    """The median height (m) of the foot contact vertices above the scene surface under
    them, over the frames where their set is labelled in contact (at most ``max_frames``
    of them, evenly spread)."""

    sets = VERTEX_SET_NAMES[:4]
    ids = model.vertex_set_ids(sets)
    which = np.concatenate([np.full(len(model.vertex_sets[n]), k) for k, n in enumerate(sets)])
    frames = np.flatnonzero(contacts[:, :4].any(1))
    if len(frames) == 0:
        return 0.0
    frames = frames[np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).astype(int)]
    verts = posed_vertices(model, pose[frames], trans[frames], ids)  # (t, N, 3)
    with torch.no_grad():
        target = field.closest_at(torch.as_tensor(verts, dtype=torch.float32), flat=True).numpy()
    down = contacts[frames][:, which]  # (t, N)
    gap = (verts[..., 2] - target[..., 2])[down]
    return float(np.median(gap)) if gap.size else 0.0


def fit_mount(inputs: FitInputs, head_rot: np.ndarray, head_pos: np.ndarray, valid: np.ndarray, segment_s: float):
    """The IMU's alignment to the scene and the camera's mount on the head, from the ``valid``
    localizations: one rigid alignment for the whole recording, then the mount's translation
    again with an alignment of its own per ``segment_s`` (:func:`refine_mount`), which the
    suit's drift does not bend."""
    cam_pos = np.where(valid[:, None], inputs.loc_pos, 0.0)
    align = align_imu_to_scene(inputs.loc_rot, cam_pos, head_rot, head_pos, valid)
    p_off = refine_mount(cam_pos, head_rot, head_pos, valid, align, inputs.fps, segment_s=segment_s)
    return Alignment(**{**align.__dict__, "offset_translation": p_off})


MOUNT_PASSES = 4  # filter runs of filter_camera: the head joint, then up to 3 refitted mounts


def filter_camera(inputs: FitInputs, conf: FitSection, head_rot: np.ndarray, head_pos: np.ndarray):
    """Algorithm 1 (:func:`filter_localization`) on the localizations against the IMU's head
    camera. The camera sits on a lever arm in front of the head joint, which swings
    centimetres when the head turns or nods; so the filter runs first on the head joint, the
    mount is fitted to the frames it kept, and it runs again on the head joint plus that
    mount, refitting the mount to each run's kept frames while fewer localizations are
    rejected (at most MOUNT_PASSES runs). The run under which the most agree is taken (a
    consensus, as RANSAC's): a mount fitted to a first pass can be far off, and a wrong one
    makes every nod a step of the residual. The mount is fitted through the suit's drift
    (:func:`fit_mount`): under one rigid alignment the clean demo's came out 18 cm off and
    had 6.4 % of its right frames rejected (now 1.2 %). The mount's height is poorly
    observable from the localizations; the scene's floor fixes it later."""

    def run(track):
        return filter_localization(
            inputs.loc_pos,
            track,
            inputs.fps,
            eta=conf.filter_eta,
            eps=conf.filter_eps,
            max_run_s=conf.filter_max_run_s,
            max_iterations=FILTER_ROUNDS,
        )

    best = run(head_pos)
    for _ in range(MOUNT_PASSES - 1):
        keep = ~best.invalid
        if keep.sum() < 3:
            break
        mount = fit_mount(inputs, head_rot, head_pos, keep, conf.mount_segment_s)
        again = run(head_pos + head_rot @ mount.offset_translation)
        if again.removed.sum() >= best.removed.sum():
            break
        best = again
    return best


def filter_and_init(
    model: BodyModel, inputs: FitInputs, conf: FitSection, scene_field, log=print
) -> tuple[dict, dict, object]:
    """The contents of filter.npz and init.npz, and the scene field.

    ``scene_field(t_f)`` gives the scene field; the filtered track is its free space when
    the scene has no database photos. The scene fixes what the localizations cannot: with
    the head upright, the camera's height above the head joint and the IMU's height offset
    are one unknown (their sum is what the camera sees), so the mount's height is chosen to
    put the feet on the floor in their contact frames.
    """

    head_rot, head_pos = head_track(model, inputs.imu_pose, inputs.imu_trans)
    localized = np.isfinite(inputs.loc_pos[:, 0])
    filt = filter_camera(inputs, conf, head_rot, head_pos)
    valid = ~filt.invalid
    st = filt.stats
    log(
        f"filter: {int(localized.sum())} of {len(localized)} frames localized, noise "
        f"{np.round(np.asarray(st['sigma_m']) * 100, 1).tolist()} cm per axis (measured); {int(filt.removed.sum())} "
        f"rejected ({st['outliers']} lone, {sum(b - a for a, b in st['runs'])} in {len(st['runs'])} run(s), "
        f"{st['speed_rejected']} by the speed test in {filt.iterations} round(s)), {int(filt.invalid.sum())} "
        "bridged by the IMU"
    )
    for u in st["unresolved"]:
        size = f"{u['size_m']} m" if "size_m" in u else f"{u['speed_m_s']} m/s"
        log(f"filter: warning: unresolved at frame {u['frame']}: {u['kind']} ({size})")
    if st["capped"]:
        log(f"filter: warning: the speed test stopped at its cap of {FILTER_ROUNDS} rounds")
    if valid.sum() < 3:
        raise InputError(
            "localization",
            f"only {int(valid.sum())} localized frames survive the filter; the alignment needs at least 3",
        )
    field = scene_field(filt.t_f)
    cam_pos = np.where(valid[:, None], inputs.loc_pos, 0.0)
    align = fit_mount(inputs, head_rot, head_pos, valid, conf.mount_segment_s)
    up_in_head = np.swapaxes(head_rot, 1, 2)[:, :, 2].mean(0)  # world +Z in the head frame, on average
    # The fit starts from (and E_prior and E_sm hold it to) the suit's pose low-passed; the
    # IMU-only baseline keeps the suit's own.
    fit_pose = smooth_pose(inputs.imu_pose, conf.pose_smooth_window)
    for _ in range(3):
        pose, trans = initial_motion(fit_pose, inputs.imu_trans, head_rot, head_pos, align, filt.t_f)
        gap = floor_gap(model, pose, trans, inputs.contacts, field)
        if abs(gap) < 1e-3:
            break
        # Lowering the body by `gap` under a fixed camera raises the camera above the head by as much.
        align = Alignment(**{**align.__dict__, "offset_translation": align.offset_translation + gap * up_in_head})
    log(
        f"alignment: yaw {np.degrees(align.yaw):.1f} deg, camera mount offset "
        f"{np.round(align.offset_translation, 3).tolist()} m (height from the floor contacts), residual "
        f"{align.rms_position_m:.3f} m / {align.rms_rotation_deg:.2f} deg"
    )
    pose, trans = initial_motion(fit_pose, inputs.imu_trans, head_rot, head_pos, align, filt.t_f)
    start = start_alignment(
        inputs.loc_rot, cam_pos, head_rot, head_pos, valid, align.offset_rotation, align.offset_translation, inputs.fps
    )
    imu_pose, imu_trans = apply_alignment(inputs.imu_pose, inputs.imu_trans, start)
    filter_out = dict(
        cam_positions=inputs.loc_pos,
        t_f=filt.t_f,
        invalid=filt.invalid,
        removed=filt.removed,
        iterations=np.int64(filt.iterations),
        eta=np.float64(conf.filter_eta),
        eps=np.float64(conf.filter_eps),
        stats_json=np.array(json.dumps(filt.stats)),
        first_frame=np.int64(inputs.first_frame),
    )
    init_out = dict(
        pose=pose.astype(np.float32),
        trans=trans.astype(np.float32),
        imu_only_pose=imu_pose.astype(np.float32),
        imu_only_trans=imu_trans.astype(np.float32),
        yaw_rad=np.float64(align.yaw),
        align_rotation=align.rotation,
        align_translation=align.translation,
        camera_offset_rotation=align.offset_rotation,
        camera_offset_translation=align.offset_translation,
        body_model=np.array(model.name),
        fps=np.float64(inputs.fps),
        frame_times=inputs.frame_times,
        first_frame=np.int64(inputs.first_frame),
    )
    return filter_out, init_out, field


# ------------------------------------------------------------------------ the windows


def face_depth_limits(model: BodyModel, max_depth: float, samples: int = 24) -> np.ndarray:
    """(F,) how deep below each face a point can go and still be inside the body (rest pose):
    march along the inward normal from the centroid, and stop where the nearest vertex's
    normal says the point is outside; 90 % of that, at most ``max_depth``."""

    mesh = trimesh.Trimesh(model.rest_vertices, model.faces, process=False)
    centres = mesh.triangles_center
    normals = mesh.face_normals
    vnormals = mesh.vertex_normals
    tree = cKDTree(model.rest_vertices)
    depths = np.linspace(0.0, max_depth, samples + 1)[1:]
    points = centres[:, None, :] - depths[None, :, None] * normals[:, None, :]  # (F, S, 3)
    _, idx = tree.query(points.reshape(-1, 3), workers=-1)
    outside = np.einsum("ij,ij->i", points.reshape(-1, 3) - model.rest_vertices[idx], vnormals[idx]) > 0
    outside = outside.reshape(len(centres), samples)
    first_out = np.where(outside.any(1), depths[np.argmax(outside, 1)], max_depth / 0.9)
    return np.minimum(0.9 * first_out, max_depth)


@dataclass
class Problem:
    """The constants of the whole sequence, as tensors."""

    model: BodyModel
    field: object  # hps_core.geometry.scene_field.SceneField
    conf: FitSection
    algorithm: str
    imu_trans: torch.Tensor  # (F, 3), the IMU's turned into the scene by the global alignment
    imu_root: torch.Tensor  # (F, 3, 3) the IMU's global orientation
    init_pose: torch.Tensor  # (F, 24, 3) the start, eq. 11: its body joints are the IMU's (E_prior's target)
    init_trans: torch.Tensor
    loc_pos: torch.Tensor  # (F, 3), 0 where invalid
    loc_rot: torch.Tensor
    loc_weight: torch.Tensor  # (F,)
    labels: torch.Tensor  # (F, K) float: K contact sets (contact_sets)
    contact_ids: np.ndarray  # (N,)
    set_index: torch.Tensor  # (N,)
    n_feet: int  # the first n_feet contact vertices are on the feet, the rest the hips (flat surfaces only)
    offset_rot: torch.Tensor
    offset_pos: torch.Tensor
    faces: np.ndarray
    depth_limits: torch.Tensor  # (faces,)
    inputs: FitInputs | None = None
    filt: dict | None = None
    init: dict | None = None


def _seed(conf: FitSection, window: int) -> int:
    return int(np.random.SeedSequence([conf.seed, window]).generate_state(1)[0])


@contextlib.contextmanager
def torch_threads(threads: int):
    """torch's intra-op threads set to ``threads`` (0: left as they are) for the block, then
    restored. A window's tensors are small: on a 2-core machine with another process busy,
    torch's default (every core) made a step about 3 times slower than one thread."""
    before = torch.get_num_threads()
    if threads > 0:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def optimize_window(p: Problem, start: int, stop: int, window_index: int, prev: dict | None, progress=None) -> dict:
    """Adam over frames [start, stop), on ``fit.threads`` torch threads. Frame ``start`` is
    also the previous window's last frame: ``prev`` holds that window's result there
    (``last_trans`` (3,), ``last_root`` (3, 3)), which this window's first frame is tied to,
    and at the frame before it (``trans``, ``root``, ``contact_vertices`` (N, 3)), which the
    smoothness and sliding terms of frame ``start`` pair with. Returns the window's pose,
    trans and per-frame term values (numpy)."""
    with torch_threads(p.conf.threads):
        return _optimize_window(p, start, stop, window_index, prev, progress)


def _optimize_window(p: Problem, start: int, stop: int, window_index: int, prev: dict | None, progress) -> dict:
    conf = p.conf
    sl = slice(start, stop)
    dtype = p.init_pose.dtype
    pose = p.init_pose[sl].clone().requires_grad_(True)
    trans = p.init_trans[sl].clone().requires_grad_(True)
    if prev is not None:
        # Start where the previous window ended, so that the tie does not have to pull.
        with torch.no_grad():
            trans += torch.as_tensor(prev["last_trans"], dtype=dtype) - trans[0]
    opt = torch.optim.Adam([{"params": [pose], "lr": conf.lr_pose}, {"params": [trans], "lr": conf.lr_trans}])
    # The step size shrinks geometrically to lr_final of itself over the steps, so that Adam,
    # whose steps do not shrink with the gradient, settles instead of dithering at its end.
    decay = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: conf.lr_final ** (k / max(1, conf.steps - 1)))
    gen = torch.Generator().manual_seed(_seed(conf, window_index))
    use_int = p.algorithm == "modified" and conf.w_int > 0
    n_faces = len(p.faces)
    labels = p.labels[sl]
    prev_t = (
        None
        if prev is None
        else (torch.as_tensor(prev["trans"], dtype=dtype), torch.as_tensor(prev["root"], dtype=dtype))
    )
    tie_to = (
        None
        if prev is None
        else (torch.as_tensor(prev["last_trans"], dtype=dtype), torch.as_tensor(prev["last_root"], dtype=dtype))
    )
    prev_imu = None if prev is None else (p.imu_trans[start - 1], p.imu_root[start - 1])
    prev_v = None if prev is None else torch.as_tensor(prev["contact_vertices"], dtype=dtype)
    prev_l = None if prev is None else p.labels[start - 1]
    n_contact = len(p.contact_ids)

    cache: dict = {}

    def evaluate(step_faces: torch.Tensor | None, report: bool = False, refresh: bool = True):
        if step_faces is not None:
            # Each sampled face's own three vertices (shared ones skinned twice: cheaper than np.unique).
            f = p.faces[step_faces.numpy()]
            ids = np.concatenate([p.contact_ids, f.reshape(-1)])
        else:
            ids = p.contact_ids
        out = p.model.forward(pose, trans, ids)
        verts = out.vertices[:, :n_contact]
        head_r, head_p = out.rotations[:, HEAD], out.joints[:, HEAD]
        cam_pos = head_p + (head_r @ p.offset_pos)
        cam_rot = head_r @ p.offset_rot
        terms = {}
        terms["self"] = E.self_localization(
            cam_pos,
            cam_rot,
            p.loc_pos[sl],
            p.loc_rot[sl],
            p.loc_weight[sl],
            delta_m=conf.self_delta_m,
            rot_weight=conf.w_self_rot,
        )
        if refresh or "targets" not in cache:
            # Nearest scene points, refreshed every few steps as in ICP: they move little between
            # steps, and the lookup costs as much as the rest of a step. The hips rest on flat
            # surfaces only; the feet on any.
            with torch.no_grad():
                v = verts.detach()
                parts = [p.field.closest_at(v[:, : p.n_feet], flat=False)]
                if p.n_feet < n_contact:
                    parts.append(p.field.closest_at(v[:, p.n_feet :], flat=True))
                cache["targets"] = torch.cat(parts, dim=1)
        targets = cache["targets"]
        terms["contact"] = E.contact(
            verts, targets, labels, p.set_index, norm=conf.contact_norm, eps=conf.contact_eps_m
        )
        terms["slide"] = E.slide(
            verts, labels, p.set_index, prev_v, prev_l, norm=conf.contact_norm, eps=conf.contact_eps_m
        )
        terms["prior"] = E.prior(pose, p.init_pose[sl])
        root = out.rotations[:, 0]
        terms["smooth"] = E.smoothness(
            trans,
            p.imu_trans[sl],
            root,
            p.imu_root[sl],
            rot_weight=conf.w_smooth_rot,
            prev=prev_t,
            prev_imu=prev_imu,
            accel_weight=conf.w_smooth_accel,
            rot_form=conf.smooth_rot_form,
        )
        if step_faces is not None:
            face_v = out.vertices[:, n_contact:]
            limits = p.depth_limits[step_faces]
            depth = 0.5 * limits if report else torch.rand(len(f), generator=gen, dtype=dtype) * limits
            pts = E.inside_points(face_v.reshape(len(face_v), len(f), 3, 3), depth)
            terms["interpenetration"] = E.interpenetration(pts, p.field.occupancy_at)
        tie = pose.new_zeros(())
        if tie_to is not None:
            tie = ((trans[0] - tie_to[0]) ** 2).sum() + E.rotation_angle(root[0], tie_to[1]) ** 2
        weights = {
            "self": conf.w_self,
            "contact": conf.w_contact,
            "slide": conf.w_slide,
            "prior": conf.w_prior,
            "smooth": conf.w_smooth,
            "interpenetration": conf.w_int,
        }
        loss = sum(weights[k] * v[0] for k, v in terms.items()) + conf.w_tie * tie
        return loss, terms, verts

    for step in range(conf.steps):
        faces = torch.randperm(n_faces, generator=gen)[: conf.int_faces] if use_int else None
        opt.zero_grad(set_to_none=True)
        loss, _, _ = evaluate(faces, refresh=step % conf.contact_refresh == 0)
        loss.backward()
        opt.step()
        decay.step()
        if progress is not None:
            progress()
    with torch.no_grad():
        # The reported values: an even spread of REPORT_FACES faces, each at half its depth limit.
        if use_int:
            _, terms, verts = evaluate(torch.arange(0, n_faces, max(1, n_faces // REPORT_FACES)), report=True)
        else:
            _, terms, verts = evaluate(None)
        roots = roma.rotvec_to_rotmat(pose[-2:, 0])
    result = {"pose": pose.detach().numpy().astype(np.float32), "trans": trans.detach().numpy().astype(np.float32)}
    for name in TERMS:
        result[f"term_{name}"] = (
            terms[name][1].numpy().astype(np.float32) if name in terms else np.zeros(stop - start, np.float32)
        )
    result["last_root"] = roots[-1].numpy()
    result["before_last_root"] = roots[0].numpy()
    result["before_last_contact_vertices"] = verts[-2].numpy()
    return result


def window_bounds(n_frames: int, window: int) -> list[tuple[int, int]]:
    """[start, stop) of each window; consecutive windows share one frame."""
    if n_frames <= window:
        return [(0, n_frames)]
    bounds, start = [], 0
    while start < n_frames - 1:
        stop = min(start + window, n_frames)
        bounds.append((start, stop))
        start = stop - 1
    return bounds


def batched_bounds(n_frames: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """[start, stop) of each window of the batched schedule: ``window`` frames, consecutive
    ones overlapping by at least ``overlap`` (the last one ends at the last frame, so it may
    overlap its neighbour by more)."""
    if n_frames <= window:
        return [(0, n_frames)]
    bounds, start = [], 0
    while start + window < n_frames:
        bounds.append((start, start + window))
        start += window - overlap
    bounds.append((max(0, n_frames - window), n_frames))
    return bounds


def blend_windows(results: list[dict], bounds: list[tuple[int, int]], pose: np.ndarray, trans: np.ndarray, terms):
    """Write each window's ``results`` into ``pose`` (F, 24, 3), ``trans`` (F, 3) and
    ``terms`` (name -> (F,)), settling every seam by a cross-fade over the two windows'
    overlap: the translation linearly, each joint's rotation along the shortest arc (a
    slerp), from all of the earlier window to all of the later one. The per-frame term
    values of an overlap frame are those of the window that weighs more there."""
    for k, ((start, stop), res) in enumerate(zip(bounds, results)):
        lo = bounds[k - 1][1] if k > 0 else start  # frames [start, lo) are shared with the previous window
        pose[lo:stop], trans[lo:stop] = res["pose"][lo - start :], res["trans"][lo - start :]
        for name in terms:
            terms[name][lo:stop] = res[f"term_{name}"][lo - start :]
        if lo == start:
            continue
        n = lo - start
        u = (np.arange(n) + 0.5) / n  # the later window's weight
        a = torch.as_tensor(pose[start:lo], dtype=torch.float64)
        b = torch.as_tensor(res["pose"][:n], dtype=torch.float64)
        ra, rb = roma.rotvec_to_rotmat(a), roma.rotvec_to_rotmat(b)
        rel = roma.rotmat_to_rotvec(ra.transpose(-1, -2) @ rb)
        mixed = ra @ roma.rotvec_to_rotmat(torch.as_tensor(u)[:, None, None] * rel)
        pose[start:lo] = roma.rotmat_to_rotvec(mixed).numpy()
        trans[start:lo] = (1 - u[:, None]) * trans[start:lo] + u[:, None] * res["trans"][:n]
        later = u > 0.5
        for name in terms:
            terms[name][start:lo][later] = res[f"term_{name}"][:n][later]


# The problem the batched schedule's worker processes inherit (fork): set before the pool
# starts, read by _batched_window.
_BATCH: dict = {}


def _die_with_parent(parent: int) -> None:
    """A batched worker's start: on Linux, ask the kernel to kill it when the fit that
    forked it dies (a crash, ``kill -9``), so that no orphan keeps fitting or waits forever
    on the pool's queue. SIGINT is ignored: Ctrl-C reaches the whole process group, and the
    parent alone handles it (its pool then ends the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before the request took hold
        os._exit(1)


def _batched_window(job: tuple[int, int, int]) -> tuple[int, dict]:
    w, start, stop = job
    return w, optimize_window(_BATCH["problem"], start, stop, w, None)


def _batch_workers(conf: FitSection, n_windows: int) -> int:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(n_windows, conf.workers or cores))


# ----------------------------------------------------------------------------- driver


def _file_digest(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()[:16]


def free_space_seeds(capture_root: Path | None, t_f: np.ndarray) -> np.ndarray:
    """Points known to be in the air, for filling closed objects in the occupancy: the
    database photos' positions when the capture has a scan-mode database (a property of
    the scene, so the field is cached once per scene), else the head camera's track."""
    if capture_root is not None:
        poses = Path(capture_root) / "scene" / "database" / "poses.json"
        if poses.exists():
            try:
                data = json.loads(poses.read_text())
                seeds = np.array([v["position"] for v in data.values()], float)
                if len(seeds):
                    return seeds
            except (ValueError, KeyError, TypeError):
                pass
    return t_f[:: max(1, len(t_f) // 500)]


def contact_subset(ids: np.ndarray, limit: int) -> np.ndarray:
    """At most ``limit`` of a vertex set's indices, evenly spread over its list."""
    ids = np.asarray(ids)
    if limit <= 0 or len(ids) <= limit:
        return ids
    return ids[np.unique(np.linspace(0, len(ids) - 1, limit).round().astype(int))]


# The main paper's scene term pulls each foot in contact onto the scene; the supplementary's
# modified algorithm splits each foot into heel and toe and adds the hips (sitting).
MAIN_CONTACT_SETS = (("left_heel", "left_toe"), ("right_heel", "right_toe"))


def contact_sets(model: BodyModel, algorithm: str, limit: int, contacts: np.ndarray):
    """The contact vertices of ``algorithm``: ``(ids (N,), set_index (N,), labels (F, K),
    n_feet)``, the feet's vertices first (``n_feet`` of them), then the hips'.
    "modified": the K = 5 sets of VERTEX_SET_NAMES, each labelled as the IMU labels it;
    "main": K = 2, each foot's heel and toe vertices together, in contact when either is.
    Each named set is an even spread of at most ``limit`` of its vertices: the terms are
    means over a set, and a toe set of 367 vertices would cost more than the rest of a step."""
    groups = MAIN_CONTACT_SETS if algorithm == "main" else tuple((n,) for n in VERTEX_SET_NAMES)
    subsets = [np.concatenate([contact_subset(model.vertex_sets[n], limit) for n in g]) for g in groups]
    labels = np.stack([contacts[:, [VERTEX_SET_NAMES.index(n) for n in g]].any(1) for g in groups], 1)
    set_index = np.concatenate([np.full(len(ids), k) for k, ids in enumerate(subsets)])
    n_feet = sum(len(ids) for g, ids in zip(groups, subsets) if "hips" not in g)
    return np.concatenate(subsets), set_index, labels.astype(float), n_feet


def build_problem(
    imu_path: Path,
    localization_path: Path,
    scan_path: Path,
    work: Path,
    config: Config,
    algorithm: str,
    capture_root: Path | None = None,
    log=print,
) -> Problem:
    """Read the inputs, filter and initialize (writing ``work/filter.npz`` and
    ``work/init.npz``), load the scene field, and set up the tensors of the fit."""

    conf = config.fit
    if algorithm not in ALGORITHMS:
        raise InputError("fit.algorithm", f"unknown algorithm {algorithm!r} (known: {', '.join(ALGORITHMS)})")
    if not 1 <= conf.steps <= 100000:
        raise InputError("fit.steps", f"{conf.steps} is not a step count")
    if conf.window < 2:
        raise InputError("fit.window", "a window needs at least 2 frames")
    if conf.schedule == "batched" and not 1 <= conf.overlap < conf.window:
        raise InputError("fit.overlap", f"{conf.overlap}: the batched windows must share 1 to window - 1 frames")
    if conf.contact_refresh < 1:
        raise InputError("fit.contact_refresh", "must be at least 1 (step)")
    if conf.pose_smooth_window < 0 or (conf.pose_smooth_window > 1 and conf.pose_smooth_window % 2 == 0):
        raise InputError(
            "fit.pose_smooth_window", f"{conf.pose_smooth_window}: the window is an odd number of frames (0: off)"
        )
    if not Path(scan_path).exists():
        raise InputError(scan_path, "scan file does not exist")
    inputs = read_inputs(Path(imu_path), Path(localization_path), log=log)
    model = load_body_model(config.body)
    if inputs.body_model != model.name:
        raise InputError(
            imu_path, f"made for body model {inputs.body_model!r}, but body.model is {model.name!r} (rerun `hps imu`)"
        )
    work = Path(work)

    def scene_field(t_f):
        return scene_field_for(
            Path(scan_path),
            free_seeds=free_space_seeds(capture_root, t_f),
            occ_voxel=conf.occ_voxel,
            cp_voxel=conf.cp_voxel,
            log=log,
        )

    filt, init, field = filter_and_init(model, inputs, conf, scene_field, log=log)
    work.mkdir(parents=True, exist_ok=True)
    with atomic_path(work / "filter.npz") as tmp:
        np.savez_compressed(tmp, **filt)
    with atomic_path(work / "init.npz") as tmp:
        np.savez_compressed(tmp, **init)
    dtype = torch.float32
    tt = lambda a: torch.as_tensor(np.asarray(a), dtype=dtype)  # noqa: E731
    valid = ~filt["invalid"]
    contact_ids, set_index, labels, n_feet = contact_sets(model, algorithm, conf.max_set_vertices, inputs.contacts)
    return Problem(
        model=model,
        field=field,
        conf=conf,
        algorithm=algorithm,
        imu_trans=tt(inputs.imu_trans @ init["align_rotation"].T + init["align_translation"]),
        imu_root=tt(init["align_rotation"])
        @ roma.rotvec_to_rotmat(tt(smooth_pose(inputs.imu_pose[:, :1], conf.pose_smooth_window)[:, 0])),
        init_pose=tt(init["pose"]),
        init_trans=tt(init["trans"]),
        loc_pos=tt(np.where(valid[:, None], inputs.loc_pos, 0.0)),
        loc_rot=tt(inputs.loc_rot),
        loc_weight=tt(valid.astype(float)),
        labels=tt(labels),
        contact_ids=contact_ids,
        set_index=torch.as_tensor(set_index),
        n_feet=n_feet,
        offset_rot=tt(init["camera_offset_rotation"]),
        offset_pos=tt(init["camera_offset_translation"]),
        faces=np.asarray(model.faces, np.int64),
        depth_limits=tt(face_depth_limits(model, conf.int_depth_m)) if algorithm == "modified" else tt([]),
        inputs=inputs,
        filt=filt,
        init=init,
    )


def run_fit(
    imu_path: Path,
    localization_path: Path,
    scan_path: Path,
    work: Path,
    config: Config,
    algorithm: str | None = None,
    capture_root: Path | None = None,
    log=print,
) -> Path:
    """Fit and write ``work/fit/<algorithm>/result.npz`` (+ json) and ``work/result.npz``."""

    conf = config.fit
    algorithm = algorithm or conf.algorithm
    t0 = time.perf_counter()
    problem = build_problem(imu_path, localization_path, scan_path, work, config, algorithm, capture_root, log)
    inputs, filt, init, model, field = problem.inputs, problem.filt, problem.init, problem.model, problem.field
    valid = ~filt["invalid"]
    work = Path(work)
    fit_dir = work / "fit" / algorithm
    fit_dir.mkdir(parents=True, exist_ok=True)

    fingerprint = hashlib.sha256(
        json.dumps(
            {
                "format": CHECKPOINT_FORMAT,
                "algorithm": algorithm,
                # Not the thread or process count: they change the speed, not the result worth keeping.
                "fit": {k: v for k, v in dataclasses.asdict(conf).items() if k not in ("threads", "workers")},
                "body": dataclasses.asdict(config.body),
                "imu": _file_digest(Path(imu_path)),
                "localization": _file_digest(Path(localization_path)),
                "scan": field.meta.get("key", str(scan_path)),
                # The sets themselves, not the path: an artist repaints them into the same file.
                "vertex_sets": vertex_sets_digest(model.vertex_sets),
                # The starting point itself, so that a checkpoint of another filter or alignment is not resumed.
                "init": hashlib.sha256(
                    b"".join(
                        np.ascontiguousarray(a).tobytes()
                        for a in (
                            init["pose"],
                            init["trans"],
                            init["camera_offset_rotation"],
                            init["camera_offset_translation"],
                            filt["invalid"],
                        )
                    )
                ).hexdigest()[:16],
            },
            sort_keys=True,
        ).encode()
    ).hexdigest()[:16]
    batched = conf.schedule == "batched"
    n = len(inputs.imu_pose)
    bounds = batched_bounds(n, conf.window, conf.overlap) if batched else window_bounds(n, conf.window)
    workers = _batch_workers(conf, len(bounds)) if batched else 1
    log(
        f"fitting {n} frames in {len(bounds)} window(s) of {conf.window}, {conf.steps} Adam steps each, "
        f"algorithm {algorithm}, "
        + (f"batched on {workers} process(es), seams over {conf.overlap} frames" if batched else "sequential")
    )
    pose = init["pose"].copy()
    trans = init["trans"].copy()
    terms = {name: np.zeros(len(pose), np.float32) for name in TERMS}
    resumed = 0
    bar = Progress(f"fit {algorithm}", total=len(bounds) * conf.steps, unit="step", log=log)
    t_fit = time.perf_counter()
    prefix = "batched_window" if batched else "window"

    def load_checkpoint(w, start, stop):
        ckpt = fit_dir / f"{prefix}_{w:04d}.npz"
        if ckpt.exists():
            try:
                with np.load(ckpt) as c:
                    if str(c["fingerprint"]) == fingerprint and tuple(c["bounds"]) == (start, stop):
                        return {k: c[k] for k in c.files}
            except (ValueError, KeyError, OSError):
                pass
        return None

    done = 0

    def save_checkpoint(w, start, stop, result, seconds):
        nonlocal done
        ckpt = fit_dir / f"{prefix}_{w:04d}.npz"
        with atomic_path(ckpt) as tmp:
            np.savez(tmp, fingerprint=np.array(fingerprint), bounds=np.array([start, stop]), **result)
        done += 1
        if not bar.terminal:  # no terminal: a line per window besides the timed lines
            # The count first: the batched schedule finishes its windows out of order.
            log(
                f"fit {algorithm}: {resumed + done}/{len(bounds)} windows done; window {w + 1} "
                f"(frames {start}-{stop - 1}) in {seconds:.1f} s, checkpoint {ckpt.name}"
            )

    if batched:
        # Every window on its own (no tie to its neighbour), in parallel, then the seams
        # settled by a cross-fade over the overlaps.
        results: list[dict | None] = [load_checkpoint(w, a, b) for w, (a, b) in enumerate(bounds)]
        resumed = sum(r is not None for r in results)
        bar.update(resumed * conf.steps)
        todo = [(w, a, b) for w, (a, b) in enumerate(bounds) if results[w] is None]
        t_last = time.perf_counter()
        if todo and workers > 1:
            _BATCH["problem"] = problem
            try:
                with multiprocessing.get_context("fork").Pool(
                    workers, initializer=_die_with_parent, initargs=(os.getpid(),)
                ) as pool:
                    for w, result in pool.imap_unordered(_batched_window, todo):
                        results[w] = result
                        save_checkpoint(w, *bounds[w], result, time.perf_counter() - t_last)
                        t_last = time.perf_counter()
                        bar.update(conf.steps)
            finally:
                _BATCH.clear()
        else:
            for w, a, b in todo:
                results[w] = optimize_window(problem, a, b, w, None, progress=lambda: bar.update(1))
                save_checkpoint(w, a, b, results[w], time.perf_counter() - t_last)
                t_last = time.perf_counter()
        blend_windows(results, bounds, pose, trans, terms)
    else:
        prev = None
        for w, (start, stop) in enumerate(bounds):
            result = load_checkpoint(w, start, stop)
            if result is not None:
                resumed += 1
                bar.update(conf.steps)
            else:
                bar.set_postfix(f"window {w + 1}/{len(bounds)}")
                t_window = time.perf_counter()
                result = optimize_window(problem, start, stop, w, prev, progress=lambda: bar.update(1))
                save_checkpoint(w, start, stop, result, time.perf_counter() - t_window)
            pose[start:stop], trans[start:stop] = result["pose"], result["trans"]
            for name in TERMS:
                terms[name][start:stop] = result[f"term_{name}"]
            prev = {
                "last_trans": result["trans"][-1],
                "last_root": result["last_root"],
                "trans": result["trans"][-2],
                "root": result["before_last_root"],
                "contact_vertices": result["before_last_contact_vertices"],
            }
    bar.close()
    elapsed = time.perf_counter() - t_fit
    fitted = len(bounds) - resumed
    if resumed:
        log(f"resumed {resumed} window(s) from {fit_dir}")
    summary = {
        "algorithm": algorithm,
        "body_model": model.name,
        "frames": len(pose),
        "first_frame": inputs.first_frame,
        "video_frames": inputs.video_frames,
        "windows": len(bounds),
        "steps_per_window": conf.steps,
        "schedule": conf.schedule,
        "processes": workers,
        "fps": inputs.fps,
        "seconds": round(time.perf_counter() - t0, 2),
        # Wall seconds per step; with several processes their steps overlap, so each took about `processes` times this.
        "seconds_per_step": round(elapsed / max(1, fitted * conf.steps), 5) if fitted else None,
        "threads": conf.threads or torch.get_num_threads(),
        "frames_localized": int(np.isfinite(inputs.loc_pos[:, 0]).sum()),
        "frames_valid": int(valid.sum()),
        "frames_rejected": int(filt["removed"].sum()),
        "filter": json.loads(str(filt["stats_json"])),
        "camera_offset_translation": np.round(init["camera_offset_translation"], 4).tolist(),
        "yaw_deg": round(float(np.degrees(init["yaw_rad"])), 3),
        "terms_mean": {k: float(v.mean()) for k, v in terms.items()},
        "vertex_sets": {
            "source": config.body.vertex_sets or "shipped",
            "digest": vertex_sets_digest(model.vertex_sets),
            "counts": {n: int(len(model.vertex_sets[n])) for n in VERTEX_SET_NAMES},
        },
    }
    out = dict(
        pose=pose.astype(np.float32),
        trans=trans.astype(np.float32),
        body_model=np.array(model.name),
        algorithm=np.array(algorithm),
        camera_offset_rotation=init["camera_offset_rotation"],
        camera_offset_translation=init["camera_offset_translation"],
        fps=np.float64(inputs.fps),
        frame_times=inputs.frame_times,
        first_frame=np.int64(inputs.first_frame),
        config=np.array(json.dumps(dataclasses.asdict(conf))),
        **{f"term_{k}": v for k, v in terms.items()},
    )
    for target in (fit_dir / "result.npz", work / "result.npz"):
        with atomic_path(target) as tmp:
            np.savez_compressed(tmp, **out)
        write_atomic(target.with_suffix(".json"), json.dumps(summary, indent=2) + "\n")
    log(
        f"wrote {work / 'result.npz'} ({algorithm}): {len(pose)} frames in {summary['seconds']} s"
        + (f", {1000 * summary['seconds_per_step']:.1f} ms per step" if fitted else "")
    )
    return fit_dir / "result.npz"


def vertex_sets_digest(sets: dict) -> str:
    """A digest of the contact sets' vertex indices (VERTEX_SET_NAMES order)."""
    h = hashlib.sha256()
    for name in VERTEX_SET_NAMES:
        h.update(name.encode() + np.asarray(np.sort(sets[name]), np.int64).tobytes())
    return h.hexdigest()[:16]


def run_capture(capture, algorithm: str | None = None, log=print) -> Path:
    """The capture form, skipped when ``work/fit/<algorithm>/result.npz`` is up to date."""
    algorithm = algorithm or capture.config.fit.algorithm
    imu = capture.output("imu")
    loc = capture.output("localize")
    scan = capture.input("scan")
    out = capture.work / "fit" / algorithm / "result.npz"
    for path, stage in ((imu, "imu"), (loc, "localize")):
        if not path.exists():
            raise InputError(path, f"missing (run `hps {stage}` first)")
    # The stamp and the checkpoints depend on the algorithm fitted, not on which one the
    # config names as the default (`hps run` fits both).
    config = dataclasses.replace(capture.config, fit=dataclasses.replace(capture.config.fit, algorithm=algorithm))
    digest = config.digest("body", "fit") + algorithm
    inputs = [imu, loc, scan]
    if config.body.vertex_sets:
        inputs.append(Path(config.body.vertex_sets).expanduser())
    if capture.is_up_to_date(out, inputs, digest):
        log(f"{out} is up to date")
        _publish(out, capture.output("fit"))
        return out
    run_fit(imu, loc, scan, capture.work, config, algorithm=algorithm, capture_root=capture.root, log=log)
    capture.mark_done(out, digest)
    return out


def _publish(src: Path, dst: Path) -> None:
    """Copy a fitted result to ``work/result.npz`` (and its json), unless it is already there."""

    if dst.exists() and dst.with_suffix(".json").exists() and filecmp.cmp(src, dst, shallow=False):
        return
    for a, b in ((src, dst), (src.with_suffix(".json"), dst.with_suffix(".json"))):
        with atomic_path(b) as tmp:
            shutil.copyfile(a, tmp)
