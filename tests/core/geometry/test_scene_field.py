"""Scene field: closest-point grids, occupancy, normals, signed distance and the cache, on
constructed scans with known answers."""

from pathlib import Path

import numpy as np
import pytest
import torch

from hps_core.errors import InputError
from hps_core.geometry import scene_field as sf
from hps_core.geometry.scene_field import (
    SceneField,
    SceneSurface,
    build_scene_field,
    estimate_normals,
    flat_mask,
    load_scan_with_normals,
    scene_field_for,
    signed_distance,
)
from hps_core.synth.scene.scan import ply_bytes

BOX_LO, BOX_HI = np.array([0.2, -0.3, 0.3]), np.array([0.6, 0.1, 0.7])  # a closed box in the air
F0 = 0.0037  # the floor's samples are at -1 + F0 + 0.01 k


def _plane(corner, u, v, normal, spacing=0.01):
    """Lattice samples (N, 3) of the parallelogram corner + a u + b v, and their normals."""
    corner, u, v = (np.asarray(a, np.float64) for a in (corner, u, v))
    nu, nv = (int(round(np.linalg.norm(w) / spacing)) + 1 for w in (u, v))
    a, b = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv), indexing="ij")
    pts = corner + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    return pts, np.tile(np.asarray(normal, np.float64), (len(pts), 1))


def _box(lo, hi, spacing=0.01):
    """The six faces of an axis-aligned box, normals outwards."""
    parts = []
    for ax in range(3):
        o1, o2 = [b for b in range(3) if b != ax]
        for sign in (-1, 1):
            corner = np.array(lo, float)
            corner[ax] = hi[ax] if sign > 0 else lo[ax]
            u, v, n = np.zeros(3), np.zeros(3), np.zeros(3)
            u[o1], v[o2], n[ax] = hi[o1] - lo[o1], hi[o2] - lo[o2], sign
            parts.append(_plane(corner, u, v, n, spacing))
    return parts


def _join(parts):
    return (
        np.concatenate([p for p, _ in parts]).astype(np.float32),
        np.concatenate([n for _, n in parts]).astype(np.float32),
    )


def open_scene():
    """A 2 x 2 m floor at z = 0, walls at x = -1 and y = 1 (1.2 m), no ceiling, and a box.
    The floor's samples are off the grid nodes' lattice (nodes are set by the walls' corner),
    so the nearest sample is not the projection."""
    return _join(
        [
            _plane([-1 + F0, -1 + F0, 0], [1.99, 0, 0], [0, 1.99, 0], [0, 0, 1]),
            _plane([-1, -1, 0], [0, 2, 0], [0, 0, 1.2], [1, 0, 0]),
            _plane([-1, 1, 0], [2, 0, 0], [0, 0, 1.2], [0, -1, 0]),
            *_box(BOX_LO, BOX_HI),
        ]
    )


def closed_room():
    """A 1.6 x 1.6 x 1 m room seen from inside (normals inwards) with a closed box in it and,
    against the wall x = 0.8, a block [0.4, 0.8] x [-0.3, 0.3] x [0, 0.4] modelled as a stair
    landing is: top and three sides, none against the wall, and a hole in the floor under it,
    so that its inside is the outside of the room."""
    room = [(p, -n) for i, (p, n) in enumerate(_box([-0.8, -0.8, 0.0], [0.8, 0.8, 1.0])) if i != 4]  # not the floor
    floor = [
        _plane([-0.8, -0.8, 0], [1.2, 0, 0], [0, 1.6, 0], [0, 0, 1]),
        _plane([0.4, -0.8, 0], [0.4, 0, 0], [0, 0.5, 0], [0, 0, 1]),
        _plane([0.4, 0.3, 0], [0.4, 0, 0], [0, 0.5, 0], [0, 0, 1]),
    ]
    block = [(p, n) for (p, n), keep in zip(_box([0.4, -0.3, 0.0], [0.8, 0.3, 0.4]), (1, 0, 1, 1, 0, 1)) if keep]
    return _join(room + floor + block + _box([-0.4, 0.1, 0.3], [-0.1, 0.4, 0.6]))


@pytest.fixture(scope="module")
def scene():
    points, normals = open_scene()
    return points, normals, build_scene_field(points, normals, log=lambda m: None)


def _t(a):
    return torch.tensor(np.asarray(a, np.float32))


def test_sampling_follows_the_axes_of_an_asymmetric_grid():
    shape = (5, 7, 9)
    origin, voxel = np.array([1.0, -2.0, 0.5]), 0.1
    i, j, k = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
    occupancy = ((1 * i + 3 * j + 7 * k) / (4 + 18 + 56)).astype(np.float32)
    nodes = origin + voxel * np.stack([i, j, k], -1)
    A = np.array([[0.5, 2.0, -1.0], [0.0, -0.3, 1.5], [1.0, 0.2, 0.1]])
    closest = (nodes @ A.T + [0.1, 0.2, 0.3]).astype(np.float32)
    field = SceneField(origin, voxel, occupancy, origin, voxel, closest, closest[..., ::-1].copy(), {})
    rng = np.random.default_rng(1)
    x = origin + rng.uniform(0, 1, (200, 3)) * voxel * (np.array(shape) - 1)
    u = (x - origin) / voxel  # fractional node index (i, j, k)
    xt = _t(x).requires_grad_()
    occ = field.occupancy_at(xt)
    assert occ.shape == (200,)
    np.testing.assert_allclose(occ.detach().numpy(), (u @ [1, 3, 7]) / 78, atol=1e-5)
    occ.sum().backward()
    np.testing.assert_allclose(xt.grad.numpy(), np.tile(np.array([1, 3, 7]) / 78 / voxel, (200, 1)), rtol=1e-3)
    np.testing.assert_allclose(field.closest_at(_t(x)).numpy(), x @ A.T + [0.1, 0.2, 0.3], atol=1e-4)
    np.testing.assert_allclose(
        field.closest_at(_t(x), flat=True).numpy(), (x @ A.T + [0.1, 0.2, 0.3])[:, ::-1], atol=1e-4
    )
    # Batched shapes and float64 queries; outside the grid: the border value.
    x64 = torch.tensor(x.reshape(10, 20, 3))
    assert field.closest_at(x64).shape == (10, 20, 3) and field.closest_at(x64).dtype == torch.float64
    far = origin + voxel * np.array([[-3.0, 2.0, 4.0], [9.0, 2.0, 4.0], [2.0, 2.0, 50.0]])
    np.testing.assert_allclose(
        field.occupancy_at(_t(far)).numpy(), [(0 + 6 + 28) / 78, (4 + 6 + 28) / 78, (2 + 6 + 56) / 78], atol=1e-5
    )


def test_closest_point_on_the_floor_is_the_projection(scene):
    _, _, field = scene
    xy = np.stack(np.meshgrid(np.linspace(-0.6, -0.1, 6), np.linspace(-0.8, 0.5, 7)), -1).reshape(-1, 2)
    xy = xy + np.random.default_rng(2).uniform(-0.013, 0.013, xy.shape)  # off the sample lattice
    for z in (-0.04, 0.0, 0.01, 0.05, 0.12, 0.25):
        x = np.column_stack([xy, np.full(len(xy), z)])
        expected = np.column_stack([xy, np.zeros(len(xy))])
        np.testing.assert_allclose(field.closest_at(_t(x)).numpy(), expected, atol=1e-4)
        np.testing.assert_allclose(field.closest_at(_t(x), flat=True).numpy(), expected, atol=1e-4)


def test_closest_point_on_the_box_and_flat_grid_ignores_the_wall(scene):
    _, _, field = scene
    above_box = np.array([[0.33, -0.17, 0.75], [0.51, 0.02, 0.8]])
    np.testing.assert_allclose(
        field.closest_at(_t(above_box)).numpy(), [[0.33, -0.17, 0.7], [0.51, 0.02, 0.7]], atol=1e-4
    )
    by_wall = np.array([[-0.95, 0.013, 0.3], [-0.93, -0.4, 0.6]])
    np.testing.assert_allclose(
        field.closest_at(_t(by_wall)).numpy(), [[-1.0, 0.013, 0.3], [-1.0, -0.4, 0.6]], atol=1e-4
    )
    np.testing.assert_allclose(
        field.closest_at(_t(by_wall), flat=True).numpy(), [[-0.95, 0.013, 0.0], [-0.93, -0.4, 0.0]], atol=1e-4
    )


def test_flat_mask():
    tilt = np.radians([0.0, 10.0, 19.0, 21.0, 30.0, 90.0, 180.0])
    normals = np.stack([np.sin(tilt), np.zeros_like(tilt), np.cos(tilt)], 1)
    assert flat_mask(normals).tolist() == [True, True, True, False, False, False, False]
    assert flat_mask(normals, max_tilt_deg=35.0).tolist() == [True, True, True, True, True, False, False]


def test_occupancy_is_one_inside_and_zero_in_the_air(scene):
    _, _, field = scene
    centre = (BOX_LO + BOX_HI) / 2
    inside_box = [centre, BOX_LO + 0.05, BOX_HI - 0.05, [0.25, 0.0, 0.4], [0.55, -0.25, 0.65]]
    under_floor = [[0.0, 0.0, -0.05], [0.8, -0.8, -0.08], [-0.7, 0.7, -0.03], [0.4, -0.1, -0.06]]
    behind_wall = [[-1.05, 0.0, 0.5], [0.3, 1.06, 0.9]]
    air = [
        [0.0, 0.0, 0.1],
        [0.0, 0.0, 0.5],
        [-0.5, 0.5, 1.0],
        [0.4, -0.1, 0.75],
        [0.4, -0.1, 0.2],
        [0.9, 0.9, 0.03],
        [-0.95, 0.0, 0.5],
        [0.7, -0.1, 0.5],
    ]
    assert field.occupancy_at(_t(inside_box)).min() > 0.99
    assert field.occupancy_at(_t(under_floor)).min() > 0.99
    assert field.occupancy_at(_t(behind_wall)).min() > 0.99
    assert field.occupancy_at(_t(air)).max() < 0.01
    # A foot resting on the floor is barely penalized; one sunk 2 cm in fully.
    on_floor = np.column_stack([np.random.default_rng(3).uniform(-0.8, 0.8, (50, 2)), np.zeros(50)])
    assert field.occupancy_at(_t(on_floor)).max() <= 0.26
    assert field.occupancy_at(_t(on_floor - [0, 0, 0.025])).min() > 0.99


def test_occupancy_gradient_points_into_the_scene(scene):
    """The fit moves points along -grad: out of the box and up out of the floor."""
    _, _, field = scene
    centre, half = (BOX_LO + BOX_HI) / 2, (BOX_HI - BOX_LO) / 2
    outward = np.concatenate([np.eye(3), -np.eye(3)])
    x = np.concatenate([centre + outward * (half - 0.01), [[0.0, 0.0, -0.01], [0.5, 0.5, -0.005]]])
    outward = np.concatenate([outward, [[0, 0, 1.0], [0, 0, 1.0]]])
    xt = _t(x).requires_grad_()
    field.occupancy_at(xt).sum().backward()
    push = -xt.grad.numpy()
    along = np.einsum("ij,ij->i", push, outward)
    assert (along > 10).all()  # about 1 / voxel
    assert (np.linalg.norm(push - along[:, None] * outward, axis=1) < 0.1 * along).all()


def test_closed_room_air_is_free_and_outside_occupied():
    points, normals = closed_room()
    room_air = [[0.0, 0.0, 0.5], [-0.6, -0.6, 0.1], [0.6, 0.6, 0.9], [-0.25, 0.25, 0.7], [0.6, 0.0, 0.5]]
    occupied = [
        [-0.25, 0.25, 0.45],
        [0.0, 0.0, -0.05],
        [0.0, 0.0, 1.05],
        [0.85, 0.6, 0.5],
        [-0.85, 0.85, 0.5],
        [0.6, 0.0, 0.35],
        [0.45, 0.2, 0.2],
    ]
    # Inside the block near the wall, the nearest surface is the wall, facing the room: only
    # the seeds tell that this is the outside.
    landing = [[0.75, 0.0, 0.1], [0.7, -0.2, 0.2], [0.6, 0.0, -0.05]]
    field = build_scene_field(points, normals, free_seeds=[[0.0, 0.0, 0.5], [-0.5, -0.5, 0.5]], log=lambda m: None)
    assert field.occupancy_at(_t(room_air)).max() < 0.01
    assert field.occupancy_at(_t(occupied + landing)).min() > 0.99
    field = build_scene_field(points, normals, log=lambda m: None)  # no seeds: the room is voted free
    assert field.occupancy_at(_t(room_air)).max() < 0.01
    assert field.occupancy_at(_t(occupied)).min() > 0.99


def test_estimated_normals_agree_with_the_true_ones(tmp_path):
    points, normals = open_scene()
    path = tmp_path / "scan.ply"  # a PLY without normals
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    path.write_bytes(header.encode() + points.astype("<f4").tobytes())
    got_points, seeded = load_scan_with_normals(path, free_seeds=[[0.0, 0.0, 0.8]], log=lambda m: None)
    np.testing.assert_array_equal(got_points, points)
    np.testing.assert_allclose(np.linalg.norm(seeded, axis=1), 1, atol=1e-5)
    # Away from edges (all 16 neighbours on the point's own face) PCA is exact.
    from scipy.spatial import cKDTree

    _, nb = cKDTree(points).query(points, k=16)
    plain_face = (normals[nb] == normals[:, None]).all(axis=(1, 2))
    assert plain_face.mean() > 0.9
    box = np.all((points >= BOX_LO - 1e-6) & (points <= BOX_HI + 1e-6), axis=1)
    agree = np.einsum("ij,ij->i", seeded, normals) > 0.99
    assert agree[plain_face].mean() > 0.999
    assert agree[plain_face & box].mean() > 0.999  # the box's faces point out of it, the bottom one too
    plain = estimate_normals(points, log=lambda m: None)  # no seeds: towards the centroid
    assert (np.abs(np.einsum("ij,ij->i", plain, normals)) > 0.99)[plain_face].mean() > 0.999
    floor = plain_face & (normals[:, 2] > 0.99) & ~box
    assert (plain[floor, 2] > 0.99).mean() > 0.999


def test_signed_distance_known_values():
    points, normals = open_scene()
    query = np.array(
        [[0.3 + F0, 0.5 + F0, 0.2], [0.3 + F0, 0.5 + F0, -0.05], [0.4, -0.1, 0.5], [-1.1, 0.0, 0.6], [0.4, -0.1, 0.8]]
    )
    expected = [0.2, -0.05, -0.2, -0.1, 0.1]
    surface = SceneSurface(points, normals)
    np.testing.assert_allclose(surface.signed_distance(query), expected, atol=1e-6)
    np.testing.assert_allclose(signed_distance(points, normals, query[:2]), expected[:2], atol=1e-6)
    # A bounded search: the same within the bound, +inf beyond it.
    bounded = surface.signed_distance(query, max_distance=0.15)
    np.testing.assert_allclose(bounded, [np.inf, -0.05, np.inf, -0.1, 0.1], atol=1e-6)


def test_save_load_round_trip(scene, tmp_path):
    _, _, field = scene
    field.save(tmp_path / "field.npz")
    back = SceneField.load(tmp_path / "field.npz")
    for name in ("occ_origin", "occupancy", "cp_origin", "closest", "closest_flat"):
        np.testing.assert_array_equal(getattr(back, name), getattr(field, name))
        assert getattr(back, name).dtype == getattr(field, name).dtype
    assert (back.occ_voxel, back.cp_voxel, back.meta) == (field.occ_voxel, field.cp_voxel, field.meta)
    x = _t(np.random.default_rng(4).uniform(-1.2, 1.2, (100, 3)))
    assert torch.equal(back.occupancy_at(x), field.occupancy_at(x))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError):
        SceneField.load(tmp_path / "bad.npz")


def test_scene_field_for_builds_once_and_reuses_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HPS_CACHE_DIR", str(tmp_path / "cache"))
    points, normals = open_scene()
    scan = tmp_path / "scan.ply"
    scan.write_bytes(ply_bytes(points, np.full((len(points), 3), 128, np.uint8), normals))
    logs = []
    first = scene_field_for(scan, log=logs.append)
    assert any("built in" in m for m in logs) and first.meta["normals"] == "file"
    cached = list((tmp_path / "cache" / "scene").glob("*.npz"))
    assert len(cached) == 1

    def no_build(*args, **kwargs):
        raise AssertionError("rebuilt although the cache holds this scan")

    monkeypatch.setattr(sf, "build_scene_field", no_build)
    logs.clear()
    again = scene_field_for(scan, log=logs.append)
    assert any("loaded from the cache" in m for m in logs)
    np.testing.assert_array_equal(again.occupancy, first.occupancy)
    np.testing.assert_array_equal(again.closest_flat, first.closest_flat)
    with pytest.raises(AssertionError, match="rebuilt"):  # other seeds: another field
        scene_field_for(scan, free_seeds=[[0.0, 0.0, 0.5]], log=logs.append)


def test_bad_scans_raise_input_errors(tmp_path):
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"\x00\x01 this is no point cloud" * 100)
    points, normals = open_scene()
    data = ply_bytes(points, np.zeros((len(points), 3), np.uint8), normals)
    truncated = tmp_path / "truncated.ply"
    truncated.write_bytes(data[: len(data) // 2])
    empty = tmp_path / "empty.ply"
    empty.write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\n"
    )
    stray = tmp_path / "stray.ply"  # one point 5 km away: no grid can cover it
    stray.write_bytes(
        ply_bytes(
            np.vstack([points, [[5000.0, 0, 0]]]),
            np.zeros((len(points) + 1, 3), np.uint8),
            np.vstack([normals, [[0, 0, 1.0]]]),
        )
    )
    for path in (garbage, truncated, empty, stray, tmp_path / "missing.ply"):
        with pytest.raises(InputError) as err:
            scene_field_for(path, log=lambda m: None)
        assert err.value.source == str(path)
    with pytest.raises(InputError):
        load_scan_with_normals(truncated)


def test_ascii_ply_normals_are_read(tmp_path):
    path = tmp_path / "ascii.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nproperty float nx\nproperty float ny\nproperty float nz\nend_header\n"
        "0 0 0 0 0 2\n1 0 0 0 0 1\n0 1 0 1 0 0\n"
    )
    points, normals = load_scan_with_normals(Path(path), log=lambda m: None)
    np.testing.assert_allclose(points, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(normals, [[0, 0, 1], [0, 0, 1], [1, 0, 0]])
    # One point without a normal (0 0 0): the file's normals are not trusted, all are estimated.
    path.write_text(path.read_text().replace("0 1 0 1 0 0", "0 1 0 0 0 0"))
    logs = []
    _, normals = load_scan_with_normals(Path(path), log=logs.append)
    assert any("estimating" in m for m in logs)
    np.testing.assert_allclose(np.abs(normals[:, 2]), 1, atol=1e-6)
