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


def test_the_stage_nulls_the_jumps_and_says_why():
    from hps_core.config import LocalizeSection
    from hps_core.outputs import pose_to_json
    from hps_core.stages.localize import _temporal_check

    t, poses = _walk(n=60)
    poses[20, :3, 3] += [0.0, 5.0, 0.0]
    results = {str(i): pose_to_json(p) for i, p in enumerate(poses)}
    results["7"] = None  # not localized: stays as it is
    stats = {k: {"inliers": 100} for k in results}
    assert _temporal_check(results, stats, lambda key: int(key) / 30.0, LocalizeSection()) == 1
    assert results["20"] is None and "temporal check" in stats["20"]["rejected"]
    assert sum(v is None for v in results.values()) == 2 and "rejected" not in stats["21"]
    assert _temporal_check(results, stats, lambda key: int(key) / 30.0, LocalizeSection(temporal_window_s=0)) == 0


def test_a_wrong_run_half_a_second_long_does_not_rejoin_the_walk():
    """A repeated wall 1.5 m along: fifteen frames, then fifteen more right after, all off by
    the same 1.5 m. After 0.5 s the walk's bounds would admit them; they must still lose."""
    t, poses = _walk(speed=0.6)
    poses[60:90, :3, 3] += [1.5, 0.0, 0.0]
    outlier, chain = temporal_outliers(t, poses)
    assert list(np.nonzero(outlier)[0]) == list(range(60, 90))
    assert len(set(chain[:60]) | set(chain[90:])) == 1
