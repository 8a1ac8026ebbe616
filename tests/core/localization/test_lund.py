"""Mapping and localization on real photos: the 29 Lund photos (1024x768, taken walking
down a street, with EXIF; ../shared/data/real/opensfm_lund, BSD-2-Clause).

No reconstruction ships with them, and COLMAP's own pipeline is no reference for their
poses: its default (focal length free) is seed-dependent here, and its fullest models hold
wrong poses, as did most of the runs on its features with the focal length fixed (a photo or
a stretch turned by 40 to 150 degrees against its neighbours; measured in the issue notes).
So COLMAP's default pipeline sets the count of photos to register, our SfM model must be
free of such jumps, and the COLMAP-mode round trip (poses fixed, 4 photos held out and
localized) runs on our SfM model's poses.
"""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from helpers import localize_images, real_file, run_hps

from hps_core.geometry.camera import Camera
from hps_core.geometry.pose_error import pose_errors, rotation_angle_deg
from hps_core.localization.database import FeatureDatabase
from hps_core.outputs import pose_from_json
from hps_core.stages import mapping

pytestmark = pytest.mark.slow

HELD_OUT = ["05.jpg", "12.jpg", "19.jpg", "26.jpg"]  # spread along the street


@pytest.fixture(scope="module")
def lund():
    return real_file("opensfm_lund/images")


COLMAP_DEFAULT = """
import sys
import pycolmap

images, work = sys.argv[1], sys.argv[2]
database = work + "/database.db"
extraction = pycolmap.FeatureExtractionOptions()
extraction.num_threads = 2
pycolmap.extract_features(database, images, camera_mode=pycolmap.CameraMode.SINGLE, extraction_options=extraction)
pycolmap.match_exhaustive(database)
for seed in range(4):
    options = pycolmap.IncrementalPipelineOptions()
    options.random_seed, options.num_threads = seed, 2
    models = pycolmap.incremental_mapping(database, images, f"{work}/default_{seed}", options)
    print("registered", max([0, *(m.num_reg_images() for m in models.values())]), flush=True)
"""


@pytest.fixture(scope="module")
def colmap_default_best(lund, tmp_path_factory) -> int:
    """The most photos pycolmap's default pipeline (its features, exhaustive matching, its
    incremental mapper) registers in one model over 4 seeds. In a child process: one run of
    the suite aborted inside pycolmap here, which took pytest down with it."""
    work = tmp_path_factory.mktemp("lund_colmap")
    for seed in range(4):
        (work / f"default_{seed}").mkdir()
    result = subprocess.run(
        [sys.executable, "-c", COLMAP_DEFAULT, str(lund), str(work)], capture_output=True, text=True, timeout=900
    )
    counts = [int(line.split()[1]) for line in result.stdout.splitlines() if line.startswith("registered ")]
    assert result.returncode == 0 and len(counts) == 4, (result.returncode, result.stdout, result.stderr[-3000:])
    return max(counts)


@pytest.fixture(scope="module")
def lund_sfm(lund, tmp_path_factory):
    """``hps map --sfm`` on the 29 photos: (the database's path, the CLI's result)."""
    db = tmp_path_factory.mktemp("lund_sfm") / "lund.h5"
    result = run_hps("map", "--sfm", "--images", str(lund), "--out", str(db), timeout=900)
    return db, result


def model_poses(model_dir):
    import pycolmap

    return mapping._model_poses(pycolmap.Reconstruction(str(model_dir)))


def street_length(poses: dict) -> float:
    return float(np.ptp(np.stack([p[:3, 3] for p in poses.values()]), axis=0).max())


def test_sfm_registers_the_street_as_colmap_does_at_best(lund_sfm, colmap_default_best):
    """``hps map --sfm`` registers all 29 photos, at least as many as pycolmap's own default
    pipeline at its best seed, with a focal length near the truth."""
    db, result = lund_sfm
    assert result.returncode == 0, result.stderr
    assert "kept the model of 29 photos" in result.stdout + result.stderr
    database = FeatureDatabase.load(db)
    assert len(database.images) == 29 >= colmap_default_best, colmap_default_best
    camera = Camera.load(db.with_name("lund.h5.sfm") / "camera.json")
    assert camera.model == "OPENCV" and 600 < camera.params[0] < 900


def test_sfm_turns_no_photo_against_its_neighbours_more_than_the_street_does(lund_sfm):
    """No photo turns against its neighbours by more than the street does (17 degrees at its
    bend; COLMAP's wrong poses turn by 40 to 150)."""
    db, result = lund_sfm
    assert result.returncode == 0, result.stderr
    poses = model_poses(db.with_name("lund.h5.sfm"))
    names = sorted(poses)
    turns = rotation_angle_deg(
        np.stack([poses[n][:3, :3] for n in names[:-1]]), np.stack([poses[n][:3, :3] for n in names[1:]])
    )
    assert turns.max() < 25.0, dict(zip(names[1:], turns.round(1)))


def test_colmap_mode_localizes_four_held_out_photos_along_the_street(lund, lund_sfm, tmp_path):
    """Our SfM model less 4 photos spread along the street, its poses fixed: ``hps map
    --colmap`` triangulates our features with them, and ``hps localize`` puts each of the 4
    within 1 degree and 2 % of the street's length of its pose in the full model, and none
    of the photos of another place anywhere."""
    import pycolmap

    db_sfm, result = lund_sfm
    assert result.returncode == 0, result.stderr
    reference = pycolmap.Reconstruction(str(db_sfm.with_name("lund.h5.sfm")))
    truth = mapping._model_poses(reference)
    assert set(HELD_OUT) <= set(truth)
    for image in list(reference.images.values()):
        if image.name in HELD_OUT:
            reference.deregister_frame(image.frame_id)
    (tmp_path / "model").mkdir()
    reference.write(str(tmp_path / "model"))
    (tmp_path / "queries").mkdir()
    for name in HELD_OUT:
        shutil.copyfile(lund / name, tmp_path / "queries" / name)

    db = tmp_path / "held_out.h5"
    result = run_hps("map", "--colmap", str(tmp_path / "model"), "--images", str(lund), "--out", str(db), timeout=900)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "loc.json"
    result = localize_images(db, db_sfm.with_name("lund.h5.sfm") / "camera.json", tmp_path / "queries", out)
    assert result.returncode == 0, result.stderr
    found = json.loads(out.read_text())
    length = street_length(truth)
    for name in HELD_OUT:
        key = name.rsplit(".", 1)[0]
        assert found.get(key) is not None, (name, found)
        dpos, drot = pose_errors(pose_from_json(found[key])[None], truth[name][None])
        assert dpos[0] < 0.02 * length and drot[0] < 1.0, (name, dpos[0] / length, drot[0])

    # Photos of another place (a chessboard on a desk) are never posed in the street: they
    # find at most about 16 PnP inliers among hundreds of matches, under the 30 needed.
    camera = Camera("PINHOLE", 640, 480, [600.0, 600.0, 319.5, 239.5])
    camera.save(tmp_path / "desk_camera.json")
    out = tmp_path / "desk.json"
    result = localize_images(db, tmp_path / "desk_camera.json", real_file("opencv_calib_left"), out)
    assert result.returncode == 0, result.stderr
    found = json.loads(out.read_text())
    assert len(found) >= 10 and all(v is None for v in found.values()), found
