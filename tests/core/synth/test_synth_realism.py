"""The harsh world's parts, each against what it was asked for: the scene's blank and repeated
surfaces, the head camera's exposure, blur and noise, the coverage and claps, and the
simulated localizer's failures (hps_core.synth.realism, scene.finishes, localization)."""

import hashlib
import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hps_core.outputs import pose_from_json
from hps_core.synth.localization import LocalizationErrors, simulate_localization
from hps_core.synth.realism import (
    HeadcamEffects,
    MotionBlur,
    draw_coverage,
    draw_crystal_drift_ms_per_hour,
    draw_headcam_effects,
    expose,
    exposure_schedule,
    vignette_field,
)
from hps_core.synth.scene.build import generate_scene
from hps_core.synth.scene.finishes import FINISHES, face_finishes
from hps_core.synth.scene.textures import VARIANT_MARK


def _tile(mesh, layout, name: str) -> np.ndarray:
    """The atlas tile of texture ``name``."""
    atlas = np.asarray(mesh.visual.material.baseColorTexture)
    cols = int(np.ceil(np.sqrt(len(layout.textures))))
    r, c = divmod(layout.textures.index(name), cols)
    T = atlas.shape[0] // int(np.ceil(len(layout.textures) / cols))
    return atlas[r * T : (r + 1) * T, c * T : (c + 1) * T]


def _keypoints(image: np.ndarray) -> int:
    return len(cv2.SIFT_create().detect(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), None))


@pytest.fixture(scope="module")
def hard_scene():
    faces: list[str] = []
    mesh, layout = generate_scene(3, "tiny", "hard", faces)
    return mesh, layout, faces


def test_a_hard_scene_has_blank_repeated_and_unique_walls(hard_scene):
    mesh, layout, faces = hard_scene
    by_room = {}
    for f in layout.finishes:
        by_room.setdefault(f["room"], []).append(f["finish"])
    for room, finishes in by_room.items():
        assert len(finishes) == 4 and 1 <= finishes.count("blank") <= 2 and finishes.count("repeated") == 1, room
    # Blank paint has nothing for a feature detector; the unique walls are full of detail.
    blank = [t for t in layout.textures if t.startswith("paint_")]
    unique = [t for t in layout.textures if t.startswith("wall_") and VARIANT_MARK in t]
    assert blank and unique
    assert max(_keypoints(_tile(mesh, layout, t)) for t in blank) < 5
    assert min(_keypoints(_tile(mesh, layout, t)) for t in unique) > 200
    # The repeated wall is one tile, no variants, shared by every room that has one.
    assert "wall_rep" in layout.textures and not any(t.startswith("wall_rep" + VARIANT_MARK) for t in layout.textures)
    assert sum(r.textures[f"wall{k}"] == "wall_rep" for r in layout.rooms for k in range(4)) == len(layout.rooms)
    # No poster hangs on a blank wall.
    for p in layout.posters:
        side = 0 if p["normal"][0] > 0.5 else 1 if p["normal"][0] < -0.5 else 2 if p["normal"][1] > 0.5 else 3
        assert not layout.rooms[p["room"]].textures[f"wall{side}"].startswith("paint_")
    # Every face has a finish, and each finish covers some of the scene.
    finish = face_finishes(faces, layout)
    assert len(finish) == len(mesh.faces)
    area = {name: mesh.area_faces[finish == k].sum() for k, name in enumerate(FINISHES)}
    assert all(a > 5.0 for a in area.values()), area


def test_the_clean_scene_is_unchanged_by_the_hard_one(hard_scene):
    _, clean = generate_scene(3, "tiny")
    _, hard, _ = hard_scene
    assert clean.realism == "clean" and "finishes" not in json.loads(clean.to_json())
    assert not any(t.startswith("paint_") or t == "wall_rep" for t in clean.textures)
    # The same rooms, doorways and seats: only the finishes differ.
    assert [r.box for r in clean.rooms] == [r.box for r in hard.rooms]
    assert clean.doorways == hard.doorways and clean.seats == hard.seats


def _effects(**kw) -> HeadcamEffects:
    base = dict(
        room_light=(1.0,),
        window_yaw=(0.0,),
        window_gain=0.0,
        colour_cast=((1.0, 1.0, 1.0),),
        base_exposure_ms=8.0,
        max_exposure_fraction=0.9,
        ae_tau_s=0.5,
        shot_noise=0.2,
        read_noise=1.5,
        vignette=0.3,
        crf=28,
        readout_ms=0.0,
    )
    return HeadcamEffects(**{**base, **kw})


def test_auto_exposure_chases_the_light_with_a_lag():
    fps, fx = 30.0, _effects()
    light = np.r_[np.ones(60), np.full(120, 0.4), np.ones(60)]
    s = exposure_schedule(light, fps, fx)
    # Settled: the exposure the light needs, and a correct picture.
    assert s["exposure_ms"][50] == pytest.approx(8.0, rel=1e-3) and s["brightness"][50] == pytest.approx(1.0, abs=1e-3)
    assert s["exposure_ms"][170] == pytest.approx(20.0, rel=0.02) and s["brightness"][170] == pytest.approx(1, abs=0.02)
    # Just after the lights drop the frame is too dark; after it comes back, too bright.
    assert s["brightness"][66] < 0.75 and s["brightness"][186] > 1.5
    # Exposure first, up to 0.9 of a frame; then gain.
    dark = exposure_schedule(np.full(60, 0.1), fps, fx)
    assert dark["exposure_ms"].max() == pytest.approx(30.0) and dark["gain"][-1] == pytest.approx(80 / 30, rel=1e-3)
    assert (s["gain"] == 1.0).all()


def test_motion_blur_is_the_rotation_during_the_exposure():
    fps, n, f = 30.0, 30, 200.0
    omega = np.radians(90.0)  # a head turning at 90 degrees a second, about the camera's y axis (yaw)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(np.outer(np.arange(n) / fps * omega, [0, 1, 0])).as_matrix()
    K = np.array([[f, 0, 159.5], [0, f, 119.5], [0, 0, 1]])
    blur = MotionBlur(poses, fps, K)
    exposure = 0.02
    assert blur.length_px(10, exposure, f) == pytest.approx(f * omega * exposure, rel=0.01)  # 6.3 px
    image = np.zeros((240, 320, 3), np.uint8)
    image[:, 158:162] = 255  # a vertical bar, 4 px wide
    row = blur.apply(image, 10, exposure)[120, :, 0].astype(float)
    lit = np.flatnonzero(row > 10)
    assert 4 + 6.3 - 2 <= len(lit) <= 4 + 6.3 + 2  # smeared sideways by the blur's length
    assert row.sum() == pytest.approx(4 * 255, rel=0.05)  # and no light lost
    # A rolling shutter: the bottom rows are exposed later, after the head turned further, so the bar slants.
    readout = 0.02
    skewed = blur.apply(image, 10, 1e-6, readout)[..., 0].astype(float)
    centre = [np.sum(skewed[y] * np.arange(320)) / skewed[y].sum() for y in (0, 239)]
    assert abs(centre[1] - centre[0]) == pytest.approx(f * omega * readout, rel=0.1)  # 6.3 px from top to bottom
    assert np.sum(skewed[120] * np.arange(320)) / skewed[120].sum() == pytest.approx(159.5, abs=0.3)  # the middle row
    still = MotionBlur(np.tile(np.eye(4), (n, 1, 1)), fps, K)
    assert still.length_px(10, exposure, f) == 0.0 and np.array_equal(still.apply(image, 10, exposure), image)


def test_sensor_noise_grows_with_the_gain():
    fx, rng = _effects(vignette=0.0), np.random.default_rng(0)
    grey = np.full((200, 200, 3), 100, np.uint8)
    flat = vignette_field(200, 200, 0.0)
    low = expose(grey, 1.0, 1.0, (1, 1, 1), flat, fx, rng).astype(float)
    high = expose(grey, 1.0, 3.0, (1, 1, 1), flat, fx, rng).astype(float)
    for image, gain in ((low, 1.0), (high, 3.0)):
        expected = np.sqrt(fx.shot_noise * gain * 100 + (fx.read_noise * gain) ** 2)
        assert image.std() == pytest.approx(expected, rel=0.1) and image.mean() == pytest.approx(100, abs=1)
    # The colour cast and the vignette: tungsten light is warm, the corners darker.
    warm = expose(
        grey, 1.0, 1.0, (1.1, 1.0, 0.7), vignette_field(200, 200, 0.3), _effects(shot_noise=0, read_noise=0), rng
    )
    assert warm[100, 100, 0] > warm[100, 100, 1] > warm[100, 100, 2] and warm[0, 0, 1] < 0.75 * warm[100, 100, 1]


def test_coverage_clocks_and_claps_over_many_seeds():
    fps, seconds = 30000 / 1001, 30.0
    singles, starts, stops = 0, [], []
    for seed in range(60):
        rng = np.random.default_rng(seed)
        drift = draw_crystal_drift_ms_per_hour(rng)
        assert 36.0 <= abs(drift) <= 180.0  # 10 to 50 ppm
        cov = draw_coverage(rng, seconds, fps)
        assert -3 <= cov.suit_start_s <= 3 and seconds - 3 <= cov.suit_stop_s <= seconds + 3
        if cov.suit_start_s < 0:
            assert cov.suit_start_s * fps == pytest.approx(round(cov.suit_start_s * fps), abs=1e-6)
        lo, hi = max(0.0, cov.suit_start_s), min(seconds, cov.suit_stop_s)
        assert all(lo + 0.5 <= c <= hi - 0.5 for c in cov.claps_s)  # both streams record every clap
        singles += len(cov.claps_s) == 1
        starts.append(cov.suit_start_s)
        stops.append(cov.suit_stop_s - seconds)
        fx = draw_headcam_effects(rng, 3)
        assert all(0.35 <= x <= 1 for x in fx.room_light) and 23 <= fx.crf <= 28
    assert 10 <= singles <= 30  # about a third of the captures have one clap
    assert min(starts) < -1 and max(starts) > 1 and min(stops) < -1 and max(stops) > 1  # either stream first, and last


def _path(n: int, fps: float = 30.0) -> np.ndarray:
    t = np.arange(n) / fps
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3], poses[:, 1, 3], poses[:, 2, 3] = 3 * np.sin(t / 10), 2 * np.cos(t / 7), 1.6
    poses[:, :3, :3] = Rotation.from_euler("z", t[:, None] * 20, degrees=True).as_matrix()
    return poses


def test_the_clean_simulated_localization_is_todays():
    # The digest of today's (clean) simulation of this path, computed with the code before the hard world.
    loc, report = simulate_localization(_path(600), 7)
    assert not LocalizationErrors().is_hard
    digest = hashlib.sha256(json.dumps(loc, sort_keys=True).encode()).hexdigest()
    assert digest == "1cd3724821a32f3c5d1d7eb8685796350ddff5d5f29e597789e0d09e77d98c1e"
    assert set(report) == {"frames", "missing", "wrong", "seed", "errors"}


def test_the_hard_simulated_localization_fails_as_localizers_do():
    fps, n = 30.0, 5400
    truth = _path(n, fps)
    blank = np.zeros(n)
    blank[3000:3900] = 0.8  # 30 s facing blank walls ...
    blank[4500:5100] = 0.6  # ... and a texture-poor stretch
    errors = LocalizationErrors.hard(np.random.default_rng(1), fps, n / fps)
    assert 0.02 <= errors.position_sigma_m <= 0.06 and 0.5 <= errors.rotation_sigma_deg <= 2.0
    loc, report = simulate_localization(truth, 5, errors, fps, blank)
    found = np.array([loc[str(k)] is not None for k in range(n)])
    est = np.stack([pose_from_json(loc[str(k)]) if found[k] else np.eye(4) for k in range(n)])
    err = est[:, :3, 3] - truth[:, :3, 3]
    # A long run in front of the blank walls, 10 to 30 s, missing.
    (a, b), *_ = report["blank_runs"]
    assert 300 <= b - a <= 900 and 3000 - 300 <= a and b <= 3900 + 300 and not found[a:b].any()
    # Missing runs of several seconds elsewhere too.
    runs = [e - s for s, e in report["missing_runs"]]
    assert max(runs) >= 90 and 0.1 <= 1 - found.mean() <= 0.35
    # Wrong bursts of 1 to 10 s, each on one false place: the error is constant over a burst, bar the noise.
    assert report["bursts"] and report["burst_frames"] >= 0.03 * n
    places = report["false_places"]
    for burst in report["bursts"]:
        s, e = burst["frames"]
        assert 30 <= e - s <= 300
        inside = np.arange(s, e)[found[s:e]]
        offset = np.asarray(places[burst["place"]]["offset_m"])
        yaw = Rotation.from_euler("z", places[burst["place"]]["yaw_deg"], degrees=True).as_matrix()
        assert np.linalg.norm(offset[:2]) >= 0.2
        # The true path turned about its first point and moved: the error that predicts, bar the noise.
        pivot = truth[s, :3, 3]
        predicted = (truth[inside, :3, 3] - pivot) @ yaw.T + pivot + offset - truth[inside, :3, 3]
        close = np.linalg.norm(err[inside] - predicted, axis=1) < 6 * errors.position_sigma_m
        assert close.mean() > 0.9
    # Noise on the good frames: per axis about sigma, worse in height, on a slowly varying bias.
    good = found.copy()
    for burst in report["bursts"]:
        good[slice(*burst["frames"])] = False
    good &= blank < 0.5
    jitter = np.diff(err[good], axis=0)[np.diff(np.flatnonzero(good)) == 1]
    sigma = 1.4826 * np.median(np.abs(jitter - np.median(jitter, axis=0)), axis=0) / np.sqrt(2)  # robust to outliers
    assert sigma[:2] == pytest.approx([errors.position_sigma_m] * 2, rel=0.15)
    assert sigma[2] == pytest.approx(1.6 * errors.position_sigma_m, rel=0.15)
    assert np.allclose(report["bias_m"], errors.bias_m, atol=1e-4) and 0.02 <= errors.bias_m <= 0.05
    # The texture-poor zone at InLoc's rates: half off by more than 25 cm, a fifth by more than 1 m.
    zone = report["zone"]
    assert zone["localized"] > 300
    assert zone["over_25cm"] == pytest.approx(0.5, abs=0.12) and zone["over_1m"] == pytest.approx(0.2, abs=0.08)
    # Deterministic per seed.
    assert simulate_localization(truth, 5, errors, fps, blank)[0] == loc


@pytest.mark.parametrize("seconds", [5.0, 10.0, 30.0])
def test_a_short_hard_capture_keeps_its_bias_at_centimetres(seconds):
    """The bias's period (30 s) is longer than the capture: it stays a few centimetres (a
    near-constant offset), as in a long one (it once came out metres: the smoothed noise's
    tiny spread was scaled up, its offset with it)."""
    fps = 29.97
    n = int(seconds * fps)
    truth = _path(n, fps)
    errors = LocalizationErrors.hard(np.random.default_rng(3), fps, seconds)
    loc, report = simulate_localization(truth, 3, errors, fps, np.zeros(n))
    good = np.ones(n, bool)
    for burst in report["bursts"]:
        good[slice(*burst["frames"])] = False
    err = [
        np.linalg.norm(pose_from_json(loc[str(k)])[:3, 3] - truth[k, :3, 3])
        for k in range(n)
        if good[k] and loc[str(k)] is not None
    ]
    assert len(err) > n / 3 and np.median(err) < 4 * errors.bias_m + 3 * errors.position_sigma_m
    assert np.allclose(report["bias_m"], errors.bias_m, atol=1e-4)


def test_the_hard_scan_is_off_the_surfaces_as_a_real_scanners_is():
    from hps_core.synth.scene.scan import scan_errors

    # A floor and a wall of a 10 m room, 5 cm apart.
    g = np.arange(0.0, 10.0, 0.05)
    x, y = np.meshgrid(g, g)
    floor = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    wall = np.stack([x.ravel(), np.zeros(x.size), y.ravel() * 0.3], 1)
    points = np.concatenate([floor, wall])
    normals = np.concatenate([np.tile([0.0, 0, 1], (len(floor), 1)), np.tile([0.0, 1, 0], (len(wall), 1))])
    moved, report = scan_errors(points, normals, 3, ranging_sigma_m=0.0)
    offset = moved - points
    assert np.sqrt((offset**2).mean(axis=0)) == pytest.approx([0.012, 0.012, 0.004], rel=1e-3)
    assert report["registration_max_m"] < 0.08
    # Smooth: points 5 cm apart move together (the registration drift is metres long).
    step = offset[1 : len(floor)] - offset[: len(floor) - 1]
    assert np.abs(step[np.diff(floor[:, 0]) > 0]).max() < 0.002
    # Ranging noise along the normals only.
    noisy, _ = scan_errors(points, normals, 3, registration_rms_m=(0.0, 0.0, 0.0))
    assert (noisy - points)[: len(floor), 2].std() == pytest.approx(0.003, rel=0.05)
    assert np.abs((noisy - points)[: len(floor), :2]).max() < 1e-6
    assert np.array_equal(scan_errors(points, normals, 3)[0], scan_errors(points, normals, 3)[0])
