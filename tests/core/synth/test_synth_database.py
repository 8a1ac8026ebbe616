"""Database photos of a synthetic scene: a scanner rig with fisheye cameras."""

import cv2
import numpy as np
import pytest

from hps_core.geometry.scene_io import export_glb
from hps_core.synth.database import load_database_poses, scanner_rig, scanner_stations, write_database
from hps_core.synth.scene.build import generate_scene


@pytest.fixture(scope="module")
def scene():
    return generate_scene(4, "tiny")


def test_stations_cover_the_walkable_floor(scene):
    _, layout = scene
    stations = scanner_stations(layout, spacing=1.5)
    grid = layout.grid
    assert len(stations) >= 6
    for position, _ in stations:
        iy, ix = grid.index(position[:2])
        assert grid.walkable[iy, ix]
        assert position[2] == pytest.approx(grid.floor_z[iy, ix] + 1.5)
    xy = np.array([p[:2] for p, _ in stations])
    gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 99
    assert gaps.min() >= 1.5 - 1e-9
    # Every walkable cell is within reach of a station.
    walk = grid.centres()[grid.walkable]
    assert np.linalg.norm(walk[:, None] - xy[None], axis=-1).min(axis=1).max() < 1.6


def test_rig_has_fisheye_cameras_and_proper_rotations():
    rig = scanner_rig(320)
    assert {c.model for c, _ in rig.values()} == {"OPENCV", "OPENCV_FISHEYE"}
    for _, r in rig.values():
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
    # The front camera looks along the rig's x, its image y axis points down.
    _, front = rig["front"]
    np.testing.assert_allclose(front[:, 2], [1, 0, 0])
    np.testing.assert_allclose(front[:, 1], [0, 0, -1])


@pytest.mark.slow
def test_photos_and_poses(scene, tmp_path):
    mesh, layout = scene
    glb = tmp_path / "mesh.glb"
    export_glb(mesh, glb)
    summary = write_database(tmp_path, glb, layout, width=320, max_stations=3, log=lambda *_: None)
    assert summary["images"] == 9
    cams, poses = load_database_poses(tmp_path / "scene" / "database")
    assert set(cams) == {"front", "left", "right"} and cams["left"].model == "OPENCV_FISHEYE"
    keypoints = []
    for name, (cam_name, pose) in poses.items():
        image = cv2.imread(str(tmp_path / "scene" / "database" / "images" / name))
        assert image.shape[:2] == (cams[cam_name].height, cams[cam_name].width)
        keypoints.append(len(cv2.ORB_create(1000).detect(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))))
        np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-9)
    # Feature-rich, as the mapping stage needs (a camera facing a near wall sees fewer).
    assert min(keypoints) > 50 and np.median(keypoints) > 300, keypoints
