"""The evaluation metrics (hps_core.evaluation.metrics) on constructed motions with known answers,
and `hps evaluate` (hps_core.stages.evaluate) on a small constructed capture."""

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hps_core.evaluation import metrics

# -- the metric functions ------------------------------------------------------------------


def test_root_error_of_a_constant_offset_is_its_length():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(50, 3))
    assert metrics.root_error_m(gt + [0.3, 0.4, 0.0], gt) == pytest.approx(0.5, abs=1e-12)
    # Errors of 1, 2 and 3 m in three frames: the mean over frames.
    steps = np.array([[1.0, 0, 0], [0, 2.0, 0], [0, 0, -3.0]])
    assert metrics.root_error_m(gt[:3] + steps, gt[:3]) == pytest.approx(2.0, abs=1e-12)


def test_mpjpe_is_root_relative():
    rng = np.random.default_rng(1)
    gt = rng.normal(size=(20, 24, 3))
    # Any translation per frame, the same for every joint of the frame: nothing.
    moved = gt + rng.normal(size=(20, 1, 3))
    assert metrics.mpjpe_mm(moved, gt) == pytest.approx(0.0, abs=1e-9)
    # One joint (not the pelvis) off by 12 mm in every frame: 12 mm / 24 joints.
    one = gt.copy()
    one[:, 5] += [0.0, 0.012, 0.0]
    assert metrics.mpjpe_mm(one, gt) == pytest.approx(0.5, abs=1e-9)
    # The pelvis alone off by 24 mm: relative to it, the other 23 joints are all 24 mm off.
    pelvis = gt.copy()
    pelvis[:, 0] += [0.024, 0.0, 0.0]
    assert metrics.mpjpe_mm(pelvis, gt) == pytest.approx(23.0, abs=1e-9)


def _poses(rotations: np.ndarray, positions: np.ndarray) -> np.ndarray:
    poses = np.tile(np.eye(4), (len(rotations), 1, 1))
    poses[:, :3, :3] = rotations
    poses[:, :3, 3] = positions
    return poses


def test_head_camera_errors_are_mean_position_and_geodesic_angle():
    rng = np.random.default_rng(2)
    rot = Rotation.random(10, random_state=3).as_matrix()
    pos = rng.normal(size=(10, 3))
    gt = _poses(rot, pos)
    # Frames 0-4 turned by 4 degrees about the camera's own z, frames 5-9 by 8 degrees about
    # a world axis, positions off by 3 cm: means 0.03 m and 6 degrees.
    turned = np.concatenate(
        [
            rot[:5] @ Rotation.from_euler("z", 4, degrees=True).as_matrix(),
            Rotation.from_euler("x", 8, degrees=True).as_matrix() @ rot[5:],
        ]
    )
    est = _poses(turned, pos + [0.0, 0.0, 0.03])
    dpos, drot = metrics.head_camera_errors(est, gt)
    assert dpos == pytest.approx(0.03, abs=1e-12)
    assert drot == pytest.approx(6.0, abs=1e-6)
    assert metrics.head_camera_errors(gt, gt) == pytest.approx((0.0, 0.0), abs=1e-5)


def test_foot_skate_counts_horizontal_motion_in_contact_frame_pairs_only():
    frames = 5
    set_index = np.array([0, 0, 1, 1, 2, 2, 3, 3])
    v = np.zeros((frames, 8, 3))
    t = np.arange(frames)[:, None]
    v[:, 0:2, 0] = 0.01 * t  # set 0 slides 1 cm per frame in x ...
    v[:, 0:2, 2] = 0.05 * t  # ... and rises: vertical motion is not skate
    v[:, 4:6, 1] = 0.02 * t  # set 2 slides 2 cm per frame, but is never in contact in two frames running
    v[4, 6, :2] = [0.03, 0.0]  # set 3: one vertex moves 3 cm, the other 1 cm, between frames 3 and 4
    v[4, 7, :2] = [0.0, 0.01]
    contacts = np.zeros((frames, 4), bool)
    contacts[:, 0] = True  # 4 pairs of 1 cm
    contacts[:3, 1] = True  # 2 pairs of 0 (set 1 stands still)
    contacts[[0, 2, 4], 2] = True  # no pair
    contacts[3:, 3] = True  # 1 pair of (3 + 1) / 2 = 2 cm
    expected = (4 * 0.01 + 2 * 0.0 + 0.02) / 7
    assert metrics.foot_skate_m(v, set_index, contacts) == pytest.approx(expected, abs=1e-12)
    assert math.isnan(metrics.foot_skate_m(v, set_index, np.zeros((frames, 4), bool)))


def test_penetration_is_the_mean_depth_of_the_vertices_inside():
    sd = np.array(
        [
            [0.10, -0.02, -0.04],  # two inside: mean depth 3 cm
            [0.30, 0.20, 0.10],  # none inside: 0
            [-0.01, 0.50, 0.50],
        ]
    )  # one inside, 1 cm deep
    assert metrics.penetration_m(sd) == pytest.approx(0.04 / 3, abs=1e-12)
    assert metrics.penetration_m(np.abs(sd)) == 0.0


def test_jitter_is_the_third_derivative():
    fps = 30.0
    t = np.arange(40) / fps
    rng = np.random.default_rng(4)
    directions = rng.normal(size=(24, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    start = rng.normal(size=(24, 3))
    # Constant velocity plus constant acceleration: no jerk at all.
    smooth = start + (0.7 * t + 2.0 * t**2)[:, None, None] * directions
    assert metrics.jitter(smooth, fps) == pytest.approx(0.0, abs=1e-6)
    # x = a t^3 along each joint's direction: jerk 6a everywhere (finite differences of a cubic
    # are exact); half the joints cubic with a = 0.5, the others still: mean 3 / 2 m/s^3.
    cubic = smooth + (0.5 * t**3)[:, None, None] * directions
    cubic[:, 12:] = start[12:]
    assert metrics.jitter(cubic, fps) == pytest.approx(1.5, rel=1e-6)
    assert math.isnan(metrics.jitter(cubic[:3], fps))


# -- hps evaluate on a constructed capture -------------------------------------------------

FPS = 32.0  # a power of two: the test motion's samples are exact in float32
FRAMES = 40
OFFSET = np.array([0.1, 0.0, -0.05])  # hps_modified's root offset: its feet sink 5 cm into the floor
TILT_DEG = 10.0  # hps_modified's camera mount, turned about the camera's x axis
ELBOW = np.array([0.0, 0.0, np.pi / 2])  # imu_only bends the left elbow by 90 degrees


@pytest.fixture(scope="module")
def body():
    from hps_core.body.capsule import make_capsule_body

    return make_capsule_body()


def _gt_motion():
    """(pose, trans, contacts): the capsule body in its rest pose on a cubic path,
    x = 0.5 t^3 (jerk 3 m/s^3), y = t / 2, z = 0.95 (soles 5 mm above the floor)."""
    k = np.arange(FRAMES)
    pose = np.zeros((FRAMES, 24, 3), np.float32)
    trans = np.stack([0.5 * (k / FPS) ** 3, k / 64.0, np.full(FRAMES, 0.95)], axis=1).astype(np.float32)
    contacts = np.zeros((FRAMES, 5), bool)
    contacts[:, 0] = True  # the left heel all along, the right heel over the first 30 frames
    contacts[:30, 2] = True
    return pose, trans, contacts


def _expected_skate(trans):
    # A pure translation moves every vertex by the root's step.
    step = np.linalg.norm(np.diff(trans[:, :2].astype(np.float64), axis=0), axis=1)
    return (step.sum() + step[:29].sum()) / (len(step) + 29)


def _write_result(path, pose, trans, offset_rotation, offset_translation, body_model="capsule", **extra):
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        path,
        pose=np.asarray(pose, np.float32),
        trans=np.asarray(trans, np.float32),
        body_model=np.array(body_model),
        camera_offset_rotation=offset_rotation,
        camera_offset_translation=offset_translation,
        fps=np.float64(FPS),
        **extra,
    )


def _make_capture(root, body, gt=True, main=False, modified_frames=FRAMES, modified_model="capsule"):
    from hps_core.outputs import pose_to_json
    from hps_core.synth.generate import MOUNT_OFFSET, headcam_poses, mount_rotation
    from hps_core.synth.scene.scan import ply_bytes

    root.mkdir(parents=True, exist_ok=True)
    (root / "capture.toml").write_text(f'[capture]\nfps = {FPS}\n\n[body]\nmodel = "capsule"\n')
    # The floor z = 0 under the whole path (x up to 0.9 m, y up to 0.6 m), samples 5 mm apart,
    # normals up: the nearest sample is at most 3.5 mm off the foot of a query.
    gx, gy = np.meshgrid(np.arange(-0.6, 1.6, 0.005), np.arange(-0.6, 1.0, 0.005), indexing="ij")
    points = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    (root / "scene").mkdir(exist_ok=True)
    (root / "scene" / "scan.ply").write_bytes(ply_bytes(points, np.full((len(points), 3), 128, np.uint8), normals))

    pose, trans, contacts = _gt_motion()
    r_off, p_off = mount_rotation(), MOUNT_OFFSET
    if gt:
        (root / "gt").mkdir(exist_ok=True)
        np.savez(
            root / "gt" / "motion.npz",
            pose=pose,
            trans=trans,
            contacts=contacts,
            frame_times=np.arange(FRAMES) / FPS,
            fps=np.float64(FPS),
            body_model=np.array("capsule"),
        )
        cams = headcam_poses(body, pose, trans)
        (root / "gt" / "headcam_poses.json").write_text(
            json.dumps({str(k): pose_to_json(m, digits=8) for k, m in enumerate(cams)})
        )
    work = root / "work"
    bent = pose.copy()
    bent[:, 18] = ELBOW
    _write_result(work / "init.npz", pose, trans, r_off, p_off, imu_only_pose=bent, imu_only_trans=trans)
    tilted = r_off @ Rotation.from_euler("x", TILT_DEG, degrees=True).as_matrix()
    _write_result(
        work / "fit" / "modified" / "result.npz",
        pose[:modified_frames],
        (trans + OFFSET)[:modified_frames],
        tilted,
        p_off,
        body_model=modified_model,
    )
    if main:
        _write_result(work / "fit" / "main" / "result.npz", pose, trans, r_off, p_off)
    return root


def _outputs(root):
    return [root / "work" / f"metrics.{ext}" for ext in ("json", "md", "png")]


def test_evaluate_capture_known_answers(tmp_path, body):
    from hps_core.capture import Capture
    from hps_core.stages import evaluate

    root = _make_capture(tmp_path / "capture", body)
    out = evaluate.run_capture(Capture.open(root), log=lambda *a: None)
    assert out == root / "work" / "metrics.json"
    report = json.loads(out.read_text())
    assert set(report) == {"methods", "frames", "units", "notes"}
    assert report["frames"] == FRAMES
    assert set(report["methods"]) == {"imu_only", "camera_only", "hps_main", "hps_modified"}
    assert set(report["units"]) == set(evaluate.METRICS) and report["units"]["jitter"] == "m/s^3"
    for values in report["methods"].values():
        assert set(values) == set(evaluate.METRICS)
    assert report["notes"]["missing"] == ["hps_main"]
    assert all(v is None for v in report["methods"]["hps_main"].values())

    _, trans, _ = _gt_motion()
    skate = _expected_skate(trans)
    approx = lambda x: pytest.approx(x, abs=2e-4)  # noqa: E731 - 4 decimals kept, float32 skinning
    exact = report["methods"]["camera_only"]  # the ground truth itself
    assert exact["root_error_m"] == 0.0 and exact["mpjpe_mm"] == 0.0
    assert exact["head_pos_error_m"] == approx(0.0) and exact["head_rot_error_deg"] == pytest.approx(0.0, abs=2e-3)
    assert exact["foot_skate_m"] == approx(skate) and exact["penetration_m"] == 0.0
    assert exact["jitter"] == pytest.approx(3.0, abs=1e-3)
    # The ground truth's own plausibility: the same as the method that is the ground truth.
    assert report["notes"]["ground_truth"] == {k: exact[k] for k in ("foot_skate_m", "penetration_m", "jitter")}

    imu = report["methods"]["imu_only"]  # the left forearm turned by 90 degrees about the elbow
    bent_mm = 1000 * 2 * np.sin(np.pi / 4) * (0.25 + 0.33) / 24  # wrist 25 cm, hand 33 cm from the elbow
    assert imu["mpjpe_mm"] == pytest.approx(bent_mm, abs=0.01)
    assert imu["root_error_m"] == 0.0 and imu["head_pos_error_m"] == approx(0.0)

    mod = report["methods"]["hps_modified"]
    assert mod["root_error_m"] == approx(np.linalg.norm(OFFSET))
    assert mod["head_pos_error_m"] == approx(np.linalg.norm(OFFSET))  # a translation moves the camera as much
    assert mod["head_rot_error_deg"] == pytest.approx(TILT_DEG, abs=2e-3)
    assert mod["mpjpe_mm"] == 0.0 and mod["jitter"] == pytest.approx(3.0, abs=1e-3)
    assert mod["foot_skate_m"] == approx(skate)
    # Rest pose, sunk 5 cm: every vertex below 5 cm in the rest mesh is inside, as deep as it is below.
    z = body.rest_vertices[:, 2] - 0.05
    assert mod["penetration_m"] == pytest.approx(float(np.mean(-z[z < 0])), abs=1e-3)
    assert mod["penetration_m"] > 0.01

    md = (root / "work" / "metrics.md").read_text()
    assert "| method |" in md and "MPJPE (mm)" in md and "jitter (m/s³)" in md
    rows = [line for line in md.splitlines() if line.startswith("| hps_")]
    assert [r.split("|")[1].strip() for r in rows] == ["hps_main", "hps_modified"]
    assert "missing" in rows[0] and f"{mod['root_error_m']:g}" in rows[1]
    assert "| *ground truth* | — |" in md
    png = (root / "work" / "metrics.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_evaluate_skips_when_up_to_date_and_redoes_when_a_fit_appears(tmp_path, body):
    from hps_core.capture import Capture
    from hps_core.stages import evaluate

    root = _make_capture(tmp_path / "capture", body)
    messages = []
    evaluate.run_capture(Capture.open(root), log=messages.append)
    first = (root / "work" / "metrics.json").stat().st_mtime_ns
    messages.clear()
    evaluate.run_capture(Capture.open(root), log=messages.append)
    assert any("up to date" in m for m in messages)
    assert (root / "work" / "metrics.json").stat().st_mtime_ns == first
    # The main fit appears: no input changed, but there is one more method to evaluate.
    pose, trans, _ = _gt_motion()
    from hps_core.synth.generate import MOUNT_OFFSET, mount_rotation

    _write_result(root / "work" / "fit" / "main" / "result.npz", pose, trans, mount_rotation(), MOUNT_OFFSET)
    evaluate.run_capture(Capture.open(root), log=lambda *a: None)
    report = json.loads((root / "work" / "metrics.json").read_text())
    assert report["notes"]["missing"] == []
    assert report["methods"]["hps_main"]["root_error_m"] == 0.0


def test_evaluate_penetration_on_a_frame_subsample(tmp_path, body, monkeypatch):
    from hps_core.stages import evaluate

    monkeypatch.setattr(evaluate, "MAX_PENETRATION_FRAMES", 15)  # 40 frames: every 3rd, 14 frames
    assert evaluate.penetration_step(FRAMES) == 3
    root = _make_capture(tmp_path / "capture", body)
    from hps_core.config import BodySection

    report = evaluate.evaluate(
        root / "gt", root / "scene" / "scan.ply", root / "work", BodySection(model="capsule"), log=lambda *a: None
    )
    assert "14 of 40" in report["notes"]["penetration_frames"]
    z = body.rest_vertices[:, 2] - 0.05
    assert report["methods"]["hps_modified"]["penetration_m"] == pytest.approx(float(np.mean(-z[z < 0])), abs=1e-3)
    assert not any(p.exists() for p in _outputs(root))  # evaluate() writes nothing


@pytest.mark.parametrize("case", ["no_gt", "frames", "body_model"])
def test_evaluate_bad_input_names_the_file_and_writes_nothing(tmp_path, body, case):
    from hps_core.capture import Capture
    from hps_core.errors import InputError
    from hps_core.stages import evaluate

    kwargs = {
        "no_gt": dict(gt=False),
        "frames": dict(modified_frames=FRAMES - 1),
        "body_model": dict(modified_model="anny"),
    }[case]
    root = _make_capture(tmp_path / "capture", body, **kwargs)
    with pytest.raises(InputError) as err:
        evaluate.run_capture(Capture.open(root), log=lambda *a: None)
    expected = {
        "no_gt": "gt/motion.npz",
        "frames": "work/fit/modified/result.npz",
        "body_model": "work/fit/modified/result.npz",
    }[case]
    assert err.value.source.endswith(expected)
    problem = {"no_gt": "no ground truth", "frames": f"{FRAMES - 1} frames", "body_model": "anny"}[case]
    assert problem in err.value.problem
    assert not any(p.exists() for p in _outputs(root))


def test_scan_distance_is_exact_near_the_scan_and_outside_beyond(tmp_path, body):
    from hps_core.geometry.scene_field import load_scan_with_normals
    from hps_core.stages.evaluate import NEAR_M, ScanDistance

    root = _make_capture(tmp_path / "capture", body)
    surface = ScanDistance(*load_scan_with_normals(root / "scene" / "scan.ply"))
    # Over the floor, at a sample (0.3, 0.2) and between samples (0.3025, 0.2025: 3.5 mm off).
    query = np.array(
        [
            [0.3, 0.2, 0.02],
            [0.3, 0.2, -0.05],
            [0.3025, 0.2025, -0.08],
            [0.3, 0.2, -0.3],
            [0.3, 0.2, 1.5],
            [0.3, 0.2, NEAR_M + 0.01],
        ]
    )
    sd = surface.signed_distance(query)
    assert sd[:2] == pytest.approx([0.02, -0.05], abs=1e-6)
    assert sd[2] == pytest.approx(-np.hypot(0.08, 0.0025 * np.sqrt(2)), abs=1e-6)
    assert np.isinf(sd[3:]).all() and (sd[3:] > 0).all()  # beyond NEAR_M of every sample: outside


def test_evaluate_results_that_stop_short_on_the_ground_truths_clock(tmp_path, body):
    from hps_core.capture import Capture
    from hps_core.errors import InputError
    from hps_core.stages import evaluate

    root = _make_capture(tmp_path / "capture", body)
    short = FRAMES - 3  # the IMU recording ended before the ground truth's last 3 frames
    for rel in ("init.npz", "fit/modified/result.npz"):
        path = root / "work" / rel
        with np.load(path) as z:
            arrays = {k: (z[k][:short] if z[k].ndim and len(z[k]) == FRAMES else z[k]) for k in z.files}
        np.savez(path, frame_times=np.arange(short) / FPS, **arrays)
    evaluate.run_capture(Capture.open(root), log=lambda *a: None)
    report = json.loads((root / "work" / "metrics.json").read_text())
    assert report["frames"] == short and f"{short} of" in report["notes"]["frames"]
    assert report["methods"]["hps_modified"]["root_error_m"] == pytest.approx(np.linalg.norm(OFFSET), abs=2e-4)
    _, trans, _ = _gt_motion()
    step = np.linalg.norm(np.diff(trans[:short, :2].astype(np.float64), axis=0), axis=1)
    assert report["methods"]["camera_only"]["foot_skate_m"] == pytest.approx(
        (step.sum() + step[:29].sum()) / (len(step) + 29), abs=2e-5
    )
    # The same count on another clock (half a frame late) is not the ground truth's frames.
    path = root / "work" / "fit" / "modified" / "result.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "frame_times"}
    np.savez(path, frame_times=(np.arange(short) + 0.5) / FPS, **arrays)
    with pytest.raises(InputError) as err:
        evaluate.run_capture(Capture.open(root), log=lambda *a: None)
    assert err.value.source.endswith("work/fit/modified/result.npz") and "frame_times" in err.value.problem


def test_evaluate_results_that_run_past_the_ground_truth(tmp_path, body):
    """A capture without video whose suit recorded on after the ground truth's last frame
    (a hard synthetic capture): the results are cut to the ground truth's frames."""
    from hps_core.capture import Capture
    from hps_core.stages import evaluate

    root = _make_capture(tmp_path / "capture", body)
    extra = 5
    for rel in ("init.npz", "fit/modified/result.npz"):
        path = root / "work" / rel
        with np.load(path) as z:
            arrays = {
                k: (np.concatenate([z[k], z[k][-extra:]]) if z[k].ndim and len(z[k]) == FRAMES else z[k])
                for k in z.files
            }
        np.savez(path, frame_times=np.arange(FRAMES + extra) / FPS, **arrays)
    evaluate.run_capture(Capture.open(root), log=lambda *a: None)
    report = json.loads((root / "work" / "metrics.json").read_text())
    assert report["frames"] == FRAMES
    assert report["methods"]["hps_modified"]["root_error_m"] == pytest.approx(np.linalg.norm(OFFSET), abs=2e-4)
