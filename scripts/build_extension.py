"""Build the Blender extension zip from the top level of the repository.

    .venv/bin/python scripts/build_extension.py [--out dist]     (what `make extension` runs)

1. ``wheels/hps_core-<version>-py3-none-any.whl``: a wheel of this project that holds
   ``hps_core`` and its package data (the shipped body model, walk clip, vertex sets and
   schema), built with pip from a staging copy whose pyproject names only ``hps_core``.
   The Blender side needs numpy and nothing heavy from it: torch, pycolmap and OpenCV stay
   in the engine.
2. The other wheels that ``blender_manifest.toml`` lists, exactly those versions, with
   ``pip download`` (from the pip cache, or the package registry).
3. ``hps_blender/build_info.json``: the checkout the zip was built from, so that the
   extension finds this checkout's engine (``.venv/bin/hps``) by itself.
4. Blender's own builder (``blender_ext.py build --split-platforms``, found inside the bpy
   wheel): ``dist/hps-<version>-<platform>.zip``, one per platform of the manifest.

Exit status 2 with one line when the manifest and pyproject disagree.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WHEEL_NAME = re.compile(r"^\./wheels/(?P<name>[A-Za-z0-9_.]+)-(?P<version>[^-]+)-py3-none-any\.whl$")


class BuildError(Exception):
    pass


def blender_ext_cli() -> Path:
    """blender_ext.py inside the bpy wheel of this Python."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("this Python has no bpy module: run the build with the .venv's Python (make extension)")
    base = Path(next(iter(spec.submodule_search_locations)))
    matches = sorted(base.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not matches:
        raise BuildError(f"no blender_ext.py inside the bpy wheel at {base}")
    return matches[0]


def manifest_wheels(root: Path = ROOT) -> dict[str, str]:
    """{distribution name: version} of the wheels the manifest lists; checks that the
    manifest's version is the project's and that it lists the hps_core wheel of it."""
    manifest = tomllib.loads((root / "blender_manifest.toml").read_text())
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    if manifest["version"] != project["version"]:
        raise BuildError(
            f"blender_manifest.toml: version {manifest['version']} is not pyproject.toml's {project['version']}"
        )
    wheels = {}
    for entry in manifest.get("wheels", []):
        m = WHEEL_NAME.match(entry)
        if m is None:
            raise BuildError(
                f"blender_manifest.toml: wheel {entry!r} is not ./wheels/NAME-VERSION-py3-none-any.whl "
                "(the bundled wheels must be pure Python)"
            )
        wheels[m["name"]] = m["version"]
    if wheels.get("hps_core") != project["version"]:
        raise BuildError(f"blender_manifest.toml: it must list ./wheels/hps_core-{project['version']}-py3-none-any.whl")
    return wheels


def _staging_pyproject(root: Path) -> str:
    """pyproject.toml of a distribution named hps-core that holds only hps_core, with the
    project's version, licence and hps_core package data."""
    pyproject = tomllib.loads((root / "pyproject.toml").read_text())
    project = pyproject["project"]
    data = pyproject["tool"]["setuptools"]["package-data"]["hps_core"]
    return "\n".join(
        [
            "[build-system]",
            f"requires = {json.dumps(pyproject['build-system']['requires'])}",
            f"build-backend = {json.dumps(pyproject['build-system']['build-backend'])}",
            "[project]",
            'name = "hps-core"',
            f"version = {json.dumps(project['version'])}",
            f"description = {json.dumps(project['description'])}",
            f"requires-python = {json.dumps(project['requires-python'])}",
            f"license = {json.dumps(project['license'])}",
            # Only numpy: the rest of the engine's dependencies are not bundled with Blender's side.
            'dependencies = ["numpy"]',
            "[tool.setuptools.packages.find]",
            'include = ["hps_core*"]',
            "[tool.setuptools.package-data]",
            f"hps_core = {json.dumps(data)}",
            "",
        ]
    )


def build_core_wheel(root: Path, wheels: Path, log=print) -> Path:
    with tempfile.TemporaryDirectory() as tmp:
        stage = Path(tmp) / "hps-core"
        shutil.copytree(root / "hps_core", stage / "hps_core", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        (stage / "pyproject.toml").write_text(_staging_pyproject(root))
        for name in ("LICENSE", "NOTICE"):  # setuptools puts them into the wheel's metadata
            shutil.copy2(root / name, stage / name)
        log(f"building the hps_core wheel from {root / 'hps_core'}")
        _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--wheel-dir", str(wheels), str(stage)])
    version = tomllib.loads((root / "pyproject.toml").read_text())["project"]["version"]
    path = wheels / f"hps_core-{version}-py3-none-any.whl"
    if not path.exists():
        raise BuildError(f"pip did not write {path}")
    return path


def _run(command: list[str], cwd: Path | None = None) -> str:
    result = subprocess.run(command, capture_output=True, text=True, cwd=cwd)
    if result.returncode != 0:
        raise BuildError(f"{' '.join(command[:4])} ... failed:\n{result.stdout[-2000:]}{result.stderr[-2000:]}")
    return result.stdout


def build(out: Path, root: Path = ROOT, log=print) -> list[Path]:
    """Build the extension zips into ``out``; returns their paths."""
    cli = blender_ext_cli()
    wanted = manifest_wheels(root)
    wheels = root / "wheels"
    shutil.rmtree(wheels, ignore_errors=True)
    wheels.mkdir()
    build_core_wheel(root, wheels, log)
    for name, version in wanted.items():
        if name == "hps_core":
            continue
        log(f"fetching {name}=={version}")
        _run(
            [
                sys.executable,
                "-m",
                "pip",
                "download",
                "--quiet",
                "--no-deps",
                "--only-binary=:all:",
                "--dest",
                str(wheels),
                f"{name}=={version}",
            ]
        )
    present = {p.name for p in wheels.glob("*.whl")}
    expected = {f"{n}-{v}-py3-none-any.whl" for n, v in wanted.items()}
    if present != expected:
        raise BuildError(f"wheels/ holds {sorted(present)}, the manifest lists {sorted(expected)}")
    (root / "hps_blender" / "build_info.json").write_text(json.dumps({"checkout": str(root)}, indent=2) + "\n")
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    version = tomllib.loads((root / "blender_manifest.toml").read_text())["version"]
    for old in out.glob(f"hps-{version}-*.zip"):
        old.unlink()
    log("validating and building with Blender's extension builder")
    _run([sys.executable, str(cli), "validate", str(root)])
    _run(
        [sys.executable, str(cli), "build", "--source-dir", str(root), "--output-dir", str(out), "--split-platforms"],
        cwd=root,
    )
    zips = sorted(out.glob(f"hps-{version}-*.zip"))
    if not zips:
        raise BuildError(f"Blender's builder wrote no hps-{version}-*.zip into {out}")
    for z in zips:
        log(f"wrote {z} ({z.stat().st_size / 1e6:.1f} MB)")
    return zips


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(ROOT / "dist"), help="folder for the zips (default: dist/)")
    args = parser.parse_args(argv)
    try:
        build(Path(args.out))
    except BuildError as exc:
        print(f"build_extension: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
