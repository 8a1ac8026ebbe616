import argparse
import json

import numpy as np
import pytest
import trimesh
from helpers import run_hps

from hps_core import cli
from hps_core.config import CalibrateSection, FitSection, LocalizeSection, load_config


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


# --- flags that set config values, and their help --------------------------------------------------


def _subparser(name: str) -> argparse.ArgumentParser:
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def test_help_texts_show_the_config_defaults():
    localize = _subparser("localize").format_help()
    assert f"(default {LocalizeSection().top_k})" in localize
    assert f"(default {LocalizeSection().max_side})" in localize
    assert f"(default {LocalizeSection().workers})" in localize
    fit = " ".join(_subparser("fit").format_help().split())
    assert f"Adam steps per window (default {FitSection().steps})" in fit
    assert f"(default: fit.algorithm, {FitSection().algorithm})" in fit
    calibrate = " ".join(_subparser("calibrate").format_help().split())
    assert f"views kept for the solve (default {CalibrateSection().max_views})" in calibrate
    assert f"(default: about {CalibrateSection().video_candidates} in all)" in calibrate
    assert f"(default: {CalibrateSection().window_fraction} of the corner spacing" in calibrate
    assert f"(default {CalibrateSection().model})" in calibrate
    assert "{FULL_OPENCV,OPENCV,PINHOLE}" in calibrate or "{OPENCV,FULL_OPENCV,PINHOLE}" in calibrate


def test_no_help_hard_codes_a_config_default():
    """Every "(default N)" of a config flag is that field's default."""
    for name in ("sync", "calibrate", "localize", "fit"):
        parser = _subparser(name)
        fields = parser.get_default("config_flags")
        assert fields, name
        for action in parser._actions:
            if action.dest in fields and "(default " in (action.help or ""):
                assert f"(default {cli.config_default(fields[action.dest])})" in action.help, action.help


@pytest.mark.parametrize(
    "argv, field, value",
    [
        (["localize", "--top-k", "7"], "localize.top_k", 7),
        (["localize", "--last", "-1"], "localize.last", -1),
        (["fit", "C", "--algorithm", "main"], "fit.algorithm", "main"),
        (["fit", "C", "--steps", "5"], "fit.steps", 5),
        (["sync", "--video-time", "1.5"], "sync.video_time", 1.5),
        (["calibrate", "--board", "7x5"], "calibrate.board", "7x5"),
        (["calibrate", "--square", "0.03"], "calibrate.square_m", 0.03),
        (["calibrate", "--model", "PINHOLE"], "calibrate.model", "PINHOLE"),
        (["calibrate", "--zero-tangent"], "calibrate.zero_tangent", True),
        (["calibrate", "--subpix-window", "11"], "calibrate.subpix_window", 11),
        (["localize", "--ray"], "localize.ray", "local"),
        (["localize", "--ray", "auto"], "localize.ray", "auto"),
    ],
)
def test_a_config_flag_is_a_set_override_after_the_others(argv, field, value):
    args = cli.build_parser().parse_args(argv)
    assert cli.flag_overrides(args) == [f"{field}={cli._toml(value)}"]
    section, key = field.split(".")
    assert getattr(load_config(None, cli.flag_overrides(args)).section(section), key) == value
    # main() puts the flags after the --set overrides: the flag wins.
    other = load_config(None, [f"{field}={cli._toml(cli.config_default(field))}", *cli.flag_overrides(args)])
    assert getattr(other.section(section), key) == value


def test_config_flags_reach_the_stage(monkeypatch, tmp_path):
    seen = {}
    monkeypatch.setattr(
        cli.localize,
        "run_localize",
        lambda db, camera, out, conf, **kw: seen.update(conf=conf) or {"failed_chunks": []},
    )
    argv = ["--set", "localize.top_k=3", "localize", "--db", "d", "--camera", "c", "--out", "o"]
    assert cli.main([*argv, "--set", "localize.every=2", "--top-k", "9", "--workers", "2"]) == 0
    assert (seen["conf"].top_k, seen["conf"].every, seen["conf"].workers) == (9, 2, 2)
    assert seen["conf"].max_side == LocalizeSection().max_side
    # In a capture too: capture.toml, then --set, then the flags.
    (tmp_path / "capture.toml").write_text("[fit]\nsteps = 11\nwindow = 50\n")
    monkeypatch.setattr(cli.fit, "run_capture", lambda capture: seen.update(fit=capture.config.fit))
    assert cli.main(["fit", str(tmp_path), "--set", "fit.steps=12", "--steps", "13", "--algorithm", "main"]) == 0
    assert (seen["fit"].steps, seen["fit"].window, seen["fit"].algorithm) == (13, 50, "main")


def test_a_bad_choice_exits_2_naming_the_flag_or_set(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:  # argparse's own choices
        cli.main(["fit", str(tmp_path), "--algorithm", "fancy"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "--algorithm" in err and "modified" in err
    assert cli.main(["localize", "--db", "d", "--camera", "c", "--out", "o", "--set", "localize.matcher=nope"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--set localize.matcher=nope" in lines[0] and "mutual_ratio" in lines[0]
    (tmp_path / "capture.toml").write_text('[body]\nmodel = "nope"\n')
    assert cli.main(["fit", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "capture.toml") in err and "anny, smpl, capsule" in err


def test_every_command_has_its_add_function():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert list(sub.choices) == [
        "inspect",
        "sync",
        "imu",
        "calibrate",
        "map",
        "localize",
        "fit",
        "evaluate",
        "run",
        "gt",
        "demo",
        "render",
        "synth",
        "bench",
    ]
    for name in sub.choices:
        assert callable(getattr(cli, f"add_{name}")) and callable(getattr(cli, f"_cmd_{name}"))
