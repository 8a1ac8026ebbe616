"""The localizer's acceptance checks on known correspondences: the inliers' co-visibility
(database photos holding them), their agreement with retrieval, and the ambiguity of a
second pose elsewhere (a repeated wall seen as its other copy)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

W, H, F = 640, 480, 500.0


def _world_of(pixels, depth, cam_to_world):
    rays = np.c_[(pixels - [W / 2, H / 2]) / F, np.ones(len(pixels))] * depth[:, None]
    return rays @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]


@pytest.fixture(scope="module")
def scene():
    """Two places: the right one (pose A, 300 matches from photos 0-5) and its copy (pose B,
    3 m away and turned 90 degrees, 150 matches from photos 6-7), and 200 random matches."""
    from hps_core.config import LocalizeSection
    from hps_core.geometry.camera import Camera
    from hps_core.localization.database import DbImage, FeatureDatabase
    from hps_core.localization.localizer import Localizer

    rng = np.random.default_rng(0)
    pose_a = np.eye(4)
    pose_b = np.eye(4)
    pose_b[:3, :3] = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    pose_b[:3, 3] = [3.0, 0.0, 0.0]
    px_a, px_b = rng.uniform([0, 0], [W, H], (300, 2)), rng.uniform([0, 0], [W, H], (150, 2))
    p3d_a = _world_of(px_a, rng.uniform(2, 6, 300), pose_a)
    p3d_b = _world_of(px_b, rng.uniform(2, 6, 150), pose_b)
    px_out = rng.uniform([0, 0], [W, H], (200, 2))
    p3d_out = rng.uniform(p3d_a.min(0), p3d_a.max(0), (200, 3))
    p2d = np.concatenate([px_a, px_b, px_out]) + rng.normal(0, 0.5, (650, 2))
    p3d = np.concatenate([p3d_a, p3d_b, p3d_out])
    sources = np.concatenate([np.arange(300) % 6, 6 + np.arange(150) % 2, rng.integers(0, 12, 200)])
    images = []
    for i in range(12):
        d = np.abs(rng.normal(size=(40, 128)))
        images.append(
            DbImage(
                f"{i}.png",
                rng.uniform(0, H, (40, 2)).astype(np.float32),
                (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float16),
                p3d[rng.choice(450, 40)].astype(np.float32),
                {"model": "PINHOLE", "width": W, "height": H, "params": [F, F, W / 2, H / 2]},
                pose_a if i < 6 else pose_b,
            )
        )
    db = FeatureDatabase("scan", "scene", {"name": "sift"}, images)
    db.finalize(codebook_size=8)
    camera = Camera("PINHOLE", W, H, [F, F, W / 2, H / 2])

    def solve(retrieved=(0, 1, 2, 9, 10, 3, 4), keep=slice(None), **settings):
        loc = Localizer(db, camera, LocalizeSection(**settings))
        stats = {}
        pose, _ = loc.solve(p2d[keep], p3d[keep], (H, W), 1.0, stats, sources[keep], np.array(retrieved))
        return pose, stats

    return solve, pose_a


def test_defaults_accept_the_best_supported_pose_and_measure_its_support(scene):
    from hps_core.geometry.pose_error import pose_errors

    solve, pose_a = scene
    pose, stats = solve()
    dp, dr = pose_errors(pose[None], pose_a[None])
    assert dp[0] < 0.02 and dr[0] < 0.2
    assert stats["support_views"] == 6  # photos 0-5 hold the inliers; 6-11 at most a chance one or two
    assert stats["retrieval_agreement"] == 0.6  # of the top 5 (0, 1, 2, 9, 10), three hold inliers
    assert "ambiguity" not in stats  # off by default: no second RANSAC


def test_too_few_supporting_photos_reject_with_a_reason(scene):
    solve, _ = scene
    assert solve(min_support_views=6)[0] is not None
    pose, stats = solve(min_support_views=7)
    assert pose is None
    assert stats["rejected"] == "inliers held by 6 database photos (fewer than 7 with 3 each)"


def test_disagreement_with_the_retrieved_photos_rejects_with_a_reason(scene):
    solve, _ = scene
    assert solve(min_retrieval_agreement=0.6)[0] is not None
    pose, stats = solve(retrieved=(9, 10, 11, 6, 0), min_retrieval_agreement=0.3)
    assert pose is None and stats["retrieval_agreement"] == 0.2
    assert stats["rejected"] == "20% of the 5 best-retrieved photos hold its inliers (below 30%)"


def test_a_second_pose_elsewhere_with_half_the_inliers_makes_the_frame_ambiguous(scene):
    solve, _ = scene
    pose, stats = solve(max_ambiguity=0.4)
    assert pose is None
    assert 0.45 <= stats["ambiguity"] <= 0.52  # 150 of the copy's matches against 300
    assert stats["rejected"].startswith("ambiguous: a second pose 3.00 scene units away and turned 90 degrees holds")
    pose, stats = solve(max_ambiguity=0.6)
    assert pose is not None and 0.45 <= stats["ambiguity"] <= 0.52
    # Without the copy's matches, the rest is random: no second pose, nothing ambiguous.
    pose, stats = solve(keep=np.r_[0:300, 450:650], max_ambiguity=0.1)
    assert pose is not None and stats["ambiguity"] == 0.0
