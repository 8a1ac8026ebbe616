"""Ground-truth subject motion of the synthetic captures (hps_core.synth.motion)."""

from __future__ import annotations

import numpy as np
import pytest

from hps_core.body.skeleton import VERTEX_SET_NAMES
from hps_core.errors import InputError
from hps_core.imu.contacts import posed_vertices
from hps_core.synth.motion import GtMotion, _Grid, load_gait, make_motion
from hps_core.synth.scene.build import generate_scene

SEED = 3  # the tiny preset's seed 3 has a bench, a chair and a staircase to a 0.70 m landing


@pytest.fixture(scope="module")
def walk_bvh():
    """The walk: the shipped CMU clip (tests/core/synth/test_walk_clip.py checks it against the real BVH)."""
    from hps_core.synth.walk_clip import SHIPPED_WALK

    return SHIPPED_WALK


@pytest.fixture(scope="module")
def layout():
    return generate_scene(SEED, "tiny")[1]


@pytest.fixture(scope="module")
def motion(capsule_body, layout, walk_bvh) -> GtMotion:
    return make_motion(capsule_body, layout, 40.0, seed=1, walk=walk_bvh)


def _sets(model, m: GtMotion):
    ids = [model.vertex_sets[n] for n in VERTEX_SET_NAMES]
    b = np.cumsum([0] + [len(i) for i in ids])
    v = posed_vertices(model, m.pose, m.trans, np.concatenate(ids))
    return [v[:, b[k] : b[k + 1]] for k in range(5)]


def test_gait_cycle(capsule_body, walk_bvh):
    g = load_gait(capsule_body, walk_bvh)
    assert 0.8 < g.duration < 1.5 and 1.0 < g.length < 1.7  # two steps of a normal walk
    assert g.contacts[0, 0]  # it starts at a left heel strike
    # Every foot is down for part of the cycle and up for part of it.
    for side in (0, 1):
        down = g.contacts[:, 2 * side] | g.contacts[:, 2 * side + 1]
        assert 0.4 < down.mean() < 0.8


def test_shapes_and_determinism(capsule_body, layout, walk_bvh, motion):
    T = 40 * 30
    assert motion.pose.shape == (T, 24, 3) and motion.trans.shape == (T, 3) and motion.contacts.shape == (T, 5)
    assert motion.contacts.dtype == bool and motion.fps == 30.0
    assert np.isfinite(motion.pose).all() and np.isfinite(motion.trans).all()
    a = make_motion(capsule_body, layout, 6.0, seed=4, walk=walk_bvh, ik_iters=60)
    b = make_motion(capsule_body, layout, 6.0, seed=4, walk=walk_bvh, ik_iters=60)
    c = make_motion(capsule_body, layout, 6.0, seed=5, walk=walk_bvh, ik_iters=60)
    assert np.array_equal(a.pose, b.pose) and np.array_equal(a.trans, b.trans)
    assert np.array_equal(a.contacts, b.contacts)
    assert not np.allclose(a.trans, c.trans)


def test_segments(motion, layout):
    kinds = {s["kind"] for s in motion.segments}
    assert {"walk", "stand", "sit", "stairs"} <= kinds
    ends = [s["end"] for s in motion.segments]
    assert [s["start"] for s in motion.segments][1:] == ends[:-1] and ends[-1] == len(motion.pose)
    landing = layout.stairs[0].landing.z
    up = next(s for s in motion.segments if s["kind"] == "stairs" and s["rise"] > 0)
    rise = motion.trans[up["end"] - 1, 2] - motion.trans[up["start"], 2]
    assert rise == pytest.approx(landing, abs=0.03)


def test_feet_touch_the_floor_without_gliding(capsule_body, layout, motion):
    grid = _Grid(layout.grid)
    sets = _sets(capsule_body, motion)
    gaps, speeds = [], []
    for k in range(4):
        on = motion.contacts[:, k]
        assert on.mean() > 0.3
        centre = sets[k].mean(axis=1)
        gaps.append((sets[k][..., 2].min(axis=1) - grid.floor(centre[:, :2]))[on])
        step = np.linalg.norm(np.diff(centre[:, :2], axis=0), axis=1) * motion.fps
        speeds.append(step[on[1:] & on[:-1]])
    gaps, speeds = np.abs(np.concatenate(gaps)), np.concatenate(speeds)
    print(
        f"floor gap mean {gaps.mean() * 1000:.2f} mm, max {gaps.max() * 1000:.1f} mm; "
        f"foot slide mean {speeds.mean() * 100:.2f} cm/s, p95 {np.percentile(speeds, 95) * 100:.2f} cm/s"
    )
    assert gaps.max() < 0.015 and gaps.mean() < 0.005
    assert speeds.mean() < 0.05
    # No sole vertex goes through the floor, in contact or not.
    soles = np.concatenate(sets[:4], axis=1)
    assert (soles[..., 2] - grid.floor(soles[..., :2])).min() > -0.015


def test_stays_in_walkable_space(motion, layout):
    grid = _Grid(layout.grid)
    pelvis = motion.trans[:, :2]
    walkable = grid.centres[grid.walk]
    d = np.min(np.linalg.norm(pelvis[:, None] - walkable[None], axis=-1), axis=1)
    sitting = np.zeros(len(pelvis), bool)
    for s in motion.segments:
        if s["kind"] == "sit":
            sitting[s["start"] : s["end"]] = True
    assert d[~sitting].max() < 0.1  # over a walkable cell, or its neighbour
    assert d[sitting].max() < 0.8
    assert (motion.trans[:, 2] - grid.floor(pelvis)).min() > 0.3


def test_sitting_touches_the_seat(anny_body, layout, walk_bvh):
    m = make_motion(anny_body, layout, 12.0, seed=1, walk=walk_bvh)
    seated = m.contacts[:, 4]
    assert seated.sum() > 30
    hips = _sets(anny_body, m)[4]
    sit = next(s for s in m.segments if s["kind"] == "sit")
    seat = layout.seats[sit["seat"]]
    low_i = hips[..., 2].argmin(axis=1)
    low = hips[np.arange(len(hips)), low_i]
    gap = np.abs(low[seated, 2] - seat.top_centre[2])
    print(f"seat gap max {gap.max() * 1000:.1f} mm; report {m.report}")
    assert gap.max() < 0.01
    # The lowest hips vertex is over the seat's footprint.
    f = np.asarray(seat.facing)
    rel = low[seated, :2] - np.asarray(seat.top_centre[:2])
    along, across = rel @ f, rel @ np.array([-f[1], f[0]])
    width, depth = seat.size
    assert np.all(np.abs(along) <= depth / 2) and np.all(np.abs(across) <= width / 2)
    # Seated feet stay on the floor (flat floor around the seats: z = 0).
    feet = np.concatenate(_sets(anny_body, m)[:4], axis=1)[seated]
    assert np.abs(feet[..., 2].min(axis=1)).max() < 0.015


def test_a_missing_walk_is_named(capsule_body, layout, tmp_path):
    for missing in (tmp_path / "walk.bvh", tmp_path / "walk.npz"):
        with pytest.raises(InputError, match=str(missing)):
            make_motion(capsule_body, layout, 1.0, seed=0, walk=missing)
