"""`hps map` and `hps localize`: the database of a synthetic capture in scan, COLMAP and
SfM modes, and localization of rendered frames against their true poses."""

import json
import shutil

import h5py
import numpy as np
import pytest
from helpers import localize_images, run_hps

from hps_core.geometry.camera import Camera
from hps_core.geometry.rotations import matrix_to_wxyz
from hps_core.localization.database import FeatureDatabase
from hps_core.outputs import pose_from_json
from hps_core.synth.queries import localization_errors, near_database_queries

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def mapped(tiny_capture):
    result = run_hps("map", str(tiny_capture))
    assert result.returncode == 0, result.stderr
    return tiny_capture


@pytest.fixture(scope="module")
def queries(tmp_path_factory, tiny_capture):
    out = tmp_path_factory.mktemp("queries")
    near_database_queries(tiny_capture, out, 16, seed=2)
    return out


def _localize_images(db, queries, out, *extra):
    return localize_images(db, queries / "query_camera.json", queries / "images", out, *extra)


def test_scan_database_points_lie_on_the_scan(mapped):
    from scipy.spatial import cKDTree

    from hps_core.geometry.scene_io import load_scan

    db = FeatureDatabase.load(mapped / "work" / "database.h5")
    photos = json.loads((mapped / "scene" / "database" / "poses.json").read_text())
    assert (db.mode, db.frame, len(db.images)) == ("scan", "scene", len(photos))
    assert db.codebook.shape == (64, 128) and db.global_descriptors.shape == (len(photos), 64 * 128)
    points, _ = load_scan(mapped / "scene" / "scan.ply")
    lifted = np.concatenate([im.points3d for im in db.images])
    assert len(lifted) > 50 * len(photos)
    gap, _ = cKDTree(points).query(lifted)
    assert np.percentile(gap, 95) < 0.01  # on the scan surface, within its 1 cm spacing
    for im in db.images:  # each keypoint's 3D point lies on that keypoint's ray
        cam = Camera(**{k: im.camera[k] for k in ("model", "width", "height", "params")})
        local = (im.points3d - im.cam_to_world[:3, 3]) @ im.cam_to_world[:3, :3]
        np.testing.assert_allclose(cam.project(local), im.keypoints, atol=1e-2)
        assert len(im.keypoints) <= 4096


def test_map_reruns_are_incremental(mapped, tmp_path):
    from hps_core.config import MapSection
    from hps_core.stages.mapping import map_scan

    result = run_hps("map", str(mapped))
    assert result.returncode == 0 and "up to date" in result.stdout
    db_dir = mapped / "scene" / "database"
    shutil.copytree(db_dir, tmp_path / "database")
    shutil.copy(mapped / "work" / "database.h5", tmp_path / "db.h5")
    photo = sorted((tmp_path / "database" / "images").iterdir())[3]
    photo.write_bytes(photo.read_bytes())  # a newer photo: recomputed; the others are reused
    summary = map_scan(
        mapped / "scene" / "scan.ply",
        tmp_path / "database" / "images",
        tmp_path / "database" / "cameras.json",
        tmp_path / "database" / "poses.json",
        tmp_path / "db.h5",
        MapSection(),
        log=lambda *_: None,
    )
    assert summary["reused"] == summary["images"] - 1
    again = FeatureDatabase.load(tmp_path / "db.h5")
    first = FeatureDatabase.load(mapped / "work" / "database.h5")
    for a, b in zip(first.images, again.images):
        np.testing.assert_array_equal(a.points3d, b.points3d)


def test_localize_near_database_photos(mapped, queries, tmp_path):
    out = tmp_path / "localization.json"
    result = _localize_images(mapped / "work" / "database.h5", queries, out)
    assert result.returncode == 0, result.stderr
    found = json.loads(out.read_text())
    errors = localization_errors(found, json.loads((queries / "query_poses.json").read_text()))
    assert errors["localized_fraction"] >= 0.8, errors
    assert errors["position_median_m"] < 0.01 and errors["rotation_median_deg"] < 0.2, errors
    stats = json.loads((tmp_path / "localization_stats.json").read_text())["frames"]
    assert set(stats) == set(found)
    for key, s in stats.items():
        assert set(s["seconds"]) == {"undistort", "features", "retrieval", "matching", "pose"}
        if found[key] is not None:
            assert s["inliers"] >= 30 and s["reprojection_error_px"] < 2.0

    # A rerun skips every frame already localized, and changes nothing.
    before = out.read_text()
    result = _localize_images(mapped / "work" / "database.h5", queries, out)
    assert result.returncode == 0 and "0 new, 16 from the last run" in result.stdout
    assert out.read_text() == before


def test_the_approximate_search_localizes_as_the_exact_one(mapped, queries, tmp_path):
    """``localize.search = "ivf"`` (one faiss search over the database per frame) localizes
    the same frames as closely as exact matching, with as many inliers within a fifth."""
    runs = {}
    for search in ("exact", "ivf"):
        out = tmp_path / f"{search}.json"
        result = _localize_images(mapped / "work" / "database.h5", queries, out, "--set", f"localize.search={search}")
        assert result.returncode == 0, result.stderr
        found = json.loads(out.read_text())
        stats = json.loads((tmp_path / f"{search}_stats.json").read_text())["frames"]
        runs[search] = (localization_errors(found, json.loads((queries / "query_poses.json").read_text())), stats)
    (exact, exact_stats), (ivf, ivf_stats) = runs["exact"], runs["ivf"]
    assert ivf["localized_fraction"] >= exact["localized_fraction"] - 1 / 16, (ivf, exact)
    assert ivf["position_median_m"] < 0.01 and ivf["rotation_median_deg"] < 0.2, ivf
    inliers = [(ivf_stats[k]["inliers"], exact_stats[k]["inliers"]) for k in exact_stats if exact_stats[k]["inliers"]]
    assert np.median([a / b for a, b in inliers]) > 0.8, inliers


def test_localize_every_and_range(mapped, queries, tmp_path):
    out = tmp_path / "loc.json"
    result = _localize_images(
        mapped / "work" / "database.h5", queries, out, "--every", "3", "--first", "2", "--last", "11", "--workers", "2"
    )
    assert result.returncode == 0, result.stderr
    assert sorted(json.loads(out.read_text())) == ["q002", "q005", "q008", "q011"]


@pytest.mark.parametrize(
    "setting, reason",
    [
        ("min_inlier_ratio=0.99", "inliers below 99% of the matches"),
        ("min_support_views=1000", "database photos (fewer than 1000 with 3 each)"),
    ],
)
def test_the_optional_checks_reject_with_a_reason(mapped, queries, tmp_path, setting, reason):
    out = tmp_path / "loc.json"
    result = _localize_images(
        mapped / "work" / "database.h5", queries, out, "--last", "3", "--set", f"localize.{setting}"
    )
    assert result.returncode == 0, result.stderr
    assert all(v is None for v in json.loads(out.read_text()).values())
    stats = json.loads((tmp_path / "loc_stats.json").read_text())["frames"]
    assert all(s["rejected"].endswith(reason) or s["rejected"] == "too few matches" for s in stats.values()), stats
    if setting.startswith("min_support_views"):  # measured on every pose found, and written down
        measured = [s for s in stats.values() if s["inliers"] >= 30]
        assert measured and all(0 < s["support_views"] and 0 <= s["retrieval_agreement"] <= 1 for s in measured)


def test_calibrate_then_localize_the_capture_video(mapped):
    """The capture forms: `hps calibrate CAPTURE` (sensors/calibration -> work/camera.json,
    close to the true camera), then the head-camera video against work/database.h5."""
    result = run_hps("calibrate", str(mapped))
    assert result.returncode == 0, result.stderr
    found = Camera.load(mapped / "work" / "camera.json")
    true = Camera.load(mapped / "gt" / "camera.json")
    assert found.model == "OPENCV" and found.extra["rms_px"] < 0.3
    np.testing.assert_allclose(found.params[:4], true.params[:4], rtol=0.01)
    np.testing.assert_allclose(found.params[4:6], true.params[4:6], atol=0.01)
    assert "up to date" in run_hps("calibrate", str(mapped)).stdout
    result = run_hps("localize", str(mapped), "--every", "60")
    assert result.returncode == 0, result.stderr
    found = json.loads((mapped / "work" / "localization.json").read_text())
    assert list(found) == ["0", "60", "120", "180", "240"]
    for pose in found.values():
        assert pose is None or (set(pose) == {"position", "quaternion"} and len(pose["quaternion"]) == 4)
    stats = json.loads((mapped / "work" / "localization_stats.json").read_text())
    assert set(stats["frames"]) == set(found)


def write_colmap_text_model(db_dir, out):
    """A COLMAP text model of a scan-mode database's cameras.json and poses.json (no points)."""
    cams = json.loads((db_dir / "cameras.json").read_text())
    poses = json.loads((db_dir / "poses.json").read_text())
    ids = {name: i + 1 for i, name in enumerate(sorted(cams))}
    out.mkdir(parents=True)
    lines = []
    for name, c in cams.items():
        p = list(c["params"])
        p[2] += 0.5  # COLMAP's pixel centres are at +0.5
        p[3] += 0.5
        lines.append(f"{ids[name]} {c['model']} {c['width']} {c['height']} " + " ".join(map(repr, map(float, p))))
    (out / "cameras.txt").write_text("\n".join(lines) + "\n")
    lines = []
    for k, name in enumerate(sorted(poses)):
        m = pose_from_json(poses[name])
        rot = m[:3, :3].T
        values = [*matrix_to_wxyz(rot), *(-rot @ m[:3, 3])]
        lines += [f"{k + 1} " + " ".join(map(repr, map(float, values))) + f" {ids[poses[name]['camera']]} {name}", ""]
    (out / "images.txt").write_text("\n".join(lines) + "\n")
    (out / "points3D.txt").write_text("")


def test_colmap_mode_triangulates_with_the_model_poses(tiny_capture, tmp_path):
    """A COLMAP model holding the true poses of the database photos (and no points): our
    keypoints triangulated with those poses land on the scan, and the front photos,
    localized against that database, recover their true poses (the model's frame is the
    scene's, so the poses compare directly)."""
    from scipy.spatial import cKDTree

    from hps_core.geometry.scene_io import load_scan

    db_dir = tiny_capture / "scene" / "database"
    write_colmap_text_model(db_dir, tmp_path / "model")
    db = tmp_path / "db.h5"
    result = run_hps("map", "--colmap", str(tmp_path / "model"), "--images", str(db_dir / "images"), "--out", str(db))
    assert result.returncode == 0, result.stderr
    database = FeatureDatabase.load(db)
    lifted = np.concatenate([im.points3d for im in database.images])
    assert database.mode == "colmap" and len(lifted) > 300
    gap, _ = cKDTree(load_scan(tiny_capture / "scene" / "scan.ply")[0]).query(lifted)
    # Most tracks are right; the synthetic wallpaper repeats every 1.5 m, and some matches
    # between repeats pass two-view verification.
    assert np.median(gap) < 0.03
    images = tmp_path / "front"
    images.mkdir()
    poses = json.loads((db_dir / "poses.json").read_text())
    for name in poses:
        if name.startswith("front_"):
            shutil.copy(db_dir / "images" / name, images / name)
    cams = json.loads((db_dir / "cameras.json").read_text())
    Camera(**cams["front"]).save(tmp_path / "front.json")
    result = run_hps(
        "localize",
        "--db",
        str(db),
        "--camera",
        str(tmp_path / "front.json"),
        "--images",
        str(images),
        "--out",
        str(tmp_path / "loc.json"),
        "--min-inliers",
        "15",
    )
    assert result.returncode == 0, result.stderr
    errors = localization_errors(
        json.loads((tmp_path / "loc.json").read_text()), {n[:-4]: p for n, p in poses.items() if n.startswith("front_")}
    )
    assert errors["localized_fraction"] >= 0.75 and errors["position_median_m"] < 0.02, errors
    assert errors["rotation_median_deg"] < 0.3, errors


def test_sfm_mode_matches_the_true_poses_up_to_a_similarity(tiny_capture, tmp_path):
    """SfM on 40 photos of a room, no scan and no intrinsics: the reconstruction, brought onto
    the truth by the similarity of its camera centres, and 8 other photos localized against
    it, are within 2 % of the room's size and 1 degree of the true poses. (The SfM is seeded;
    over other RANSAC seeds its median stays within 0.1 % and 0.2 degrees here. A broken reconstruction, as the room's repeated
    wall textures caused with COLMAP's unscaled 4-pixel filter, is off by tens of degrees.)"""
    from hps_core.geometry.pose_error import apply_similarity, pose_errors, umeyama
    from hps_core.synth.queries import orbit_views

    orbit_views(tiny_capture, tmp_path / "db", 40)
    orbit_views(tiny_capture, tmp_path / "query", 8, phase=0.37)
    db = tmp_path / "db.h5"
    result = run_hps("map", "--sfm", "--images", str(tmp_path / "db" / "images"), "--out", str(db))
    assert result.returncode == 0, result.stderr
    database = FeatureDatabase.load(db)
    assert database.mode == "sfm" and database.frame == "model" and len(database.images) >= 36
    assert (tmp_path / "db.h5.sfm" / "images.bin").exists()
    truth = json.loads((tmp_path / "db" / "query_poses.json").read_text())
    est = np.stack([im.cam_to_world for im in database.images])
    ref = np.stack([pose_from_json(truth[im.name.rsplit(".", 1)[0]]) for im in database.images])
    similarity = umeyama(est[:, :3, 3], ref[:, :3, 3])
    room = np.ptp(np.asarray(json.loads((tiny_capture / "gt" / "scene.json").read_text())["rooms"][0]["box"]), axis=0)
    extent = float(np.linalg.norm(room))
    dp, dr = pose_errors(apply_similarity(est, *similarity), ref)
    assert np.median(dp) < 0.02 * extent and np.median(dr) < 1.0, (np.median(dp), np.median(dr))

    out = tmp_path / "loc.json"
    result = run_hps(
        "localize",
        "--db",
        str(db),
        "--camera",
        str(tmp_path / "query" / "query_camera.json"),
        "--images",
        str(tmp_path / "query" / "images"),
        "--out",
        str(out),
    )
    assert result.returncode == 0, result.stderr
    found = {k: v for k, v in json.loads(out.read_text()).items() if v is not None}
    assert len(found) >= 6
    truth = json.loads((tmp_path / "query" / "query_poses.json").read_text())
    est = apply_similarity(np.stack([pose_from_json(found[k]) for k in found]), *similarity)
    dp, dr = pose_errors(est, np.stack([pose_from_json(truth[k]) for k in found]))
    assert np.median(dp) < 0.02 * extent and np.median(dr) < 1.0, (dp, dr)


def test_bad_inputs_exit_2_and_write_nothing(mapped, queries, tmp_path):
    out = tmp_path / "loc.json"
    result = _localize_images(tmp_path / "missing.h5", queries, out)
    assert result.returncode == 2 and "missing.h5" in result.stderr and not out.exists()
    damaged = tmp_path / "damaged.h5"
    damaged.write_bytes(b"not hdf5")
    result = _localize_images(damaged, queries, out)
    assert result.returncode == 2 and "damaged.h5" in result.stderr and not out.exists()
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["format"] = "something else"
    result = _localize_images(tmp_path / "other.h5", queries, out)
    assert result.returncode == 2 and "not an HPS localization database" in result.stderr
    # A camera.json of another size than the frames: named, and nothing written.
    Camera("PINHOLE", 640, 480, [500, 500, 320, 240]).save(tmp_path / "wrong.json")
    result = run_hps(
        "localize",
        "--db",
        str(mapped / "work" / "database.h5"),
        "--camera",
        str(tmp_path / "wrong.json"),
        "--images",
        str(queries / "images"),
        "--out",
        str(out),
    )
    assert result.returncode == 2 and "wrong.json is 640x480" in result.stderr and not out.exists()
    db_dir = mapped / "scene" / "database"
    poses = json.loads((db_dir / "poses.json").read_text())
    first = sorted(poses)[0]
    poses[first]["camera"] = "nonexistent"
    (tmp_path / "poses.json").write_text(json.dumps(poses))
    result = run_hps(
        "map",
        "--scan",
        str(mapped / "scene" / "scan.ply"),
        "--images",
        str(db_dir / "images"),
        "--cameras",
        str(db_dir / "cameras.json"),
        "--poses",
        str(tmp_path / "poses.json"),
        "--out",
        str(tmp_path / "db.h5"),
    )
    assert result.returncode == 2 and "nonexistent" in result.stderr and not (tmp_path / "db.h5").exists()
    result = run_hps("map", "--sfm", "--images", str(tmp_path / "no_such_dir"), "--out", str(tmp_path / "db.h5"))
    assert result.returncode == 2 and "no_such_dir" in result.stderr
    result = run_hps("map", "--images", str(db_dir / "images"), "--out", str(tmp_path / "db.h5"))
    assert result.returncode == 2 and "exactly one of" in result.stderr


def test_cameras_standing_outside_their_points_are_inside_the_mapped_scene():
    from hps_core.localization.database import DbImage
    from hps_core.localization.localizer import mapped_scene_bounds

    # A street 40 m long and 10 m wide, photographed from 30 m before its start, looking down it.
    rng = np.random.default_rng(0)
    points = rng.uniform([-5.0, 0.0, 0.0], [5.0, 40.0, 8.0], (500, 3)).astype(np.float32)
    images = []
    for k, y in enumerate((-30.0, -28.0, -26.0)):
        pose = np.eye(4)
        pose[:3, 3] = [0.0, y, 1.6]
        empty = np.zeros((0, 2), np.float32)
        images.append(DbImage(f"{k}.jpg", empty, np.zeros((0, 128), np.float16), points[k::3], {}, pose))
    lo, hi = mapped_scene_bounds(images)
    for y in (-31.0, -27.0, 20.0):  # a query beside the database's cameras, and one in the street
        assert ((lo <= [0.0, y, 1.6]) & ([0.0, y, 1.6] <= hi)).all()
    # A degenerate pose far off is still outside: 100 m beyond the street's end, or 60 m up.
    assert not ((lo <= [0.0, 140.0, 1.6]) & ([0.0, 140.0, 1.6] <= hi)).all()
    assert not ((lo <= [0.0, 10.0, 60.0]) & ([0.0, 10.0, 60.0] <= hi)).all()
