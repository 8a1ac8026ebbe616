import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REAL_DATA = ROOT.parent / "shared" / "data" / "real"


def real_file(relative: str) -> Path:
    """A real recording from ../shared/data/real. Missing: skip locally, fail under CI."""
    path = REAL_DATA / relative
    if not path.exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"real test data missing under CI: {path}")
        pytest.skip(f"real test data missing: {path}")
    return path


def run_hps(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hps_core.cli", *args], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=300)


@pytest.fixture(scope="session")
def anny_body():
    """The folded Anny model, built once per session (the first build takes a minute or two)."""
    from hps_core.body.anny_model import load_anny

    return load_anny()


@pytest.fixture(scope="session")
def anny_reference():
    """Anny's own model, as the folded model was built from it."""
    from hps_core.body.anny_model import make_anny

    return make_anny()


@pytest.fixture(scope="session")
def capsule_body():
    from hps_core.body.capsule import make_capsule_body

    return make_capsule_body()


@pytest.fixture(scope="session")
def tiny_capture(tmp_path_factory, anny_body):
    """A `hps synth --preset tiny --seed 1` capture, made once per session (about a minute).
    Tests may add files under its work/ folder, never change its inputs."""
    out = tmp_path_factory.mktemp("synth") / "capture"
    result = run_hps("synth", "--preset", "tiny", "--seed", "1", "--out", str(out))
    assert result.returncode == 0, result.stderr
    return out
