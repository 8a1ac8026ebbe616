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


def walk_queries(capture: Path, out: Path, frames: int = 20) -> tuple[Path, Path]:
    """``hps map`` of ``capture``, and ``frames`` query images in ``out`` walking 1.5 cm and
    turning 0.4 degrees per frame from its first database station (GoPro-like, 480x360):
    (the database, the queries' folder)."""
    import json

    import numpy as np
    from scipy.spatial.transform import Rotation

    from hps_core.geometry.camera import gopro_like
    from hps_core.outputs import pose_from_json
    from hps_core.synth.queries import write_queries

    result = run_hps("map", str(capture))
    assert result.returncode == 0, result.stderr
    db = json.loads((capture / "scene" / "database" / "poses.json").read_text())
    start = pose_from_json(db[sorted(db)[0]])
    poses = []
    for t in range(frames):
        m = start.copy()
        m[:3, :3] = Rotation.from_rotvec(np.radians(0.4 * t) * np.array([0, 0, 1.0])).as_matrix() @ m[:3, :3]
        m[:3, 3] += t * np.array([0.012, 0.009, 0.0])
        poses.append(m)
    write_queries(capture, out, [f"{t:06d}" for t in range(frames)], np.stack(poses), gopro_like(480, 360))
    return capture / "work" / "database.h5", out


FIT_STEPS = "fit.steps=40"


def copy_inputs(capture: Path, out: Path) -> Path:
    """A capture of the same scene, IMU and ground truth, without the video."""
    for part in ("scene/scan.ply", "sensors/imu.mvnx", "gt", "capture.toml"):
        src, dst = capture / part, out / part
        dst.parent.mkdir(parents=True, exist_ok=True)
        (shutil.copytree if src.is_dir() else shutil.copyfile)(src, dst)
    return out
