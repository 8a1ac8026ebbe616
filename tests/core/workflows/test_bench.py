"""`hps bench`: the report's figures from known per-seed results, bad options, and a real run
on a tiny capture with Kinects."""

import json
import shutil

import numpy as np
import pytest
from helpers import run_hps


def _run(seed: int, root_cm: dict, chamfer: dict | None) -> dict:
    methods = {
        m: {
            "root_error_m": root_cm[m] / 100.0,
            "mpjpe_mm": 4.0,
            "head_pos_error_m": 0.01,
            "head_rot_error_deg": 0.5,
            "foot_skate_m": 0.002,
            "penetration_m": None,
            "jitter": 500.0 + seed,
        }
        for m in root_cm
    }
    run = {
        "seed": seed,
        "localization": {
            "frames": 10,
            "localized": 9,
            "localized_fraction": 0.9,
            "wrong": 1,
            "position_median_m": 0.002 * (seed + 1),
            "rotation_median_deg": 0.03,
            "fps": 2.0,
            "width": 640,
            "workers": 2,
            "top_k": 40,
            "stage_seconds_per_frame": {"features": 0.3},
            "frame_errors": {"position_m": [0.001] * 8 + [3.0], "rotation_deg": [0.02] * 8 + [90.0]},
        },
        "fit": {
            "methods": methods,
            "frames": 300,
            "fit_seconds": {"main": 10.0, "modified": 20.0 + seed},
            "fit_frames_per_second": {"main": 30.0, "modified": 15.0},
            "step_ms": 18.0,
        },
    }
    if chamfer is not None:
        run["rgbd"] = {
            "cameras": {
                "kinect_0": {
                    "position_error_cm": 0.2 + seed,
                    "rotation_error_deg": 0.05,
                    "localized_position_error_cm": 1.0,
                    "localized_rotation_error_deg": 0.2,
                }
            },
            "register_seconds": 6.0,
            "cloud_seconds": 1.0,
            "frames": 3,
            "dbscan_ms": 20.0 + seed,
            "frame_ms": 40.0,
            "foreground_points_per_frame": 6000.0,
            "points_per_frame": 5000.0,
            "chamfer": {m: {"chamfer_cm": v, "gt_to_body_cm": v, "body_to_gt_cm": v} for m, v in chamfer.items()},
            "chamfer_per_frame": {m: [v, v, v] for m, v in chamfer.items()},
        }
    return run


ROOT_CM = {"imu_only": 18.0, "camera_only": 2.4, "hps_main": 1.7, "hps_modified": 1.0}


def test_summary_is_the_mean_over_seeds_and_the_table_shows_it(tmp_path):
    from hps_core.workflows.bench import BenchOptions, summarize, summary_table, write_report

    runs = [
        _run(0, ROOT_CM, {"imu_only": 9.0, "camera_only": 3.0, "hps_main": 2.0, "hps_modified": 1.5, "gt": 0.5}),
        _run(
            1,
            {k: 2 * v for k, v in ROOT_CM.items()},
            {"imu_only": 11.0, "camera_only": 3.0, "hps_main": 2.0, "hps_modified": 2.5, "gt": 0.7},
        ),
    ]
    s = summarize(runs)
    assert s["methods"]["imu_only"]["root_error_m"] == pytest.approx(0.27)
    assert s["methods"]["hps_modified"]["chamfer_cm"] == pytest.approx(2.0)
    assert s["methods"]["hps_main"]["penetration_m"] is None  # no seed measured it
    assert s["localization"]["frames"] == 20 and s["localization"]["wrong"] == 2
    assert s["localization"]["position_median_cm"] == pytest.approx(0.3)
    assert s["fit"]["modified_seconds"] == pytest.approx(20.5)
    assert s["rgbd"]["position_error_cm_max"] == pytest.approx(1.2)
    assert s["rgbd"]["gt_chamfer_cm"] == pytest.approx(0.6)
    assert s["rgbd"]["dbscan_ms"] == pytest.approx(20.5)
    table = summary_table(s)
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]] for line in table.splitlines()[2:]}
    assert rows["IMU-only"][0] == "27.00" and rows["HPS modified"][0] == "1.50"
    assert rows["HPS main"][5] == "n/a"  # penetration
    assert rows["HPS modified"][-1] == "2.00" and rows["IMU-only"][-1] == "10.00"  # Chamfer

    out = tmp_path / "report"
    index = write_report(out, BenchOptions(out=out, root=tmp_path, seeds=[0, 1]), runs)
    text = index.read_text()
    assert table in text and "![rgbd](rgbd.png)" in text
    assert "DBSCAN 20.5 ms (49 frames/s" in text
    for name in ("accuracy.png", "localization.png", "fit_speed.png", "rgbd.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "summary.md").read_text() == table
    assert json.loads((out / "summary.json").read_text())["summary"]["fit"]["step_ms"] == pytest.approx(18.0)


def test_without_rgbd_the_report_has_no_chamfer(tmp_path):
    from hps_core.workflows.bench import BenchOptions, summarize, summary_table, write_report

    runs = [_run(3, ROOT_CM, None)]
    assert "Chamfer" not in summary_table(summarize(runs))
    out = tmp_path / "report"
    text = write_report(out, BenchOptions(out=out, root=tmp_path, seeds=[3], rgbd=False), runs).read_text()
    assert not (out / "rgbd.png").exists() and "## RGB-D" not in text


@pytest.mark.parametrize(
    "args, message",
    [
        (["--preset", "huge"], "invalid choice"),
        (["--realism", "gritty"], "invalid choice"),
        (["--seeds", "1", "1"], "distinct seeds"),
        (["--localize-every", "0"], "at least 1"),
        (["--kinect-seconds", "0"], "outside"),
    ],
)
def test_bad_options_exit_2_and_write_nothing(tmp_path, args, message):
    out = tmp_path / "report"
    result = run_hps("bench", "--out", str(out), "--root", str(tmp_path / "root"), *args)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr
    assert not out.exists() and not (tmp_path / "root").exists()


def test_out_must_be_a_folder(tmp_path):
    out = tmp_path / "report"
    out.write_text("not a folder")
    result = run_hps("bench", "--out", str(out), "--root", str(tmp_path / "root"))
    assert result.returncode == 2 and "not a folder" in result.stderr


@pytest.mark.slow
def test_bench_on_a_tiny_capture_with_kinects(rgbd_capture, ray_address, tmp_path):
    """A real run, its seed a task on the session's Ray (``--ray``): map, localization of
    rendered frames, both fits (5 steps a window), the evaluation and the RGB-D chain;
    then a rerun without Ray that reuses the kept figures."""
    root = tmp_path / "root"
    cap = root / "tiny_1"
    for part in ("scene", "gt", "sensors", "capture.toml"):
        src = rgbd_capture / part
        (shutil.copytree if src.is_dir() else shutil.copyfile)(src, cap / part)
    out = tmp_path / "report"
    args = (
        "bench",
        "--out",
        str(out),
        "--root",
        str(root),
        "--preset",
        "tiny",
        "--realism",
        "clean",  # the session's clean capture, copied in as tiny_1
        "--seeds",
        "1",
        "--steps",
        "5",
        "--localize-every",
        "30",
    )
    result = run_hps(*args, "--ray", ray_address, timeout=900)
    assert result.returncode == 0, result.stderr + result.stdout
    summary = json.loads((out / "summary.json").read_text())
    run = summary["runs"][0]
    loc = run["localization"]
    # The tiny database is 8 stations of 320-pixel photos: not every frame localizes.
    assert loc["frames"] == 10 and loc["localized"] >= 3 and loc["position_median_m"] < 0.05
    methods = run["fit"]["methods"]
    assert set(methods) == {"imu_only", "camera_only", "hps_main", "hps_modified"}
    assert all(np.isfinite(methods[m]["root_error_m"]) for m in methods)
    assert run["fit"]["fit_seconds"]["main"] > 0 and run["fit"]["step_ms"] > 0
    rg = run["rgbd"]
    assert len(rg["cameras"]) == 3
    assert all(c["position_error_cm"] < 1.0 and c["rotation_error_deg"] < 0.5 for c in rg["cameras"].values())
    assert rg["chamfer"]["gt"]["chamfer_cm"] < 2.0
    assert rg["chamfer"]["imu_only"]["chamfer_cm"] > rg["chamfer"]["gt"]["chamfer_cm"]
    assert rg["frames"] == 15 and rg["dbscan_ms"] > 0 and rg["points_per_frame"] > 1000
    index = (out / "index.md").read_text()
    for label in ("IMU-only", "camera-only", "HPS main", "HPS modified", "RGB-D Chamfer"):
        assert label in index
    assert (cap / "work" / "bench.json").exists()

    again = run_hps(*args)
    assert again.returncode == 0 and "kept figures" in again.stdout
    assert json.loads((out / "summary.json").read_text())["runs"] == summary["runs"]
