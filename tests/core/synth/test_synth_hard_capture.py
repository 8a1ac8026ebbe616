"""`hps synth --realism hard`: a whole harsh capture (tiny, without renders), and its
gt/realism.json checked against the capture's own files and against what was asked for."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from hps_core.geometry.camera import Camera
from hps_core.io.mvnx import read_mvnx
from hps_core.io.mvnx_schema import validate_mvnx
from hps_core.outputs import pose_from_json
from hps_core.synth.generate import synthesize
from hps_core.synth.scene import SceneLayout

SEED = 2


@pytest.fixture(scope="module")
def hard(tmp_path_factory, anny_body):
    out = tmp_path_factory.mktemp("hard") / "capture"
    synthesize(out, "tiny", SEED, render=False, realism="hard", log=lambda *_: None)
    return out


def _realism(cap):
    return json.loads((cap / "gt" / "realism.json").read_text())


def _poses(cap) -> np.ndarray:
    gt = json.loads((cap / "gt" / "headcam_poses.json").read_text())
    return np.stack([pose_from_json(gt[str(k)]) for k in range(len(gt))])


def test_every_section_is_written(hard):
    r = _realism(hard)
    assert set(r) == {"realism", "scene", "headcam", "imu", "clock", "coverage"} and r["realism"] == "hard"
    n = len(_poses(hard))
    for key in ("exposure_ms", "gain", "brightness", "blur_px", "rolling_shutter_px", "room", "light"):
        assert len(r["headcam"][key]) == n, key
    assert set(r["headcam"]["view_share"]) == {"unique", "repeated", "blank"}
    seeds = json.loads((hard / "gt" / "seeds.json").read_text())
    assert "realism" in seeds and "--realism hard" in (hard / "capture.toml").read_text()
    assert np.load(hard / "gt" / "motion.npz")["fps"] == pytest.approx(30000 / 1001)


def test_the_blur_is_the_heads_turn_during_each_exposure(hard):
    """Recomputed from the true camera path: the optical axis' turn over the exposure, in pixels."""
    r, poses = _realism(hard), _poses(hard)
    camera = Camera.load(hard / "gt" / "camera.json")
    fps = r["clock"]["camera_fps"]
    times = np.arange(len(poses)) / fps
    slerp = Slerp(times, Rotation.from_matrix(poses[:, :3, :3]))
    exposure = np.asarray(r["headcam"]["exposure_ms"]) / 1000.0
    inner = slice(5, len(poses) - 5)
    a = slerp(times[inner] - exposure[inner] / 2).as_matrix()[:, :, 2]
    b = slerp(times[inner] + exposure[inner] / 2).as_matrix()[:, :, 2]
    expected = camera.focal * np.arccos(np.clip(np.sum(a * b, axis=1), -1, 1))
    assert np.asarray(r["headcam"]["blur_px"])[inner] == pytest.approx(expected, abs=0.02)
    assert np.percentile(expected, 90) > 1.0  # the walk's head turns blur the video
    # The rolling shutter's skew: the same turn over the readout, from the first row to the last.
    readout = r["headcam"]["readout_ms"] / 1000.0
    assert 0.010 <= readout <= 0.025
    a = slerp(times[inner] - readout / 2).as_matrix()[:, :, 2]
    b = slerp(times[inner] + readout / 2).as_matrix()[:, :, 2]
    skew = camera.focal * np.arccos(np.clip(np.sum(a * b, axis=1), -1, 1))
    assert np.asarray(r["headcam"]["rolling_shutter_px"])[inner] == pytest.approx(skew, abs=0.02)


def test_exposure_and_gain_are_a_real_cameras(hard):
    h = _realism(hard)["headcam"]
    fps = _realism(hard)["clock"]["camera_fps"]
    exposure, gain, brightness = (np.asarray(h[k]) for k in ("exposure_ms", "gain", "brightness"))
    cap_ms = h["max_exposure_fraction"] * 1000 / fps
    assert (exposure > 0).all() and (exposure <= cap_ms + 0.01).all() and (gain >= 1 - 1e-6).all()
    assert (gain[exposure < cap_ms - 0.05] < 1.001).all()  # gain only once the exposure is at its longest
    assert np.median(brightness) == pytest.approx(1.0, abs=0.1) and brightness.std() > 0.01  # it hunts, and settles
    assert 23 <= h["crf"] <= 28 and 0.2 <= h["vignette"] <= 0.4


def test_blank_and_repeated_surfaces_are_in_view(hard):
    r = _realism(hard)
    layout = SceneLayout.from_json((hard / "gt" / "scene.json").read_text())
    assert layout.realism == "hard" and r["scene"]["finishes"] == layout.finishes
    assert {f["finish"] for f in layout.finishes} == {"unique", "repeated", "blank"}
    assert all(r["scene"]["finish_area_m2"][k] > 5 for k in ("unique", "repeated", "blank"))
    assert r["scene"]["scan_error"]["registration_rms_m"] == pytest.approx([0.012, 0.012, 0.004], abs=1e-4)
    share = {k: np.asarray(v) for k, v in r["headcam"]["view_share"].items()}
    assert np.allclose(share["unique"] + share["repeated"] + share["blank"], 1.0, atol=0.01)
    # The frame that sees the most blank wall looks at one of the walls listed as blank.
    k = int(np.argmax(share["blank"]))
    assert share["blank"][k] > 0.5
    pose = _poses(hard)[k]
    room = layout.rooms[r["headcam"]["room"][k]]
    (x0, y0), (x1, y1) = room.box
    o, d = pose[:3, 3], pose[:3, 2]
    hits = {}
    for side, (axis, plane) in {"west": (0, x0), "east": (0, x1), "south": (1, y0), "north": (1, y1)}.items():
        t = (plane - o[axis]) / d[axis] if abs(d[axis]) > 1e-9 else -1
        if t > 0:
            hits[side] = t
    nearest = min(hits, key=hits.get)
    blank_sides = {f["side"] for f in layout.finishes if f["room"] == room.id and f["finish"] == "blank"}
    assert nearest in blank_sides


def test_the_suit_runs_on_its_own_clock_and_span(hard):
    r = _realism(hard)
    sync = json.loads((hard / "gt" / "sync.json").read_text())
    ppm = abs(r["clock"]["crystal_drift_ppm"])
    assert 10 <= ppm <= 50 and sync["scale"] == pytest.approx(1 + r["clock"]["crystal_drift_ppm"] * 1e-6)
    validate_mvnx(hard / "sensors" / "imu.mvnx")
    rec = read_mvnx(hard / "sensors" / "imu.mvnx", channels=("orientation",))
    start, stop = r["coverage"]["suit_s"]
    # The recording spans the suit's coverage, on the suit's clock (a dropped sample may end it early).
    span = (rec.index[-1] - rec.index[0]) / rec.frame_rate
    assert span == pytest.approx((stop - start) * sync["scale"], abs=0.2)
    assert sync["offset_s"] == pytest.approx(-start * sync["scale"], abs=1e-9)
    # Every clap is heard and felt: inside both recordings.
    claps = sync.get("clap_video_times_s", [sync["clap_video_time_s"]])
    assert claps == pytest.approx(r["coverage"]["claps_s"]) and 1 <= len(claps) <= 2
    assert all(max(0, start) < c < min(10.0, stop) for c in claps)


def test_the_suits_errors_are_in_the_asked_ranges(hard):
    imu = _realism(hard)["imu"]
    e = imu["errors"]
    assert 0.2 <= e["heading_drift_deg_per_min"] <= 1.0 and 0.05 <= e["height_drift_m_per_min"] <= 0.2
    assert 1.0 <= imu["translation_drift_pct"] <= 6.0
    assert imu["height_drift_m_per_min"] == pytest.approx(
        np.sign(imu["height_drift_m_per_min"]) * e["height_drift_m_per_min"], rel=0.3
    )
    assert all(5 <= abs(d["size_deg"]) <= 20 and 10 <= d["settle_s"] <= 30 for d in imu["magnetic_disturbances"])
    assert imu["time_jitter_std_ms"] == pytest.approx(e["time_jitter_ms"], rel=0.4)


def test_the_simulated_localizer_is_centimetres_off_where_it_is_right(hard):
    """What `hps bench` fits on: the hard capture's simulated localization. Where it is
    neither missing nor on a false place it is a few centimetres off (a 10 s capture once
    got a bias of metres)."""
    from hps_core.synth.localization import simulate_capture_localization

    report = simulate_capture_localization(hard, seed=SEED)
    loc = json.loads((hard / "work" / "localization.json").read_text())
    truth = _poses(hard)
    wrong = np.zeros(len(truth), bool)
    for burst in report["bursts"]:
        wrong[slice(*burst["frames"])] = True
    err = np.array(
        [
            np.linalg.norm(pose_from_json(loc[str(k)])[:3, 3] - truth[k, :3, 3])
            for k in np.flatnonzero(~wrong)
            if loc[str(k)]
        ]
    )
    assert len(err) > 0.3 * len(truth) and np.median(err) < 0.15
    assert report["position_error_m"]["median"] < 0.15


@pytest.mark.slow
def test_the_same_seed_gives_the_same_capture(hard, tmp_path):
    again = tmp_path / "again"
    synthesize(again, "tiny", SEED, render=False, realism="hard", log=lambda *_: None)
    for part in ("gt/realism.json", "gt/scene.json", "gt/sync.json", "gt/headcam_poses.json", "sensors/imu.mvnx"):
        assert (again / part).read_bytes() == (hard / part).read_bytes(), part


@pytest.fixture(scope="module")
def hard_video(tmp_path_factory, anny_body):
    """A rendered hard capture (tiny, seed 5: two claps, the suit starting after the video)."""
    out = tmp_path_factory.mktemp("hard_video") / "capture"
    synthesize(out, "tiny", 5, realism="hard", log=lambda *_: None)
    return out


@pytest.mark.slow
def test_the_hard_video_has_its_claps_and_frames(hard_video):
    from hps_core.media.audio import read_audio
    from hps_core.media.video import read_frames
    from hps_core.media.video_summary import summarize_video
    from hps_core.sync.clap import detect_audio_claps

    r = _realism(hard_video)
    assert (
        len(r["coverage"]["claps_s"]) == 2 and r["coverage"]["suit_s"][0] > 0
    )  # the seed's draw, as the docstring says
    summary = summarize_video(hard_video / "sensors" / "headcam.mp4")
    assert summary["frames"] == r["headcam"]["frames"] and summary["fps"] == pytest.approx(29.97, abs=0.01)
    samples, rate = read_audio(hard_video / "sensors" / "headcam.mp4")
    claps = [c.time_s for c in detect_audio_claps(samples, rate)]
    assert claps == pytest.approx(r["coverage"]["claps_s"], abs=0.003)
    # The frames carry the exposure: the darkest planned frames are darker than the brightest.
    brightness = np.asarray(r["headcam"]["brightness"])
    frames = read_frames(hard_video / "sensors" / "headcam.mp4", 0, summary["frames"])
    means = np.array([f.mean() for f in frames if f is not None])
    low, high = brightness < np.percentile(brightness, 20), brightness > np.percentile(brightness, 80)
    assert means[low].mean() < means[high].mean()


@pytest.mark.slow
def test_hps_sync_and_imu_on_the_hard_capture(hard_video):
    from helpers import run_hps

    assert run_hps("sync", str(hard_video)).returncode == 0
    found = json.loads((hard_video / "work" / "sync.json").read_text())
    true = json.loads((hard_video / "gt" / "sync.json").read_text())
    assert found["offset_s"] == pytest.approx(true["offset_s"], abs=0.005)
    assert found["scale"] == pytest.approx(true["scale"], abs=2e-4)  # two claps 8 s apart
    result = run_hps("imu", str(hard_video))
    assert result.returncode == 0, result.stderr
    imu = np.load(hard_video / "work" / "imu.npz")
    start, stop = _realism(hard_video)["coverage"]["suit_s"]
    times = imu["frame_times"]
    # The frames before the suit starts are not covered; the rest are.
    assert (
        not imu["valid"][times < start - 0.05].any()
        and imu["valid"][(times > start + 0.05) & (times < stop - 0.05)].all()
    )


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["demo", "bench"])
def test_every_preset_makes_a_hard_capture_with_a_real_shaped_suit(preset, tmp_path, anny_body):
    """The bigger presets (30 s and 3 min, without renders: about 2 and 4 minutes): the
    MVNX has a real export's structure, and the suit's drift stays at Xsens magnitudes over
    the longer walk (a drift that grew with the room, not the walk, would fall below 1 %)."""
    from helpers.mvnx_structure import assert_structure_of_a_real_export

    out = tmp_path / preset
    synthesize(out, preset, 0, render=False, realism="hard", log=lambda *_: None)
    validate_mvnx(out / "sensors" / "imu.mvnx")
    assert_structure_of_a_real_export(out / "sensors" / "imu.mvnx")
    r = _realism(out)
    assert r["realism"] == "hard" and len(r["headcam"]["blur_px"]) == len(_poses(out))
    imu = r["imu"]
    assert imu["distance_walked_m"] > 10 and 1.0 <= imu["translation_drift_pct"] <= 6.0
    assert 0.05 <= abs(imu["height_drift_m_per_min"]) <= 0.25
    shares = {k: np.mean(v) for k, v in r["headcam"]["view_share"].items()}  # per frame
    assert shares["blank"] > 0.02 and shares["repeated"] > 0.02
