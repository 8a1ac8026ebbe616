"""The shipped walk clip that synthetic motion is built from (hps_core.synth.walk_clip)."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
from helpers import real_file

from hps_core.errors import InputError
from hps_core.synth.motion import load_gait
from hps_core.synth.walk_clip import SHIPPED_WALK, clip_from_bvh, default_walk, load_walk, read_clip


@pytest.fixture(scope="module")
def walk_bvh():
    return real_file("cmu_bvh/walk.bvh")


def test_the_shipped_clip_is_rebuilt_from_the_real_recording(walk_bvh):
    shipped = read_clip(SHIPPED_WALK)
    fresh = clip_from_bvh(walk_bvh)
    assert set(shipped) == set(fresh)
    assert str(shipped["source_sha256"]) == hashlib.sha256(walk_bvh.read_bytes()).hexdigest()
    for key in ("names", "root", "joint_map", "source", "format"):
        assert np.array_equal(shipped[key], fresh[key]), key
    for key in ("rotations", "root_positions", "rest_positions", "up", "frame_time"):
        assert shipped[key].dtype == fresh[key].dtype and shipped[key].shape == fresh[key].shape, key
        np.testing.assert_allclose(shipped[key], fresh[key], rtol=0, atol=1e-6, err_msg=key)
    # The clip holds every joint the CMU map drives, and nothing else.
    assert len(json.loads(str(shipped["joint_map"]))) == len(shipped["names"]) == 24
    assert SHIPPED_WALK.stat().st_size < 200_000


def test_the_clip_retargets_as_the_bvh_does(capsule_body, walk_bvh):
    from_bvh, from_clip = load_walk(capsule_body, walk_bvh), load_walk(capsule_body, SHIPPED_WALK)
    assert from_bvh.pose.shape == from_clip.pose.shape == (344, 24, 3)
    np.testing.assert_allclose(from_clip.times_s, from_bvh.times_s, atol=1e-12)
    np.testing.assert_allclose(from_clip.pose, from_bvh.pose, atol=1e-6)
    np.testing.assert_allclose(from_clip.trans, from_bvh.trans, atol=1e-6)
    a, b = load_gait(capsule_body, walk_bvh), load_gait(capsule_body)
    assert np.array_equal(a.contacts, b.contacts)
    np.testing.assert_allclose(b.pose, a.pose, atol=1e-6)
    assert b.length == pytest.approx(a.length, abs=1e-6) and b.duration == a.duration


def test_the_motion_library_replaces_the_walk(tmp_path, monkeypatch, walk_bvh):
    monkeypatch.delenv("HPS_MOTION_LIBRARY", raising=False)
    assert default_walk() == SHIPPED_WALK
    assert SHIPPED_WALK.parent.parent.name == "synth" and SHIPPED_WALK.is_file()  # package data
    monkeypatch.setenv("HPS_MOTION_LIBRARY", str(tmp_path))
    assert default_walk() == SHIPPED_WALK  # a library without walk.bvh adds nothing
    (tmp_path / "walk.bvh").write_bytes(walk_bvh.read_bytes())
    assert default_walk() == tmp_path / "walk.bvh"


def test_bad_clips_are_named(tmp_path, capsule_body):
    with pytest.raises(InputError, match="does not exist"):
        load_walk(capsule_body, tmp_path / "missing.npz")
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="broken.npz: not a readable walk clip"):
        load_walk(capsule_body, broken)
    partial = tmp_path / "partial.npz"
    z = read_clip(SHIPPED_WALK)
    np.savez(partial, **{k: v for k, v in z.items() if k != "rotations"})
    with pytest.raises(InputError, match="missing rotations"):
        load_walk(capsule_body, partial)
    short = tmp_path / "short.npz"
    np.savez(short, **{**z, "rotations": z["rotations"][:, :3]})
    with pytest.raises(InputError, match="inconsistent"):
        load_walk(capsule_body, short)
