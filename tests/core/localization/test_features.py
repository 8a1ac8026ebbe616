"""Local features, matching, VLAD retrieval, lifting keypoints and pose errors: known answers."""

import numpy as np
import pytest

from hps_core.geometry.pose_error import apply_similarity, pose_errors, pose_similarity, umeyama
from hps_core.localization.features import SiftExtractor, resize_max_side
from hps_core.localization.retrieval import top_k, train_codebook, vlad


def _unit(x):
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_mutual_ratio_matches_known_answer(precision):
    from hps_core.localization.matching import make_matcher

    mutual_ratio_matches = make_matcher("mutual_ratio", 0.8, precision)
    rng = np.random.default_rng(0)
    d = _unit(rng.normal(size=(50, 128)))
    q = _unit(d[[3, 7, 11]] + 0.01 * rng.normal(size=(3, 128)))
    np.testing.assert_array_equal(mutual_ratio_matches(q, d), [[0, 3], [1, 7], [2, 11]])
    # Two near-identical database rows: the ratio test rejects the ambiguous query.
    d2 = np.concatenate([d, _unit(d[[7]] + 0.001)])
    assert [1, 7] not in mutual_ratio_matches(q, d2).tolist()
    # Mutual check: two queries near one database row keep only the nearer one.
    q2 = _unit(np.stack([d[5] + 0.01 * rng.normal(size=128), d[5] + 0.05 * rng.normal(size=128)]))
    np.testing.assert_array_equal(mutual_ratio_matches(q2, d), [[0, 5]])
    assert mutual_ratio_matches(q[:0], d).shape == (0, 2)


def test_vlad_retrieves_the_image_with_the_same_content():
    """Images share visual words; each sees its own variant of each word (as a place sees its
    own instance of a door or a poster), and a new photo of image 5 retrieves image 5."""
    rng = np.random.default_rng(1)
    words = rng.normal(size=(24, 32)) * 2
    variants = [(rng.choice(24, 10, replace=False), rng.normal(size=(10, 32)) * 0.4) for _ in range(8)]

    def photo(k, n=300):
        chosen, offsets = variants[k]
        pick = rng.integers(10, size=n)
        return _unit(words[chosen[pick]] + offsets[pick] + 0.1 * rng.normal(size=(n, 32)))

    images = [photo(k) for k in range(8)]
    codebook = train_codebook(np.concatenate(images), 16)
    g = np.stack([vlad(im, codebook) for im in images])
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, rtol=1e-5)
    assert top_k(vlad(photo(5, 200), codebook), g, 3)[0] == 5
    assert not vlad(np.zeros((0, 32), np.float32), codebook).any()


def test_sift_keeps_the_strongest_and_rootsift_is_unit():
    rng = np.random.default_rng(2)
    image = (rng.random((240, 320)) * 255).astype(np.uint8)
    f = SiftExtractor(max_keypoints=100)(image)
    assert len(f) == 100 and np.all(np.diff(f.scores) <= 0)
    np.testing.assert_allclose(np.linalg.norm(f.descriptors, axis=1), 1.0, rtol=1e-4)
    with pytest.raises(ValueError):
        SiftExtractor()(image.astype(np.float32))


def test_resize_never_enlarges():
    small, factor = resize_max_side(np.zeros((100, 200), np.uint8), 1024)
    assert small.shape == (100, 200) and factor == 1.0
    small, factor = resize_max_side(np.zeros((1080, 1920), np.uint8), 1024)
    assert small.shape == (576, 1024) and factor == pytest.approx(1.875)


def test_lift_keypoints_on_a_plane_and_at_an_edge():
    from hps_core.geometry.camera import Camera
    from hps_core.geometry.splat import render_splats
    from hps_core.localization.lifting import lift_keypoints

    # A wall 2 m ahead, and a box 1 m ahead covering the left half of the view.
    g = np.arange(-2, 2, 0.005)
    wall = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    box = wall[(wall[:, 0] < 0) & (np.abs(wall[:, 1]) < 1)] / 2
    points = np.concatenate([np.c_[wall, np.full(len(wall), 2.0)], np.c_[box, np.full(len(box), 1.0)]]).astype(
        np.float32
    )
    camera = Camera("PINHOLE", 160, 120, [100, 100, 79.5, 59.5])
    index = render_splats(points, None, camera, np.eye(4), point_size=0.005).index
    kp = np.array([[120.3, 40.7], [30.2, 60.1], [79.5, 59.5], [100.0, 30.0]], np.float32)
    keep, world = lift_keypoints(kp, index, points, camera, np.eye(4), 0.03)
    np.testing.assert_array_equal(keep, [True, True, False, True])  # the third straddles the box's edge
    np.testing.assert_allclose(world[0], [(120.3 - 79.5) / 100 * 2, (40.7 - 59.5) / 100 * 2, 2.0], atol=1e-5)
    np.testing.assert_allclose(world[1, 2], 1.0, atol=1e-6)


def test_pose_similarity_holds_for_cameras_along_a_line():
    """Cameras walking down a straight street: their centres leave Umeyama's rotation free
    about the line, but their orientations fix it."""
    from scipy.spatial.transform import Rotation

    poses = np.tile(np.eye(4), (12, 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("y", np.linspace(-4, 4, 12)[:, None], degrees=True).as_matrix()
    poses[:, :3, 3] = np.outer(np.arange(12.0), [0, 0, 1.5])  # along the cameras' z
    rot = Rotation.random(random_state=7).as_matrix()
    moved = apply_similarity(poses, 0.4, rot, np.array([3.0, -1, 2]))
    s, r, t = pose_similarity(poses, moved)
    assert s == pytest.approx(0.4) and np.allclose(r, rot) and np.allclose(t, [3, -1, 2])
    dp, dr = pose_errors(apply_similarity(poses, s, r, t), moved)
    assert dp.max() < 1e-9 and dr.max() < 1e-4
    with pytest.raises(ValueError, match="at least 2"):
        pose_similarity(poses[:1], moved[:1])


def test_inliers_bunched_in_one_corner_cover_one_cell():
    from hps_core.localization.localizer import inlier_cells

    rng = np.random.default_rng(0)
    assert inlier_cells(rng.uniform(0, 100, (50, 2)), 640, 480) == 1
    assert inlier_cells(rng.uniform([0, 0], [640, 480], (400, 2)), 640, 480) == 16
    assert inlier_cells(np.array([[639.9, 479.9], [0, 0], [320, 0]]), 640, 480) == 3


def test_umeyama_recovers_a_similarity():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    poses = np.tile(np.eye(4), (10, 1, 1))
    poses[:, :3, :3] = Rotation.random(10, random_state=4).as_matrix()
    poses[:, :3, 3] = rng.normal(size=(10, 3))
    rot = Rotation.random(random_state=5).as_matrix()
    moved = apply_similarity(poses, 2.5, rot, np.array([1.0, 2, 3]))
    s, r, t = umeyama(poses[:, :3, 3], moved[:, :3, 3])
    assert s == pytest.approx(2.5) and np.allclose(r, rot) and np.allclose(t, [1, 2, 3])
    dp, dr = pose_errors(apply_similarity(poses, s, r, t), moved)
    assert dp.max() < 1e-9 and dr.max() < 1e-4


def test_the_database_index_finds_the_right_matches_of_the_retrieved_images_only():
    """Descriptors of 20,000 distinct points seen (with noise) by 60 database images: the
    inverted file's matches against 40 retrieved images are right, are in those images only,
    and are nearly as many as exact matching finds."""
    from hps_core.localization.matching import DatabaseIndex, mutual_ratio_matches

    rng = np.random.default_rng(0)

    def unit(x):
        return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)

    points = unit(np.abs(rng.normal(size=(20000, 128))) ** 3)
    seen = [rng.choice(20000, 2000, replace=False) for _ in range(60)]
    db = [unit(points[ids] + 0.05 * rng.normal(size=(2000, 128))) for ids in seen]
    query_ids = rng.choice(20000, 4096, replace=False)
    query = unit(points[query_ids] + 0.05 * rng.normal(size=(4096, 128)))
    retrieved = np.arange(5, 45)
    found = DatabaseIndex(db).match(query, retrieved)
    assert set(found) <= set(retrieved.tolist())
    right = sum(int((query_ids[m[:, 0]] == seen[j][m[:, 1]]).sum()) for j, m in found.items())
    total = sum(len(m) for m in found.values())
    exact = sum(
        int((query_ids[m[:, 0]] == seen[j][m[:, 1]]).sum())
        for j in retrieved
        for m in [mutual_ratio_matches(query, db[j])]
    )
    assert right >= 0.999 * total and right >= 0.9 * exact, (right, total, exact)
    assert DatabaseIndex(db).match(query[:0], retrieved) == {}


def test_the_localizer_searches_by_the_index_by_default_and_exactly_in_a_small_database():
    """``localize.search`` is ivf by default. A database of fewer rows than the index
    needs (``DatabaseIndex.MIN_ROWS``) is matched exactly; one of that many gets the index."""
    from hps_core.config import LocalizeSection
    from hps_core.geometry.camera import Camera
    from hps_core.localization.database import DbImage, FeatureDatabase
    from hps_core.localization.localizer import Localizer
    from hps_core.localization.matching import DatabaseIndex

    rng = np.random.default_rng(1)
    camera = Camera("PINHOLE", 320, 240, [300.0, 300.0, 160.0, 120.0])

    def database(rows_per_image: int) -> FeatureDatabase:
        images = []
        for i in range(4):
            d = np.abs(rng.normal(size=(rows_per_image, 128)))
            images.append(
                DbImage(
                    f"{i}.png",
                    rng.uniform(0, 240, (rows_per_image, 2)).astype(np.float32),
                    (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float16),
                    rng.normal(size=(rows_per_image, 3)).astype(np.float32),
                    {"model": "PINHOLE", "width": 320, "height": 240, "params": [300.0, 300.0, 160.0, 120.0]},
                    np.eye(4),
                )
            )
        db = FeatureDatabase("scan", "scene", {"name": "sift"}, images)
        db.finalize(codebook_size=8)
        return db

    conf = LocalizeSection()
    assert conf.search == "ivf"
    small = Localizer(database(DatabaseIndex.MIN_ROWS // 4 - 1), camera, conf)
    assert small.index is None and len(small.descriptors) == 4
    large = Localizer(database(DatabaseIndex.MIN_ROWS // 4), camera, conf)
    assert isinstance(large.index, DatabaseIndex)


@pytest.mark.parametrize("scene", ["depth", "plane", "rotation"])
def test_sfm_flags_the_photo_pairs_whose_verified_matches_a_model_does_not_explain(scene):
    """Matches of 3D points seen by two cameras (0.3 px noise) are explained by their true
    relative pose, whatever the scene: points at many depths, one wall (a homography), or a
    camera that only turns (no baseline). A second camera turned 10 degrees more, or moved
    sideways where it walked forward, leaves them unexplained."""
    import pycolmap
    from scipy.spatial.transform import Rotation

    from hps_core.stages.mapping import _unexplained_by

    rng = np.random.default_rng(3)
    camera = pycolmap.Camera.create_from_model_name(1, "SIMPLE_RADIAL", 750.0, 1024, 768)
    if scene == "plane":
        world = np.c_[rng.uniform(-3, 3, (400, 2)), np.full(400, 8.0)]
    else:
        world = np.c_[rng.uniform(-4, 4, (400, 2)), rng.uniform(4, 30, 400)]
    first = np.eye(4)
    second = np.eye(4)
    second[:3, :3] = Rotation.from_euler("y", 12, degrees=True).as_matrix()
    second[:3, 3] = [0.0, 0.0, 0.0] if scene == "rotation" else [0.2, 0.0, 1.5]

    def seen(cam_to_world):
        local = (world - cam_to_world[:3, 3]) @ cam_to_world[:3, :3]
        return camera.img_from_cam(local) + rng.normal(0, 0.3, (len(world), 2))

    pairs = [("a.jpg", "b.jpg", seen(first), seen(second))]
    assert _unexplained_by({"a.jpg": first, "b.jpg": second}, camera, pairs, 1024) == []
    turned = second.copy()
    turned[:3, :3] = Rotation.from_euler("y", 22, degrees=True).as_matrix()
    assert _unexplained_by({"a.jpg": first, "b.jpg": turned}, camera, pairs, 1024) == [("a.jpg", "b.jpg")]
    if scene != "rotation":  # a pure rotation's matches fit any baseline
        sideways = second.copy()
        sideways[:3, 3] = [1.5, 0.0, 0.2]
        assert _unexplained_by({"a.jpg": first, "b.jpg": sideways}, camera, pairs, 1024) == [("a.jpg", "b.jpg")]
    assert _unexplained_by({"a.jpg": first}, camera, pairs, 1024) == []  # b not in the model
