"""Algorithm 1 (camera localization filtering) on constructed walks with known answers."""

import numpy as np
import pytest

from hps_core.errors import InputError
from hps_core.fusion.alignment import best_yaw, rot_z
from hps_core.fusion.filtering import filter_localization

FPS = 30.0
IMU_YAW, IMU_ORIGIN = 0.7, np.array([5.0, -3.0, 0.1])


def walk(n: int = 900, seed: int = 0, noise: float = 0.0115, heading_drift: float = 0.0):
    """A smooth head trajectory (scene), the IMU's view of it (its own yaw and origin, with an
    optional heading drift in rad/s integrated over the displacements) and the localization
    (truth plus noise, ~2 cm 3-D RMS at the default)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    truth = np.stack(
        [3 * np.sin(0.25 * t) + 0.4 * t, 2 * np.sin(0.4 * t + 1) + 0.3 * t, 1.6 + 0.02 * np.sin(2 * np.pi * 1.8 * t)],
        axis=1,
    )  # 0.05 .. 1.45 m/s
    steps = np.diff(truth, axis=0, prepend=truth[:1])
    imu = np.cumsum(np.einsum("nij,nj->ni", rot_z(IMU_YAW + heading_drift * t), steps), axis=0) + IMU_ORIGIN
    cam = truth + rng.normal(0.0, noise, truth.shape)
    return truth, imu, cam, rng


def jump(cam, frames, rng, low=0.5, high=5.0):
    """Move the localization of ``frames`` by 0.5-5 m in random directions (in place)."""
    frames = np.asarray(frames)
    d = rng.normal(size=(len(frames), 3))
    cam[frames] += d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(low, high, (len(frames), 1))


def removed_set(result):
    return set(np.flatnonzero(result.removed).tolist())


def test_clean_walk_keeps_every_frame():
    truth, imu, cam, _ = walk()
    res = filter_localization(cam, imu, FPS)
    assert not res.invalid.any() and res.iterations == 0
    np.testing.assert_array_equal(res.t_f, cam)


def test_isolated_outliers_are_all_found():
    truth, imu, cam, rng = walk(seed=1)
    outliers = np.arange(20, 880, 37)
    jump(cam, outliers, rng)
    res = filter_localization(cam, imu, FPS)
    assert removed_set(res) == set(outliers.tolist())
    np.testing.assert_array_equal(res.invalid, res.removed)
    assert np.linalg.norm(res.t_f - truth, axis=1)[outliers].max() < 0.05


def test_bursts_of_consecutive_outliers_are_found_whole():
    truth, imu, cam, rng = walk(seed=2)
    bursts = [np.arange(100, 102), np.arange(300, 303), np.arange(500, 505)]
    for b in bursts:
        jump(cam, b, rng)  # each frame its own wrong place
    stuck = np.arange(700, 706)
    cam[stuck] += np.array([0.6, -0.4, 0.0])  # stuck on one wrong place for 0.2 s
    res = filter_localization(cam, imu, FPS)
    expected = set(np.concatenate(bursts + [stuck]).tolist())
    assert removed_set(res) == expected
    assert np.linalg.norm(res.t_f - truth, axis=1)[sorted(expected)].max() < 0.05


def test_a_two_second_snap_onto_one_wrong_place_goes_whole():
    # The demo's failure: 2 s of frames snapped onto the same wrong wall, 2 m off, each with
    # its own noise.
    from hps_core.config import FitSection

    truth, imu, cam, rng = walk(seed=7)
    snap = np.arange(400, 460)
    cam[snap] += np.array([1.6, -1.2, 0.3])
    res = filter_localization(cam, imu, FPS, max_run_s=FitSection().filter_max_run_s)
    assert removed_set(res) == set(snap.tolist()) and res.stats["runs"] == [[400, 460]]
    assert np.linalg.norm(res.t_f - truth, axis=1)[snap].max() < 0.1
    # A run longer than max_run_s is taken as right: with 0.5 s the 2 s snap is kept (only
    # Algorithm 1's speed test nibbles at its edges), and its disagreement is reported.
    short = filter_localization(cam, imu, FPS, max_run_s=0.5)
    assert short.removed[snap].mean() < 0.5 and short.stats["unresolved"][0]["kind"] == "disagreeing link kept"


def test_outliers_next_to_and_between_gaps():
    truth, imu, cam, rng = walk(seed=3)
    gaps = [np.arange(100, 101), np.arange(200, 205), np.arange(400, 420), np.arange(600, 640)]
    for g in gaps:
        cam[g] = np.nan
    # Just before a gap, just after one, on both sides of one, and a lone localized frame
    # between two gaps that is wrong. Across a 20-frame gap the speed test is lax (a 0.5 m
    # jump over 0.7 s is within eta), so these are found from their other pair.
    outliers = np.array([99, 205, 399, 420, 599, 640])
    jump(cam, outliers, rng)
    cam[[700, 701, 703, 704]] = np.nan
    jump(cam, [702], rng)
    res = filter_localization(cam, imu, FPS)
    assert removed_set(res) == set(outliers.tolist()) | {702}
    missing = np.zeros(len(cam), bool)
    missing[np.concatenate(gaps)] = True
    missing[[700, 701, 703, 704]] = True
    np.testing.assert_array_equal(res.invalid, missing | res.removed)
    err = np.linalg.norm(res.t_f - truth, axis=1)
    assert np.isfinite(res.t_f).all()
    assert err[res.invalid].max() < 0.06  # a few cm: the anchor's own noise, and the yaw's


def test_outliers_at_the_first_and_last_frames():
    truth, imu, cam, rng = walk(seed=4)
    outliers = np.array([0, 1, 450, len(cam) - 1])
    jump(cam, outliers, rng)
    res = filter_localization(cam, imu, FPS)
    assert removed_set(res) == set(outliers.tolist())
    assert np.linalg.norm(res.t_f - truth, axis=1)[outliers].max() < 0.05


def test_random_outliers_and_missing_frames_in_a_long_walk():
    truth, imu, cam, rng = walk(n=3000, seed=5)
    wrong = rng.random(len(cam)) < 0.05
    wrong |= np.roll(wrong & (rng.random(len(cam)) < 0.3), 1)  # some bursts of two
    jump(cam, np.flatnonzero(wrong), rng)
    missing = rng.random(len(cam)) < 0.05
    cam[missing] = np.nan
    res = filter_localization(cam, imu, FPS)
    np.testing.assert_array_equal(res.removed, wrong & ~missing)
    assert np.linalg.norm(res.t_f - truth, axis=1)[res.invalid].max() < 0.06


def test_gaps_follow_the_imu_exactly_without_noise():
    truth, imu, cam, _ = walk(noise=0.0)
    for g in (slice(0, 30), slice(200, 260), slice(500, 501), slice(850, 900)):
        cam[g] = np.nan
    res = filter_localization(cam, imu, FPS)
    assert not res.removed.any()
    np.testing.assert_allclose(res.t_f, truth, atol=1e-9)


def test_each_gap_takes_the_yaw_of_its_own_neighbours():
    # The IMU's heading drifts 1 rad over the walk (far more than a real suit, to make the
    # point): one yaw for the whole recording would misplace a long gap by decimetres, the
    # yaw between the gap's own neighbours does not.
    truth, imu, cam, _ = walk(noise=0.0, heading_drift=1.0 / 30.0)
    cam[150:210] = np.nan
    res = filter_localization(cam, imu, FPS)
    err = np.linalg.norm(res.t_f - truth, axis=1)[150:210]
    assert err.max() < 0.02
    kept = np.isfinite(cam).all(axis=1)
    one_yaw = best_yaw(np.diff(imu[kept], axis=0), np.diff(cam[kept], axis=0))
    one_yaw_fill = cam[149] + (imu[150:210] - imu[149]) @ rot_z(one_yaw).T
    assert np.linalg.norm(one_yaw_fill - truth[150:210], axis=1).max() > 0.1


def test_camera_faster_than_eps_is_rejected_even_when_the_imu_agrees():
    truth, imu, cam, _ = walk(noise=0.0)
    # A glitch in both: the camera and the IMU jump 1 m at frame 300 and come back.
    cam[300] += [1.0, 0.0, 0.0]
    imu[300] += rot_z(IMU_YAW) @ [1.0, 0.0, 0.0]
    assert not filter_localization(cam, imu, FPS, eps=100.0).removed.any()
    assert removed_set(filter_localization(cam, imu, FPS)) == {300}


def test_no_localized_frame_is_an_input_error():
    _, imu, cam, _ = walk(n=50)
    with pytest.raises(InputError, match="localized"):
        filter_localization(np.full_like(cam, np.nan), imu, FPS)
    imu[3] = np.nan
    with pytest.raises(InputError):
        filter_localization(cam, imu, FPS)


def test_a_single_localized_frame_anchors_the_whole_imu_trajectory():
    truth, imu, cam, _ = walk(n=60, noise=0.0)
    only = np.full_like(cam, np.nan)
    only[10] = cam[10]
    res = filter_localization(only, imu, FPS)
    assert res.invalid.sum() == 59 and not res.removed.any()
    # No displacement to read a yaw from: the IMU's own heading is kept, anchored at frame 10.
    np.testing.assert_allclose(res.t_f, cam[10] + imu - imu[10], atol=1e-12)


def test_a_wrong_frame_between_long_gaps_is_found():
    """A lone wrong localization between two gaps of 2 and 4 s: averaged over the gaps its
    1 m jump is under eta, but it is as wrong as after a single frame (the demo's failure)."""
    truth, imu, cam, rng = walk(seed=7)
    cam[300:360] = np.nan
    cam[361:481] = np.nan
    cam[360] += np.array([1.0, 0.0, 0.0])
    res = filter_localization(cam, imu, FPS)
    assert removed_set(res) == {360}
    assert np.linalg.norm(res.t_f - truth, axis=1)[300:481].max() < 0.1


def test_a_bridge_meets_both_neighbours_despite_imu_scale_error():
    truth, imu, cam, _ = walk(seed=8, noise=0.0)
    imu = imu * 1.05  # the suit overestimates the distance walked by 5 %
    cam[400:520] = np.nan
    closed = filter_localization(cam, imu, FPS)
    paper = filter_localization(cam, imu, FPS, close_gaps=False)
    step = lambda r: np.linalg.norm(r.t_f[520] - r.t_f[519])  # noqa: E731
    assert step(paper) > 0.05  # the paper's bridge leaves what the IMU drifted as a step
    assert step(closed) < 0.03  # about one frame's walk
    gap = slice(400, 520)
    assert np.abs(closed.t_f[gap] - truth[gap]).max() < np.abs(paper.t_f[gap] - truth[gap]).max()


def harsh_walk(seed: int, noise: float, n: int = 3600):
    """A 2-minute walk as a real capture gives it: per-axis localization noise ``noise`` (1.6x
    in height) on a slowly varying 3 cm bias, and an IMU whose heading drifts 0.5 deg/min and
    whose translation drifts 3 % of the distance walked."""
    from scipy.ndimage import gaussian_filter1d

    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    heading = np.cumsum(rng.normal(0.0, 0.03, n)) + 0.3 * np.sin(0.1 * t)
    speed = 1.0 + 0.5 * np.sin(0.05 * t + rng.uniform(0, 6))  # 0.5 .. 1.5 m/s
    vel = np.stack([np.cos(heading) * speed, np.sin(heading) * speed, 0.2 * np.cos(2 * np.pi * 1.8 * t)], 1) / FPS
    truth = np.cumsum(vel, axis=0) + [0.0, 0.0, 1.6]
    steps = np.diff(truth, axis=0, prepend=truth[:1])
    walked = np.linalg.norm(steps[:, :2], axis=1)[:, None]
    drift_dir = rng.uniform(-np.pi, np.pi) + 0.01 * t
    steps_imu = steps + 0.03 * walked * np.stack([np.cos(drift_dir), np.sin(drift_dir), 0 * t], 1)
    imu = np.cumsum(np.einsum("nij,nj->ni", rot_z(IMU_YAW + np.radians(0.5 / 60) * t), steps_imu), axis=0) + IMU_ORIGIN
    bias = gaussian_filter1d(rng.normal(size=(n, 3)), 30 * FPS / 4, axis=0)
    cam = truth + rng.normal(0.0, noise, truth.shape) * [1.0, 1.0, 1.6] + bias * 0.03 / np.sqrt((bias**2).mean(0))
    return truth, imu, cam, rng


def snap(cam, truth, frames, offset_m, yaw_deg, rng):
    """Frames snapped onto a false place: the true path moved rigidly by ``offset_m`` in a
    random horizontal direction and turned by ``yaw_deg`` about its first frame (in place)."""
    angle = rng.uniform(-np.pi, np.pi)
    pivot = truth[frames[0]]
    cam[frames] = pivot + (cam[frames] - pivot) @ rot_z(np.radians(yaw_deg)).T
    cam[frames] += offset_m * np.array([np.cos(angle), np.sin(angle), 0.0])


@pytest.mark.parametrize("noise", [0.03, 0.05])
def test_centimetres_of_noise_reject_almost_no_good_frame(noise):
    # The paper's absolute threshold (2 m/s, tuned to 1 cm) rejected 39 % and 63 % of these.
    truth, imu, cam, rng = harsh_walk(seed=11, noise=noise)
    cam[500:545] = np.nan
    cam[2000:2300] = np.nan  # 10 s in front of a blank wall
    res = filter_localization(cam, imu, FPS)
    localized = np.isfinite(cam[:, 0])
    assert res.removed[localized].mean() < 0.01
    np.testing.assert_allclose(res.stats["sigma_m"], [noise, noise, 1.6 * noise], rtol=0.15)
    assert not res.stats["unresolved"]


@pytest.mark.parametrize(("offset", "yaw", "noise"), [(0.3, 5.0, 0.03), (0.3, -8.0, 0.05), (1.5, 20.0, 0.05)])
def test_a_six_second_snap_is_removed_whole(offset, yaw, noise):
    # Offsets under about 0.5 m passed the paper's test by construction (2-4 % caught at 0.3 m),
    # and runs over 1 s were mostly missed (52 % of a 6 s burst at 0.6-2 m).
    truth, imu, cam, rng = harsh_walk(seed=12, noise=noise)
    wrong = np.arange(1500, 1680)
    snap(cam, truth, wrong, offset, yaw, rng)
    lone = rng.choice(np.r_[100:1400, 1800:3500], 30, replace=False)
    jump(cam, lone, rng, 0.3, 3.0)
    cam[3000:3045] = np.nan
    res = filter_localization(cam, imu, FPS)
    bad = np.zeros(len(cam), bool)
    bad[wrong] = bad[lone] = True
    assert res.removed[bad].mean() >= 0.97
    assert res.removed[~bad & np.isfinite(cam[:, 0])].mean() < 0.02
    assert [1500, 1680] in res.stats["runs"] or res.removed[wrong].all()
    err = np.linalg.norm(res.t_f - truth, axis=1)
    assert err[wrong].max() < 0.25  # bridged by the IMU over 6 s: its drift and the noise at the ends


def test_a_ten_second_snap_next_to_a_gap_goes_and_a_long_disagreement_is_reported():
    truth, imu, cam, rng = harsh_walk(seed=13, noise=0.03)
    cam[1000:1090] = np.nan  # 3 s without a pose, then 10 s on the wrong copy
    wrong = np.arange(1090, 1390)
    snap(cam, truth, wrong, 0.6, 12.0, rng)
    # A suit that jumps 1 m for good (a bad reset) cannot be explained by dropping a short run:
    # both sides are kept, and the disagreement is reported.
    imu[2500:] += rot_z(IMU_YAW) @ [1.0, 0.0, 0.0]
    res = filter_localization(cam, imu, FPS)
    assert res.removed[wrong].mean() >= 0.97
    localized = np.isfinite(cam[:, 0])
    good = localized.copy()
    good[wrong] = False
    assert res.removed[good].mean() < 0.02
    assert any(abs(u["frame"] - 2500) < 40 for u in res.stats["unresolved"])


def test_two_wrong_runs_a_moment_apart_are_both_cut():
    # The harsh bench's failure: a wrong run, half a second of right poses, another wrong run.
    # The stronger step hid the weaker one within its window, and the right moment, cut into the
    # wrong run, carried it into the kept track.
    truth, imu, cam, rng = harsh_walk(seed=14, noise=0.03)
    first, between, second = np.arange(1500, 1700), np.arange(1700, 1717), np.arange(1717, 1830)
    snap(cam, truth, first, 1.5, 10.0, rng)
    snap(cam, truth, second, 2.0, -15.0, rng)
    res = filter_localization(cam, imu, FPS)
    wrong = np.r_[first, second]
    assert res.removed[wrong].all()
    assert not res.removed[between].any()
    good = np.ones(len(cam), bool)
    good[wrong] = False
    assert res.removed[good].mean() < 0.01


def test_a_stretch_cut_off_by_a_gap_keeps_its_right_poses_not_its_longest_wrong_run():
    # The harsh bench's other failure: the capture starts with 5.5 s of right poses, 8.3 s on a
    # false place and 8 s of right poses again, then 14 s in front of a blank wall. Decided on its
    # own, longest first, the stretch kept its wrong run and rejected the right poses around it.
    truth, imu, cam, rng = harsh_walk(seed=15, noise=0.04)
    wrong = np.arange(165, 415)
    snap(cam, truth, wrong, 2.0, 15.0, rng)
    cam[650:1060] = np.nan
    res = filter_localization(cam, imu, FPS)
    assert res.removed[wrong].mean() >= 0.97
    good = np.isfinite(cam[:, 0])
    good[wrong] = False
    assert res.removed[good].mean() < 0.02
    assert not res.removed[:165].any()


def test_a_wrong_run_that_only_a_far_judge_agrees_with_goes():
    # A 0.35 m snap, 1.5 s of right poses, then a 1.5 m snap: judged before the right moment
    # was, the first snap agreed with the next kept stretch 7 s on (within what the IMU may
    # drift over 7 s) though the stretch right before it disagreed, and it stayed.
    truth, imu, cam, rng = harsh_walk(seed=16, noise=0.03)
    first, between, second = np.arange(1500, 1665), np.arange(1665, 1710), np.arange(1710, 1890)
    snap(cam, truth, first, 0.35, 5.0, rng)
    snap(cam, truth, second, 1.5, 20.0, rng)
    res = filter_localization(cam, imu, FPS)
    assert res.removed[first].all() and res.removed[second].all()
    assert not res.removed[between].any()
    good = np.ones(len(cam), bool)
    good[first] = good[second] = False
    assert res.removed[good].mean() < 0.01


def nodding_walk(seed: int, n: int = 1800):
    """A minute's walk whose head glances 70 degrees aside every 3 s and looks 50 degrees down
    for 1.5 s every 4 s, with the camera on a real lever arm (9 cm ahead of the head joint and
    10 cm above it), localized with 3 mm of noise on a 2 cm bias, by a suit whose translation
    drifts 3 % of the distance walked; two wrong runs of 2 s, 1 m off. Returns the fit's
    inputs, the suit's head track (rotations, positions) and the wrong frames."""
    from scipy.ndimage import gaussian_filter1d
    from scipy.spatial.transform import Rotation

    from hps_core.stages.fit import FitInputs

    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    heading = np.cumsum(rng.normal(0.0, 0.03, n)) + 0.3 * np.sin(0.1 * t)
    speed = 1.0 + 0.4 * np.sin(0.05 * t)
    head = np.cumsum(np.stack([np.cos(heading) * speed, np.sin(heading) * speed, 0 * t], 1) / FPS, 0) + [0, 0, 1.6]
    pitch, glance = np.zeros(n), np.zeros(n)
    for s in np.arange(60, n - 60, 120) + rng.integers(-20, 20, len(range(60, n - 60, 120))):
        pitch[s : s + 48] = np.radians(50) * np.clip(np.minimum(np.arange(48), 47 - np.arange(48)) / 3, 0, 1)
    for s in np.arange(100, n - 40, 90) + rng.integers(-15, 15, len(range(100, n - 40, 90))):
        glance[s : s + 30] = np.radians(rng.choice([-70, 70])) * np.sin(np.pi * np.arange(30) / 30)
    # The head's -Y looks ahead, its +Z up (the body model's axes).
    rot = rot_z(heading + glance - np.pi / 2) @ Rotation.from_euler("x", -pitch[:, None]).as_matrix()
    r_off = Rotation.from_euler("xyz", [92.0, 4.0, -7.0], degrees=True).as_matrix()
    bias = gaussian_filter1d(rng.normal(size=(n, 3)), 60, axis=0)
    loc = head + rot @ np.array([0.0, -0.09, 0.10]) + rng.normal(0, 0.003, (n, 3))
    loc += 0.02 * bias / np.sqrt((bias**2).mean(0))
    wrong = np.r_[400:460, 1000:1060]
    loc[400:460] += [0.8, -0.6, 0.0]
    loc[1000:1060] += [-1.0, 0.3, 0.0]
    steps = np.diff(head, axis=0, prepend=head[:1])
    walked = np.linalg.norm(steps[:, :2], axis=1)[:, None]
    angle = rng.uniform(-np.pi, np.pi)
    drifted = np.cumsum(steps + 0.03 * walked * np.array([np.cos(angle), np.sin(angle), 0.0]), axis=0) + head[0]
    inputs = FitInputs(
        imu_pose=np.zeros((n, 24, 3)),
        imu_trans=np.zeros((n, 3)),
        contacts=np.zeros((n, 5), bool),
        fps=FPS,
        frame_times=t,
        loc_rot=rot @ r_off,
        loc_pos=loc,
        body_model="anny",
    )
    return inputs, rot_z(IMU_YAW) @ rot, drifted @ rot_z(IMU_YAW).T + IMU_ORIGIN, wrong


@pytest.mark.parametrize("seed", [0, 1])
def test_the_camera_mount_is_fitted_through_the_suits_drift_so_nods_and_glances_are_kept(seed):
    # The clean demo lost 6 % of its right frames: the mount, fitted under one rigid alignment
    # of the drifting suit, came out 18 cm off, and every nod stepped the residual. Here such a
    # mount had 40 % of the right frames rejected.
    from hps_core.config import FitSection
    from hps_core.stages.fit import filter_camera

    inputs, head_rot, head_pos, wrong = nodding_walk(seed)
    res = filter_camera(inputs, FitSection(), head_rot, head_pos)
    is_wrong = np.zeros(len(head_pos), bool)
    is_wrong[wrong] = True
    assert res.removed[is_wrong].all()
    assert res.removed[~is_wrong].mean() < 0.01
