"""The extension through Blender's own extension system: built with blender_ext, installed
with `bpy.ops.extensions.package_install_files`, enabled, used, disabled, enabled again and
uninstalled, in a Blender user folder of its own (BLENDER_USER_RESOURCES)."""

import os
import re
import subprocess
import sys
import textwrap
import zipfile

INSTALL_SCRIPT = textwrap.dedent("""
    import sys, bpy
    zip_path = sys.argv[-1]
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                    enable_on_install=True) == {"FINISHED"}
    module = "bl_ext.user_default.hps"
    assert module in bpy.context.preferences.addons, list(bpy.context.preferences.addons.keys())
    import importlib
    installed = importlib.import_module(module)
    assert "extensions/user_default/hps" in installed.__file__, installed.__file__
    assert importlib.import_module(module + ".hps_blender.properties").addon_package() == module
    assert hasattr(bpy.types, "HPS_PT_body") and hasattr(bpy.context.scene, "hps")
    # The installed copy works: its operators reach hps_core and build the body.
    assert bpy.ops.hps.add_body() == {"FINISHED"}
    assert bpy.context.scene.hps.body_object.type == "ARMATURE"
    print("installed and used")
    # The engine: this Python has it (the bpy module in the .venv), or the preference names one.
    import os, stat, tempfile
    preferences = importlib.import_module(module + ".hps_blender.preferences")
    assert preferences.hps_command() == [sys.executable, "-m", "hps_core.cli"]
    assert bpy.ops.hps.run_fit.poll() and bpy.ops.hps.render_video.poll()
    hps = os.path.join(os.path.realpath(tempfile.mkdtemp()), "hps")
    open(hps, "w").close()
    os.chmod(hps, stat.S_IRWXU)
    prefs = bpy.context.preferences.addons[module].preferences
    prefs.hps_executable = hps
    assert preferences.hps_command() == [hps]
    assert not hasattr(prefs, "core_site_packages")
    print("preferences")
    assert bpy.ops.preferences.addon_disable(module=module) == {"FINISHED"}
    assert not hasattr(bpy.types, "HPS_PT_body") and not hasattr(bpy.types.Scene, "hps")
    assert not hasattr(bpy.types, "HPS_OT_add_body")
    print("disabled")
    assert bpy.ops.preferences.addon_enable(module=module) == {"FINISHED"}
    assert hasattr(bpy.types, "HPS_PT_body") and hasattr(bpy.types.Scene, "hps")
    print("enabled again")
    assert bpy.ops.extensions.package_uninstall(repo_index=1, pkg_id="hps") == {"FINISHED"}
    assert module not in bpy.context.preferences.addons and not hasattr(bpy.types, "HPS_PT_body")
    print("uninstalled")
""")


def test_extension_builds_installs_enables_disables_and_uninstalls(tmp_path, extension_zip):
    zip_path = extension_zip
    names = zipfile.ZipFile(zip_path).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names and "hps_blender/rig.py" in names
    assert not [n for n in names if "__pycache__" in n]
    script = tmp_path / "install.py"
    script.write_text(INSTALL_SCRIPT)
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "blender_user"), "OMP_NUM_THREADS": "1"}
    # Run from outside the checkout, so that only the installed copy can provide the extension.
    result = subprocess.run(
        [sys.executable, str(script), str(zip_path)], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    for step in ("installed and used", "preferences", "disabled", "enabled again", "uninstalled"):
        assert step in result.stdout
    assert (tmp_path / "blender_user").is_dir()


def test_a_failing_blender_test_fails_pytest(tmp_path):
    # A Blender test's failure must come through pytest's exit status.
    (tmp_path / "test_broken.py").write_text(
        textwrap.dedent("""
        import bpy
        def test_empty_file_has_no_objects():
            bpy.ops.wm.read_homefile(use_empty=True)
            bpy.ops.mesh.primitive_cube_add()
            assert len(bpy.data.objects) == 0
    """)
    )
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert result.returncode == 1, result.stdout
    assert re.search(r"1 failed", result.stdout)
