"""``hps calibrate``: OpenCV's own reference calibration reproduced on its real photos,
the true camera recovered from synthetic photos and video, bad views rejected with a
reason, and bad input refused with one line and no output."""

import inspect
import json
from fractions import Fraction

import cv2
import numpy as np
import pytest
from helpers import real_file, run_hps

from hps_core import cli
from hps_core.calibration import checkerboard as cal
from hps_core.config import CalibrateSection
from hps_core.errors import InputError
from hps_core.geometry.camera import PARAM_COUNT, Camera, gopro_like
from hps_core.stages.calibrate import run_calibrate
from hps_core.synth.checkerboard import random_board_poses, render_checkerboard
from hps_core.synth.headcam import write_video

COLS, ROWS, SQUARE = 9, 6, 0.025
QUIET = {"log": lambda message: None, "progress": lambda message: None}


# --- OpenCV's sample set: 13 photos of a 9x6 board, and the sample's calibration of them -------------


@pytest.fixture(scope="module")
def reference():
    """The folder of OpenCV's left*.jpg and its left_intrinsics.yml, read with cv2.FileStorage."""
    path = real_file("opencv_calib_left/left_intrinsics.yml")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        ref = {
            "K": fs.getNode("camera_matrix").mat(),
            "dist": fs.getNode("distortion_coefficients").mat().ravel(),
            "rms": fs.getNode("avg_reprojection_error").real(),
            "flags": int(fs.getNode("flags").real()),
            "size": (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real())),
            "board": (int(fs.getNode("board_width").real()), int(fs.getNode("board_height").real())),
            "square": fs.getNode("square_size").real(),
            "nframes": int(fs.getNode("nframes").real()),
            "per_view": fs.getNode("per_view_reprojection_errors").mat().ravel(),
        }
    finally:
        fs.release()
    return path.parent, ref


def _reference_conf(ref: dict, **overrides) -> dict:
    # The yml's flags are CALIB_FIX_ASPECT_RATIO and nothing else we would have to match:
    # five distortion coefficients (k3 free) is FULL_OPENCV's solve.
    assert ref["flags"] == cv2.CALIB_FIX_ASPECT_RATIO
    assert ref["dist"].shape == (5,)
    return cal.options(model="FULL_OPENCV", fix_aspect_ratio=True, **overrides)


def test_opencv_sample_settings_reproduce_the_reference_yml(reference):
    """With the OpenCV sample's corner refinement (11-pixel half-window, stopping at 0.1 px
    moves) and without rejection, the solve is the sample's to a hundredth of a pixel."""
    folder, ref = reference
    assert ref["board"] == (COLS, ROWS) and ref["square"] == pytest.approx(SQUARE)
    conf = _reference_conf(ref, subpix_window=11, subpix_eps=0.1, reject_factor=np.inf)
    views, rejected, size = cal.image_views(folder, COLS, ROWS, conf, progress=lambda m: None)
    assert size == ref["size"] and len(views) == ref["nframes"] and not rejected
    rms, K, dist, per_view, used, dropped = cal.calibrate_views(views, size, COLS, ROWS, ref["square"], conf)
    assert not dropped
    got = [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
    want = [ref["K"][0, 0], ref["K"][1, 1], ref["K"][0, 2], ref["K"][1, 2]]
    np.testing.assert_allclose(got, want, atol=0.05)  # pixels
    assert rms == pytest.approx(ref["rms"], abs=0.002)
    np.testing.assert_allclose(dist, ref["dist"], atol=0.003)
    np.testing.assert_allclose(per_view, ref["per_view"], atol=0.01)


def test_rejection_drops_the_view_the_sample_kept(reference):
    """The sample's large window drags the outer corners of left02.jpg (thin board margin)
    by up to 6 px; per-view RMS 1.18 px against a median of 0.19. Rejection drops it."""
    folder, ref = reference
    conf = _reference_conf(ref, subpix_window=11, subpix_eps=0.1)
    views, _, size = cal.image_views(folder, COLS, ROWS, conf, progress=lambda m: None)
    _, _, _, per_view, used, dropped = cal.calibrate_views(views, size, COLS, ROWS, SQUARE, conf)
    assert [name for name, _ in dropped] == ["left02.jpg"]
    assert "reprojection RMS 1.18 px > 1.00 px" in dropped[0][1]
    assert len(used) == ref["nframes"] - 1 and per_view.max() < 0.5


def test_default_refinement_fits_the_real_set_twice_as_well(reference):
    """The default window (0.3 of the corner spacing) halves the reference's RMS, keeps every
    view under 0.25 px, and lands within 0.6 % of the reference focal length (whose left02
    corners were off)."""
    folder, ref = reference
    conf = _reference_conf(ref)
    views, rejected, size = cal.image_views(folder, COLS, ROWS, conf, progress=lambda m: None)
    rms, K, dist, per_view, used, dropped = cal.calibrate_views(views, size, COLS, ROWS, SQUARE, conf)
    assert not rejected and not dropped
    assert rms < 0.2 < ref["rms"] / 1.9
    assert per_view.max() < 0.25
    assert K[0, 0] == pytest.approx(ref["K"][0, 0], rel=0.006)
    np.testing.assert_allclose(K[:2, 2], ref["K"][:2, 2], atol=2.0)


def test_default_opencv_model_on_the_real_set(reference, tmp_path):
    folder, ref = reference
    out = tmp_path / "camera.json"
    camera = run_calibrate(out, images=folder, board="9x6", square=0.025, **QUIET)
    back = Camera.load(out)
    assert (back.model, back.width, back.height) == ("OPENCV", 640, 480) and len(back.params) == 8
    np.testing.assert_array_equal(back.params, camera.params)
    assert back.extra["rms_px"] < 0.5
    assert back.extra["flags"] == ["CALIB_FIX_K3"]
    assert back.extra["board"] == {"cols": 9, "rows": 6, "square_m": 0.025}
    assert back.extra["rejected"] == []
    assert [v["image"] for v in back.extra["per_view"]][:2] == ["left01.jpg", "left02.jpg"]
    assert len(back.extra["per_view"]) == 13
    fx, fy = back.params[:2]
    assert fx == pytest.approx(fy, rel=0.002) and fx == pytest.approx(ref["K"][0, 0], rel=0.01)
    assert -0.35 < back.params[4] < -0.2  # k1: the barrel distortion is plain in the photos


@pytest.mark.skipif("FULL_OPENCV" not in PARAM_COUNT, reason="camera.json has no FULL_OPENCV model yet")
def test_full_opencv_output(reference, tmp_path):
    folder, ref = reference
    out = tmp_path / "camera.json"
    run_calibrate(
        out,
        images=folder,
        board="9x6",
        square=0.025,
        conf=cal.options(model="FULL_OPENCV", fix_aspect_ratio=True),
        **QUIET,
    )
    data = json.loads(out.read_text())
    assert data["model"] == "FULL_OPENCV" and len(data["params"]) == 12
    fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6 = data["params"]
    assert fx == fy and (k4, k5, k6) == (0, 0, 0) and k3 != 0
    assert data["flags"] == ["CALIB_FIX_ASPECT_RATIO"]


def test_pinhole_and_zero_tangent_flags(reference):
    folder, _ = reference
    camera = cal.calibrate(folder, None, "9x6", 0.025, cal.options(zero_tangent=True), **QUIET)
    assert camera.params[6:].tolist() == [0.0, 0.0]
    assert camera.extra["flags"] == ["CALIB_ZERO_TANGENT_DIST", "CALIB_FIX_K3"]
    pinhole = cal.calibrate(folder, None, "9x6", 0.025, cal.options(model="PINHOLE", reject_factor=np.inf), **QUIET)
    assert pinhole.model == "PINHOLE" and len(pinhole.params) == 4
    assert pinhole.extra["rms_px"] > 1.0  # no distortion model for a lens with k1 = -0.29


# --- synthetic photos of a known camera --------------------------------------------------------------


@pytest.fixture(scope="module")
def synth():
    """A GoPro-like 480x270 camera and 14 photos of a 9x6 board, (270, 480) uint8 each."""
    camera = gopro_like(480, 270)
    rng = np.random.default_rng(4)
    poses = random_board_poses(camera, COLS, ROWS, SQUARE, 14, rng, distance=(1.0, 2.0))
    images = [render_checkerboard(camera, r, t, COLS, ROWS, SQUARE, supersample=2, rng=rng) for r, t in poses]
    return camera, images


def _write_images(folder, images):
    folder.mkdir(parents=True, exist_ok=True)
    for i, image in enumerate(images):
        cv2.imwrite(str(folder / f"view{i:02d}.png"), image)
    return folder


def _assert_recovers(camera: Camera, truth: Camera):
    np.testing.assert_allclose(camera.params[:2], truth.params[:2], rtol=0.005)
    np.testing.assert_allclose(camera.params[2:4], truth.params[2:4], atol=1.0)  # pixels
    np.testing.assert_allclose(camera.params[4:6], truth.params[4:6], atol=0.01)  # k1, k2
    np.testing.assert_allclose(camera.params[6:8], truth.params[6:8], atol=0.002)  # p1, p2


def test_photos_recover_the_true_camera(synth, tmp_path):
    truth, images = synth
    folder = _write_images(tmp_path / "photos", images)
    camera = cal.calibrate(folder, None, "9x6", SQUARE, **QUIET)
    assert camera.extra["rms_px"] < 0.3
    _assert_recovers(camera, truth)


def _warp(image: np.ndarray, amplitude: float = 2.5, period: float = 40.0) -> np.ndarray:
    """The image bent by a wave, as a board printed on a crumpled sheet would be."""
    h, w = image.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(
        image,
        u + amplitude * np.sin(2 * np.pi * v / period),
        v + amplitude * np.sin(2 * np.pi * u / period),
        cv2.INTER_LINEAR,
    )


def test_bad_views_are_rejected_with_a_reason(synth, tmp_path):
    truth, images = synth
    folder = _write_images(tmp_path / "photos", images)
    cv2.imwrite(str(folder / "blank.png"), np.full_like(images[0], 90))
    covered = images[1].copy()
    h, w = covered.shape
    covered[:, w // 3 : w // 2] = 90  # a hand across the board
    cv2.imwrite(str(folder / "covered.png"), covered)
    cv2.imwrite(str(folder / "warped.png"), _warp(images[2]))
    camera = cal.calibrate(folder, None, "9x6", SQUARE, **QUIET)
    reasons = {r["image"]: r["reason"] for r in camera.extra["rejected"]}
    assert reasons["blank.png"] == "board not found"
    assert reasons["covered.png"] == "board not found"
    assert reasons["warped.png"].startswith("reprojection RMS")
    assert {v["image"] for v in camera.extra["per_view"]}.isdisjoint(reasons)
    _assert_recovers(camera, truth)


def test_a_corrupted_view_is_dropped_and_too_few_views_is_an_error(synth):
    truth, images = synth
    conf = cal.options()
    views = [v for v, _ in (cal.find_view(image, f"v{i}", COLS, ROWS, conf) for i, image in enumerate(images)) if v]
    bad = cal.View(
        "bad",
        views[0].points + np.random.default_rng(0).normal(0, 3, views[0].points.shape).astype(np.float32),
        views[0].ids,
    )
    _, _, _, per_view, used, dropped = cal.calibrate_views([bad, *views], (480, 270), COLS, ROWS, SQUARE, conf)
    assert [name for name, _ in dropped] == ["bad"] and len(used) == len(views)
    with pytest.raises(InputError, match="only 4 usable view"):
        cal.calibrate_views(views[:4], (480, 270), COLS, ROWS, SQUARE, conf, source="photos")


def test_corners_at_the_image_border_are_dropped(synth):
    """cornerSubPix pads the image by repeating its edge, so a corner whose window leaves the
    image is dropped; a view left with too few corners is rejected."""
    _, images = synth
    conf = cal.options(subpix_window=11)
    cut = int(cal.detect_board(images[0], COLS, ROWS)[:, 0].min()) - 9  # leftmost corners 9 px from the edge
    cropped = np.ascontiguousarray(images[0][:, cut:])
    view, reason = cal.find_view(cropped, "cropped", COLS, ROWS, conf)
    assert reason is None and 0 < COLS * ROWS - len(view.ids) <= ROWS
    assert (view.points[:, 0] >= 11).all()
    view, reason = cal.find_view(cropped, "cropped", COLS, ROWS, {**conf, "min_corner_fraction": 1.0})
    assert (
        view is None
        and reason.startswith("too few corners")
        and reason.endswith(f"of {COLS * ROWS} away from the image border")
    )


def test_edge_blur_measures_the_blur(synth):
    _, images = synth
    view, _ = cal.find_view(images[0], "v", COLS, ROWS, cal.options())
    sharp = cal.edge_blur(images[0], view.points, COLS, ROWS)
    blurred = cal.edge_blur(cv2.GaussianBlur(images[0], (0, 0), 2.0), view.points, COLS, ROWS)
    assert sharp < 0.8 and blurred == pytest.approx(2.0, rel=0.25)


def test_video_recovers_the_true_camera(synth, tmp_path):
    """Each photo held for three frames, blank frames between, and one blurred frame: the
    repeats are near-duplicates, the blurred one is skipped, and a downscaled detection
    refined at full resolution still gives the camera back."""
    truth, images = synth
    frames = []
    for i, image in enumerate(images):
        frames += [image] * 3
        if i % 4 == 0:
            frames.append(np.full_like(image, 90))
    frames.append(cv2.GaussianBlur(images[0], (0, 0), 2.0))
    video = tmp_path / "board.mp4"
    write_video(video, (np.repeat(f[..., None], 3, axis=2) for f in frames), Fraction(30))
    shown = []
    conf = cal.options(max_views=10, stride=1, detect_max_side=400)
    camera = cal.calibrate(None, video, "9x6", SQUARE, conf, log=lambda m: None, progress=shown.append)
    assert shown and shown[-1] == ""  # progress was shown, and cleared at the end
    reasons = [r["reason"] for r in camera.extra["rejected"]]
    assert any(r.startswith("near-duplicate of frame") for r in reasons)
    assert any(r.startswith("blurry") for r in reasons)
    assert "board not found" in reasons
    assert len(camera.extra["per_view"]) <= 10
    assert len(camera.extra["per_view"]) + len(reasons) == len(frames)  # every frame accounted for
    _assert_recovers(camera, truth)


def test_select_views_prefers_coverage(synth):
    truth, images = synth
    conf = cal.options()
    views = [v for v, _ in (cal.find_view(image, f"v{i}", COLS, ROWS, conf) for i, image in enumerate(images)) if v]
    twins = views + [cal.View(v.name + "-again", v.points + 0.5, v.ids) for v in views[:3]]
    chosen, reasons = cal.select_views(twins, np.full(len(twins), 0.5), COLS, ROWS, 480, 270, 6, duplicate_px=10)
    assert len(chosen) == 6
    assert sum(r.startswith("near-duplicate") for r in reasons.values()) == 3
    assert len(chosen) + len(reasons) == len(twins)

    # The chosen boards reach further into the image than the same number of the first views.
    def reach(ids):
        pts = np.concatenate([twins[i].points for i in ids])
        return np.ptp(pts[:, 0]) * np.ptp(pts[:, 1])

    assert reach(chosen) >= reach(range(6))


# --- bad input ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("text", ["9by6", "9x", "2x6", "x"])
def test_bad_board_strings(text):
    with pytest.raises(InputError, match="--board"):
        cal.parse_board(text)
    assert cal.parse_board("9x6") == (9, 6) and cal.parse_board("7X5") == (7, 5)


def test_bad_input_is_an_input_error_naming_the_file(synth, tmp_path):
    _, images = synth
    with pytest.raises(InputError, match="image folder does not exist"):
        cal.calibrate(tmp_path / "nowhere", None, "9x6", SQUARE, **QUIET)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="holds no images"):
        cal.calibrate(tmp_path / "empty", None, "9x6", SQUARE, **QUIET)
    mixed = _write_images(tmp_path / "mixed", images[:2])
    cv2.imwrite(str(mixed / "view99.png"), cv2.resize(images[2], (320, 180)))
    with pytest.raises(InputError, match="view99.png: is 320x180 but view00.png is 480x270"):
        cal.calibrate(mixed, None, "9x6", SQUARE, **QUIET)
    blank = tmp_path / "blank"
    blank.mkdir()
    cv2.imwrite(str(blank / "a.png"), np.full((270, 480), 90, np.uint8))
    with pytest.raises(InputError, match="no 9x6 checkerboard found"):
        cal.calibrate(blank, None, "9x6", SQUARE, **QUIET)
    with pytest.raises(InputError, match="no 10x7 checkerboard found"):  # counted squares, not inner corners
        cal.calibrate(_write_images(tmp_path / "ok", images[:3]), None, "10x7", SQUARE, **QUIET)
    with pytest.raises(InputError, match="--square"):
        cal.calibrate(blank, None, "9x6", 0.0, **QUIET)
    with pytest.raises(InputError, match="file does not exist"):
        cal.calibrate(None, tmp_path / "missing.mp4", "9x6", SQUARE, **QUIET)
    (tmp_path / "junk.mp4").write_bytes(b"not a video at all")
    with pytest.raises(InputError, match="junk.mp4: cannot be opened as a video"):
        cal.calibrate(None, tmp_path / "junk.mp4", "9x6", SQUARE, **QUIET)
    with pytest.raises(ValueError, match="unknown calibrate option"):
        cal.options(max_veiws=3)


# --- the command line --------------------------------------------------------------------------------


def test_cli_writes_camera_json(reference, tmp_path):
    folder, _ = reference
    out = tmp_path / "X" / "camera.json"
    result = run_hps("calibrate", "--images", str(folder), "--board", "9x6", "--square", "0.025", "--out", str(out))
    assert result.returncode == 0, result.stderr
    data = json.loads(out.read_text())
    assert data["model"] == "OPENCV" and data["width"] == 640 and data["rms_px"] < 0.5
    assert "RMS" in result.stdout


@pytest.mark.parametrize("case", ["unreadable", "missing", "board"])
def test_cli_bad_input_exits_2_with_one_line_and_no_output(case, reference, tmp_path):
    folder, _ = reference
    photos = tmp_path / "photos"
    photos.mkdir()
    for name in ("left01.jpg", "left03.jpg"):
        (photos / name).write_bytes((folder / name).read_bytes())
    (photos / "left04.jpg").write_bytes(b"not a jpeg")
    args = {
        "unreadable": ["--images", str(photos), "--board", "9x6"],
        "missing": ["--images", str(tmp_path / "nowhere"), "--board", "9x6"],
        "board": ["--images", str(photos), "--board", "nine-by-six"],
    }[case]
    named = {"unreadable": "left04.jpg", "missing": "nowhere", "board": "--board"}[case]
    out = tmp_path / "X" / "camera.json"
    result = run_hps("calibrate", *args, "--square", "0.025", "--out", str(out))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and named in lines[0], result.stderr
    assert not out.parent.exists()


def test_cli_images_honour_set_calibrate_and_the_flags_win(reference, tmp_path, capsys):
    """``--images`` mode: the defaults, then ``--set calibrate.*``, then the flags."""
    folder, ref = reference
    out = tmp_path / "camera.json"
    sample = ["calibrate.subpix_window=11", "calibrate.subpix_eps=0.1", "calibrate.reject_factor=inf"]
    argv = ["--set", "calibrate.model=FULL_OPENCV", "calibrate", "--images", str(folder), "--out", str(out)]
    argv += ["--board", "9x6", "--square", "0.025", "--set", "calibrate.fix_aspect_ratio=true"]
    assert cli.main(argv + [a for s in sample for a in ("--set", s)]) == 0, capsys.readouterr().err
    data = json.loads(out.read_text())
    # OpenCV's sample settings, from --set alone, reproduce its yml (as the library test above).
    assert data["model"] == "FULL_OPENCV" and "CALIB_FIX_ASPECT_RATIO" in data["flags"]
    assert data["rejected"] == [] and len(data["per_view"]) == ref["nframes"]
    np.testing.assert_allclose(
        data["params"][:4], [ref["K"][0, 0], ref["K"][1, 1], ref["K"][0, 2], ref["K"][1, 2]], atol=0.05
    )
    # A flag is an override after --set: it wins.
    argv = ["calibrate", "--images", str(folder), "--out", str(out), "--board", "9x6", "--square", "0.025"]
    argv += ["--set", "calibrate.model=PINHOLE", "--set", "calibrate.square_m=0.5", "--model", "OPENCV"]
    assert cli.main(argv) == 0, capsys.readouterr().err
    data = json.loads(out.read_text())
    assert data["model"] == "OPENCV" and data["board"]["square_m"] == 0.025


def test_cli_capture_form_takes_the_flags_over_capture_toml(reference, tmp_path, capsys):
    folder, _ = reference
    capture = tmp_path / "capture"
    (capture / "sensors" / "calibration").mkdir(parents=True)
    for image in sorted(folder.glob("left*.jpg")):
        (capture / "sensors" / "calibration" / image.name).write_bytes(image.read_bytes())
    (capture / "capture.toml").write_text('[calibrate]\nsquare_m = 0.025\nmodel = "FULL_OPENCV"\n')
    assert cli.main(["calibrate", str(capture), "--model", "PINHOLE", "--board", "9x6"]) == 0, capsys.readouterr().err
    data = json.loads((capture / "work" / "camera.json").read_text())
    assert data["model"] == "PINHOLE" and data["board"] == {"cols": 9, "rows": 6, "square_m": 0.025}


def test_run_calibrate_defaults_are_the_configs(reference, tmp_path):
    defaults = inspect.signature(run_calibrate).parameters
    assert defaults["square"].default == CalibrateSection().square_m
    assert defaults["board"].default == CalibrateSection().board
    folder, _ = reference
    camera = run_calibrate(tmp_path / "camera.json", images=folder, **QUIET)
    assert camera.extra["board"] == {"cols": 9, "rows": 6, "square_m": CalibrateSection().square_m}
    assert camera.model == CalibrateSection().model
