"""The temporal check: wrong single-frame poses among a walking head's are found; fast
but real head motion, and frames without neighbours, are left alone."""

import numpy as np
from scipy.spatial.transform import Rotation

from hps_core.localization.temporal import temporal_outliers


def _walk(n=120, fps=30.0, speed=1.4, turn_dps=0.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    poses = np.repeat(np.eye(4)[None], n, axis=0)
    poses[:, 0, 3] = speed * t
    poses[:, :3, 3] += rng.normal(scale=0.01, size=(n, 3))  # localization noise
    yaw = np.radians(turn_dps) * t
    poses[:, :3, :3] = Rotation.from_rotvec(np.outer(yaw, [0, 0, 1.0])).as_matrix()
    return t, poses


def test_wrong_single_frame_poses_are_outliers_and_only_they():
    t, poses = _walk()
    wrong = [10, 11, 57, 90]
    flip = Rotation.from_rotvec([0, 0, np.pi]).as_matrix()
    for i in wrong:
        poses[i, :3, :3] = flip @ poses[i, :3, :3]  # the other side of a symmetric room
        poses[i, :3, 3] += [3.0, -2.0, 0.0]
    outlier, chain = temporal_outliers(t, poses)
    assert sorted(np.nonzero(outlier)[0]) == wrong
    assert len(set(chain[~outlier])) == 1  # the right frames are one chain


def test_a_wrong_keyframe_followed_by_tracking_loses_against_the_walk_around_it():
    t, poses = _walk()
    poses[30:40, :3, 3] += [0.0, 4.0, 0.0]  # ten consecutive frames, consistent among themselves
    outlier, _ = temporal_outliers(t, poses)
    assert list(np.nonzero(outlier)[0]) == list(range(30, 40))


def test_after_a_long_gap_the_localization_starts_afresh():
    t, poses = _walk()
    keep = (t < 1.0) | (t > 3.5)  # 2.5 s without a localized frame
    t, poses = t[keep], poses[keep]
    poses[t > 3.5, :3, 3] += [5.0, 0.0, 0.0]  # far away, but nothing within 2 s contradicts it
    assert not temporal_outliers(t, poses)[0].any()


def test_a_wrong_pose_half_a_turn_away_at_the_same_place_is_found():
    t, poses = _walk()
    poses[40, :3, :3] = Rotation.from_rotvec([0, 0, np.pi / 2]).as_matrix() @ poses[40, :3, :3]
    assert list(np.nonzero(temporal_outliers(t, poses)[0])[0]) == [40]


def test_fast_real_motion_and_sparse_frames_are_kept():
    t, poses = _walk(speed=2.2, turn_dps=150.0)  # a quick head turn while hurrying
    assert not temporal_outliers(t, poses)[0].any()
    # Every 20th frame only, shuffled: the same verdict, whatever the order.
    order = np.random.default_rng(1).permutation(np.arange(0, 120, 20))
    assert not temporal_outliers(t[order], poses[order])[0].any()
    # A lone frame and a pair have too few neighbours to be judged.
    t2, p2 = _walk(n=2)
    p2[1, :3, 3] += 10
    assert not temporal_outliers(t2, p2)[0].any()
    far = np.array([0.0, 10.0, 20.0])
    assert not temporal_outliers(far, _walk(n=3)[1])[0].any()
