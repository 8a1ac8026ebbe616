import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from hps_core.imu.resample import resample_motion


@pytest.mark.parametrize("imu_rate, fps", [(60, 30), (100, 29.97), (120, 30000 / 1001), (240, 30)])
def test_matches_scipy_slerp_and_linear(imu_rate, fps):
    rng = np.random.default_rng(imu_rate)
    n = imu_rate * 2
    times = np.arange(n) / imu_rate + 0.013
    # A smooth motion, so consecutive quaternions are close.
    pose = np.cumsum(rng.normal(0, 0.03, (n, 24, 3)), axis=0)
    trans = np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0)
    flags = rng.random((n, 5)) > 0.5
    frames = np.arange(int(1.9 * fps)) / fps
    out = resample_motion(times, pose, trans, frames, flags)
    inside = (frames >= times[0]) & (frames <= times[-1])
    np.testing.assert_array_equal(out.valid, inside)
    for j in (0, 7, 23):
        expected = Slerp(times, Rotation.from_rotvec(pose[:, j]))(frames[inside])
        got = Rotation.from_rotvec(out.pose[inside, j])
        assert np.degrees((expected.inv() * got).magnitude()).max() < 1e-6
    np.testing.assert_allclose(
        out.trans[inside], np.stack([np.interp(frames[inside], times, trans[:, k]) for k in range(3)], 1), atol=1e-12
    )
    nearest = np.abs(frames[inside, None] - times[None]).argmin(axis=1)
    np.testing.assert_array_equal(out.flags[inside], flags[nearest])


def test_slerp_takes_the_short_way_across_the_quaternion_sign_flip():
    times = np.array([0.0, 1.0])
    pose = np.zeros((2, 24, 3))
    pose[0, 0] = [0, 0, np.radians(170)]
    pose[1, 0] = [0, 0, np.radians(-170)]  # 20 degrees away through 180
    out = resample_motion(times, pose, np.zeros((2, 3)), np.array([0.5]))
    angle = Rotation.from_rotvec(out.pose[0, 0]).magnitude()
    assert np.degrees(angle) == pytest.approx(180.0, abs=1e-6)


def test_bad_times():
    with pytest.raises(ValueError, match="increase"):
        resample_motion(np.array([0.0, 0.0, 1.0]), np.zeros((3, 24, 3)), np.zeros((3, 3)), np.array([0.5]))
