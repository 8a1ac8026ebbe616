"""Ground-truth subject motion for synthetic captures: walking along paths through the
rooms, turning on the spot, stepping up and down stairs, sitting down on the furniture
and standing up, and standing still, at the video rate.

The walk is a real one: one gait cycle of a CMU recording (``walk.bvh``, shipped as
:mod:`hps_core.synth.walk_clip`), retargeted onto the body model (:func:`load_gait`), made periodic and expressed
relative to the root's travel. It is played along planned paths with its phase tied to
the distance travelled, so the stride matches the ground speed. Standing, turning on
the spot (small steps) and sitting are procedural.

Construction, then contact, then IK:

1. A *raw* motion is laid out segment by segment (:class:`_Builder`), together with
   its contact labels, which come from the construction: the gait's stance phases,
   the planted foot of a turning step, both feet while standing or seated, the hips
   while seated.
2. Each run of a label (one stance of one heel, say) gets an anchor: where the set
   is planted, horizontally the mean of its raw centre over the run, vertically the
   floor there (on stairs the anchor is moved onto one tread); seated hips are
   anchored on the seat top.
3. A small leg IK (:func:`_lock_contacts`) pulls every labelled set onto its anchor:
   gradient descent on the hip, knee, ankle and toe rotations and the root height of
   every frame, through :meth:`BodyModel.forward` on the contact vertices only, with
   a penalty for any sole vertex below the floor and a smoothness term over frames.

``make_motion`` returns :class:`GtMotion`; ``GtMotion.report`` holds the residual
foot slide and the floor and seat errors the IK left.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch  # the motion is posed in torch  # noqa: TID253
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from hps_core.body.model import BodyModel
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.skeleton import NUM_JOINTS, VERTEX_SET_NAMES
from hps_core.body.tpose import limb_pose, tpose_directions
from hps_core.errors import InputError
from hps_core.imu.contacts import detect_foot_contacts, posed_vertices
from hps_core.imu.resample import resample_motion, slerp
from hps_core.synth.demo_scene import seated_pose
from hps_core.synth.runs import true_runs
from hps_core.synth.walk_clip import load_walk

FOOT_SETS = VERTEX_SET_NAMES[:4]
LEG_JOINTS = np.array([J[f"{s}_{n}"] for n in ("hip", "knee", "ankle", "foot") for s in ("left", "right")])
TURN_STEP = np.radians(35.0)  # the most a turn on the spot rotates per step
SHUFFLE_STEP = 0.2  # m, the most a step on the spot moves the pelvis
STEP_S = 0.45  # one turning step
SIT_BLEND_S = 1.2  # standing -> seated, and back
WALK_BLEND_S = 0.5  # standing <-> walking
REACH = 0.03  # m; a laid-out contact set higher than this above its anchor is not down yet


@dataclass
class GtMotion:
    """Ground truth of the subject.

    pose: (T, 24, 3) axis-angle, local, SMPL semantics. trans: (T, 3) pelvis joint,
    world, metres. contacts: (T, 5) bool in VERTEX_SET_NAMES order. segments:
    ``{"kind": "walk"|"stand"|"turn"|"sit"|"stairs", "start", "end"}`` (end exclusive;
    stairs are walks that climb or descend, with ``"rise"``).
    """

    pose: np.ndarray
    trans: np.ndarray
    contacts: np.ndarray
    fps: float
    segments: list[dict]
    report: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- rotations


def _quat(rotvec: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(rotvec.shape[:-1] + (4,))


def _rotvec(quat: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(quat.reshape(-1, 4)).as_rotvec().reshape(quat.shape[:-1] + (3,))


def _yaw(h) -> Rotation:
    return Rotation.from_rotvec(np.outer(np.atleast_1d(h), [0.0, 0.0, 1.0]))


def _rz2(h: np.ndarray) -> np.ndarray:
    """(n, 2, 2) rotations by ``h`` about the vertical."""
    c, s = np.cos(h), np.sin(h)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def heading_of(direction) -> float:
    """The yaw that turns the rest facing (-Y) onto the horizontal ``direction``."""
    return float(np.arctan2(direction[0], -direction[1]))


def _with_heading(pose: np.ndarray, h: np.ndarray) -> np.ndarray:
    """(n, 24, 3) copies of ``pose`` (n or 1, 24, 3) with the root turned by yaw ``h`` (n,)."""
    out = np.array(np.broadcast_to(pose, (len(h),) + pose.shape[-2:]))
    out[:, 0] = (_yaw(h) * Rotation.from_rotvec(out[:, 0])).as_rotvec()
    return out


def _blend(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(n, 24, 3) slerp per joint from pose(s) ``a`` to ``b`` by weights ``w`` (n,)."""
    n = len(w)
    qa = np.broadcast_to(_quat(a), (n, NUM_JOINTS, 4))
    qb = np.broadcast_to(_quat(b), (n, NUM_JOINTS, 4))
    return _rotvec(slerp(qa, qb, np.repeat(np.asarray(w, float)[:, None], NUM_JOINTS, 1)))


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def _fk(model: BodyModel, pose: np.ndarray, trans: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(T, N, 3) float64 positions of vertices ``ids`` (skinned in float32, chunk by chunk)."""
    return posed_vertices(model, pose, trans, ids).astype(np.float64)


# --------------------------------------------------------------------------- gait


@dataclass
class Gait:
    """One periodic gait cycle, starting at a left heel strike.

    pose: (K, 24, 3) with a heading-free root (the travel direction is -Y).
    offset: (K, 3) root position in that frame relative to the point moving steadily
    along the path (x left, y back, z height above the floor). contacts: (K, 4) foot
    labels. length: metres per cycle (two steps). duration: seconds per cycle.
    """

    pose: np.ndarray
    offset: np.ndarray
    contacts: np.ndarray
    length: float
    duration: float

    def sample(self, phase: np.ndarray):
        """Pose (n, 24, 3), offset (n, 3) and contacts (n, 4) at phases (n,) in cycles."""
        k = len(self.pose)
        u = (np.asarray(phase, float) % 1.0) * k
        i0 = np.floor(u).astype(int) % k
        i1 = (i0 + 1) % k
        a = u - np.floor(u)
        q = _quat(self.pose)
        pose = _rotvec(slerp(q[i0], q[i1], np.repeat(a[:, None], NUM_JOINTS, 1)))
        offset = self.offset[i0] * (1 - a[:, None]) + self.offset[i1] * a[:, None]
        contacts = self.contacts[np.where(a < 0.5, i0, i1)]
        return pose, offset, contacts


def load_gait(model: BodyModel, walk: Path | None = None, rate: float = 60.0) -> Gait:
    """One clean gait cycle of a walk (a BVH or a walk clip; default: the shipped CMU walk,
    :func:`hps_core.synth.walk_clip.default_walk`), retargeted onto ``model``, resampled to
    ``rate``."""

    rec = load_walk(model, walk)
    bvh_path = rec.path
    times = np.arange(rec.times_s[0], rec.times_s[-1], 1.0 / rate)
    res = resample_motion(rec.times_s, rec.pose, rec.trans, times)
    pose, trans = res.pose, res.trans
    contacts = detect_foot_contacts(model, pose, trans, rate)
    strikes = np.flatnonzero(contacts[1:, 0] & ~contacts[:-1, 0]) + 1
    strikes = strikes[times[strikes] > 0.1]  # a first frame may be the BVH's rest pose
    pairs = [(a, b) for a, b in zip(strikes[:-1], strikes[1:]) if 0.7 < (b - a) / rate < 1.6]
    if not pairs:
        raise InputError(bvh_path, "no complete gait cycle (two left heel strikes 0.7 to 1.6 s apart) found")
    a, b = pairs[0]
    k = b - a
    travel = trans[b, :2] - trans[a, :2]
    length = float(np.linalg.norm(travel))
    if length < 0.3:
        raise InputError(bvh_path, f"the gait cycle travels only {length:.2f} m; is this a walk?")
    h = heading_of(travel / length)
    inv = _yaw(-h)
    cyc = pose[a : b + 1].copy()
    cyc[:, 0] = (inv * Rotation.from_rotvec(cyc[:, 0])).as_rotvec()
    # Periodic: spread each joint's end-to-start mismatch over the cycle.
    q = _quat(cyc)
    u = np.arange(k + 1) / k
    for j in range(NUM_JOINTS):
        r = Rotation.from_quat(q[0, j]) * Rotation.from_quat(q[k, j]).inv()
        corr = Rotation.from_rotvec(np.outer(u, r.as_rotvec()))
        q[:, j] = (corr * Rotation.from_quat(q[:, j])).as_quat()
    rel = trans[a : b + 1] - trans[a]
    off = np.zeros((k + 1, 3))
    off[:, :2] = inv.apply(np.c_[rel[:, :2], np.zeros(k + 1)])[:, :2]
    off[:, 1] += u * length  # remove the steady travel along -Y
    off[:, 2] = trans[a : b + 1, 2]
    off -= np.outer(u, off[k] - off[0])
    off[:, :2] -= off[:, :2].mean(axis=0)
    gait_pose = _rotvec(q[:k])
    cont = contacts[a:b]
    # Put the labelled soles on z = 0 on average, so the legs are not overstretched.
    ids = np.concatenate([model.vertex_sets[n] for n in FOOT_SETS])
    bounds = np.cumsum([0] + [len(model.vertex_sets[n]) for n in FOOT_SETS])
    v = _fk(model, gait_pose, off[:k], ids)
    low = np.stack([v[:, s:e, 2].min(axis=1) for s, e in zip(bounds[:-1], bounds[1:])], axis=1)
    off[:, 2] -= float(np.median(low[cont])) + 0.01
    return Gait(pose=gait_pose, offset=off[:k], contacts=cont, length=length, duration=k / rate)


# --------------------------------------------------------------------------- static poses


def standing_pose(model: BodyModel) -> np.ndarray:
    """(24, 3): legs straight down, arms hanging a little away from the body."""

    d = tpose_directions()
    for s, sign in (("left", 1.0), ("right", -1.0)):
        d[(f"{s}_shoulder", f"{s}_elbow")] = np.array([sign * 0.18, 0.02, -1.0])
        d[(f"{s}_elbow", f"{s}_wrist")] = np.array([sign * 0.1, -0.2, -1.0])
        d[(f"{s}_wrist", f"{s}_hand")] = np.array([sign * 0.1, -0.2, -1.0])
    return limb_pose(model.rest_joints, d)


def seated_pose_for(model: BodyModel, seat_height: float) -> tuple[np.ndarray, float, np.ndarray]:
    """A seated pose whose feet reach the floor from a seat ``seat_height`` high.

    Returns the (24, 3) pose, the root height above the seat top that puts the hips
    set's lowest vertex on it, and the (2,) horizontal offset (heading frame) from
    the hips set's centre to the root.
    """

    knees = np.radians(np.linspace(20.0, 120.0, 41))
    base = seated_pose(model.rest_joints)
    poses = np.repeat(base[None], len(knees), axis=0)
    for s in ("left", "right"):
        poses[:, J[f"{s}_knee"], 0] = knees
        poses[:, J[f"{s}_ankle"], 0] = np.pi / 2 - knees  # feet flat on the floor
    hips = model.vertex_sets["hips"]
    soles = np.concatenate([model.vertex_sets[n] for n in FOOT_SETS])
    v = _fk(model, poses, np.zeros((len(knees), 3)), np.concatenate([hips, soles]))
    hip_low = v[:, : len(hips), 2].min(axis=1)
    drop = hip_low - v[:, len(hips) :, 2].min(axis=1)
    i = int(np.argmin(np.abs(drop - seat_height)))
    return poses[i], float(-hip_low[i]), -v[i, : len(hips), :2].mean(axis=0)


# --------------------------------------------------------------------------- paths


class _Grid:
    def __init__(self, grid):
        self.g = grid
        self.walk = grid.walkable
        self.z = np.where(np.isnan(grid.floor_z), 0.0, grid.floor_z)
        self.centres = grid.centres()

    def cell(self, xy) -> tuple[int, int]:
        iy, ix = self.g.index(xy)
        ny, nx = self.walk.shape
        return int(np.clip(iy, 0, ny - 1)), int(np.clip(ix, 0, nx - 1))

    def floor(self, xy: np.ndarray) -> np.ndarray:
        """Floor heights (...,) under points (..., 2)."""
        xy = np.asarray(xy, float)
        ix = np.floor((xy[..., 0] - self.g.origin[0]) / self.g.cell).astype(int).clip(0, self.walk.shape[1] - 1)
        iy = np.floor((xy[..., 1] - self.g.origin[1]) / self.g.cell).astype(int).clip(0, self.walk.shape[0] - 1)
        return self.z[iy, ix]

    def walkable_at(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, float)
        ix = np.floor((xy[..., 0] - self.g.origin[0]) / self.g.cell).astype(int)
        iy = np.floor((xy[..., 1] - self.g.origin[1]) / self.g.cell).astype(int)
        ok = (ix >= 0) & (iy >= 0) & (ix < self.walk.shape[1]) & (iy < self.walk.shape[0])
        out = np.zeros(ix.shape, bool)
        out[ok] = self.walk[iy[ok], ix[ok]]
        return out

    def nearest(self, xy) -> np.ndarray:
        d = np.where(self.walk, np.hypot(self.centres[..., 0] - xy[0], self.centres[..., 1] - xy[1]), np.inf)
        i = np.unravel_index(np.argmin(d), d.shape)
        return self.centres[i]

    def astar(self, a, b) -> list[tuple[int, int]]:
        start, goal = self.cell(a), self.cell(b)
        ny, nx = self.walk.shape
        step = self.g.max_step + 1e-6
        moves = [(dy, dx, np.hypot(dy, dx)) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
        dist = {start: 0.0}
        prev = {}
        heap = [(0.0, start)]
        while heap:
            _, c = heapq.heappop(heap)
            if c == goal:
                break
            for dy, dx, w in moves:
                n = (c[0] + dy, c[1] + dx)
                if not (0 <= n[0] < ny and 0 <= n[1] < nx) or not self.walk[n]:
                    continue
                if abs(self.z[n] - self.z[c]) > step:
                    continue
                if dy and dx and not (self.walk[c[0] + dy, c[1]] and self.walk[c[0], c[1] + dx]):
                    continue
                nd = dist[c] + w
                if nd < dist.get(n, np.inf):
                    dist[n], prev[n] = nd, c
                    heapq.heappush(heap, (nd + np.hypot(goal[0] - n[0], goal[1] - n[1]), n))
        if goal not in dist:
            raise RuntimeError(f"no walkable path from {a} to {b}")
        cells = [goal]
        while cells[-1] != start:
            cells.append(prev[cells[-1]])
        return cells[::-1]

    def line_ok(self, p, q) -> bool:
        n = max(2, int(np.ceil(np.linalg.norm(q - p) / 0.025)) + 1)
        pts = p + np.linspace(0, 1, n)[:, None] * (q - p)
        if not self.walkable_at(pts).all():
            return False
        return bool(np.all(np.abs(np.diff(self.floor(pts))) <= self.g.max_step + 1e-6))

    def path(self, a, b, ds: float = 0.05) -> np.ndarray:
        """(n, 2) a smooth walkable path from ``a`` to ``b``, sampled every ``ds`` metres."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        pts = [a] + [self.centres[c] for c in self.astar(a, b)[1:-1]] + [b]
        pts = np.array(pts)
        pulled = [pts[0]]
        i = 0
        while i < len(pts) - 1:  # string pulling: the farthest point in sight
            j = len(pts) - 1
            while j > i + 1 and not self.line_ok(pts[i], pts[j]):
                j -= 1
            pulled.append(pts[j])
            i = j
        poly = np.array(pulled)
        seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        if s[-1] < 1e-6:
            return poly[:1]
        t = np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / ds)) + 1))
        dense = np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], axis=1)
        for window in (0.8, 0.4, 0.2, 0.0):
            half = int(round(window / ds / 2))
            if half == 0:
                return dense
            padded = np.concatenate([np.repeat(dense[:1], half, 0), dense, np.repeat(dense[-1:], half, 0)])
            kernel = np.ones(2 * half + 1) / (2 * half + 1)
            smooth = np.stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(2)], axis=1)
            if self.walkable_at(smooth).all() and np.all(np.abs(np.diff(self.floor(smooth))) <= self.g.max_step):
                # Resample at even spacing again: smoothing shortens corners.
                seg = np.linalg.norm(np.diff(smooth, axis=0), axis=1)
                s2 = np.concatenate([[0.0], np.cumsum(seg)])
                t2 = np.linspace(0.0, s2[-1], max(2, int(np.ceil(s2[-1] / ds)) + 1))
                return np.stack([np.interp(t2, s2, smooth[:, 0]), np.interp(t2, s2, smooth[:, 1])], axis=1)
        return dense


# --------------------------------------------------------------------------- building


class _Builder:
    """Lays out the raw motion segment by segment, with its construction labels."""

    def __init__(self, model: BodyModel, layout, gait: Gait, fps: float, rng):
        self.model, self.layout, self.gait, self.fps, self.rng = model, layout, gait, fps, rng
        self.grid = _Grid(layout.grid)
        self.stand = standing_pose(model)
        soles = np.concatenate([model.vertex_sets[n] for n in FOOT_SETS])
        self.bounds = np.cumsum([0] + [len(model.vertex_sets[n]) for n in FOOT_SETS])
        v = _fk(model, self.stand[None], np.zeros((1, 3)), soles)[0]
        self.stand_height = -float(v[:, 2].min())
        self.stand_feet = self._feet(v)  # (2, 2) left, right foot centres, heading frame
        gp, go, _ = gait.sample(np.zeros(1))
        vg = _fk(model, gp, go * [0, 0, 1], soles)[0]
        self.gait_feet = self._feet(vg) + go[0, :2]  # relative to the path point at phase 0
        self.pose, self.trans, self.labels, self.segments = [], [], [], []
        self.floor_ref: list[np.ndarray] = []  # (n,) floor under the pelvis, for the report
        self.xy = None
        self.h = 0.0
        self.frames = 0

    def _feet(self, v: np.ndarray) -> np.ndarray:
        b = self.bounds
        left = v[b[0] : b[2], :2].mean(axis=0)
        right = v[b[2] : b[4], :2].mean(axis=0)
        return np.stack([left, right])

    def _emit(self, kind: str, pose, trans, labels, **info) -> None:
        n = len(pose)
        if n == 0:
            return
        self.pose.append(pose)
        self.trans.append(trans)
        self.labels.append(labels)
        self.segments.append({"kind": kind, "start": self.frames, "end": self.frames + n, **info})
        self.frames += n
        self.xy = trans[-1, :2].copy()

    def _n(self, seconds: float) -> int:
        return max(1, int(round(seconds * self.fps)))

    # -- segments ----------------------------------------------------------------
    def start(self, xy, h: float) -> None:
        self.xy, self.h = np.asarray(xy, float), float(h)

    def standing(self, seconds: float) -> None:
        n = self._n(seconds)
        t = np.arange(n) / self.fps
        ph = self.rng.uniform(0, 2 * np.pi, 2)
        sway = np.stack([0.012 * np.sin(2 * np.pi * 0.25 * t + ph[0]), 0.008 * np.sin(2 * np.pi * 0.17 * t + ph[1])], 1)
        sway -= sway[0]
        pose = _with_heading(self.stand[None], np.full(n, self.h))
        trans = np.zeros((n, 3))
        trans[:, :2] = self.xy + sway @ _rz2(np.array([self.h]))[0].T
        trans[:, 2] = self.grid.floor(self.xy) + self.stand_height
        labels = np.zeros((n, 5), bool)
        labels[:, :4] = True
        self._emit("stand", pose, trans, labels)
        self.xy = trans[-1, :2].copy()

    def turn(self, h_to: float, to_xy=None) -> None:
        """Turn on the spot to heading ``h_to`` in small steps (one foot at a time),
        shuffling over to ``to_xy`` on the way when it is given."""
        delta = (h_to - self.h + np.pi) % (2 * np.pi) - np.pi
        move = np.zeros(2) if to_xy is None else np.asarray(to_xy, float) - self.xy
        if abs(delta) < np.radians(4) and np.linalg.norm(move) < 0.02:
            self.h = self.h + delta
            return
        steps = max(int(np.ceil(abs(delta) / TURN_STEP)), int(np.ceil(np.linalg.norm(move) / SHUFFLE_STEP)), 1)
        m = self._n(STEP_S)
        u = (np.arange(steps * m) + 1) / m  # steps done, fractional
        done = np.floor(u - 1e-9)
        h = self.h + delta * (done + _smoothstep(u - done)) / steps
        pose = _with_heading(self.stand[None], h)
        first = 0 if delta > 0 else 1  # turning left (counter-clockwise) leads with the left foot
        labels = np.ones((len(u), 5), bool)
        labels[:, 4] = False
        for k in range(steps):
            side = (first + k) % 2
            sl = slice(k * m, (k + 1) * m)
            w = np.sin(np.pi * (np.arange(m) + 1) / m) ** 2  # the swing of this step
            hip, knee, ankle = (J[f"{('left', 'right')[side]}_{n}"] for n in ("hip", "knee", "ankle"))
            pose[sl, hip, 0] -= 0.35 * w
            pose[sl, knee, 0] += 0.7 * w
            pose[sl, ankle, 0] -= 0.25 * w
            off = w > 0.05
            labels[sl, 2 * side : 2 * side + 2] &= ~off[:, None]
        trans = np.zeros((len(u), 3))
        frac = (done + _smoothstep(u - done)) / steps
        trans[:, :2] = self.xy + frac[:, None] * move
        trans[:, 2] = self.grid.floor(trans[:, :2]) + self.stand_height
        self._emit("turn", pose, trans, labels, degrees=float(np.degrees(delta)), moved_m=float(np.linalg.norm(move)))
        self.h = float(h[-1])

    def walk_to(self, target, kind: str = "walk") -> None:
        """Turn towards the path, walk it, and stop standing near ``target``."""
        g = self.gait
        path = self.grid.path(
            self.xy, self.grid.nearest(target) if not self.grid.walkable_at(np.asarray(target, float)) else target
        )
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        total = s[-1]
        if total < 0.4:
            self.turn(self.h, path[-1])
            return
        # Start and stop: the trailing foot (right) stays planted as the walk starts,
        # the leading foot (left) as it stops, so the path point at the first and last
        # gait frame is a little inside the path's ends.
        s0 = float(-(self.stand_feet[1] - self.gait_feet[1])[1])
        s1 = float(-(self.gait_feet[0] - self.stand_feet[0])[1])
        s0, s1 = np.clip([s0, s1], 0.0, 0.45)
        usable = total - s0 - s1
        if usable < 0.5 * g.length:
            self.turn(self.h, path[-1])
            return
        cycles = max(1, int(round(usable / g.length)))
        stride = usable / cycles
        tangent = np.gradient(path, axis=0)
        heading = np.unwrap(np.arctan2(tangent[:, 0], -tangent[:, 1]))
        # The body turns gradually even where the grid path kinks: smooth the heading over
        # about 0.3 m of path (a kink would otherwise turn the trunk in a single frame).
        uniform = np.linspace(0.0, total, max(2, int(np.ceil(total / 0.05)) + 1))
        smooth = gaussian_filter1d(np.interp(uniform, s, heading), sigma=0.3 / 0.05, mode="nearest")
        heading = np.interp(s, uniform, smooth)

        def at(sq):
            xy = np.stack([np.interp(sq, s, path[:, 0]), np.interp(sq, s, path[:, 1])], -1)
            return xy, np.interp(sq, s, heading)

        h_path0 = float(at(np.array([s0]))[1][0])
        self.turn(h_path0)
        heading += self.h - h_path0
        floor_s = self.grid.floor(path)
        k = max(1, int(round(0.5 / 0.05)))
        floor_smooth = np.convolve(
            np.concatenate([np.repeat(floor_s[:1], k), floor_s, np.repeat(floor_s[-1:], k)]),
            np.ones(2 * k + 1) / (2 * k + 1),
            mode="valid",
        )
        start_frame = self.frames

        # Walking proper: cadence of the recording, stride scaled to a whole number of cycles.
        n = int(round(cycles * g.duration * self.fps))
        phase = np.arange(n + 1) / (g.duration * self.fps)
        phase = phase * cycles / phase[-1]
        sq = s0 + phase * stride
        xy, h = at(sq)
        gp, go, gc = g.sample(phase)
        pose_w = _with_heading(gp, h)
        trans_w = np.zeros((len(sq), 3))
        trans_w[:, :2] = xy + np.einsum("nij,nj->ni", _rz2(h), go[:, :2] * [1.0, stride / g.length])
        trans_w[:, 2] = go[:, 2] + np.interp(sq, s, floor_smooth)
        lab_w = np.zeros((len(sq), 5), bool)
        lab_w[:, :4] = gc
        # On stairs the recorded swing clears a flat floor only: lift the swinging foot
        # by the local slope of the floor.
        slope = np.abs(np.gradient(floor_smooth, s))
        climb = np.clip(np.interp(sq, s, slope) / 0.35, 0.0, 1.0)
        for side in (0, 1):
            for a, e in true_runs(~(gc[:, 2 * side] | gc[:, 2 * side + 1])):
                lift = climb[a:e] * np.sin(np.pi * (np.arange(e - a) + 0.5) / (e - a)) ** 2
                name = ("left", "right")[side]
                pose_w[a:e, J[f"{name}_hip"], 0] -= 0.55 * lift
                pose_w[a:e, J[f"{name}_knee"], 0] += 0.9 * lift

        # Start blend: standing -> the gait's first frame; the right foot stays.
        m = self._n(WALK_BLEND_S)
        w = _smoothstep((np.arange(m) + 1) / (m + 1))
        stand0 = _with_heading(self.stand[None], np.array([h[0]]))
        pose_a = _blend(stand0, pose_w[:1], w)
        z0 = self.grid.floor(self.xy) + self.stand_height
        trans_a = np.zeros((m, 3))
        trans_a[:, :2] = self.xy + w[:, None] * (trans_w[0, :2] - self.xy)
        trans_a[:, 2] = z0 + w * (trans_w[0, 2] - z0)
        lab_a = np.zeros((m, 5), bool)
        lab_a[:, 3] = True
        lab_a[:, 2] = w < 0.5
        self._emit(
            "walk",
            np.concatenate([pose_a, pose_w[:-1]]),
            np.concatenate([trans_a, trans_w[:-1]]),
            np.concatenate([lab_a, lab_w[:-1]]),
        )

        # Stop blend: the last gait frame (a left heel strike) -> standing; the left foot stays.
        he = h[-1]
        end_xy = xy[-1] + _rz2(np.array([he]))[0] @ (self.gait_feet[0] - self.stand_feet[0])
        stand1 = _with_heading(self.stand[None], np.array([he]))
        pose_b = _blend(pose_w[-1:], stand1, np.concatenate([[0.0], w]))
        z1 = self.grid.floor(end_xy) + self.stand_height
        ww = np.concatenate([[0.0], w])
        trans_b = np.zeros((m + 1, 3))
        trans_b[:, :2] = trans_w[-1, :2] + ww[:, None] * (end_xy - trans_w[-1, :2])
        trans_b[:, 2] = trans_w[-1, 2] + ww * (z1 - trans_w[-1, 2])
        lab_b = np.zeros((m + 1, 5), bool)
        lab_b[:, 0] = True
        lab_b[:, 1] = ww > 0.3
        self.h = float(he)
        rise = float(self.grid.floor(end_xy) - self.grid.floor(path[0]))
        self._emit("walk", pose_b, trans_b, lab_b)
        # One segment for the whole walk, blends included.
        last = self.segments.pop()
        self.segments.pop()
        info = {"rise": rise} if kind == "stairs" else {}
        self.segments.append({"kind": kind, "start": start_frame, "end": last["end"], "length_m": float(total), **info})

    def sit(self, seat: dict, seconds: float) -> None:
        """Sit down on ``seat`` from where the subject stands, stay, and stand up again."""
        f = np.asarray(seat.facing, float)
        h = heading_of(f)
        self.turn(h)
        h = self.h
        pose_s, root_above, hips_to_root = seated_pose_for(self.model, seat.height)
        rot = _rz2(np.array([h]))[0]
        centre = np.asarray(seat.top_centre[:2], float) + 0.03 * f
        seated_trans = np.r_[centre + rot @ hips_to_root, seat.top_centre[2] + root_above]
        seated = _with_heading(pose_s[None], np.array([h]))
        stand = _with_heading(self.stand[None], np.array([h]))
        m = self._n(SIT_BLEND_S)
        u = (np.arange(m) + 1) / m
        w = _smoothstep(u)
        start = np.r_[self.xy, self.grid.floor(self.xy) + self.stand_height]
        # The pelvis goes back first and down late, and the trunk leans forward on the way.
        wxy = _smoothstep(np.clip(u * 1.3, 0, 1))
        wz = _smoothstep(np.clip(u * 1.2 - 0.2, 0, 1))
        down_t = np.stack(
            [
                start[0] + wxy * (seated_trans[0] - start[0]),
                start[1] + wxy * (seated_trans[1] - start[1]),
                start[2] + wz * (seated_trans[2] - start[2]),
            ],
            1,
        )
        down_p = _blend(stand, seated, w)
        lean = 0.45 * np.sin(np.pi * u) ** 2
        lean_rot = Rotation.from_rotvec(np.outer(lean, [1.0, 0.0, 0.0]))
        down_p[:, J["spine1"]] = (lean_rot * Rotation.from_rotvec(down_p[:, J["spine1"]])).as_rotvec()
        hold = self._n(seconds)
        pose = np.concatenate([down_p, np.repeat(seated, hold, 0), down_p[::-1][1:], stand])
        trans = np.concatenate([down_t, np.repeat(seated_trans[None], hold, 0), down_t[::-1][1:], start[None]])
        labels = np.zeros((len(pose), 5), bool)
        labels[:, :4] = True
        labels[m : m + hold, 4] = True
        self._emit("sit", pose, trans, labels, seat=int(seat.id), seated=[self.frames + m, self.frames + m + hold])

    def arrays(self):
        return (np.concatenate(self.pose), np.concatenate(self.trans), np.concatenate(self.labels))


# --------------------------------------------------------------------------- contact locking


def _stair_snap(layout, xy_centre: np.ndarray, half_length: float) -> float:
    """Shift (m, along the stair) that moves a foot centred at ``xy_centre`` off any riser
    edge onto one tread; 0 off the stairs. Returns a 2-vector as the shift."""
    for st in layout.stairs:
        (x0, y0), (x1, y1) = st.footprint
        ax = 0 if st.direction[0] else 1
        lat = xy_centre[1 - ax]
        lo, hi = (y0, y1) if ax == 0 else (x0, x1)
        if not (lo - 0.05 <= lat <= hi + 0.05):
            continue
        a0, a1 = (x0, x1) if ax == 0 else (y0, y1)
        edges = np.linspace(a0, a1, st.steps)  # the risers' faces along the axis
        c = xy_centre[ax]
        margin = half_length + 0.01
        near = edges[np.abs(edges - c) < margin]
        if len(near) == 0:
            continue
        e = near[np.argmin(np.abs(near - c))]
        shift = (e + margin - c) if c >= e else (e - margin - c)
        out = np.zeros(2)
        out[ax] = shift
        return out
    return np.zeros(2)


def _anchors(model, layout, grid: _Grid, pose, trans, labels, seat_top: np.ndarray):
    """Per frame and set: anchor (T, 5, 3); clears (in place) the labels of a set that
    overhangs a stair nosing."""
    ids = [model.vertex_sets[n] for n in VERTEX_SET_NAMES]
    b = np.cumsum([0] + [len(i) for i in ids])
    v = _fk(model, pose, trans, np.concatenate(ids))
    cent = np.stack([v[:, b[k] : b[k + 1]].mean(axis=1) for k in range(5)], axis=1)  # (T, 5, 3)
    low = np.stack([v[:, b[k] : b[k + 1], 2].min(axis=1) for k in range(5)], axis=1)  # (T, 5)
    foot_c = np.stack([v[:, b[0] : b[2]].mean(axis=1), v[:, b[2] : b[4]].mean(axis=1)], axis=1)
    foot_half = [
        0.5
        * float(
            np.linalg.norm(
                model.rest_vertices[ids[2 * s + 1]].mean(0)[:2] - model.rest_vertices[ids[2 * s]].mean(0)[:2]
            )
        )
        + 0.04
        for s in (0, 1)
    ]
    anchor = np.zeros((len(pose), 5, 3))
    for side in (0, 1):
        # One stance of a foot (heel or toe down) moves both its sets onto the same tread.
        for a, e in true_runs(labels[:, 2 * side] | labels[:, 2 * side + 1]):
            centre = foot_c[a:e, side, :2].mean(axis=0)
            shift = _stair_snap(layout, centre, foot_half[side])
            spans = [(k, a + ra, a + re) for k in (2 * side, 2 * side + 1) for ra, re in true_runs(labels[a:e, k])]
            xys = [cent[ra:re, k, :2].mean(axis=0) + shift for k, ra, re in spans]
            z = max(float(grid.floor(xy)) for xy in xys)
            for (k, ra, re), xy in zip(spans, xys):
                if grid.floor(xy) < z - 1e-3:
                    # A stair tread is shorter than a foot: this end hangs over the nosing.
                    labels[ra:re, k] = False
                    continue
                # The set touches down when it gets there: frames at either end of the run
                # where the laid-out set is still well above its anchor are left out.
                high = low[ra:re, k] > z + REACH
                while ra < re and high[0]:
                    labels[ra, k], ra, high = False, ra + 1, high[1:]
                while re > ra and high[-1]:
                    labels[re - 1, k], re, high = False, re - 1, high[:-1]
                anchor[ra:re, k, :2] = xy
                anchor[ra:re, k, 2] = z
    anchor[:, 4, 2] = seat_top
    return anchor, v, b


def _lock_contacts(model: BodyModel, grid: _Grid, pose, trans, labels, anchor, iters: int = 400):
    """The leg IK: hip, knee, ankle and toe rotations and the root height of every frame,
    so every labelled set rests on its anchor and no sole vertex is below the floor."""
    ids = [model.vertex_sets[n] for n in VERTEX_SET_NAMES]
    b = np.cumsum([0] + [len(i) for i in ids])
    all_ids = np.concatenate(ids)
    T = len(pose)
    dt = torch.float32
    p0 = torch.as_tensor(pose, dtype=dt)
    t0 = torch.as_tensor(trans, dtype=dt)
    lab = torch.as_tensor(labels)
    anc = torch.as_tensor(anchor, dtype=dt)
    v_raw = _fk(model, pose, trans, all_ids)
    floor_v = torch.as_tensor(grid.floor(v_raw[:, : b[4], :2]), dtype=dt)  # (T, Nfeet)
    d_rot = torch.zeros((T, len(LEG_JOINTS), 3), dtype=dt, requires_grad=True)
    d_z = torch.zeros((T,), dtype=dt, requires_grad=True)
    opt = torch.optim.Adam([d_rot, d_z], lr=0.02)
    leg = torch.as_tensor(LEG_JOINTS)
    fl = lab.to(dt)

    def objective():
        p = p0.clone()
        p[:, leg] = p0[:, leg] + d_rot
        tr = t0 + torch.stack([torch.zeros_like(d_z), torch.zeros_like(d_z), d_z], 1)
        v = model.forward(p, tr, all_ids).vertices
        loss = 0.0
        for k in range(5):
            vk = v[:, b[k] : b[k + 1]]
            low = vk[..., 2].min(dim=1).values
            err_z = (low - anc[:, k, 2]) ** 2
            if k < 4:
                err_xy = ((vk[..., :2].mean(dim=1) - anc[:, k, :2]) ** 2).sum(-1)
            else:
                err_xy = torch.zeros_like(err_z)
            loss = loss + (3e4 if k < 4 else 2e5) * ((err_z + err_xy) * fl[:, k]).sum()
        pen = torch.relu(floor_v - v[:, : b[4], 2])
        loss = loss + 1e4 * (pen**2).sum()
        loss = loss + 1.0 * (d_rot**2).sum() + 10.0 * (d_z**2).sum()
        if T > 1:
            loss = loss + 10.0 * ((d_rot[1:] - d_rot[:-1]) ** 2).sum() + 2e3 * ((d_z[1:] - d_z[:-1]) ** 2).sum()
        return loss / T, p, tr

    for it in range(iters):
        if it and it % 25 == 0:
            with torch.no_grad():
                _, p, tr = objective()
                v_now = model.forward(p, tr, all_ids[: b[4]]).vertices.numpy()
            floor_v.copy_(torch.as_tensor(grid.floor(v_now[..., :2]), dtype=dt))
        if it in (int(iters * 0.5), int(iters * 0.8)):
            for g in opt.param_groups:
                g["lr"] *= 0.3
        opt.zero_grad()
        loss, _, _ = objective()
        loss.backward()
        opt.step()
    with torch.no_grad():
        _, p, tr = objective()
    return p.numpy().astype(np.float64), tr.numpy().astype(np.float64)


def contact_report(model: BodyModel, layout, motion: GtMotion) -> dict:
    """Residual figures of the labelled contacts: floor gap (lowest vertex of a labelled
    foot set minus the floor under its centre), horizontal speed of a labelled set's
    centre, and the hips' gap to the seat top while seated."""
    grid = _Grid(layout.grid)
    ids = [model.vertex_sets[n] for n in VERTEX_SET_NAMES]
    b = np.cumsum([0] + [len(i) for i in ids])
    v = _fk(model, motion.pose, motion.trans, np.concatenate(ids))
    gaps, speeds = [], []
    for k in range(4):
        vk = v[:, b[k] : b[k + 1]]
        c = vk.mean(axis=1)
        on = motion.contacts[:, k]
        gaps.append((vk[..., 2].min(axis=1) - grid.floor(c[:, :2]))[on])
        sp = np.linalg.norm(np.diff(c[:, :2], axis=0), axis=1) * motion.fps
        both = on[1:] & on[:-1]
        speeds.append(sp[both])
    gaps, speeds = np.concatenate(gaps), np.concatenate(speeds)
    out = {
        "floor_gap_abs_mean_m": float(np.abs(gaps).mean()) if len(gaps) else 0.0,
        "floor_gap_abs_max_m": float(np.abs(gaps).max()) if len(gaps) else 0.0,
        "foot_slide_mean_m_s": float(speeds.mean()) if len(speeds) else 0.0,
        "foot_slide_p95_m_s": float(np.percentile(speeds, 95)) if len(speeds) else 0.0,
    }
    seated = motion.contacts[:, 4]
    if seated.any():
        seat_top = np.zeros(len(seated))
        for sg in motion.segments:
            if sg["kind"] == "sit":
                a, e = sg["seated"]
                seat_top[a:e] = next(s for s in layout.seats if s.id == sg["seat"]).top_centre[2]
        low = v[:, b[4] : b[5], 2].min(axis=1)
        out["seat_gap_abs_max_m"] = float(np.abs(low - seat_top)[seated].max())
    return out


# --------------------------------------------------------------------------- plan


def _room_of(layout, xy) -> int | None:
    for r in layout.rooms:
        (x0, y0), (x1, y1) = r.box
        if x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1:
            return r.id
    return None


def _random_spot(rng, grid: _Grid, layout, room: int, avoid=None, min_dist: float = 0.0) -> np.ndarray:
    (x0, y0), (x1, y1) = layout.rooms[room].box
    c = grid.centres
    ok = grid.walk & (c[..., 0] > x0) & (c[..., 0] < x1) & (c[..., 1] > y0) & (c[..., 1] < y1) & (grid.z == 0.0)
    if avoid is not None:
        ok &= np.hypot(c[..., 0] - avoid[0], c[..., 1] - avoid[1]) >= min_dist
    cand = c[ok]
    if len(cand) == 0:
        cand = c[grid.walk]
    return cand[rng.integers(len(cand))].copy()


def _pre_sit_spot(b: _Builder, seat: dict) -> np.ndarray:
    """Where to stand, back to the seat, so the feet need not move when sitting down."""
    f = np.asarray(seat.facing, float)
    h = heading_of(f)
    pose_s, root_above, hips_to_root = seated_pose_for(b.model, seat.height)
    rot = _rz2(np.array([h]))[0]
    centre = np.asarray(seat.top_centre[:2], float) + 0.03 * f
    root = centre + rot @ hips_to_root
    soles = np.concatenate([b.model.vertex_sets[n] for n in FOOT_SETS])
    v = _fk(b.model, _with_heading(pose_s[None], np.array([h])), np.r_[root, 0.0][None], soles)[0]
    feet = b._feet(v).mean(axis=0)
    spot = feet - rot @ b.stand_feet.mean(axis=0)
    return spot if b.grid.walkable_at(spot) else b.grid.nearest(spot)


def make_motion(
    model: BodyModel,
    layout,
    seconds: float,
    seed: int,
    fps: float = 30.0,
    walk: Path | None = None,
    ik_iters: int = 400,
) -> GtMotion:
    """The subject's motion through ``layout`` (a :class:`~hps_core.synth.scene.SceneLayout`)
    for ``seconds`` at ``fps``: stand, walk to a seat, turn and sit, stand up, walk into
    another room, up the stairs to the landing and back down, stand; repeated to length.
    ``walk``: the walk whose gait cycle is played (see :func:`load_gait`)."""
    if layout.grid is None:
        raise ValueError("the layout has no walkable grid")
    gait = load_gait(model, walk)
    rng = np.random.default_rng([int(seed), 17])
    b = _Builder(model, layout, gait, fps, rng)
    n_target = int(round(seconds * fps))
    room = int(rng.integers(len(layout.rooms)))
    first_seat = layout.seats[int(rng.integers(len(layout.seats)))]
    b.start(
        _random_spot(rng, b.grid, layout, room, avoid=first_seat.approach, min_dist=2.0),
        float(rng.uniform(-np.pi, np.pi)),
    )
    b.standing(rng.uniform(1.0, 2.0))
    seat_order = [first_seat.id] + [i for i in rng.permutation(len(layout.seats)) if i != first_seat.id]
    rounds = 0
    while b.frames < n_target and rounds < 20:
        rounds += 1
        here = _room_of(layout, b.xy)
        seats = (
            seat_order
            if rounds == 1
            else sorted(seat_order, key=lambda i: (layout.seats[i].room != here, seat_order.index(i)))
        )
        seat = layout.seats[seats[0]]
        seat_order.remove(seats[0])
        seat_order.append(seats[0])
        b.walk_to(_pre_sit_spot(b, seat))
        b.sit(seat, rng.uniform(2.5, 4.0))
        if b.frames >= n_target:
            break
        # Through a doorway into a neighbouring room.
        here = _room_of(layout, b.xy)
        doors = [d for d in layout.doorways if here in d["rooms"]] or layout.doorways
        door = doors[rng.integers(len(doors))]
        other = door["rooms"][1] if door["rooms"][0] == here else door["rooms"][0]
        b.walk_to(_random_spot(rng, b.grid, layout, other, avoid=door["centre"][:2], min_dist=1.2))
        b.standing(rng.uniform(1.0, 2.0))
        if b.frames >= n_target:
            break
        for st in layout.stairs[:1]:
            landing = np.mean(st.landing.box, axis=0)
            d = np.asarray(st.direction, float)
            (x0, y0), (x1, y1) = st.footprint
            centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
            run = abs(np.dot([x1 - x0, y1 - y0], d))
            foot_of = centre - d * (run / 2 + 0.8)
            if b.grid.walkable_at(foot_of):
                b.walk_to(foot_of)
            up_target = landing - d * 0.0
            b.walk_to(up_target, kind="stairs")
            b.standing(rng.uniform(1.0, 1.5))
            if b.frames >= n_target:
                break
            b.walk_to(foot_of if b.grid.walkable_at(foot_of) else b.grid.nearest(foot_of), kind="stairs")
            b.standing(rng.uniform(1.5, 2.5))
    if b.frames < n_target:
        b.standing((n_target - b.frames) / fps + 0.1)
    pose, trans, labels = b.arrays()
    pose, trans, labels = pose[:n_target], trans[:n_target], labels[:n_target]
    segments = []
    for sg in b.segments:
        if sg["start"] >= n_target:
            break
        sg = dict(sg, end=min(sg["end"], n_target))
        if "seated" in sg:
            sg["seated"] = [min(x, n_target) for x in sg["seated"]]
        segments.append(sg)
    seat_top = np.zeros(len(pose))
    for sg in segments:
        if sg["kind"] == "sit":
            a, e = sg["seated"]
            seat_top[a:e] = layout.seats[sg["seat"]].top_centre[2]
    anchor, _, _ = _anchors(model, layout, b.grid, pose, trans, labels, seat_top)
    pose, trans = _lock_contacts(model, b.grid, pose, trans, labels, anchor, iters=ik_iters)
    motion = GtMotion(pose=pose, trans=trans, contacts=labels, fps=float(fps), segments=segments)
    motion.report = contact_report(model, layout, motion)
    return motion


__all__ = [
    "GtMotion",
    "Gait",
    "load_gait",
    "make_motion",
    "standing_pose",
    "seated_pose_for",
    "contact_report",
    "heading_of",
]
