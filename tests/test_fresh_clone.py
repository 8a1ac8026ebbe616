"""The fresh-machine promise: a clone with nothing beside it (no ../shared), an empty home
(no HPS or Anny caches, no HPS_MOTION_LIBRARY), installed as the README says (`make
install`, with a warm pip cache), runs the demo's whole chain on the tiny preset: `hps
synth`, `hps run` and the result video."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import ROOT

pytestmark = pytest.mark.slow


def _clone(dest: Path) -> None:
    """The files a clone of this working tree has: tracked, plus new files git does not ignore."""
    listed = (
        subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT,
            capture_output=True,
            check=True,
        )
        .stdout.decode()
        .split("\0")
    )
    for rel in filter(None, listed):
        src = ROOT / rel
        if src.is_file():  # a tracked file deleted in the working tree is not part of it
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def _pip_cache() -> str:
    out = subprocess.run([sys.executable, "-m", "pip", "cache", "dir"], capture_output=True, text=True)
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else str(Path.home() / ".cache" / "pip")


def test_a_fresh_clone_runs_the_demo_chain_on_its_own(tmp_path):
    site = tmp_path / "site"  # the clone's parent: nothing but the clone in it
    clone, home, capture = site / "hps", tmp_path / "home", tmp_path / "capture"
    _clone(clone)
    home.mkdir()
    assert sorted(p.name for p in site.iterdir()) == ["hps"] and not (site / "shared").exists()
    # The machine's pip settings stay (PIP_FIND_LINKS may be where its CPU torch wheel lies).
    env = {k: v for k, v in os.environ.items() if not k.startswith(("HPS_", "ANNY_", "PYTHON", "VIRTUAL_ENV"))}
    base_python = str(Path(sys._base_executable).resolve())
    env.update(HOME=str(home), PIP_CACHE_DIR=_pip_cache(), OMP_NUM_THREADS="1")
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".venv" not in p)

    def run(*command, timeout):
        result = subprocess.run(command, cwd=clone, env=env, capture_output=True, text=True, timeout=timeout)
        assert result.returncode == 0, (
            f"{' '.join(map(str, command))}:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
        )
        return result

    run("make", "install", f"PYTHON={base_python}", timeout=1800)
    freeze = run(str(clone / ".venv" / "bin" / "python"), "-m", "pip", "freeze", timeout=120).stdout
    assert "torch==2.13.0" in freeze and "nvidia-" not in freeze, "a CUDA build of torch was installed"
    hps = str(clone / ".venv" / "bin" / "hps")
    synth = run(hps, "synth", "--preset", "tiny", "--seed", "2", "--out", str(capture), timeout=900)
    pipeline = run(hps, "run", str(capture), timeout=1800)
    render = run(hps, "render", str(capture), "--split", "--width", "320", "--height", "180", timeout=900)

    for rel in ("work/result.npz", "work/metrics.json", "work/localization.json", "work/render_fit.mp4"):
        assert (capture / rel).is_file(), rel
    output = "\n".join(r.stdout + r.stderr for r in (synth, pipeline, render))
    # Quiet: Blender's loader noise is in the logs, not on the terminal.
    assert "EGL" not in output and "Saved:" not in output and "glTF import" not in output
    assert (capture / "work" / "logs" / "synth_blender.log").stat().st_size > 0
    # Progress without a terminal: localize printed plain lines.
    assert "localize: " in pipeline.stdout and "frames/s" in pipeline.stdout
    # The shipped body and walk: nothing was built in the empty home, and nothing outside the clone was read.
    assert not (home / ".cache" / "anny").exists()
    assert not list((home / ".cache" / "hps").rglob("anny-*.npz"))
