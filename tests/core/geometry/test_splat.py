"""Point-cloud splatting: the z-buffer keeps the nearest covering point at every pixel
(against a brute-force z-buffer), known scenes render as they must, every camera model
renders, and fisheye images and index maps undistort onto a perspective camera."""

import numpy as np
import pytest

import hps_core.geometry.splat as splat
from hps_core.geometry.camera import Camera, equidistant_ocam, gopro_like
from hps_core.geometry.splat import (
    perspective_camera,
    render_splats,
    splat_radius,
    undistort_image,
    undistort_index_map,
    undistortion_maps,
)

PINHOLE = Camera("PINHOLE", 64, 48, [60.0, 61.0, 31.5, 23.5])
FISHEYE = Camera("OPENCV_FISHEYE", 60, 60, [30.7, 30.7, 29.5, 29.5, 0.02, -0.01, 0.002, 0.0])  # the rig's lens


def random_pose(seed: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    m[:3, 3] = np.random.default_rng(seed).uniform(-3, 3, 3)
    return m


def to_world(cam_points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    return (cam_points @ pose[:3, :3].T + pose[:3, 3]).astype(np.float32)


def jittered_cloud(camera: Camera, n: int, seed: int, ranges=(0.4, 5.0)) -> np.ndarray:
    """(n, 3) camera-frame points whose pixels sit at least 0.2 px from a pixel boundary
    (so that float32 and float64 agree on the centre pixel), some beyond the image."""
    rng = np.random.default_rng(seed)
    px = np.stack([rng.integers(-3, camera.width + 3, n), rng.integers(-3, camera.height + 3, n)], 1)
    px = px + rng.uniform(-0.3, 0.3, (n, 2))
    return camera.pixel_rays(px) * rng.uniform(*ranges, (n, 1))


def brute_force(cam_points: np.ndarray, camera: Camera, point_size: float, max_radius: int) -> np.ndarray:
    """(H, W) index of the nearest point whose (2k + 1)^2 square covers each pixel, one
    point at a time."""
    h, w = camera.height, camera.width
    best = np.full((h, w), np.inf)
    index = np.full((h, w), -1)
    centre = np.floor(camera.project(cam_points) + 0.5).astype(int)
    ranges = np.linalg.norm(cam_points, axis=1)
    near = (np.abs(centre[:, 0] - (w - 1) / 2) <= (w - 1) / 2 + max_radius) & (
        np.abs(centre[:, 1] - (h - 1) / 2) <= (h - 1) / 2 + max_radius
    )
    k = np.zeros(len(cam_points), int)
    k[near] = splat_radius(camera, centre[near], ranges[near], point_size, max_radius)
    for i in np.flatnonzero(near):
        (u, v), r = centre[i], k[i]
        ys, xs = slice(max(v - r, 0), max(v + r + 1, 0)), slice(max(u - r, 0), max(u + r + 1, 0))
        closer = best[ys, xs] > ranges[i]
        best[ys, xs][closer] = ranges[i]
        index[ys, xs][closer] = i
    return index


@pytest.mark.parametrize("camera", [PINHOLE, FISHEYE], ids=["pinhole", "fisheye"])
@pytest.mark.parametrize("dense", [0.0, np.inf], ids=["min-filter", "scatter"])
def test_index_is_the_nearest_covering_point(camera, dense, monkeypatch):
    monkeypatch.setattr(splat, "DENSE_FRACTION", dense)  # both ways of spreading splats
    pose = random_pose(1)
    cam_pts = jittered_cloud(camera, 3000, seed=2)
    size = 4.0 / camera.focal  # splats of 11 px at 0.4 m (clamped to 9), of 1 px from 4 m on
    out = render_splats(to_world(cam_pts, pose), None, camera, pose, point_size=size, max_radius=4)
    assert out.rgb is None and out.index.dtype == np.int32 and out.depth.dtype == np.float32
    expected = brute_force(cam_pts, camera, size, 4)
    k = splat_radius(camera, np.floor(camera.project(cam_pts) + 0.5), np.linalg.norm(cam_pts, axis=1), size, 4)
    assert set(np.unique(k)) >= {0, 1, 2, 3, 4}  # every splat size took part
    np.testing.assert_array_equal(out.index, expected)
    # Each visible point projects into its splat's square round the pixel, and the depth is its z.
    v, u = np.nonzero(out.index >= 0)
    i = out.index[v, u]
    px = camera.project(cam_pts[i])
    assert (np.abs(px - np.stack([u, v], 1)).max(axis=1) <= k[i] + 0.5).all()
    np.testing.assert_allclose(out.depth[v, u], cam_pts[i, 2], rtol=1e-5)
    assert (out.depth[out.index < 0] == 0).all()


def test_single_pixel_splats_keep_the_nearest_point_per_pixel():
    cam_pts = jittered_cloud(PINHOLE, 5000, seed=3)
    out = render_splats(cam_pts.astype(np.float32), None, PINHOLE, np.eye(4), max_radius=0)
    px = np.floor(PINHOLE.project(cam_pts) + 0.5).astype(int)
    inside = (px[:, 0] >= 0) & (px[:, 0] < 64) & (px[:, 1] >= 0) & (px[:, 1] < 48)
    order = np.lexsort([np.linalg.norm(cam_pts, axis=1)[inside], px[inside, 1] * 64 + px[inside, 0]])
    flat = (px[inside, 1] * 64 + px[inside, 0])[order]
    first = np.concatenate([[True], flat[1:] != flat[:-1]])
    expected = np.full(64 * 48, -1)
    expected[flat[first]] = np.flatnonzero(inside)[order][first]
    np.testing.assert_array_equal(out.index.ravel(), expected)


def test_splat_size_is_the_point_size_at_its_range():
    # At the centre of a pinhole a 2 cm point at 1 m is 0.02 * 60 = 1.2 px wide: k = 1 (3 px);
    # at 0.2 m, 6 px: k = 3; far away, one pixel; never more than max_radius.
    k = splat_radius(PINHOLE, np.array([[32, 24]] * 4), np.array([1.0, 0.2, 30.0, 0.01]), 0.02, 8)
    np.testing.assert_array_equal(k, [1, 3, 0, 8])
    # The fisheye's periphery is stretched tangentially (equidistant: theta / sin theta).
    edge = splat_radius(FISHEYE, np.array([[29, 29], [59, 59]]), np.array([0.1, 0.1]), 0.1, 99)
    assert edge[1] > edge[0]


def plane(z: float, half: float, spacing: float, color) -> tuple[np.ndarray, np.ndarray]:
    """A square lattice at depth z, shifted by a tenth of its spacing (so that no point of
    it lands on a pixel boundary of the camera below)."""
    g = np.arange(-half, half + 1e-9, spacing) + spacing / 10
    x, y = np.meshgrid(g, g)
    pts = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1).astype(np.float32)
    return pts, np.tile(np.asarray(color, np.uint8), (len(pts), 1))


def test_plane_and_occluder_known_answer():
    camera = Camera("PINHOLE", 80, 60, [50.0, 50.0, 39.5, 29.5])
    wall, wall_rgb = plane(2.0, 1.0, 0.01, (200, 30, 30))
    card, card_rgb = plane(1.0, 0.2, 0.005, (30, 200, 30))
    behind, behind_rgb = plane(-2.0, 1.0, 0.01, (30, 30, 200))  # what a pinhole would mirror into view
    points = np.concatenate([wall, card, behind])
    colors = np.concatenate([wall_rgb, card_rgb, behind_rgb])
    out = render_splats(points, colors, camera, np.eye(4), point_size=0.01)
    assert out.index.max() < len(wall) + len(card)
    # The wall spans x, y in [-1, 1] at 2 m: pixels 39.5 -+ 25 across, 29.5 -+ 25 down.
    seen = out.index >= 0
    assert seen[5:54, 15:65].all() and not seen[:, :14].any() and not seen[:, 66:].any()
    # The card, 0.4 m wide at 1 m, hides the wall over 20 px; the depth map is 1 there, 2 round it.
    on_card = out.index >= len(wall)
    assert on_card[20:40, 30:50].all() and on_card.sum() <= 21 * 21
    np.testing.assert_array_equal(out.depth[on_card], 1.0)
    np.testing.assert_array_equal(out.depth[seen & ~on_card], 2.0)
    assert (out.depth[~seen] == 0).all() and (out.rgb[~seen] == 0).all()
    # Colours are the visible points' colours.
    np.testing.assert_array_equal(out.rgb[seen], colors[out.index[seen]])
    assert (out.rgb[on_card] == [30, 200, 30]).all() and (out.rgb[seen & ~on_card] == [200, 30, 30]).all()
    # The same scene moved by a rigid transform, camera with it, renders the same.
    pose = random_pose(5)
    moved = render_splats(to_world(points.astype(np.float64), pose), colors, camera, pose, point_size=0.01)
    np.testing.assert_array_equal(moved.index, out.index)
    np.testing.assert_allclose(moved.depth, out.depth, atol=1e-5)


def room(spacing: float, size=(5.0, 4.0, 3.0), seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points on a lattice over the six walls of a box room centred at the origin, with a
    smooth colour pattern."""
    pts = []
    half = np.array(size) / 2
    for axis in range(3):
        a, b = [i for i in range(3) if i != axis]
        ga, gb = np.arange(-half[a], half[a], spacing), np.arange(-half[b], half[b], spacing)
        A, B = np.meshgrid(ga, gb)
        for side in (-1, 1):
            p = np.zeros((A.size, 3))
            p[:, a], p[:, b], p[:, axis] = A.ravel(), B.ravel(), side * half[axis]
            pts.append(p)
    pts = np.concatenate(pts)
    phase = np.sin(pts @ [2.1, 1.3, 0.7]) + np.sin(pts @ [-0.9, 2.4, 1.7])
    colors = np.stack([128 + 60 * phase, 128 - 50 * phase, 128 + 40 * np.sin(pts @ [0.5, -1.5, 3.0])], 1)
    return pts.astype(np.float32), colors.astype(np.uint8)


ALL_MODELS = {
    "PINHOLE": Camera("PINHOLE", 96, 72, [60.0, 60.0, 47.5, 35.5]),
    "OPENCV": gopro_like(96, 72),
    "FULL_OPENCV": Camera(
        "FULL_OPENCV", 96, 72, [70.0, 70.0, 47.0, 36.0, -0.28, 0.09, 0.0008, -0.0005, -0.01, 0.05, 0.012, 0.001]
    ),
    "OPENCV_FISHEYE": FISHEYE,
    "OCAM": equidistant_ocam(80, 80, 200.0),
}


@pytest.mark.parametrize("name", ALL_MODELS)
def test_every_camera_model_renders_a_closed_room(name):
    camera = ALL_MODELS[name]
    points, colors = room(0.02)
    pose = random_pose(7)
    pose[:3, 3] = [0.3, -0.2, 0.1]  # off the room's centre, looking anywhere
    out = render_splats(points, colors, camera, pose, point_size=0.02)
    assert out.rgb.shape == (camera.height, camera.width, 3)
    assert (out.index >= 0).mean() > 0.99  # the room surrounds the camera
    v, u = np.nonzero(out.index >= 0)
    i = out.index[v, u]
    cam_pts = (points[i].astype(np.float64) - pose[:3, 3]) @ pose[:3, :3]
    px = camera.project(cam_pts)
    k = splat_radius(camera, np.floor(px + 0.5), np.linalg.norm(cam_pts, axis=1), 0.02)
    assert (np.abs(px - np.stack([u, v], 1)).max(axis=1) <= k + 0.5 + 1e-3).all()
    np.testing.assert_array_equal(out.rgb[v, u], colors[i])


def test_fisheye_undistorts_onto_the_perspective_rendering():
    fisheye = Camera("OPENCV_FISHEYE", 240, 240, [122.8, 122.8, 119.5, 119.5, 0.02, -0.01, 0.002, 0.0])
    target = perspective_camera(fisheye, fov_deg=100)
    assert target.model == "PINHOLE" and target.params[0] == pytest.approx(122.8)
    assert target.width == target.height
    assert 2 * np.degrees(np.arctan(target.width / 2 / 122.8)) == pytest.approx(100, abs=0.5)
    points, colors = room(0.01)
    pose = np.eye(4)
    pose[:3, :3] = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # looking along +x at the 2.5 m wall
    seen_fish = render_splats(points, colors, fisheye, pose, point_size=0.01)
    seen_pin = render_splats(points, colors, target, pose, point_size=0.01)
    maps = undistortion_maps(fisheye, target)
    image = undistort_image(seen_fish.rgb, maps)
    index = undistort_index_map(seen_fish.index, maps)
    assert image.shape == seen_pin.rgb.shape and index.shape == seen_pin.index.shape
    # Images: the smooth pattern agrees up to resampling.
    diff = np.abs(image.astype(int) - seen_pin.rgb.astype(int))
    assert np.median(diff) <= 2 and np.percentile(diff, 99) < 25
    # Index maps: nearest resampling keeps real indices only, and they are points that the
    # perspective camera sees at (or next to) the same pixel.
    assert index.dtype == np.int32 and ((index == -1) | ((index >= 0) & (index < len(points)))).all()
    assert set(np.unique(index)) <= set(np.unique(seen_fish.index))
    valid = index >= 0
    assert valid.mean() > 0.99
    v, u = np.nonzero(valid)
    cam_pts = (points[index[v, u]].astype(np.float64) - pose[:3, 3]) @ pose[:3, :3]
    err = np.abs(target.project(cam_pts) - np.stack([u, v], 1)).max(axis=1)
    assert np.median(err) < 1.0 and np.percentile(err, 99) < 2.5
    # Depth maps resample the same way.
    depth = undistort_index_map(seen_fish.depth, maps, fill=0.0)
    assert depth.dtype == np.float32
    np.testing.assert_allclose(depth[valid], cam_pts[:, 2], rtol=1e-5)


def test_undistort_index_map_never_mixes_indices():
    index = np.arange(12, dtype=np.int32).reshape(3, 4)
    mx = np.array([[0.4, 0.6, 3.4, 3.6, -0.6, -0.4]], np.float32)
    my = np.zeros_like(mx)
    out = undistort_index_map(index, (mx, my))
    np.testing.assert_array_equal(out, [[0, 1, 3, -1, -1, 0]])


def test_bad_input_is_rejected():
    pts = np.zeros((10, 3), np.float32)
    pts[:, 2] = 2.0
    rgb = np.zeros((10, 3), np.uint8)
    cases = [
        (dict(points=np.zeros((10, 2))), "points must be"),
        (dict(points=np.zeros((0, 3)), colors=np.zeros((0, 3), np.uint8)), "empty"),
        (dict(colors=np.zeros((9, 3), np.uint8)), "colors must be"),
        (dict(colors=np.zeros((10, 3))), "uint8"),
        (dict(points=np.where(np.eye(10, 3) > 0, np.nan, pts)), "non-finite"),
        (dict(cam_to_world=np.eye(3)), r"\(4, 4\)"),
        (dict(cam_to_world=np.diag([2.0, 2.0, 2.0, 1.0])), "not a rigid transform"),
        (dict(cam_to_world=np.diag([1.0, 1.0, -1.0, 1.0])), "not a rigid transform"),
        (dict(cam_to_world=np.array([[1.0, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])), "not a rigid"),
        (dict(cam_to_world=np.vstack([np.eye(4)[:3], [0, 0, 1, 1]])), "last row"),
        (dict(camera="PINHOLE"), "Camera"),
        (dict(point_size=0.0), "point_size"),
        (dict(max_radius=1.5), "max_radius"),
    ]
    for change, message in cases:
        args = {**dict(points=pts, colors=rgb, camera=PINHOLE, cam_to_world=np.eye(4)), **change}
        with pytest.raises(ValueError, match=message):
            render_splats(**args)
    with pytest.raises(ValueError, match="field of view"):
        perspective_camera(FISHEYE, fov_deg=180)
