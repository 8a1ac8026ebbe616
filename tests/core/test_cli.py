import json

import numpy as np
import pytest
import trimesh
from helpers import run_hps

from hps_core import cli


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenes")
    rng = np.random.default_rng(0)
    points = rng.uniform([-1, -2, 0], [3, 2, 2.5], size=(5000, 3))
    colors = rng.integers(0, 255, size=(5000, 4), dtype=np.uint8)
    colors[:, 3] = 255
    trimesh.PointCloud(points, colors=colors).export(d / "scan.ply")
    trimesh.PointCloud(points).export(d / "plain.ply")
    box = trimesh.creation.box(extents=[2, 3, 4])
    box.export(d / "box.obj")
    coloured = trimesh.creation.icosphere(subdivisions=2)
    coloured.visual.vertex_colors = np.tile([200, 10, 10, 255], (len(coloured.vertices), 1))
    from hps_core.geometry.scene_io import export_glb

    export_glb(trimesh.Scene([box, coloured]), d / "room.glb")
    return d, points


def test_help_lists_subcommands():
    result = run_hps("--help")
    assert result.returncode == 0
    assert "inspect" in result.stdout


def test_inspect_point_cloud_json(scenes):
    d, points = scenes
    result = run_hps("inspect", str(d / "scan.ply"), "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["format"] == "PLY" and summary["kind"] == "point cloud"
    assert summary["points"] == 5000 and summary["faces"] == 0
    np.testing.assert_allclose(summary["bounds_min"], points.min(axis=0), atol=1e-5)
    np.testing.assert_allclose(summary["bounds_max"], points.max(axis=0), atol=1e-5)
    assert summary["has_colours"] and summary["colours"] == ["vertex"]


def test_inspect_plain_cloud_has_no_colours(scenes):
    d, _ = scenes
    summary = json.loads(run_hps("inspect", str(d / "plain.ply"), "--json").stdout)
    assert not summary["has_colours"]


def test_inspect_obj_mesh_text(scenes):
    d, _ = scenes
    result = run_hps("inspect", str(d / "box.obj"))
    assert result.returncode == 0, result.stderr
    assert "OBJ (mesh" in result.stdout
    assert "faces:    12" in result.stdout
    assert "2.000 x 3.000 x 4.000 m" in result.stdout


def test_inspect_glb_scene(scenes):
    d, _ = scenes
    summary = json.loads(run_hps("inspect", str(d / "room.glb"), "--json").stdout)
    assert summary["format"] == "GLB" and summary["kind"] == "scene"
    assert summary["geometries"] == 2
    assert summary["points"] == 8 + 162
    assert "vertex" in summary["colours"]
    # Stored Y up as glTF requires, reported in the world frame, Z up: the 4 m side is vertical.
    assert summary["bounds_max"][2] == pytest.approx(2.0) and summary["bounds_max"][1] == pytest.approx(1.5)


@pytest.mark.parametrize(
    "name, content, problem",
    [
        ("missing.ply", None, "file does not exist"),
        ("empty.ply", b"", "file is empty"),
        ("garbage.ply", b"ply\nformat nonsense\n\x00\x01\x02", "cannot be read as PLY"),
        ("truncated.glb", b"glTF\x02\x00\x00\x00", "cannot be read as GLB"),
        ("scene.xyz", b"1 2 3\n", "unsupported file type"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, name, content, problem):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    result = run_hps("inspect", str(path))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert str(path) in lines[0] and problem in lines[0]
    assert "Traceback" not in result.stderr


def test_debug_shows_the_traceback(tmp_path):
    result = run_hps("--debug", "inspect", str(tmp_path / "missing.ply"))
    assert result.returncode != 0
    assert "Traceback" in result.stderr


def test_internal_failure_exits_1(monkeypatch, capsys):
    import hps_core.geometry.scene_summary as summary

    def broken(path):
        raise RuntimeError("bug")

    monkeypatch.setattr(summary, "summarize_scene", broken)
    assert cli.main(["inspect", "whatever.ply"]) == 1
    err = capsys.readouterr().err
    assert "internal error" in err and "Traceback" not in err


def test_inspect_real_mvnx_and_bvh():
    from helpers import real_file

    mvnx = json.loads(run_hps("inspect", str(real_file("xsens_mvnx_full_body/Meri-020.mvnx")), "--json").stdout)
    assert (mvnx["format"], mvnx["version"], mvnx["configuration"]) == ("MVNX", "3", "FullBody")
    assert (mvnx["frame_rate"], mvnx["frames"], mvnx["segments"], mvnx["sensors"]) == (240.0, 4, 23, 17)
    assert "orientation" in mvnx["channels"] and "sensorMagneticField" in mvnx["channels"]
    assert sorted(mvnx["calibration"]) == ["npose", "tpose"]
    bvh = json.loads(run_hps("inspect", str(real_file("cmu_bvh/walk.bvh")), "--json").stdout)
    assert (bvh["format"], bvh["joints"], bvh["frames"]) == ("BVH", 31, 344)
    assert bvh["frame_rate"] == pytest.approx(120.0, rel=1e-4) and bvh["rotation_orders"] == ["ZYX"]
    text = run_hps("inspect", str(real_file("cmu_bvh/walk.bvh")))
    assert text.returncode == 0 and "344 at 120" in text.stdout


def test_inspect_truncated_mvnx_names_the_line(tmp_path):
    from helpers import real_file

    bad = tmp_path / "cut.mvnx"
    bad.write_text(real_file("xsens_mvnx_full_body/Meri-020.mvnx").read_text()[:30000])
    result = run_hps("inspect", str(bad))
    assert result.returncode == 2
    assert result.stderr.startswith(f"hps: error: {bad}:") and len(result.stderr.strip().splitlines()) == 1
