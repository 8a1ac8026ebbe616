"""`hps synth`: a whole synthetic capture, and the product's own stages on it."""

import json

import cv2
import numpy as np
import pytest
from helpers import run_hps

from hps_core.capture import Capture
from hps_core.io.mvnx import read_mvnx
from hps_core.io.mvnx_schema import validate_mvnx

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def tiny(tiny_capture):
    return tiny_capture


def test_the_capture_has_every_part(tiny):
    cap = Capture.open(tiny)
    assert cap.config.capture.fps == pytest.approx(30000 / 1001)
    for name in ("scan", "mesh", "database", "imu", "headcam", "calibration"):
        assert cap.find_input(name) is not None, name
    for name in ("motion.npz", "headcam_poses.json", "camera.json", "sync.json", "seeds.json", "scene.json"):
        assert (tiny / "gt" / name).is_file(), name
    poses = json.loads((tiny / "scene" / "database" / "poses.json").read_text())
    assert len(poses) == len(list((tiny / "scene" / "database" / "images").iterdir())) > 0


def test_mvnx_validates_and_reads_back(tiny):
    validate_mvnx(tiny / "sensors" / "imu.mvnx")
    rec = read_mvnx(tiny / "sensors" / "imu.mvnx")
    assert (rec.version, rec.frame_rate, len(rec.segment_names)) == ("4", 60.0, 23)
    assert {"orientation", "position", "acceleration", "footContacts"} <= set(rec.channels)
    assert {"tpose", "npose"} <= set(rec.calibration)


def test_video_frames_and_clap(tiny):
    from hps_core.media.audio import read_audio
    from hps_core.media.video_summary import summarize_video
    from hps_core.sync.clap import detect_audio_claps

    gt = np.load(tiny / "gt" / "motion.npz")
    summary = summarize_video(tiny / "sensors" / "headcam.mp4")
    assert summary["frames"] == len(gt["pose"]) == len(json.loads((tiny / "gt" / "headcam_poses.json").read_text()))
    assert (summary["width"], summary["height"]) == (320, 180) and summary["fps"] == pytest.approx(29.97, abs=0.01)
    samples, rate = read_audio(tiny / "sensors" / "headcam.mp4")
    claps = detect_audio_claps(samples, rate)
    sync = json.loads((tiny / "gt" / "sync.json").read_text())
    assert len(claps) == 1 and abs(claps[0].time_s - sync["clap_video_time_s"]) < 0.003


def test_hps_sync_recovers_the_true_clock(tiny):
    result = run_hps("sync", str(tiny))
    assert result.returncode == 0, result.stderr
    found = json.loads((tiny / "work" / "sync.json").read_text())
    true = json.loads((tiny / "gt" / "sync.json").read_text())
    assert abs(found["offset_s"] - true["offset_s"]) < 1 / 30  # one video frame
    assert abs(found["offset_s"] - true["offset_s"]) < 0.005  # in fact


def test_calibration_photos_show_the_board(tiny):
    photos = sorted((tiny / "sensors" / "calibration").glob("*.png"))
    assert len(photos) == 12
    found = [cv2.findChessboardCorners(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), (9, 6))[0] for p in photos]
    assert sum(found) >= 0.75 * len(photos)  # at 320 x 180 a tilted board near a corner can be missed


def test_same_seed_same_capture_other_seed_other_capture(tmp_path, anny_body):
    from hps_core.synth.generate import synthesize

    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        synthesize(tmp_path / name, "tiny", seed, render=False, log=lambda *_: None)
    for rel in (
        "scene/scan.ply",
        "scene/mesh.glb",
        "gt/scene.json",
        "sensors/imu.mvnx",
        "gt/headcam_poses.json",
        "gt/sync.json",
        "sensors/calibration/board_00.png",
    ):
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    a, b = np.load(tmp_path / "a" / "gt" / "motion.npz"), np.load(tmp_path / "b" / "gt" / "motion.npz")
    for key in a.files:
        np.testing.assert_array_equal(a[key], b[key])
    assert (tmp_path / "a" / "gt" / "scene.json").read_text() != (tmp_path / "c" / "gt" / "scene.json").read_text()


def test_bad_synth_arguments(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("keep me")
    result = run_hps("synth", "--out", str(tmp_path / "full"))
    assert result.returncode == 2 and "not empty" in result.stderr
    assert (tmp_path / "full" / "x").read_text() == "keep me"
    result = run_hps("synth", "--out", str(tmp_path / "new"), "--scan-spacing", "0.5")
    assert result.returncode == 2 and "--scan-spacing" in result.stderr


def test_ground_truth_contacts_touch_the_scene(tiny, anny_body):
    """On the Anny subject of the capture: labelled feet on the floor without gliding,
    hips on the seat."""
    from hps_core.synth.motion import GtMotion, contact_report
    from hps_core.synth.scene.layout import SceneLayout

    z = np.load(tiny / "gt" / "motion.npz")
    layout = SceneLayout.from_json((tiny / "gt" / "scene.json").read_text())
    motion = GtMotion(
        pose=z["pose"].astype(np.float64),
        trans=z["trans"].astype(np.float64),
        contacts=z["contacts"],
        fps=float(z["fps"]),
        segments=json.loads(str(z["segments"])),
    )
    report = contact_report(anny_body, layout, motion)
    assert report["floor_gap_abs_mean_m"] < 0.005 and report["floor_gap_abs_max_m"] < 0.015
    assert report["foot_slide_mean_m_s"] < 0.05
    assert report["seat_gap_abs_max_m"] < 0.01
    assert z["contacts"][:, 4].any()  # the subject sits at some point
