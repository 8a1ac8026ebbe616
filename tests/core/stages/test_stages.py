"""`hps sync` and `hps imu` on a generated capture: an MVNX recording (written by the
product's own MVNX writer) of a motion made with the body model, with two claps in the
hand accelerations, and a head-camera video whose audio has the same claps."""

import json
from fractions import Fraction

import numpy as np
import pytest
from helpers import run_hps
from helpers.signals import clap_burst, pink_noise, walking_hands, write_video
from helpers.xsens import XSENS_NAMES, export_xsens
from scipy.spatial.transform import Rotation, Slerp

from hps_core.body.capsule import make_capsule_body
from hps_core.geometry.rotations import matrix_to_wxyz
from hps_core.io.mvnx import MvnxPose, MvnxRecording, write_mvnx

IMU_RATE = 60.0
IMU_SECONDS = 20.0
OFFSET = 2.5  # imu_time = OFFSET + video_time: the suit started 2.5 s before the camera
IMU_CLAPS = (3.2, 14.7)
VIDEO_FPS = Fraction(30000, 1001)
VIDEO_SECONDS = 24.0


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    root = tmp_path_factory.mktemp("capture")
    (root / "sensors").mkdir()
    (root / "capture.toml").write_text('[body]\nmodel = "capsule"\n')
    rng = np.random.default_rng(5)
    model = make_capsule_body()
    frames = int(IMU_RATE * IMU_SECONDS)
    t = np.arange(frames) / IMU_RATE
    pose = 0.3 * np.sin(2 * np.pi * 0.4 * t[:, None, None] + rng.uniform(0, 6, (1, 24, 3)))
    pose[:, [22, 23]] = 0.0
    trans = np.stack([0.3 * t, 0.1 * np.sin(t), 0.9 + 0.02 * np.sin(4 * t)], axis=1)
    src = export_xsens(model, pose, trans, rng)
    _, hands = walking_hands(rng, IMU_RATE, IMU_SECONDS, claps=IMU_CLAPS)
    acc = np.zeros((frames, len(XSENS_NAMES), 3))
    acc[:, XSENS_NAMES.index("LeftHand")] = hands[:, 0]
    acc[:, XSENS_NAMES.index("RightHand")] = hands[:, 1]
    positions = np.repeat(src.root_positions[:, None], len(XSENS_NAMES), axis=1)
    rec = MvnxRecording(
        path=root / "sensors" / "walk.mvnx",
        version="4",
        mvn_version="2022.0.0",
        configuration="FullBody",
        frame_rate=IMU_RATE,
        segment_names=XSENS_NAMES,
        sensor_names=["Pelvis", "LeftHand", "RightHand"],
        joint_names=[],
        points={n: {} for n in XSENS_NAMES},
        calibration={"tpose": MvnxPose("tpose", matrix_to_wxyz(src.calib_rotations), src.calib_positions)},
        time_ms=t * 1000.0,
        timecode=[""] * frames,
        index=np.arange(frames),
        channels={"orientation": matrix_to_wxyz(src.rotations), "position": positions, "acceleration": acc},
    )
    write_mvnx(rec.path, rec, version="4")

    audio_rate = 16000
    n = int(VIDEO_SECONDS * audio_rate)
    audio = 0.01 * pink_noise(rng, n)
    for clap in IMU_CLAPS:
        audio += clap_burst(rng, audio_rate, clap - OFFSET, n, rms=0.3)
    write_video(
        root / "sensors" / "head.mp4",
        np.clip(audio, -1, 1),
        audio_rate,
        frames=int(VIDEO_SECONDS * VIDEO_FPS),
        rate=VIDEO_FPS,
    )
    return root, model, pose, t


def test_sync_then_imu_on_a_capture(capture):
    root, model, pose, t = capture
    result = run_hps("sync", str(root))
    assert result.returncode == 0, result.stderr
    sync = json.loads((root / "work" / "sync.json").read_text())
    assert abs(sync["offset_s"] - OFFSET) < 1 / 30  # the target: one video frame
    assert abs(sync["offset_s"] - OFFSET) < 0.01  # in fact
    assert len(sync["pairs"]) == 2 and abs(sync["scale"] - 1) < 1e-3 and sync["drift_assumed"] is False

    result = run_hps("imu", str(root))
    assert result.returncode == 0, result.stderr
    z = np.load(root / "work" / "imu.npz")
    assert str(z["body_model"]) == "capsule" and str(z["contact_source"]) == "detector"
    n_video = int(VIDEO_SECONDS * VIDEO_FPS)
    assert z["pose"].shape == (n_video, 24, 3) and z["contacts"].shape == (n_video, 5)
    np.testing.assert_allclose(np.diff(z["frame_times"]), 1001 / 30000, atol=1e-6)
    np.testing.assert_allclose(z["imu_times"], sync["offset_s"] + sync["scale"] * z["frame_times"])
    inside = (z["imu_times"] >= 0) & (z["imu_times"] <= t[-1])
    np.testing.assert_array_equal(z["valid"], inside)
    # Every covered frame is the original motion at that IMU time.
    k = np.flatnonzero(z["valid"])
    for j in (0, 4, 16, 18):
        expected = Slerp(t, Rotation.from_rotvec(pose[:, j]))(z["imu_times"][k])
        err = np.degrees((expected.inv() * Rotation.from_rotvec(z["pose"][k, j])).magnitude())
        assert err.max() < 0.01, j

    again = run_hps("imu", str(root))
    assert again.returncode == 0 and "up to date" in again.stdout


def test_manual_clap_overrides_detection(capture, tmp_path):
    root, *_ = capture
    out = tmp_path / "sync.json"
    frame = int(round(IMU_CLAPS[0] * IMU_RATE))
    result = run_hps(
        "sync",
        "--video",
        str(root / "sensors" / "head.mp4"),
        "--imu",
        str(root / "sensors" / "walk.mvnx"),
        "--out",
        str(out),
        "--imu-frame",
        str(frame),
        "--video-time",
        str(IMU_CLAPS[0] - OFFSET),
        "--set",
        "body.model=capsule",
    )
    assert result.returncode == 0, result.stderr
    sync = json.loads(out.read_text())
    video_time = IMU_CLAPS[0] - OFFSET
    assert sync["offset_s"] == pytest.approx(frame / IMU_RATE - sync["scale"] * video_time, abs=1e-9)
    assert sync["manual"] == {"video_time": pytest.approx(video_time), "imu_frame": frame}
    # One clap pair: the expected drift (the paper's 87 ms/h), and the log says so.
    assert sync["drift_assumed"] is True and sync["scale"] == pytest.approx(1 + 87.0 / 3.6e6, abs=1e-12)
    assert "one clap pair" in result.stdout and "87 ms/h" in result.stdout
    again = run_hps(*result.args[3:], "--set", "sync.drift_ms_per_hour=-20")
    assert again.returncode == 0, again.stderr
    assert json.loads(out.read_text())["drift_ms_per_hour"] == pytest.approx(-20.0)


def test_stage_input_errors(tmp_path, capture):
    root, *_ = capture
    result = run_hps("sync", str(tmp_path))
    assert result.returncode == 2
    assert "missing headcam input" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    result = run_hps("imu", "--input", str(root / "sensors" / "walk.mvnx"))
    assert result.returncode == 2 and "--out" in result.stderr
    bad = tmp_path / "bad.mvnx"
    bad.write_text((root / "sensors" / "walk.mvnx").read_text()[:5000])
    result = run_hps("imu", "--input", str(bad), "--out", str(tmp_path / "imu.npz"), "--set", "body.model=capsule")
    assert result.returncode == 2 and f"{bad}:" in result.stderr
    assert not (tmp_path / "imu.npz").exists()
