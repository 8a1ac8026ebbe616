"""The extension zip in a Blender that has nothing else: a Python with only ``bpy==5.0.1``
(and what bpy itself pulls in, as a Blender binary bundles it: numpy, requests, zstandard,
Cython), the stand-in for a Blender binary. The zip is built as `make extension` builds it,
installed through Blender's own extension system in a user folder of its own, and used:
the HPS tab's operators, scene import, the body from the shipped folded model, painting and
saving contact sets, result import and playback, and the engine buttons greyed out when
there is no engine.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT

BPY_VERSION = "5.0.1"
OPERATORS = [
    "add_body",
    "assign_vertex_set",
    "cancel_fit",
    "cancel_render",
    "clear_vertex_set",
    "export_vertex_sets",
    "import_result",
    "import_scene",
    "import_vertex_sets",
    "remove_vertex_set",
    "render_video",
    "run_fit",
    "select_vertex_set",
]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="session")
def bpy_only_python() -> Path:
    """The Python of a venv with only bpy (made once, then kept under $HPS_CACHE_DIR/test)."""
    from hps_core.cache import cache_dir

    root = cache_dir("test") / f"bpy-only-{BPY_VERSION}"
    python = root / "bin" / "python"
    if (root / ".ready").exists() and python.exists():
        return python
    tmp = root.with_name(f"{root.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    subprocess.run([sys._base_executable, "-m", "venv", str(tmp)], check=True, timeout=300)
    result = subprocess.run(
        [str(tmp / "bin" / "python"), "-m", "pip", "install", "--quiet", f"bpy=={BPY_VERSION}"],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (tmp / ".ready").write_text(f"bpy=={BPY_VERSION}\n")
    shutil.rmtree(root, ignore_errors=True)
    tmp.rename(root)  # a venv's own Python finds its site-packages wherever the folder is
    return python


def test_the_zip_holds_the_extension_and_its_wheels_only(extension_zip):
    assert extension_zip.name == "hps-0.1.0-linux_x64.zip"
    names = set(zipfile.ZipFile(extension_zip).namelist())
    wheels = {n for n in names if n.startswith("wheels/")}
    assert wheels == {"wheels/hps_core-0.1.0-py3-none-any.whl", "wheels/trimesh-5.2.5-py3-none-any.whl"}
    code = {n for n in names if n.startswith("hps_blender/")}
    assert code == {f"hps_blender/{p.name}" for p in (ROOT / "hps_blender").glob("*.py")} | {
        "hps_blender/build_info.json"
    }
    assert names == {"blender_manifest.toml", "__init__.py", "LICENSE", "NOTICE"} | wheels | code
    with zipfile.ZipFile(extension_zip) as z, zipfile.ZipFile(z.open("wheels/hps_core-0.1.0-py3-none-any.whl")) as w:
        core = set(w.namelist())
    for data in (
        "hps_core/body/data/anny_default.npz",
        "hps_core/synth/data/cmu_walk.npz",
        "hps_core/body/vertex_sets/anny.json",
        "hps_core/io/schema/mvnx.xsd",
    ):
        assert data in core
    assert not [n for n in core if n.startswith("hps_blender")]
    assert "hps_core-0.1.0.dist-info/licenses/NOTICE" in core


def _capture(root: Path, anny_body) -> tuple[Path, dict]:
    """A capture with a coloured scan and a fitted result of 40 frames."""
    import trimesh

    rng = np.random.default_rng(0)
    points = rng.uniform([-2, -2, 0], [2, 2, 2.5], (5000, 3))
    colours = rng.integers(0, 255, (5000, 3), dtype=np.uint8)
    (root / "scene").mkdir(parents=True)
    cloud = trimesh.PointCloud(points, colors=colours)
    cloud.export(root / "scene" / "scan.ply")
    cloud.export(root / "scene" / "scan_ascii.ply", encoding="ascii")  # read by the bundled trimesh
    frames = 40
    pose = np.zeros((frames, 24, 3))
    pose[:, 18, 2] = np.linspace(0.0, 1.2, frames)  # the left elbow bends
    trans = np.c_[np.linspace(0.0, 1.0, frames), np.zeros(frames), np.full(frames, 0.95)]
    (root / "work").mkdir()
    np.savez(
        root / "work" / "result.npz",
        pose=pose.astype(np.float32),
        trans=trans.astype(np.float32),
        fps=np.float64(30.0),
        frame_times=np.arange(frames) / 30.0,
        body_model=np.array("anny"),
        camera_offset_rotation=np.eye(3),
        camera_offset_translation=np.array([0.0, -0.09, 0.1]),
    )
    joints, _, _ = anny_body.posed(pose, trans)
    return root, {"points": 5000, "frames": frames, "left_wrist_last": joints[-1, 20].tolist()}


SCRIPT = textwrap.dedent("""
    import importlib, importlib.util, json, os, sys
    zip_path, capture, expected = sys.argv[-3], sys.argv[-2], json.loads(sys.argv[-1])
    for name in ("torch", "scipy", "cv2", "pycolmap", "anny", "hps_core", "trimesh"):
        assert importlib.util.find_spec(name) is None, f"{name} must not be in a Blender-only Python"
    import bpy
    import numpy as np

    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                    enable_on_install=True) == {"FINISHED"}
    module = "bl_ext.user_default.hps"
    assert module in bpy.context.preferences.addons, list(bpy.context.preferences.addons.keys())
    import hps_core
    site = os.path.join(os.environ["BLENDER_USER_RESOURCES"], "extensions", ".local", "lib")
    assert os.path.realpath(hps_core.__file__).startswith(os.path.realpath(site)), hps_core.__file__
    print("operators", sorted(dir(bpy.ops.hps)))
    assert hasattr(bpy.types, "HPS_PT_main") and hasattr(bpy.context.scene, "hps")

    s = bpy.context.scene.hps
    s.capture_dir = capture
    assert bpy.ops.hps.import_scene() == {"FINISHED"}
    scan = bpy.data.objects["HPS_scan"]
    assert len(scan.data.vertices) == expected["points"], len(scan.data.vertices)
    s.scan_path = os.path.join(capture, "scene", "scan_ascii.ply")
    assert bpy.ops.hps.import_scene() == {"FINISHED"}
    assert len(bpy.data.objects["HPS_scan"].data.vertices) == expected["points"]
    assert "trimesh" in sys.modules
    s.scan_path = ""
    print("scene imported")

    assert bpy.ops.hps.add_body() == {"FINISHED"}
    arm = s.body_object
    mesh = next(o for o in arm.children if o.type == "MESH")
    assert len(mesh.data.vertices) == 13718 and "left_heel" in mesh.vertex_groups
    print("body added")

    import bmesh
    bpy.context.view_layer.objects.active = mesh
    mesh.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    bm = bmesh.from_edit_mesh(mesh.data)
    for face in bm.faces:
        face.select_set(False)
    bm.verts.ensure_lookup_table()
    painted = list(range(100, 140))
    for i in painted:
        bm.verts[i].select_set(True)
    bm.select_flush_mode()
    bmesh.update_edit_mesh(mesh.data)
    s.vertex_set = "hips"
    assert bpy.ops.hps.clear_vertex_set() == {"FINISHED"}
    assert bpy.ops.hps.assign_vertex_set() == {"FINISHED"}
    sets_path = os.path.join(capture, "sets.json")
    s.vertex_sets_path = sets_path
    assert bpy.ops.hps.export_vertex_sets() == {"FINISHED"}
    bpy.ops.object.mode_set(mode="OBJECT")
    saved = json.load(open(sets_path))
    print("contact sets saved", sorted(saved))

    s.result_source = "fit"
    assert bpy.ops.hps.import_result() == {"FINISHED"}
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (0, expected["frames"] - 1)
    scene.frame_set(expected["frames"] - 1)
    wrist = arm.matrix_world @ arm.pose.bones["left_wrist"].head
    err = float(np.linalg.norm(np.array(wrist) - expected["left_wrist_last"]))
    assert err < 1e-3, err
    print("result played back", round(err, 6))

    # The engine's buttons: greyed out with a preference that points nowhere, with the reason.
    prefs = bpy.context.preferences.addons[module].preferences
    prefs.hps_executable = "/nonexistent/hps"
    assert not bpy.ops.hps.run_fit.poll() and not bpy.ops.hps.render_video.poll()
    try:
        bpy.ops.hps.run_fit()
        raise AssertionError("run_fit ran without an engine")
    except RuntimeError as exc:
        assert "make install" in str(exc), str(exc)
    print("engine buttons greyed out")
    prefs.hps_executable = ""
    engine = importlib.import_module(module + ".hps_blender.preferences").hps_command()
    print("engine-command", json.dumps(engine))
    for name in ("torch", "scipy", "cv2", "pycolmap", "roma", "anny"):
        assert name not in sys.modules, name
    print("no heavy module was imported")
""")


def test_the_zip_works_in_a_blender_with_nothing_else(bpy_only_python, extension_zip, anny_body, tmp_path):
    capture, expected = _capture(tmp_path / "capture", anny_body)
    script = tmp_path / "use_extension.py"
    script.write_text(SCRIPT)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    # No hps on PATH: the engine can only be the checkout the zip was built from.
    env.update(BLENDER_USER_RESOURCES=str(tmp_path / "blender_user"), PATH="/usr/bin:/bin", OMP_NUM_THREADS="1")
    result = subprocess.run(
        [str(bpy_only_python), str(script), str(extension_zip), str(capture), json.dumps(expected)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=900,
    )
    out = result.stdout
    assert result.returncode == 0, out[-4000:] + result.stderr[-4000:]
    assert f"operators {OPERATORS}" in out
    for step in (
        "scene imported",
        "body added",
        "contact sets saved",
        "result played back",
        "engine buttons greyed out",
        "no heavy module was imported",
    ):
        assert step in out, out[-3000:]
    engine = json.loads(out.split("engine-command ", 1)[1].splitlines()[0])
    assert engine == [str(ROOT / ".venv" / "bin" / "hps")]
    saved = json.loads((capture / "sets.json").read_text())
    assert saved["body_model"] == "anny"
    print(out[-1500:])
