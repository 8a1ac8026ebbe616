"""The package layout the design fixes: a bpy-free core, a valid Blender extension."""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

from helpers import ROOT

BPY_IMPORT = re.compile(r"^\s*(import\s+bpy\b|from\s+bpy\b|import\s+mathutils\b|from\s+mathutils\b)", re.M)


def test_core_source_never_imports_bpy():
    offenders = [
        str(p.relative_to(ROOT))
        for p in (ROOT / "hps_core").rglob("*.py")
        if BPY_IMPORT.search(p.read_text(encoding="utf-8"))
    ]
    assert offenders == []


def test_core_imports_with_bpy_unavailable():
    # bpy set to None in sys.modules makes any `import bpy` raise ImportError.
    code = (
        "import sys, pkgutil, importlib; sys.modules['bpy'] = None; import hps_core; "
        "[importlib.import_module(m.name) for m in pkgutil.walk_packages(hps_core.__path__, 'hps_core.')]; "
        "print('ok')"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"


def _blender_ext_cli() -> Path:
    spec = importlib.util.find_spec("bpy")
    base = Path(next(iter(spec.submodule_search_locations)))
    matches = sorted(base.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    assert matches, f"no blender_ext.py inside the bpy wheel at {base}"
    return matches[0]


def test_manifest_passes_blenders_validator():
    result = subprocess.run(
        [sys.executable, str(_blender_ext_cli()), "validate", str(ROOT)], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Success" in result.stdout


def test_validator_rejects_a_broken_manifest(tmp_path):
    # The check above must be able to fail.
    broken = tmp_path / "ext"
    broken.mkdir()
    (broken / "__init__.py").write_text("")
    text = (ROOT / "blender_manifest.toml").read_text()
    (broken / "blender_manifest.toml").write_text(text.replace('blender_version_min = "4.2.0"', ""))
    result = subprocess.run(
        [sys.executable, str(_blender_ext_cli()), "validate", str(broken)], capture_output=True, text=True, timeout=120
    )
    assert result.returncode != 0


def test_extension_registers_and_unregisters_cleanly():
    code = (
        "import bpy, hps_blender\n"
        "hps_blender.register()\n"
        "assert hasattr(bpy.types, 'HPS_PT_main')\n"
        "hps_blender.unregister()\n"
        "assert not hasattr(bpy.types, 'HPS_PT_main')\n"
        "hps_blender.register(); hps_blender.unregister()\n"
        "print('ok')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("ok")


def test_every_registered_blender_class_and_operator_has_the_prefix():
    names, idnames = [], []
    for path in (ROOT / "hps_blender").glob("*.py"):
        source = path.read_text()
        names += re.findall(r"^class\s+(\w+)\(.*bpy\.types\.", source, re.M)
        idnames += re.findall(r'^\s+bl_idname\s*=\s*"([^"]+)"', source, re.M)
    assert len(names) >= 10 and all(n.startswith("HPS_") for n in names), names
    operators = [i for i in idnames if "." in i]
    assert operators and all(i.startswith("hps.") for i in operators), operators
    assert all(i.startswith("HPS_") for i in idnames if "." not in i), idnames


def test_extension_modules_import_only_bpy_at_the_top():
    # Heavy modules (numpy, torch, hps_core) load inside operators, not at registration.
    code = (
        "import sys, bpy, hps_blender; hps_blender.register(); "
        "print(sorted(m for m in ('numpy', 'torch', 'hps_core', 'scipy') if m in sys.modules))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "torch" not in result.stdout and "hps_core" not in result.stdout, result.stdout


# What Blender's side imports from the core: it must load in a Blender whose Python has
# numpy and nothing else (tests/blender/test_blender_zip.py checks the whole extension there).
BLENDER_FACING = (
    "hps_core.body",
    "hps_core.body.anny_model",
    "hps_core.body.vertex_sets",
    "hps_core.geometry.camera",
    "hps_core.capture",
    "hps_core.config",
    "hps_core.errors",
    "hps_core.outputs",
    "hps_core.render.playback",
    "hps_core.geometry.rotations",
    "hps_core.geometry.scene_field",
    "hps_core.geometry.scene_io",
)


def test_blender_facing_core_modules_import_with_numpy_only():
    code = (
        "import sys, importlib\n"
        "for name in ('torch', 'roma', 'scipy', 'cv2', 'pycolmap', 'anny', 'h5py', 'av', 'sklearn'):\n"
        "    sys.modules[name] = None\n"
        f"for name in {BLENDER_FACING!r}:\n"
        "    importlib.import_module(name)\n"
        "print('ok')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"


def _builder():
    spec = importlib.util.spec_from_file_location("build_extension", ROOT / "scripts" / "build_extension.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_manifest_and_pyproject_agree(tmp_path):
    import tomllib

    builder = _builder()
    wheels = builder.manifest_wheels()
    assert wheels["hps_core"] == tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    assert manifest["platforms"] == ["linux-x64"] and "files" in manifest["permissions"]
    (tmp_path / "pyproject.toml").write_text(
        (ROOT / "pyproject.toml").read_text().replace('version = "0.1.0"', 'version = "0.2.0"')
    )
    (tmp_path / "blender_manifest.toml").write_text((ROOT / "blender_manifest.toml").read_text())
    try:
        builder.manifest_wheels(tmp_path)
        raise AssertionError("a version mismatch went through")
    except builder.BuildError as exc:
        assert "0.2.0" in str(exc)


# ---------------------------------------------------------------- the core's own structure


def _core_modules() -> dict[str, Path]:
    modules = {}
    for path in (ROOT / "hps_core").rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


def _imported_core_modules(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Every hps_core module that ``name`` imports, function-local imports included (an
    ``from a import b`` counts as a.b when that is a module, else as a)."""
    import ast

    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
        else:
            continue
        for target in targets:
            if target not in modules or target == name:
                continue
            found.add(target)
            # Importing a.b.c runs a/__init__ and a/b/__init__ first: an edge to each
            # package above the target that does not also hold the importer.
            parts = target.split(".")
            for k in range(2, len(parts)):
                parent = ".".join(parts[:k])
                if parent in modules and not name.startswith(parent + "."):
                    found.add(parent)
    return found


def _import_graph() -> dict[str, set[str]]:
    modules = _core_modules()
    return {name: _imported_core_modules(name, path, modules) for name, path in modules.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_core_never_names_the_blender_package():
    offenders = [
        str(p.relative_to(ROOT))
        for p in (ROOT / "hps_core").rglob("*.py")
        if "hps_blender" in p.read_text(encoding="utf-8")
    ]
    assert offenders == []


def test_no_import_cycle_in_the_core():
    assert _cycles(_import_graph()) == []


def test_the_cycle_check_can_fail():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_stages_are_leaves():
    graph = _import_graph()
    offenders = {
        name: sorted(d for d in deps if d.startswith("hps_core.stages."))
        for name, deps in graph.items()
        if name.startswith("hps_core.stages.")
    }
    assert {k: v for k, v in offenders.items() if v} == {}
    # Only the CLI and the workflows that chain stages import them.
    users = sorted(
        name
        for name, deps in graph.items()
        if any(d.startswith("hps_core.stages.") for d in deps)
        and not name.startswith(("hps_core.stages", "hps_core.workflows"))
        and name != "hps_core.cli"
    )
    assert users == []


def test_the_top_level_shim_imports_as_a_plain_module_too():
    # pytest imports the checkout's __init__.py as a plain module when the checkout's folder
    # is not a valid package name (a clone in "hps-blender", or mktemp's "tmp.x1y2").
    import hps_blender

    spec = importlib.util.spec_from_file_location("__init__", ROOT / "__init__.py")
    shim = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(shim)
    assert shim.register is hps_blender.register and shim.unregister is hps_blender.unregister
