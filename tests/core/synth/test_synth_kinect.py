"""The synthetic Kinects (hps_core.synth.kinect): the files of the RGB-D contract, checked
against the ground truth by independent means (the scan, a fresh ray cast, the posed body)."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from hps_core.errors import InputError
from hps_core.geometry.camera import Camera

CAMS = ("kinect_0", "kinect_1", "kinect_2")
FRAMES, EMPTY = 15, 8  # the fixture's 0.5 s at 30 fps, and its empty-scene frames


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def _depth(root: Path, cam: str, k: int, empty: bool = False) -> np.ndarray:
    sub = "empty/depth" if empty else "depth"
    image = cv2.imread(str(root / "sensors" / "rgbd" / cam / sub / f"{k:06d}.png"), cv2.IMREAD_UNCHANGED)
    assert image is not None
    return image


def _video(path: Path) -> list[np.ndarray]:
    import av

    with av.open(str(path)) as c:
        return [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]


def _unproject(camera: Camera, depth_mm: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(N, 3) depth-camera points of (N, 2) integer pixels (depth along z)."""
    rays = camera.pixel_rays(pixels.astype(np.float64))
    z = depth_mm[pixels[:, 1], pixels[:, 0]].astype(np.float64) / 1000.0
    return rays / rays[:, 2:3] * z[:, None]


def _to_world(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ m[:3, :3].T + m[:3, 3]


@pytest.fixture(scope="module")
def truth(rgbd_capture):
    """Per camera: the cameras, true poses, and a fresh noise-free ray cast of the scene mesh
    (trimesh's Embree caster directly): z (H, W), cosine of incidence (H, W)."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    from hps_core.geometry.scene_io import load_scene

    root = rgbd_capture
    rig = _json(root / "sensors" / "rgbd" / "rig.json")
    gt = _json(root / "gt" / "rgbd.json")
    loaded = load_scene(root / "scene" / "mesh.glb")
    mesh = loaded.to_mesh() if hasattr(loaded, "to_mesh") else loaded.dump(concatenate=True)
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    ray = RayMeshIntersector(mesh)
    out = {"rig": rig, "gt": gt, "mesh": mesh, "cams": {}}
    for name in CAMS:
        dcam = Camera(**rig["cameras"][name]["depth_camera"])
        d2w = np.array(gt["cameras"][name]["depth_to_world"])
        u, v = np.meshgrid(np.arange(dcam.width), np.arange(dcam.height))
        rays = dcam.pixel_rays(np.stack([u.ravel(), v.ravel()], 1))
        dirs = rays @ d2w[:3, :3].T
        origin = np.tile(d2w[:3, 3], (len(dirs), 1))
        tri, idx, loc = ray.intersects_id(origin, dirs, multiple_hits=False, return_locations=True)
        z = np.full(len(dirs), np.inf)
        z[idx] = np.einsum("ij,ij->i", loc - origin[idx], dirs[idx]) * rays[idx, 2]
        cos = np.zeros(len(dirs))
        cos[idx] = np.abs(np.einsum("ij,ij->i", mesh.face_normals[tri], dirs[idx]))
        out["cams"][name] = {
            "depth": dcam,
            "colour": Camera(**rig["cameras"][name]["colour_camera"]),
            "d2w": d2w,
            "c2w": np.array(gt["cameras"][name]["colour_to_world"]),
            "c_from_d": np.array(rig["cameras"][name]["colour_from_depth"]),
            "z": z.reshape(dcam.height, dcam.width),
            "cos": cos.reshape(dcam.height, dcam.width),
            "empty": np.stack([_depth(root, name, k, empty=True) for k in range(EMPTY)]),
        }
    return out


@pytest.fixture(scope="module")
def scan(rgbd_capture):
    from scipy.spatial import cKDTree

    from hps_core.geometry.scene_field import read_ply_vertices

    props = read_ply_vertices(rgbd_capture / "scene" / "scan.ply")
    points = np.stack([props[k] for k in "xyz"], 1).astype(np.float64)
    normals = np.stack([props[k] for k in ("nx", "ny", "nz")], 1).astype(np.float64)
    return cKDTree(points), normals


@pytest.fixture(scope="module")
def bodies(rgbd_capture, anny_body, truth):
    """(N, V, 3) true posed body vertices at the depth frames' times."""
    from hps_core.imu.resample import resample_motion

    with np.load(rgbd_capture / "gt" / "motion.npz") as z:
        res = resample_motion(
            z["frame_times"],
            z["pose"].astype(np.float64),
            z["trans"].astype(np.float64),
            np.array(truth["gt"]["frame_times_s"]),
        )
    return anny_body.posed(res.pose, res.trans, np.arange(anny_body.num_vertices))[2].astype(np.float64)


def _masks(root: Path, cam: str) -> np.ndarray:
    with np.load(root / "gt" / "rgbd" / f"{cam}_body_mask.npz") as z:
        return z["mask"]


# --------------------------------------------------------------------------- the files


def test_files_follow_the_contract(rgbd_capture, truth):
    from hps_core.synth.kinect import PLACEMENT

    root = rgbd_capture
    rig, gt = truth["rig"], truth["gt"]
    assert rig["format"] == "hps-rgbd/1" and rig["fps"] == 30.0 and rig["depth_unit_m"] == 0.001
    assert sorted(rig["cameras"]) == list(CAMS) == sorted(gt["cameras"])
    times = np.array(gt["frame_times_s"])
    assert len(times) == FRAMES and times[0] == pytest.approx(rig["start_time_s"])
    np.testing.assert_allclose(np.diff(times), 1 / 30.0, atol=1e-9)
    with np.load(root / "gt" / "motion.npz") as z:
        t0, t1 = z["frame_times"][[0, -1]]
    assert t0 <= times[0] and times[-1] <= t1
    assert abs((times[0] + times[-1]) / 2 - (t0 + t1) / 2) < 0.01  # centred by default
    assert gt["start_time_s"] == rig["start_time_s"] and gt["window"] == 0  # the centred window has room
    assert gt["placement_tier"] == 0 and gt["placement"] == PLACEMENT
    for name in CAMS:
        c = rig["cameras"][name]
        d, col = c["depth_camera"], c["colour_camera"]
        assert (d["width"], d["height"], col["width"], col["height"]) == (640, 576, 1920, 1080)
        assert d["model"] in ("PINHOLE", "OPENCV") and col["model"] == "PINHOLE"
        dcam, ccam = Camera(**d), Camera(**col)
        assert dcam.params[0] == pytest.approx(504, rel=0.02) and ccam.params[0] == pytest.approx(915, rel=0.02)
        fov = np.degrees(2 * np.arctan([320 / dcam.params[0], 288 / dcam.params[1]]))
        np.testing.assert_allclose(fov, [65, 59], atol=1.5)
        assert ccam.params[2:4].tolist() == [959.5, 539.5] and ccam.params[0] == ccam.params[1]
        m = np.array(c["colour_from_depth"])
        assert m.shape == (4, 4) and np.allclose(m[3], [0, 0, 0, 1])
        np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.norm(m[:3, 3]) == pytest.approx(0.032, abs=0.004)
        tilt = np.degrees(np.arccos(np.clip(m[:3, :3][:, 2] @ [0, 0, 1], -1, 1)))
        assert tilt == pytest.approx(6.0, abs=0.6)
        assert m[1, 2] > 0  # the depth camera looks down against the colour camera (y down)
        cam_dir = root / "sensors" / "rgbd" / name
        assert len(list((cam_dir / "depth").glob("*.png"))) == FRAMES
        assert len(list((cam_dir / "empty" / "depth").glob("*.png"))) == EMPTY
        for k in (0, FRAMES - 1):
            image = _depth(root, name, k)
            assert image.dtype == np.uint16 and image.shape == (576, 640)
        empty = cv2.imread(str(cam_dir / "empty" / "colour.png"))
        assert empty.shape == (1080, 1920, 3)
        frames = _video(cam_dir / "colour.mp4")
        assert len(frames) == FRAMES and frames[0].shape == (1080, 1920, 3)
        mask = _masks(root, name)
        assert mask.dtype == bool and mask.shape == (FRAMES, 576, 640)
    assert not list((root / "sensors").glob(".rgbd*")) and not list((root / "gt").glob(".rgbd*"))


def test_colour_to_world_times_colour_from_depth_is_depth_to_world(truth):
    for name in CAMS:
        c = truth["cams"][name]
        np.testing.assert_allclose(c["c2w"] @ c["c_from_d"], c["d2w"], atol=1e-9)
        for m in (c["d2w"], c["c2w"]):
            np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-9)
            assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0)


# --------------------------------------------------------------------------- depth


def test_empty_depth_lies_on_the_scan(truth, scan):
    tree, _ = scan
    for name in CAMS:
        c = truth["cams"][name]
        depth = c["empty"][0]
        v, u = np.nonzero(depth)
        points = _to_world(c["d2w"], _unproject(c["depth"], depth, np.stack([u, v], 1)))
        dist, _ = tree.query(points)
        assert len(points) > 100_000
        assert np.median(dist) < 0.01, name
        assert np.percentile(dist, 95) < 0.02, name


def test_depth_noise_has_the_documented_sigma(truth):
    noise = truth["gt"]["noise"]
    assert (noise["sigma_base_mm"], noise["sigma_quadratic_mm_per_m2"]) == (1.0, 0.3)
    err, z_all = [], []
    for name in CAMS:
        c = truth["cams"][name]
        ok = (c["empty"] > 0) & np.isfinite(c["z"])[None]
        z = np.broadcast_to(c["z"], c["empty"].shape)[ok]
        err.append(c["empty"][ok].astype(np.float64) - z * 1000.0)
        z_all.append(z)
    err, z = np.concatenate(err), np.concatenate(z_all)
    sigma = np.sqrt((noise["sigma_base_mm"] + noise["sigma_quadratic_mm_per_m2"] * z**2) ** 2 + 1 / 12.0)
    r = err / sigma
    inlier = np.abs(r) < 8  # the flying pixels are at random depths
    assert np.mean(~inlier) < 0.001
    assert abs(np.mean(err[inlier])) < 0.1  # mm: no bias
    assert np.std(r[inlier]) == pytest.approx(1.0, abs=0.04)
    for lo, hi in ((0.3, 1.8), (1.8, 2.8), (2.8, 3.9)):  # the growth with distance, bin by bin
        sel = inlier & (z >= lo) & (z < hi)
        assert sel.sum() > 10_000, (lo, hi)
        assert np.std(r[sel]) == pytest.approx(1.0, abs=0.06), (lo, hi)
    # and a model without the quadratic term would not fit the far bin
    far = inlier & (z > 3.0)
    assert np.std(err[far]) > 1.8 * np.sqrt(1 + 1 / 12.0)


def _edge_band(z: np.ndarray, jump: float) -> np.ndarray:
    zz = np.where(np.isfinite(z), z, 1e3)
    h, w = z.shape
    p = np.pad(zz, 1, mode="edge")
    return np.any(
        [
            np.abs(p[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] - zz) > jump
            for dy in (-1, 0, 1)
            for dx in (-1, 0, 1)
            if dy or dx
        ],
        axis=0,
    )


def test_invalid_pixels_follow_the_noise_model(truth):
    noise = truth["gt"]["noise"]
    lo, hi = noise["range_m"]
    for name in CAMS:
        c = truth["cams"][name]
        z, cos = c["z"], c["cos"]
        predicted_invalid = (
            ~np.isfinite(z)
            | (z < lo)
            | (z > hi)
            | (cos < np.cos(np.radians(noise["max_incidence_deg"])))
            | _edge_band(z, noise["edge_jump_m"])
        )
        # the range test is on the noisy value: allow pixels within a few sigma of its ends
        near_end = np.isfinite(z) & ((np.abs(z - lo) < 0.005) | (np.abs(z - hi) < 0.02))
        zero = c["empty"] == 0
        wrong = c["empty"][:, predicted_invalid & ~near_end] > 0
        assert wrong.mean() < 3 * noise["flying_pixel_fraction"], name  # only flying pixels there
        dropout = zero[:, ~predicted_invalid & ~near_end].mean()
        assert dropout == pytest.approx(noise["dropout_fraction"], rel=0.25), name
        share = zero.mean()
        expected = predicted_invalid.mean() + (1 - predicted_invalid.mean()) * noise["dropout_fraction"]
        assert share == pytest.approx(expected, abs=0.01), name
        assert 0.005 < share < 0.8


def test_body_mask_pixels_lie_on_the_posed_body(rgbd_capture, truth, bodies, anny_body):
    from scipy.spatial import cKDTree
    from trimesh.triangles import closest_point

    faces = np.asarray(anny_body.faces)
    for name in CAMS:
        c = truth["cams"][name]
        masks = _masks(rgbd_capture, name)
        for k in (0, FRAMES // 2, FRAMES - 1):
            depth = _depth(rgbd_capture, name, k)
            v, u = np.nonzero(masks[k])
            assert (depth[v, u] > 0).all()
            points = _to_world(c["d2w"], _unproject(c["depth"], depth, np.stack([u, v], 1)))
            tris = bodies[k][faces]
            _, near = cKDTree(tris.mean(axis=1)).query(points, k=12)
            q = closest_point(tris[near.ravel()], np.repeat(points, 12, axis=0))
            dist = np.linalg.norm(q - np.repeat(points, 12, axis=0), axis=1).reshape(-1, 12).min(axis=1)
            assert np.median(dist) < 0.01, (name, k)
            assert np.percentile(dist, 90) < 0.02, (name, k)
            # the pixels left out of the mask are not on the body (the scene, or invalid)
            depth_empty = truth["cams"][name]["empty"][0].astype(np.float64)
            valid_other = (depth > 0) & ~masks[k] & (depth_empty > 0)
            assert np.median(np.abs(depth[valid_other] - depth_empty[valid_other])) < 10  # mm


def test_each_camera_sees_the_body_from_free_space(rgbd_capture, truth, bodies):
    from trimesh.triangles import closest_point

    from hps_core.synth.scene.layout import SceneLayout

    layout = SceneLayout.from_json((rgbd_capture / "gt" / "scene.json").read_text())
    mesh = truth["mesh"]
    tris = np.asarray(mesh.triangles)
    centre = bodies.mean(axis=(0, 1))
    room = [
        r for r in layout.rooms if r.box[0][0] <= centre[0] <= r.box[1][0] and r.box[0][1] <= centre[1] <= r.box[1][1]
    ]
    assert len(room) == 1
    (x0, y0), (x1, y1) = room[0].box
    azimuths = []
    for name in CAMS:
        counts = _masks(rgbd_capture, name).reshape(FRAMES, -1).sum(axis=1)
        assert counts.min() > 500, name
        eye = truth["cams"][name]["d2w"][:3, 3]
        assert x0 + 0.3 <= eye[0] <= x1 - 0.3 and y0 + 0.3 <= eye[1] <= y1 - 0.3, name
        clearance = np.linalg.norm(closest_point(tris, np.tile(eye, (len(tris), 1))) - eye, axis=1).min()
        assert clearance >= 0.3, name
        assert 1.5 <= eye[2] - room[0].floor_z <= 2.2
        assert 1.8 < np.linalg.norm(eye[:2] - centre[:2]) < 3.2
        axis = truth["cams"][name]["d2w"][:3, 2]
        to_body = centre - eye
        assert np.degrees(np.arccos(axis @ to_body / np.linalg.norm(to_body))) < 15  # looking at the subject
        azimuths.append(np.degrees(np.arctan2(*(eye[:2] - centre[:2])[::-1])))
    for i in range(3):
        for j in range(i + 1, 3):
            gap = abs(azimuths[i] - azimuths[j]) % 360
            assert min(gap, 360 - gap) >= 59.0


# --------------------------------------------------------------------------- registration criterion


def test_information_matrix_criterion():
    from hps_core.synth.kinect import information_matrix

    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-2, 2, (500, 2)), np.full(500, 2.0)]
    n_floor = np.tile([0.0, 0, 1], (500, 1))
    assert np.linalg.eigvalsh(information_matrix(floor, n_floor))[0] < 1e-9  # a plane alone slides
    wall = np.c_[np.full(500, 1.0), rng.uniform(-2, 2, (500, 2))]
    n_wall = np.tile([1.0, 0, 0], (500, 1))
    two = information_matrix(np.r_[floor, wall], np.r_[n_floor, n_wall])
    assert np.linalg.eigvalsh(two)[0] < 1e-9  # two planes: slides along their line
    side = np.c_[rng.uniform(-2, 2, 500), np.full(500, -1.5), rng.uniform(-2, 2, 500)]
    three = information_matrix(np.r_[floor, wall, side], np.r_[n_floor, n_wall, np.tile([0.0, 1, 0], (500, 1))])
    assert np.linalg.eigvalsh(three)[0] > 50


def test_chosen_views_constrain_icp(truth, scan):
    """Recomputed from the recorded empty depth with the scan's normals, not the mesh's."""
    from hps_core.synth.kinect import information_matrix

    tree, normals = scan
    for name in CAMS:
        c = truth["cams"][name]
        depth = c["empty"][0]
        v, u = np.nonzero(depth[::8, ::8])
        px = np.stack([u, v], 1) * 8
        local = _unproject(c["depth"], depth, px)
        _, idx = tree.query(_to_world(c["d2w"], local))
        n_cam = normals[idx] @ c["d2w"][:3, :3]
        info = information_matrix(local, n_cam)
        lam = np.linalg.eigvalsh(info)
        assert lam[0] / len(px) > 0.002, (name, lam[0] / len(px))
        recorded = truth["gt"]["cameras"][name]["placement"]["min_eigenvalue"]
        assert recorded > 0
        # the recorded value (a 16-pixel grid, the mesh's normals) agrees up to the grid density
        assert lam[0] == pytest.approx(4 * recorded, rel=0.5)


# --------------------------------------------------------------------------- colour


def test_body_shows_in_the_colour_video_where_the_mask_says(rgbd_capture, truth):
    for name in CAMS:
        c = truth["cams"][name]
        cam_dir = rgbd_capture / "sensors" / "rgbd" / name
        empty = cv2.cvtColor(cv2.imread(str(cam_dir / "empty" / "colour.png")), cv2.COLOR_BGR2RGB).astype(np.int32)
        frames = _video(cam_dir / "colour.mp4")
        masks = _masks(rgbd_capture, name)
        for k in (0, FRAMES - 1):
            depth = _depth(rgbd_capture, name, k)
            v, u = np.nonzero(masks[k])
            local = _unproject(c["depth"], depth, np.stack([u, v], 1))
            in_colour = local @ c["c_from_d"][:3, :3].T + c["c_from_d"][:3, 3]
            cu, cv_ = np.round(c["colour"].project(in_colour)).astype(int).T
            ok = (cu >= 0) & (cu < 1920) & (cv_ >= 0) & (cv_ < 1080)
            changed = (np.abs(frames[k].astype(np.int32) - empty).sum(axis=2) > 40).astype(np.uint8)
            # an opening drops the compression's thin ringing along the texture's sharp edges
            changed = cv2.morphologyEx(changed, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8)) > 0
            # the body is there (a clothing colour may come close to the floor's here and there) ...
            assert np.mean(changed[cv_[ok], cu[ok]]) > 0.8, (name, k)
            # ... and nowhere else: the rest of the frame is the empty scene, up to the video's compression
            near = np.zeros((1080, 1920), np.uint8)
            near[cv_[ok], cu[ok]] = 1
            near = cv2.dilate(near, np.ones((15, 15), np.uint8)) > 0
            assert np.mean(changed[near]) > 0.5 and np.mean(changed[~near]) < 0.001, (name, k)
            assert changed[~near].sum() < 0.05 * changed[near].sum(), (name, k)


def test_colour_camera_matches_the_blender_render(truth, rgbd_capture):
    """The plane boundaries of a ray cast through the colour camera fall on the render's
    edges at zero shift: the principal point and focal length agree with Blender's."""
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    mesh = truth["mesh"]
    name = CAMS[0]
    c = truth["cams"][name]
    cam = c["colour"]
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    dirs = cam.pixel_rays(np.stack([u.ravel(), v.ravel()], 1)) @ c["c2w"][:3, :3].T
    tri = RayMeshIntersector(mesh).intersects_first(np.tile(c["c2w"][:3, 3], (len(dirs), 1)), dirs)
    n = np.where(tri[:, None] >= 0, mesh.face_normals[np.maximum(tri, 0)], 0).reshape(cam.height, cam.width, 3)
    edges = (np.abs(np.diff(n, axis=1)).sum(-1) > 0.5)[:-1] | (np.abs(np.diff(n, axis=0)).sum(-1) > 0.5)[:, :-1]
    image = cv2.imread(str(rgbd_capture / "sensors" / "rgbd" / name / "empty" / "colour.png"), cv2.IMREAD_GRAYSCALE)
    g = cv2.GaussianBlur(image.astype(np.float32), (3, 3), 0)
    grad = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))[:-1, :-1]
    assert edges.sum() > 1000
    score = {(dx, dy): grad[np.roll(edges, (dy, dx), axis=(0, 1))].mean() for dx in range(-3, 4) for dy in range(-3, 4)}
    assert max(score, key=score.get) == (0, 0)
    assert score[(0, 0)] > 1.3 * np.median(list(score.values()))


# --------------------------------------------------------------------------- determinism, atomicity, bad input


class _GreyRenderer:
    """Every view one grey: the depth does not depend on the colour renders."""

    def pinhole_views(self, scene_file, cam_to_world, width, height, focal_px, **_):
        for _pose in cam_to_world:
            yield np.full((height, width, 3), 128, np.uint8)


@pytest.mark.slow
def test_same_seed_same_recording_and_a_crash_leaves_nothing(rgbd_capture, anny_body, tmp_path, monkeypatch):
    import hps_core.synth.kinect
    from hps_core.synth.kinect import write_kinects

    copy = tmp_path / "capture"
    shutil.copytree(rgbd_capture, copy, ignore=shutil.ignore_patterns("database", "work"))
    for f in (copy / "sensors" / "rgbd").rglob("000003.png"):
        f.unlink()  # the old recording must be replaced as a whole
    write_kinects(
        copy, seed=3, seconds=0.5, empty_frames=8, model=anny_body, log=lambda *_: None, renderer=_GreyRenderer()
    )
    for name in CAMS:
        for sub in ("depth", "empty/depth"):
            for k in (0, 3, 7):
                a = rgbd_capture / "sensors" / "rgbd" / name / sub / f"{k:06d}.png"
                assert (copy / "sensors" / "rgbd" / name / sub / f"{k:06d}.png").read_bytes() == a.read_bytes()
        np.testing.assert_array_equal(_masks(copy, name), _masks(rgbd_capture, name))
    assert _json(copy / "sensors" / "rgbd" / "rig.json") == _json(rgbd_capture / "sensors" / "rgbd" / "rig.json")
    assert _json(copy / "gt" / "rgbd.json") == _json(rgbd_capture / "gt" / "rgbd.json")

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    fresh = tmp_path / "fresh"
    for part in ("scene/mesh.glb", "scene/scan.ply", "gt/motion.npz", "gt/scene.json", "capture.toml"):
        (fresh / part).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(rgbd_capture / part, fresh / part)
    monkeypatch.setattr(hps_core.synth.kinect, "write_video", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        write_kinects(
            fresh, seed=3, seconds=0.2, empty_frames=2, model=anny_body, log=lambda *_: None, renderer=_GreyRenderer()
        )
    assert not (fresh / "sensors" / "rgbd").exists() and not (fresh / "gt" / "rgbd").exists()
    assert not (fresh / "gt" / "rgbd.json").exists()
    assert not list((fresh / "sensors").glob(".*")) and not list((fresh / "gt").glob(".*"))


def test_missing_motion_is_an_input_error(rgbd_capture, anny_body, tmp_path):
    from hps_core.synth.kinect import write_kinects

    for part in ("scene/mesh.glb", "scene/scan.ply", "gt/scene.json"):
        (tmp_path / part).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(rgbd_capture / part, tmp_path / part)
    with pytest.raises(InputError, match="motion.npz") as err:
        write_kinects(tmp_path, seed=0, model=anny_body, log=lambda *_: None)
    assert err.value.source.endswith(str(Path("gt") / "motion.npz"))
    assert not (tmp_path / "sensors").exists()


def test_window_outside_the_motion_is_an_input_error(rgbd_capture, anny_body, tmp_path):
    from hps_core.synth.kinect import write_kinects

    for part in ("scene/mesh.glb", "scene/scan.ply", "gt/scene.json", "gt/motion.npz"):
        (tmp_path / part).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(rgbd_capture / part, tmp_path / part)
    with pytest.raises(InputError, match="outside the motion"):
        write_kinects(tmp_path, seed=0, start_s=9.9, seconds=1.0, model=anny_body, log=lambda *_: None)


def test_synthesize_kinects_needs_render(tmp_path):
    from hps_core.synth.generate import synthesize

    with pytest.raises(InputError) as err:
        synthesize(tmp_path / "out", kinects=True, render=False, log=lambda *_: None)
    assert err.value.source == "--kinects"
    assert not (tmp_path / "out").exists()
