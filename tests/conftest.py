import signal
from pathlib import Path

import pytest
from helpers import FIT_STEPS, ROOT, copy_inputs, run_hps

# A suite started as a background job of a shell without job control inherits SIGINT
# ignored, and passes that on to every child: the Ctrl-C tests' children would ignore the
# interrupt they send. A handled signal is reset to the default in a child, so handle it here.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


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
    # A minute or two; the whole session depends on it, so a busy machine gets 15 minutes.
    result = run_hps("synth", "--preset", "tiny", "--seed", "1", "--out", str(out), timeout=900)
    assert result.returncode == 0, result.stderr
    return out


@pytest.fixture(scope="session")
def hps_extension():
    """The Blender extension registered in this process (the bpy module), once per session."""
    import hps_blender

    hps_blender.register()
    yield hps_blender
    hps_blender.unregister()


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory) -> Path:
    """The extension zip, built as `make extension` builds it (scripts/build_extension.py)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("build_extension", ROOT / "scripts" / "build_extension.py")
    builder = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(builder)
    (path,) = builder.build(tmp_path_factory.mktemp("dist"), log=lambda *_: None)
    return path


@pytest.fixture
def blender(hps_extension):
    """bpy with the extension registered, reset to an empty file."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy


@pytest.fixture(scope="session")
def fitted_capture(tiny_capture, tmp_path_factory):
    """The tiny capture without its video, localized by simulation and run through `hps run`
    (both fits, 40 steps a window, and the evaluation): (capture, simulation report, run report).
    Tests must not change it."""
    import json

    from hps_core.synth.localization import simulate_capture_localization

    cap = copy_inputs(tiny_capture, tmp_path_factory.mktemp("fit") / "capture")
    report = simulate_capture_localization(cap, seed=4)
    result = run_hps("run", str(cap), "--set", FIT_STEPS, timeout=900)
    assert result.returncode == 0, result.stderr
    return cap, report, json.loads(result.stdout[result.stdout.index("{") :])


@pytest.fixture(scope="session")
def rgbd_capture(tiny_capture, anny_body, tmp_path_factory):
    """The tiny capture's scene (with its database), ground truth, IMU and capture.toml, plus
    three synthetic Kinects: `write_kinects(root, seed=3, seconds=0.5, empty_frames=8)`
    (15 frames each, about 20 s). Tests may add files under its work/ folder, never change
    its inputs."""
    import shutil

    from hps_core.synth.kinect import write_kinects

    root = tmp_path_factory.mktemp("rgbd") / "capture"
    for part in ("scene", "gt", "sensors/imu.mvnx", "capture.toml"):
        src, dst = tiny_capture / part, root / part
        dst.parent.mkdir(parents=True, exist_ok=True)
        (shutil.copytree if src.is_dir() else shutil.copyfile)(src, dst)
    write_kinects(root, seed=3, seconds=0.5, empty_frames=8, model=anny_body, log=lambda *_: None)
    return root


@pytest.fixture(scope="session")
def ray_address():
    """One local Ray for the whole session (2 CPUs, no dashboard; starting one takes 4 to 5
    s): its GCS address, which the CLI's child processes join with ``--ray ADDRESS``, and
    this process's own Ray for in-process runs."""
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="ERROR")
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()
