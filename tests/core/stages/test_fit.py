"""`hps fit`, `hps run` and `hps evaluate` end to end on a synthetic capture: the tiny
capture's scene, IMU recording and ground truth, with a simulated localization (1 cm noise per axis,
10 % missing, 3 % wrong) instead of its video, so that the fit runs in seconds."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import FIT_STEPS as STEPS
from helpers import ROOT, run_hps


@pytest.fixture(scope="module")
def fitted(fitted_capture):
    return fitted_capture


def test_run_fits_both_algorithms_and_evaluates(fitted):
    cap, simulated, report = fitted
    assert report["localize"] == "skipped: no head-camera video"
    for name in ("imu", "fit main", "fit modified", "evaluate"):
        assert isinstance(report[name], float), report
    result = np.load(cap / "work" / "result.npz")
    n = len(result["pose"])
    assert str(result["algorithm"]) == "modified" and str(result["body_model"]) == "anny"
    assert result["pose"].shape == (n, 24, 3) and result["trans"].shape == (n, 3)
    for term in ("self", "contact", "slide", "prior", "smooth", "interpenetration"):
        assert result[f"term_{term}"].shape == (n,)
    assert json.loads(str(result["config"]))["steps"] == 40
    summary = json.loads((cap / "work" / "result.json").read_text())
    assert summary["frames"] == n and summary["windows"] == 4 and summary["algorithm"] == "modified"
    assert summary["threads"] == 1  # fit.threads' default: one torch thread, whatever the machine
    main = np.load(cap / "work" / "fit" / "main" / "result.npz")
    assert not main["term_interpenetration"].any()  # the main algorithm has no such term
    filt = np.load(cap / "work" / "filter.npz")
    assert filt["invalid"].sum() >= simulated["missing"]


def test_fit_beats_imu_only_and_smooths_the_camera(fitted):
    cap, _, _ = fitted
    metrics = json.loads((cap / "work" / "metrics.json").read_text())["methods"]
    assert set(metrics) == {"imu_only", "camera_only", "hps_main", "hps_modified"}
    keys = {
        "root_error_m",
        "mpjpe_mm",
        "head_pos_error_m",
        "head_rot_error_deg",
        "foot_skate_m",
        "penetration_m",
        "jitter",
    }
    for m in metrics.values():
        assert keys <= set(m)
    for name in ("hps_main", "hps_modified"):
        hps = metrics[name]
        assert hps["root_error_m"] < 0.1
        assert hps["root_error_m"] < metrics["imu_only"]["root_error_m"]
        assert hps["jitter"] < metrics["camera_only"]["jitter"]
        assert hps["foot_skate_m"] < metrics["camera_only"]["foot_skate_m"]
    # The filter, scored against the true camera: every wrong localization of the simulation
    # (3 % of frames, 0.3 to 4 m off) removed, and few right ones.
    score = json.loads((cap / "work" / "metrics.json").read_text())["filter"]
    assert score["wrong"] >= 5 and score["wrong_removed_share"] == 1.0 and score["good_rejected_share"] < 0.05
    for name in ("metrics.md", "metrics.png"):
        assert (cap / "work" / name).stat().st_size > 0


def test_rerun_is_up_to_date(fitted):
    cap, _, _ = fitted
    before = (cap / "work" / "result.npz").stat().st_mtime
    result = run_hps("fit", str(cap), "--set", STEPS)
    assert result.returncode == 0, result.stderr
    assert "up to date" in result.stdout
    assert (cap / "work" / "result.npz").stat().st_mtime == before


def clone_fit_inputs(cap, clone):
    """A new capture at ``clone`` with ``cap``'s inputs and its work/ inputs of the fit, but no fit."""
    for part in ("scene", "gt", "sensors", "capture.toml"):
        (shutil.copytree if (cap / part).is_dir() else shutil.copyfile)(cap / part, clone / part)
    (clone / "work").mkdir()
    for name in ("imu.npz", "localization.json", "sync.json"):
        shutil.copy2(cap / "work" / name, clone / "work" / name)
    return clone


def orphans(capture) -> list[int]:
    """The processes whose command line names ``capture``."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                cmdline = open(f"/proc/{entry}/cmdline", "rb").read()
            except OSError:
                continue
            if str(capture).encode() in cmdline:
                found.append(int(entry))
    return found


def test_a_killed_fit_resumes_to_the_same_result(fitted, tmp_path):
    cap, _, _ = fitted
    work = cap / "work"
    clone = clone_fit_inputs(cap, tmp_path / "capture")
    proc = subprocess.Popen(
        [sys.executable, "-m", "hps_core.cli", "fit", str(clone), "--algorithm", "modified", "--set", STEPS],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    fit_dir = clone / "work" / "fit" / "modified"
    deadline = time.time() + 240
    while not list(fit_dir.glob("batched_window_*.npz")) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    kept = list(fit_dir.glob("batched_window_*.npz"))
    assert 1 <= len(kept) < 4 and not (clone / "work" / "result.npz").exists()
    # The pool's workers die with the fit (no orphan keeps fitting or waits on its queue).
    deadline = time.time() + 10
    while orphans(clone) and time.time() < deadline:
        time.sleep(0.1)
    assert not orphans(clone)
    result = run_hps("fit", str(clone), "--algorithm", "modified", "--set", STEPS)
    assert result.returncode == 0, result.stderr
    assert f"resumed {len(kept)} window(s)" in result.stdout
    a = np.load(clone / "work" / "result.npz")
    b = np.load(work / "fit" / "modified" / "result.npz")
    for key in ("pose", "trans", "term_self", "term_interpenetration"):
        np.testing.assert_array_equal(a[key], b[key])


def test_bad_inputs_exit_2_and_write_nothing(fitted, tmp_path):
    cap, _, _ = fitted
    clone = tmp_path / "capture"
    for part in ("scene", "capture.toml"):
        (shutil.copytree if (cap / part).is_dir() else shutil.copyfile)(cap / part, clone / part)
    (clone / "work").mkdir()
    shutil.copy2(cap / "work" / "imu.npz", clone / "work" / "imu.npz")
    result = run_hps("fit", str(clone))
    assert result.returncode == 2 and "localization.json" in result.stderr and "hps localize" in result.stderr
    (clone / "work" / "localization.json").write_text(json.dumps({"0": None, "1": None}))
    result = run_hps("fit", str(clone))
    assert result.returncode == 2 and "no frame is localized" in result.stderr
    (clone / "work" / "localization.json").write_text("{not json")
    result = run_hps("fit", str(clone))
    assert result.returncode == 2 and "not valid JSON" in result.stderr
    shutil.copy2(cap / "work" / "localization.json", clone / "work" / "localization.json")
    result = run_hps("fit", str(clone), "--set", "body.model=capsule")
    assert result.returncode == 2 and "body model" in result.stderr
    result = run_hps("fit", str(clone), "--set", "fit.algorithm=fancy")
    assert result.returncode == 2 and "fancy" in result.stderr
    result = run_hps("fit", str(clone), "--set", "fit.pose_smooth_window=4")
    assert result.returncode == 2 and "fit.pose_smooth_window" in result.stderr and "odd" in result.stderr
    assert not (clone / "work" / "result.npz").exists() and not (clone / "work" / "fit" / "modified").exists()


def test_run_without_video_or_localization_and_demo_into_a_foreign_folder_exit_2(tiny_capture, tmp_path):
    cap = tmp_path / "capture"
    for part in ("scene/scan.ply", "sensors/imu.mvnx", "capture.toml"):
        (cap / part).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(tiny_capture / part, cap / part)
    result = run_hps("run", str(cap))
    assert result.returncode == 2 and "no head-camera video" in result.stderr
    assert not (cap / "work").exists()
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    result = run_hps("demo", "--out", str(foreign))
    assert result.returncode == 2 and "choose another --out" in result.stderr
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    result = run_hps("demo", "--out", str(tiny_capture), "--seed", "0")
    assert result.returncode == 2 and "tiny capture with seed 1" in result.stderr


def test_the_fit_sets_its_threads_and_gives_them_back():
    import torch

    from hps_core.stages.fit import torch_threads

    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    with torch_threads(0):  # 0: torch's own choice, untouched
        assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError), torch_threads(1):
        raise RuntimeError("a failed window")
    assert torch.get_num_threads() == before


def test_frames_the_suit_does_not_cover_are_left_out_and_marked(fitted, tmp_path, anny_body):
    """A video that starts 3 s before the suit, while the subject walks: `hps imu` marks those
    frames as not covered (``valid``) and holds the first sample there. They are not fitted
    as a frozen body: result.npz starts at ``first_frame`` 90 with those frames' times, and the
    evaluation, the playback and the trajectories line up with the video's frames."""
    from hps_core.render.playback import load_playback, trajectories

    cap, _, _ = fitted
    clone = tmp_path / "capture"
    for part in ("scene", "gt", "sensors", "capture.toml"):
        (shutil.copytree if (cap / part).is_dir() else shutil.copyfile)(cap / part, clone / part)
    (clone / "work").mkdir()
    for name in ("localization.json", "sync.json"):
        shutil.copy2(cap / "work" / name, clone / "work" / name)
    imu = dict(np.load(cap / "work" / "imu.npz"))
    late = 90
    imu["valid"] = np.arange(len(imu["pose"])) >= late
    for key in ("pose", "trans"):
        imu[key][:late] = imu[key][late]  # what resampling holds before the first sample
    np.savez(clone / "work" / "imu.npz", **imu)
    result = run_hps("fit", str(clone), "--algorithm", "main", "--set", STEPS)
    assert result.returncode == 0, result.stderr
    assert f"the suit covers video frames {late}-" in result.stdout
    out = np.load(clone / "work" / "result.npz")
    n = len(imu["pose"]) - late
    assert int(out["first_frame"]) == late and out["trans"].shape == (n, 3)
    np.testing.assert_array_equal(out["frame_times"], imu["frame_times"][late:])
    assert json.loads((clone / "work" / "result.json").read_text())["first_frame"] == late
    result = run_hps("evaluate", str(clone))
    assert result.returncode == 0, result.stderr
    metrics = json.loads((clone / "work" / "metrics.json").read_text())
    assert metrics["frames"] == n and f"frames {late}-" in metrics["notes"]["frames"]
    assert metrics["methods"]["hps_main"]["root_error_m"] < 0.1
    playback = load_playback(clone, anny_body)
    assert playback.first_frame == late and playback.frames == n
    loc = json.loads((clone / "work" / "localization.json").read_text())
    camera = trajectories(clone, n, late)["camera"]
    first_localized = next(k for k in range(late, late + n) if loc.get(str(k)))
    np.testing.assert_allclose(camera[first_localized - late], loc[str(first_localized)]["position"])


def test_main_pulls_the_two_feet_and_modified_the_heels_toes_and_hips(anny_body):
    from hps_core.body.skeleton import VERTEX_SET_NAMES
    from hps_core.stages.fit import contact_sets

    # Frame 0: left heel only; 1: right toe only; 2: hips only (sitting); 3: nothing.
    contacts = np.zeros((4, len(VERTEX_SET_NAMES)), bool)
    contacts[0, VERTEX_SET_NAMES.index("left_heel")] = True
    contacts[1, VERTEX_SET_NAMES.index("right_toe")] = True
    contacts[2, VERTEX_SET_NAMES.index("hips")] = True
    sets = anny_body.vertex_sets
    ids, index, labels, n_feet = contact_sets(anny_body, "main", 64, contacts)
    assert labels.tolist() == [[1, 0], [0, 1], [0, 0], [0, 0]]  # the hips are not the paper's
    assert n_feet == len(ids)
    left = set(sets["left_heel"]) | set(sets["left_toe"])
    assert set(ids[index == 0]) <= left and set(ids[index == 1]) <= set(sets["right_heel"]) | set(sets["right_toe"])
    assert set(ids[index == 0]) & set(sets["left_heel"]) and set(ids[index == 0]) & set(sets["left_toe"])
    ids, index, labels, n_feet = contact_sets(anny_body, "modified", 64, contacts)
    assert np.array_equal(labels, contacts.astype(float)) and index.max() == len(VERTEX_SET_NAMES) - 1
    assert n_feet == int((index < VERTEX_SET_NAMES.index("hips")).sum())
    assert all(len(ids[index == k]) == min(64, len(sets[n])) for k, n in enumerate(VERTEX_SET_NAMES))


def test_blend_windows_cross_fades_the_overlap():
    from hps_core.stages.fit import TERMS, blend_windows

    bounds = [(0, 6), (4, 10)]  # frames 4 and 5 are shared

    def window(n, angle, x, term):
        pose = np.zeros((n, 24, 3))
        pose[:, 0, 2] = angle  # the global orientation about z
        return {
            "pose": pose,
            "trans": np.full((n, 3), x),
            **{f"term_{t}": np.full(n, term, np.float32) for t in TERMS},
        }

    results = [window(6, 0.0, 0.0, 1.0), window(6, 1.0, 1.0, 2.0)]
    pose, trans = np.zeros((10, 24, 3)), np.zeros((10, 3))
    terms = {t: np.zeros(10, np.float32) for t in TERMS}
    blend_windows(results, bounds, pose, trans, terms)
    np.testing.assert_allclose(trans[:, 0], [0, 0, 0, 0, 0.25, 0.75, 1, 1, 1, 1])
    np.testing.assert_allclose(pose[:, 0, 2], [0, 0, 0, 0, 0.25, 0.75, 1, 1, 1, 1], atol=1e-9)  # the slerp's angle
    assert terms["self"].tolist() == [1, 1, 1, 1, 1, 2, 2, 2, 2, 2]


def test_the_sequential_schedule_agrees_with_the_batched_and_resumes(fitted, tmp_path):
    cap, _, _ = fitted
    work = cap / "work"
    summary = json.loads((work / "result.json").read_text())
    # The default: the windows on their own, one process per core (2 here, at most the windows).
    assert summary["schedule"] == "batched" and summary["processes"] == min(4, len(os.sched_getaffinity(0)))
    clone = clone_fit_inputs(cap, tmp_path / "capture")
    args = ["fit", str(clone), "--algorithm", "modified", "--set", STEPS, "--set", "fit.schedule=sequential"]
    result = run_hps(*args)
    assert result.returncode == 0, result.stderr
    assert "sequential" in result.stdout
    summary = json.loads((clone / "work" / "result.json").read_text())
    assert summary["schedule"] == "sequential" and summary["processes"] == 1 and summary["windows"] == 4
    sequential = np.load(clone / "work" / "result.npz")
    batched = np.load(work / "fit" / "modified" / "result.npz")
    # The same motion as the paper's schedule, within centimetres, and no step at a seam.
    apart = np.linalg.norm(batched["trans"] - sequential["trans"], axis=1)
    assert np.median(apart) < 0.03, np.median(apart)
    steps = np.linalg.norm(np.diff(batched["trans"], axis=0), axis=1)
    seq_steps = np.linalg.norm(np.diff(sequential["trans"], axis=0), axis=1)
    assert steps.max() < 2 * seq_steps.max() + 0.01
    # A run that lost a window's checkpoint and its result fits from that window on, to the same
    # result (the later windows' checkpoints are still good: the tie to window 3 is the same).
    ckpts = sorted((clone / "work" / "fit" / "modified").glob("window_*.npz"))
    assert len(ckpts) == 4
    ckpts[2].unlink()
    (clone / "work" / "fit" / "modified" / "result.npz").unlink()
    result = run_hps(*args)
    assert result.returncode == 0, result.stderr
    assert "resumed 3 window(s)" in result.stdout
    again = np.load(clone / "work" / "result.npz")
    for key in ("pose", "trans", "term_self"):
        np.testing.assert_array_equal(again[key], sequential[key])


def test_smooth_pose_takes_the_suits_white_noise_out_and_keeps_its_motion():
    from scipy.spatial.transform import Rotation

    from hps_core.evaluation.metrics import jitter
    from hps_core.stages.fit import smooth_pose

    t = np.arange(300) / 30.0
    # Two joints: a 1.5 Hz swing of 40 degrees, and a turn through 180 degrees and on, whose
    # axis-angle flips sign at pi (its quaternions change hemisphere there).
    swing = np.stack([np.radians(40) * np.sin(2 * np.pi * 1.5 * t), 0 * t, 0 * t], 1)
    turn = np.stack([0 * t, 0 * t, np.pi * t / 5.0], 1)
    turn = Rotation.from_rotvec(turn).as_rotvec()  # angles wrapped into [0, pi]
    clean = np.stack([swing, turn], 1)
    rng = np.random.default_rng(0)
    noise = Rotation.from_rotvec(np.radians(0.5) * rng.normal(size=(600, 3)))
    noisy = (Rotation.from_rotvec(clean.reshape(-1, 3)) * noise).as_rotvec().reshape(300, 2, 3)

    def error_deg(a, b):
        d = Rotation.from_rotvec(a.reshape(-1, 3)).inv() * Rotation.from_rotvec(b.reshape(-1, 3))
        return np.degrees(d.magnitude()).reshape(a.shape[:2])

    def tips(p):  # the tip of a 0.5 m bone on each joint, for the jitter
        return Rotation.from_rotvec(p.reshape(-1, 3)).apply([0.0, 0.5, 0.0]).reshape(p.shape)

    smooth = smooth_pose(noisy, 7)
    assert smooth.shape == noisy.shape and smooth.dtype == noisy.dtype
    # The jitter that the noise adds to the motion's own.
    assert jitter(tips(smooth) - tips(clean), 30.0) < 0.3 * jitter(tips(noisy) - tips(clean), 30.0)
    inner = slice(5, -5)
    assert error_deg(smooth, clean)[inner].mean() < 0.7 * error_deg(noisy, clean)[inner].mean()
    assert error_deg(smooth, clean)[inner].max() < 1.5  # the 40-degree swing keeps its amplitude
    assert smooth_pose(noisy, 0) is noisy
