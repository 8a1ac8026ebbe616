"""What the tests share: the repository's paths, the real recordings, the CLI in a
subprocess, and small capture helpers. Fixtures live in conftest.py."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
REAL_DATA = ROOT.parent / "shared" / "data" / "real"


def real_file(relative: str) -> Path:
    """A real recording from ../shared/data/real. Missing: skip locally, fail under CI."""
    path = REAL_DATA / relative
    if not path.exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"real test data missing under CI: {path}")
        pytest.skip(f"real test data missing: {path}")
    return path


def run_hps(*args: str, cwd: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hps_core.cli", *args], capture_output=True, text=True, cwd=cwd or ROOT, timeout=timeout
    )


def localize_images(db: Path, camera: Path, images: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    """``hps localize`` of a folder of photos against a database."""
    return run_hps(
        "localize", "--db", str(db), "--camera", str(camera), "--images", str(images), "--out", str(out), *extra
    )


FIT_STEPS = "fit.steps=40"


def copy_inputs(capture: Path, out: Path) -> Path:
    """A capture of the same scene, IMU and ground truth, without the video."""
    for part in ("scene/scan.ply", "sensors/imu.mvnx", "gt", "capture.toml"):
        src, dst = capture / part, out / part
        dst.parent.mkdir(parents=True, exist_ok=True)
        (shutil.copytree if src.is_dir() else shutil.copyfile)(src, dst)
    return out
