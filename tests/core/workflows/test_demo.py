"""The demo (`make demo`): the body posed in a scene, written to a PLY and rendered."""

import json
import subprocess
import sys

import cv2
import pytest
import trimesh
from helpers import ROOT, run_hps


def run_demo(out, *extra):
    return subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "demo.py"), "--out", str(out), *extra],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )


def report_of(stdout: str) -> dict:
    return json.loads(stdout[stdout.index("{") :])


def test_demo_poses_anny_on_the_scene(tmp_path, anny_body):
    result = run_demo(tmp_path, "--no-render")
    assert result.returncode == 0, result.stderr
    report = report_of(result.stdout)
    assert report["body_model"] == "anny"
    # The contact sets rest on the bench, the floor and the step.
    assert report["seated_sole_gap_m"] == 0.0 and report["seated_hips_gap_m"] == 0.0
    assert report["standing_sole_gap_m"] == 0.0
    assert 0.3 < report["bench_height_m"] < 0.6
    mesh = trimesh.load(tmp_path / "demo_scene.ply", process=False)
    assert len(mesh.vertices) > 2 * anny_body.num_vertices
    assert mesh.visual.kind == "vertex"
    summary = json.loads(run_hps("inspect", str(tmp_path / "demo_scene.ply"), "--json").stdout)
    assert summary["has_colours"] and summary["bounds_max"][2] > 1.5


@pytest.mark.slow
def test_demo_renders_with_blender(tmp_path):
    result = run_demo(tmp_path, "--set", "body.model=capsule")
    assert result.returncode == 0, result.stderr
    image = cv2.imread(str(tmp_path / "demo.png"))
    assert image is not None and image.shape == (640, 960, 3)
    assert image.std() > 20  # a scene, not a blank frame
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_demo_bad_config_exits_2(tmp_path):
    result = run_demo(tmp_path, "--set", "body.model=nosuch")
    assert result.returncode == 2
    assert "body.model=nosuch: expected one of anny, smpl, capsule" in result.stderr
    assert not (tmp_path / "demo_scene.ply").exists()
