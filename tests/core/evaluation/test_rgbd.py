"""The RGB-D ground truth (hps_core.evaluation.rgbd, `hps gt`): known answers on hand-made inputs, then
end to end on the synthetic Kinect capture (the `rgbd_capture` fixture)."""

import json
import math
import shutil

import cv2
import numpy as np
import pytest
from helpers import run_hps

from hps_core.config import RgbdSection
from hps_core.errors import InputError
from hps_core.evaluation import rgbd
from hps_core.geometry.camera import Camera, look_at


def rgbd_camera(model="PINHOLE", width=64, height=48) -> rgbd.RgbdCamera:
    f = 0.8 * width
    params = [f, f * 1.01, (width - 1) / 2 + 1.5, (height - 1) / 2 - 1.0]
    if model == "OPENCV":
        params += [-0.12, 0.03, 0.001, -0.0008]
    cam = Camera(model, width, height, params)
    return rgbd.RgbdCamera("cam", cam, cam, np.eye(4))


# ------------------------------------------------------------------ background, unprojection


def test_empty_model_is_the_mean_of_the_valid_frames():
    frames = np.array(
        [[[1000, 0, 0], [2000, 3000, 0]], [[1200, 500, 0], [0, 3003, 0]], [[1400, 0, 0], [0, 3006, 0]]], np.uint16
    )
    mean, count = rgbd.empty_model(frames, 0.001)
    np.testing.assert_allclose(mean, [[1.2, 0.5, 0.0], [2.0, 3.003, 0.0]], atol=1e-6)
    np.testing.assert_array_equal(count, [[3, 1, 0], [1, 3, 0]])
    assert mean.dtype == np.float32


def test_foreground_at_the_tolerance_boundary():
    empty = np.array([[2.0, 2.0, 2.0, 2.0, 0.0, 2.0]], np.float32)
    depth = np.array([[1.95, 1.971, 1.969, 2.5, 1.0, 0.0]], np.float32)
    # 5 cm nearer: in; 2.9 cm nearer: out; 3.1 cm: in; farther: out; never seen empty: in; invalid: out
    np.testing.assert_array_equal(rgbd.foreground(depth, empty, 0.03), [[True, False, True, False, True, False]])
    # exactly at the tolerance is background (strictly nearer by more than the tolerance)
    assert not rgbd.foreground(np.array([1.5]), np.array([2.0]), 0.5)[0]


@pytest.mark.parametrize("model", ["PINHOLE", "OPENCV"])
def test_unprojection_round_trips_through_project(model):
    cam = rgbd_camera(model)
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 4.0, (cam.depth.height, cam.depth.width)).astype(np.float32)
    depth[3, 5] = 0.0  # invalid: not unprojected
    mask = np.ones(depth.shape, bool)
    mask[10, 20] = False  # not asked for
    points, index = rgbd.unproject(cam, depth, mask)
    assert len(points) == depth.size - 2
    assert 3 * cam.depth.width + 5 not in index and 10 * cam.depth.width + 20 not in index
    np.testing.assert_allclose(points[:, 2], depth.reshape(-1)[index], rtol=1e-6)  # depth is z, not range
    uv = cam.depth.project(points.astype(np.float64))
    np.testing.assert_allclose(uv[:, 0], index % cam.depth.width, atol=1e-3)
    np.testing.assert_allclose(uv[:, 1], index // cam.depth.width, atol=1e-3)
    # and to the world through a pose
    pose = look_at([1.0, 2.0, 1.5], [3.0, 0.0, 0.5])
    world = rgbd.transform(points.astype(np.float64), pose)
    back = (world - pose[:3, 3]) @ pose[:3, :3]
    np.testing.assert_allclose(back, points, atol=1e-5)


# ------------------------------------------------------------------------------ clustering


@pytest.mark.parametrize("voxel", [0.0, 0.03])
def test_dbscan_keeps_the_largest_cluster_and_drops_outliers(voxel):
    rng = np.random.default_rng(1)

    def cylinder(centre, radius, height, n):  # a surface sampled like a depth camera's points
        angle, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(-height / 2, height / 2, n)
        return np.stack([radius * np.cos(angle), radius * np.sin(angle), z], axis=1) + centre

    body = cylinder([2.0, 1.0, 1.0], 0.2, 1.7, 6000)  # the subject
    chair = cylinder([4.0, 3.0, 0.5], 0.25, 0.5, 1500)  # a smaller cluster, far away
    flying = rng.uniform([0, 0, 0], [5, 5, 3], (60, 3))  # isolated flying pixels
    flying = flying[np.linalg.norm(flying - [2.0, 1.0, 1.0], axis=1) > 1.5]
    flying = flying[np.linalg.norm(flying - [4.0, 3.0, 0.5], axis=1) > 1.0]
    points = np.concatenate([body, chair, flying]).astype(np.float32)
    keep = rgbd.largest_cluster(points, eps=0.12, min_samples=30, voxel=voxel)
    assert keep[: len(body)].all()
    assert not keep[len(body) :].any()
    assert not rgbd.largest_cluster(flying, eps=0.12, min_samples=30, voxel=voxel).any()  # all noise
    assert rgbd.largest_cluster(np.zeros((0, 3)), 0.12, 30, voxel).shape == (0,)


def test_voxel_reduce_means_and_counts():
    points = np.array([[0.01, 0.01, 0.01], [0.02, 0.02, 0.02], [0.5, 0.5, 0.5]])
    centres, counts, inverse = rgbd.voxel_reduce(points, 0.1)
    assert sorted(counts.tolist()) == [1, 2]
    np.testing.assert_allclose(centres[inverse[0]], [0.015] * 3)
    assert inverse[0] == inverse[1] != inverse[2]


# ---------------------------------------------------------------------------- registration


def synthetic_room():
    """A 5 x 4 x 2.6 m room with a sofa, a cupboard and a table, as one trimesh mesh."""
    import trimesh

    parts = [
        ((5.0, 4.0, 2.6), (2.5, 2.0, 1.3)),
        ((1.8, 0.8, 0.8), (1.2, 3.4, 0.4)),
        ((0.6, 0.5, 1.9), (4.5, 0.6, 0.95)),
        ((1.0, 0.7, 0.05), (2.8, 1.6, 0.74)),
        ((0.08, 0.08, 0.72), (2.4, 1.35, 0.36)),
    ]
    meshes = [
        trimesh.creation.box(extents=e, transform=trimesh.transformations.translation_matrix(c)) for e, c in parts
    ]
    return trimesh.util.concatenate(meshes)


def depth_view(mesh, camera: Camera, cam_to_world: np.ndarray) -> np.ndarray:
    """(H, W) float depth along z of a mesh seen from a camera (0 where nothing is hit)."""
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
    rays = camera.pixel_rays(np.stack([u.ravel(), v.ravel()], axis=1))
    dirs = rays @ cam_to_world[:3, :3].T
    origins = np.repeat(cam_to_world[:3, 3][None], len(dirs), axis=0)
    hits, ray_ids, _ = RayMeshIntersector(mesh).intersects_location(origins, dirs, multiple_hits=False)
    depth = np.zeros(len(dirs))
    depth[ray_ids] = (hits - cam_to_world[:3, 3]) @ cam_to_world[:3, 2]
    return depth.reshape(camera.height, camera.width)


@pytest.mark.slow
def test_icp_recovers_a_known_perturbation_of_a_room():
    room = synthetic_room()
    scan = np.asarray(room.sample(300_000, seed=0))  # the "scan": samples independent of the depth pixels
    camera = Camera("PINHOLE", 160, 144, [126.0, 126.0, 79.5, 71.5])
    truth = look_at([0.4, 0.4, 1.9], [3.0, 2.6, 0.6])
    depth = depth_view(room, camera, truth)
    assert (depth > 0).mean() > 0.99
    points, _ = rgbd.unproject(rgbd.RgbdCamera("c", camera, camera, np.eye(4)), depth.astype(np.float32))
    start = rgbd.apply_correction(truth, [0.05, -0.04, 0.03], [1.5, -1.0, 2.0])
    target = rgbd.IcpTarget.from_points(scan, 0.01)
    result = rgbd.icp(points, target, start, [0.25, 0.1, 0.05, 0.02], iterations=50, voxel=0.01)
    pos, rot = rgbd.pose_difference(result["matrix"], truth)
    assert pos < 0.001 and rot < 0.05, (pos, rot)
    assert result["fitness"] > 0.95 and result["rmse_m"] < 0.002
    # from too far away it does not converge to the truth, and says so through the fitness
    far = rgbd.icp(points, target, rgbd.apply_correction(truth, [0.6, 0.4, 0.0], [0, 0, 20]), [0.02], voxel=0.01)
    assert far["fitness"] < 0.5


def test_correction_rotates_about_the_camera_centre():
    pose = look_at([1.0, 2.0, 1.5], [3.0, 0.0, 0.5])
    out = rgbd.apply_correction(pose, [0.0, 0.0, 0.0], [0.0, 0.0, 90.0])
    np.testing.assert_allclose(out[:3, 3], pose[:3, 3])  # the centre stays
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(out[:3, :3], rz @ pose[:3, :3], atol=1e-12)  # world-axis rotation
    # a point 1 m in front of the camera turns about the centre
    ahead = pose[:3, 3] + pose[:3, 2]
    np.testing.assert_allclose(out[:3, 3] + out[:3, 2], pose[:3, 3] + rz @ (ahead - pose[:3, 3]), atol=1e-12)
    moved = rgbd.apply_correction(pose, [0.0, 0.02, 0.0], [0.0, 0.0, 1.5])
    np.testing.assert_allclose(moved[:3, 3], pose[:3, 3] + [0.0, 0.02, 0.0])
    assert rgbd.pose_difference(moved, pose)[1] == pytest.approx(1.5, abs=1e-9)


# ------------------------------------------------------------------------------- Chamfer


def test_point_to_triangle_regions():
    a, b, c = np.array([0.0, 0, 0]), np.array([1.0, 0, 0]), np.array([0.0, 1, 0])
    p = np.array([[0.2, 0.2, 0.5], [-1, -1, 0], [2, -0.5, 0], [0.5, -1, 1], [1, 1, 0], [-1, 0.5, 0], [0, 3, 0]])
    expected = np.array([[0.2, 0.2, 0], [0, 0, 0], [1, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0], [0, 0.5, 0], [0, 1, 0]])
    n = len(p)
    q = rgbd.closest_points_on_triangles(p, np.tile(a, (n, 1)), np.tile(b, (n, 1)), np.tile(c, (n, 1)))
    np.testing.assert_allclose(q, expected, atol=1e-12)


def test_mesh_distance_matches_brute_force():
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=3)
    mesh.vertices *= [0.3, 0.2, 0.9]  # faces 3 to 9 cm, stretched 3:1, like a coarse body mesh's largest
    rng = np.random.default_rng(2)
    query = np.concatenate(
        [
            rng.uniform(-1.2, 1.2, (300, 3)),  # far and near the surface
            mesh.sample(300, seed=2) * rng.uniform(0.9, 1.1, (300, 1)),
        ]
    )
    tri = mesh.vertices[mesh.faces]
    brute = np.array(
        [
            np.linalg.norm(
                q - rgbd.closest_points_on_triangles(np.tile(q, (len(tri), 1)), tri[:, 0], tri[:, 1], tri[:, 2]), axis=1
            ).min()
            for q in query
        ]
    )
    np.testing.assert_allclose(rgbd.MeshDistance(mesh.vertices, mesh.faces).distance(query), brute, atol=1e-12)


def test_chamfer_of_points_at_a_known_offset():
    import trimesh

    mesh = trimesh.creation.box(extents=(1.0, 0.6, 1.8))
    # points inside the faces (away from the edges), 1 cm out along the face normals
    rng = np.random.default_rng(3)
    bary = rng.dirichlet([4, 4, 4], 4000)
    face = rng.integers(0, len(mesh.faces), 4000)
    on = np.einsum("nk,nkj->nj", bary, mesh.vertices[mesh.faces[face]])
    inner = np.all(np.abs(on) < np.array([0.5, 0.3, 0.9]) - 0.011 + (np.abs(on) > [0.499, 0.299, 0.899]) * 1.0, axis=1)
    gt = on[inner] + 0.01 * mesh.face_normals[face[inner]]
    to_body, to_gt = rgbd.chamfer(gt, mesh.vertices, mesh.faces)
    assert to_body == pytest.approx(1.0, abs=1e-9)
    # body -> GT: each box corner to its nearest GT point, at least the 1 cm offset
    assert to_gt > 1.0
    assert math.isnan(rgbd.chamfer(np.zeros((0, 3)), mesh.vertices, mesh.faces)[0])


# ---------------------------------------------------------------------------- rig and PNGs


def rig_json(width=64, height=48) -> dict:
    cam = {"model": "PINHOLE", "width": width, "height": height, "params": [50.0, 50.0, 31.5, 23.5]}
    colour = {"model": "PINHOLE", "width": 96, "height": 54, "params": [80.0, 80.0, 47.5, 26.5]}
    c2d = np.eye(4)
    c2d[0, 3] = -0.032
    return {
        "format": "hps-rgbd/1",
        "fps": 30.0,
        "start_time_s": 3.0,
        "depth_unit_m": 0.001,
        "cameras": {
            "b": {"depth_camera": cam, "colour_camera": colour, "colour_from_depth": c2d.tolist()},
            "a": {"depth_camera": cam, "colour_camera": colour, "colour_from_depth": c2d.tolist()},
        },
    }


def test_rig_json_reads(tmp_path):
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(rig_json()))
    rig = rgbd.load_rig(path)
    assert rig.names == ["a", "b"]  # sorted: the camera index of clouds.npz
    assert rig.fps == 30.0 and rig.depth_unit_m == 0.001
    np.testing.assert_allclose(rig.frame_times(3), [3.0, 3.0 + 1 / 30, 3.0 + 2 / 30])
    assert rig.cameras["a"].depth.width == 64 and rig.cameras["a"].colour_from_depth[0, 3] == -0.032


def _broken(change):
    data = rig_json()
    change(data)
    return data


@pytest.mark.parametrize(
    "data, problem",
    [
        ("{", "not valid JSON"),
        (_broken(lambda d: d.update(format="hps-rgbd/9")), "format must be"),
        (_broken(lambda d: d.update(fps=0)), "must be positive"),
        (_broken(lambda d: d.pop("depth_unit_m")), "depth_unit_m must be a number"),
        (_broken(lambda d: d.update(cameras={})), "cameras must be a non-empty object"),
        (_broken(lambda d: d["cameras"]["a"].pop("colour_camera")), "cameras.a lacks colour_camera"),
        (
            _broken(lambda d: d["cameras"]["a"]["depth_camera"].update(params=[1, 2])),
            "cameras.a.depth_camera is not a camera",
        ),
        (
            _broken(lambda d: d["cameras"]["a"]["depth_camera"].update(model="OPENCV_FISHEYE", params=[1] * 8)),
            "must be PINHOLE, OPENCV or FULL_OPENCV",
        ),
        (_broken(lambda d: d["cameras"]["b"].update(colour_from_depth=[[1, 0, 0], [0, 1, 0]])), "4x4"),
        (_broken(lambda d: d["cameras"]["b"].update(colour_from_depth=(2 * np.eye(4)).tolist())), "last row"),
        (
            _broken(lambda d: d["cameras"]["b"].update(colour_from_depth=np.diag([1, 1, -1, 1.0]).tolist())),
            "orthonormal and right-handed",
        ),
        (_broken(lambda d: d["cameras"].update({"../x": d["cameras"]["a"]})), "not a folder name"),
    ],
)
def test_bad_rig_json_names_the_file_and_the_problem(tmp_path, data, problem):
    path = tmp_path / "rig.json"
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    with pytest.raises(InputError, match=problem) as info:
        rgbd.load_rig(path)
    assert info.value.source == str(path)


def test_depth_png_validation(tmp_path):
    rig_path = tmp_path / "rig.json"
    rig_path.write_text(json.dumps(rig_json()))
    rig = rgbd.load_rig(rig_path)
    cam = rig.cameras["a"].depth
    for name in "ab":
        rig.depth_dir(name).mkdir(parents=True)
        for k in range(3):
            cv2.imwrite(str(rig.depth_dir(name) / f"{k:06d}.png"), np.full((48, 64), 1000 + k, np.uint16))
    frames = rgbd.capture_frames(rig)
    assert [p.name for p in frames["a"]] == ["000000.png", "000001.png", "000002.png"]
    assert rgbd.read_depth(frames["a"][2], cam)[0, 0] == 1002
    bad8 = tmp_path / "eight.png"
    cv2.imwrite(str(bad8), np.zeros((48, 64), np.uint8))
    with pytest.raises(InputError, match="16-bit single-channel") as info:
        rgbd.read_depth(bad8, cam)
    assert info.value.source == str(bad8)
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((40, 64), np.uint16))
    with pytest.raises(InputError, match="64x40, but the depth camera in rig.json is 64x48"):
        rgbd.read_depth(small, cam)
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not a png")
    with pytest.raises(InputError, match="not a readable PNG"):
        rgbd.read_depth(junk, cam)
    (rig.depth_dir("b") / "000002.png").unlink()
    with pytest.raises(InputError, match="2 depth frames, but .* has 3") as info:
        rgbd.capture_frames(rig)
    assert info.value.source == str(rig.depth_dir("b"))
    shutil.rmtree(rig.depth_dir("b"))
    with pytest.raises(InputError, match="depth folder does not exist"):
        rgbd.capture_frames(rig)


def test_corrections_validation(tmp_path):
    path = tmp_path / "corrections.json"
    path.write_text(
        json.dumps(
            {
                "a": {"translation_m": [0, 0.02, 0], "rotation_deg": [0, 0, 1.5]},
                "b": {"depth_to_world": np.eye(4).tolist()},
            }
        )
    )
    out = rgbd.read_corrections(path, ["a", "b"])
    np.testing.assert_allclose(out["a"]["rotation_deg"], [0, 0, 1.5])
    np.testing.assert_allclose(out["b"]["depth_to_world"], np.eye(4))
    for data, problem in [
        ({"c": {}}, "unknown camera 'c'"),
        ({"a": {"translation_m": [1, 2]}}, "3 numbers"),
        ({"a": {"shift": [1, 2, 3]}}, "unknown key"),
        ([1], "expected"),
        ({"a": {"depth_to_world": [[1]]}}, "4x4"),
    ]:
        path.write_text(json.dumps(data))
        with pytest.raises(InputError, match=problem):
            rgbd.read_corrections(path, ["a", "b"])


def test_rgbd_config_defaults():
    conf = RgbdSection()
    assert conf.tolerance_m == 0.03 and conf.cluster_eps_m == 0.12
    assert conf.icp_distances_m[0] > conf.icp_distances_m[-1] >= conf.final_icp_distances_m[-1]


def test_localization_failure_names_the_colour_file_and_the_reason(tmp_path):
    cam = rgbd_camera()
    colour = tmp_path / "colour.png"
    cv2.imwrite(str(colour), np.zeros((cam.colour.height, cam.colour.width, 3), np.uint8))
    with pytest.raises(InputError, match="could not localize.*too few matches.*corrections.json") as info:
        rgbd.register_camera(
            cam,
            np.zeros((10, 3)),
            np.zeros((10, 3)),
            RgbdSection(),
            localize=lambda rgb: (None, {"rejected": "too few matches", "inliers": 3}),
            colour_path=colour,
            log=lambda *_: None,
        )
    assert info.value.source == str(colour)


# ------------------------------------------------------------------- end to end: `hps gt`


def _rig_truth(root):
    data = json.loads((root / "gt" / "rgbd.json").read_text())
    return {n: np.asarray(c["depth_to_world"]) for n, c in data["cameras"].items()}


@pytest.fixture(scope="module")
def gt_capture(rgbd_capture, tmp_path_factory):
    """A copy of the Kinect capture, mapped (`hps map`) and registered (`hps gt register`)."""
    root = tmp_path_factory.mktemp("gt") / "capture"
    shutil.copytree(rgbd_capture, root, ignore=shutil.ignore_patterns("work"))
    result = run_hps("map", str(root))
    assert result.returncode == 0, result.stderr
    result = run_hps("gt", "register", str(root))
    assert result.returncode == 0, result.stderr
    return root


def _registration(root):
    return json.loads((root / "work" / "rgbd" / "registration.json").read_text())


@pytest.mark.slow
def test_registration_recovers_every_camera(gt_capture):
    reg = _registration(gt_capture)
    truth = _rig_truth(gt_capture)
    assert sorted(reg["cameras"]) == sorted(truth) and reg["inputs_digest"]
    for name, m in truth.items():
        cam = reg["cameras"][name]
        pos, rot = rgbd.pose_difference(np.asarray(cam["depth_to_world"]), m)
        assert pos < 0.01 and rot < 0.5, (name, pos, rot)
        stages = cam["stages"]
        assert stages["localize"]["source"] == "localizer" and stages["localize"]["inliers"] >= 30
        assert stages["correction"] is None
        for stage in ("icp", "final_icp"):
            assert stages[stage]["fitness"] > 0.9 and stages[stage]["rmse_m"] < 0.005
            assert stages[stage]["iterations"] >= 1
        # ICP improves on the localizer's pose
        loc = rgbd.pose_difference(np.asarray(stages["localize"]["depth_to_world"]), m)[0]
        assert pos <= loc + 1e-4


def _mask(root, name):
    with np.load(root / "gt" / "rgbd" / f"{name}_body_mask.npz") as z:
        if "mask" in z.files:
            return z["mask"]
        shape = tuple(z["shape"])
        return np.unpackbits(z["packed"], axis=-1, count=shape[-1]).astype(bool).reshape(shape)


@pytest.mark.slow
def test_cloud_recovers_the_body_points(gt_capture):
    result = run_hps("gt", "cloud", str(gt_capture))
    assert result.returncode == 0, result.stderr
    assert "ms per frame" in result.stdout + result.stderr
    out = gt_capture / "work" / "rgbd" / "clouds.npz"
    rig = rgbd.load_rig(gt_capture / "sensors" / "rgbd" / "rig.json")
    truth = json.loads((gt_capture / "gt" / "rgbd.json").read_text())
    with np.load(out) as z:
        clouds = {k: z[k] for k in z.files}
    frames = len(clouds["times_s"])
    np.testing.assert_allclose(clouds["times_s"], truth["frame_times_s"], atol=1e-6)
    assert clouds["offsets"].shape == (frames + 1,) and clouds["points"].dtype == np.float32
    assert list(clouds["camera_names"]) == rig.names
    assert (clouds["count_kept"] <= clouds["count_foreground"]).all()
    for c, name in enumerate(rig.names):
        mask = _mask(gt_capture, name)
        depth_paths = rgbd.list_depth_frames(rig.depth_dir(name))
        tp = fp = fn = 0
        for k in range(frames):
            sel = slice(clouds["offsets"][k], clouds["offsets"][k + 1])
            mine = np.zeros(mask[k].size, bool)
            mine[clouds["pixel"][sel][clouds["camera"][sel] == c]] = True
            valid = rgbd.read_depth(depth_paths[k], rig.cameras[name].depth).reshape(-1) > 0
            body = mask[k].reshape(-1) & valid
            tp += int((mine & body).sum())
            fp += int((mine & ~body).sum())
            fn += int((~mine & body).sum())
        precision, recall = tp / (tp + fp), tp / (tp + fn)
        assert precision >= 0.95 and recall >= 0.95, (name, precision, recall)
    # the points lie where the true poses put the masked pixels: the first frame's body points
    # of camera 0, unprojected with the true pose, match the cloud's
    sel = slice(clouds["offsets"][0], clouds["offsets"][1])
    ours = clouds["camera"][sel] == 0
    depth = rgbd.read_depth(rgbd.list_depth_frames(rig.depth_dir(rig.names[0]))[0], rig.cameras[rig.names[0]].depth)
    flat = depth.reshape(-1).astype(np.float32) * rig.depth_unit_m
    pix = clouds["pixel"][sel][ours]
    true_pts = rgbd.transform(
        rig.cameras[rig.names[0]].rays[pix] * flat[pix, None],
        np.asarray(truth["cameras"][rig.names[0]]["depth_to_world"]),
    )
    assert np.median(np.linalg.norm(true_pts - clouds["points"][sel][ours], axis=1)) < 0.01


def _light_copy(src, dst):
    """A capture folder whose scene and sensors are symbolic links to ``src``'s (read only),
    with its own work/ holding a copy of the database."""
    dst.mkdir(parents=True)
    for part in ("scene", "gt", "sensors"):
        (dst / part).symlink_to(src / part)
    shutil.copyfile(src / "capture.toml", dst / "capture.toml")
    (dst / "work").mkdir()
    shutil.copyfile(src / "work" / "database.h5", dst / "work" / "database.h5")
    return dst


@pytest.mark.slow
def test_correction_is_undone_by_the_final_icp_and_manual_init_works(gt_capture, tmp_path):
    root = _light_copy(gt_capture, tmp_path / "capture")
    truth = _rig_truth(root)
    names = sorted(truth)
    manual = rgbd.apply_correction(truth[names[2]], [0.04, -0.03, 0.02], [1.0, 1.5, -1.0])
    corrections = tmp_path / "corrections.json"
    corrections.write_text(
        json.dumps(
            {
                names[1]: {"translation_m": [0.03, -0.02, 0.01], "rotation_deg": [0.5, -0.5, 1.2]},
                names[2]: {"depth_to_world": manual.tolist()},
            }
        )
    )
    result = run_hps("gt", "register", str(root), "--corrections", str(corrections))
    assert result.returncode == 0, result.stderr
    reg = _registration(root)
    assert reg["corrections"] == str(corrections)
    for name in names:
        cam = reg["cameras"][name]
        pos, rot = rgbd.pose_difference(np.asarray(cam["depth_to_world"]), truth[name])
        assert pos < 0.01 and rot < 0.5, (name, pos, rot)
    corrected = reg["cameras"][names[1]]["stages"]["correction"]
    assert corrected["translation_m"] == [0.03, -0.02, 0.01]
    # the correction moved the camera away from the truth, and the final ICP brought it back
    assert rgbd.pose_difference(np.asarray(corrected["depth_to_world"]), truth[names[1]])[0] > 0.03
    assert reg["cameras"][names[2]]["stages"]["localize"]["source"] == "manual"
    assert reg["cameras"][names[0]]["stages"]["localize"]["source"] == "localizer"
    # a fitness below the bar: the registration fails, names the camera, and writes nothing
    out = root / "work" / "rgbd" / "registration.json"
    out.unlink()
    result = run_hps("gt", "register", str(root), "--set", "rgbd.min_fitness=0.9999")
    assert result.returncode == 2
    assert f"registration of {names[0]} failed" in result.stderr and "min_fitness" in result.stderr
    assert not out.exists()


def _shifted_result(root, shift):
    """The ground-truth motion moved by ``shift``, written as the hps_modified result."""
    with np.load(root / "gt" / "motion.npz") as z:
        pose, trans, times, fps, body = z["pose"], z["trans"], z["frame_times"], z["fps"], z["body_model"]
    path = root / "work" / "fit" / "modified" / "result.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        path,
        pose=pose,
        trans=trans + np.asarray(shift),
        body_model=body,
        fps=fps,
        frame_times=times,
        camera_offset_rotation=np.eye(3),
        camera_offset_translation=np.zeros(3),
    )
    return path


@pytest.mark.slow
def test_chamfer_of_the_ground_truth_is_small_and_a_shift_scores_worse(gt_capture):
    if not (gt_capture / "work" / "rgbd" / "clouds.npz").exists():
        assert run_hps("gt", "cloud", str(gt_capture)).returncode == 0
    _shifted_result(gt_capture, [0.05, 0.0, 0.0])
    result = run_hps("gt", "chamfer", str(gt_capture))
    assert result.returncode == 0, result.stderr
    assert "| gt |" in result.stdout and "| hps_modified |" in result.stdout
    report = json.loads((gt_capture / "work" / "rgbd" / "chamfer.json").read_text())
    assert sorted(report) == ["gt", "hps_modified"]
    gt, shifted = report["gt"], report["hps_modified"]
    frames = len(json.loads((gt_capture / "gt" / "rgbd.json").read_text())["frame_times_s"])
    assert gt["frames"] == frames and len(gt["per_frame"]["chamfer_cm"]) == frames
    assert gt["chamfer_cm"] < 1.0 and gt["gt_to_body_cm"] < 0.5
    assert gt["chamfer_cm"] == pytest.approx((gt["gt_to_body_cm"] + gt["body_to_gt_cm"]) / 2, abs=1e-3)
    # 5 cm off: every point moves up to 5 cm from the surface (less where the surface runs along the shift)
    assert 2.0 < shifted["gt_to_body_cm"] - gt["gt_to_body_cm"] < 5.5
    assert 1.5 < shifted["chamfer_cm"] - gt["chamfer_cm"] < 5.5


@pytest.mark.slow
def test_cli_up_to_date_and_bad_inputs(gt_capture, tmp_path):
    out = gt_capture / "work" / "rgbd" / "registration.json"
    before = out.stat().st_mtime_ns
    result = run_hps("gt", "register", str(gt_capture))
    assert result.returncode == 0 and "up to date" in result.stdout
    assert out.stat().st_mtime_ns == before
    result = run_hps("gt", "all", str(gt_capture))  # computes whatever an earlier test did not
    assert result.returncode == 0, result.stderr
    stamps = {p.name: p.stat().st_mtime_ns for p in (gt_capture / "work" / "rgbd").iterdir()}
    result = run_hps("gt", "all", str(gt_capture))
    assert result.returncode == 0 and result.stdout.count("up to date") == 3, result.stdout
    assert "| gt |" in result.stdout
    assert {p.name: p.stat().st_mtime_ns for p in (gt_capture / "work" / "rgbd").iterdir()} == stamps

    # no database
    bare = tmp_path / "bare"
    _light_copy(gt_capture, bare)
    (bare / "work" / "database.h5").unlink()
    result = run_hps("gt", "register", str(bare))
    assert result.returncode == 2 and "hps map" in result.stderr and "database.h5" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (bare / "work" / "rgbd").exists()
    # later steps before the earlier ones
    result = run_hps("gt", "cloud", str(bare))
    assert result.returncode == 2 and "hps gt register" in result.stderr
    result = run_hps("gt", "chamfer", str(bare))
    assert result.returncode == 2 and "hps gt cloud" in result.stderr
    # a broken rig.json
    broken = tmp_path / "broken"
    _light_copy(gt_capture, broken)
    (broken / "sensors").unlink()
    (broken / "sensors" / "rgbd").mkdir(parents=True)
    for cam in (gt_capture / "sensors" / "rgbd").iterdir():
        if cam.is_dir():
            (broken / "sensors" / "rgbd" / cam.name).symlink_to(cam)
    (broken / "sensors" / "rgbd" / "rig.json").write_text('{"format": "hps-rgbd/1", "fps": 30}')
    result = run_hps("gt", "all", str(broken))
    assert result.returncode == 2 and "rig.json" in result.stderr and "start_time_s" in result.stderr
    assert not (broken / "work" / "rgbd").exists()
    # a missing corrections file, a bad setting
    result = run_hps("gt", "register", str(gt_capture), "--corrections", str(tmp_path / "nope.json"))
    assert result.returncode == 2 and "nope.json" in result.stderr
    result = run_hps("gt", "cloud", str(gt_capture), "--set", "rgbd.cluster_eps_m=0")
    assert result.returncode == 2 and "rgbd.cluster_eps_m" in result.stderr
    # a changed setting redoes the step
    result = run_hps("gt", "cloud", str(gt_capture), "--set", "rgbd.min_samples=40")
    assert result.returncode == 0 and "up to date" not in result.stdout
    assert (gt_capture / "work" / "rgbd" / "clouds.npz").stat().st_mtime_ns != stamps["clouds.npz"]
