"""The background fit: FitJob on real `hps fit` runs of the tiny capture (failing, cancelled,
finished, with the progress parsed from the fit's own log lines), and the hps.run_fit /
hps.cancel_fit operators, polled through ops_fit.poll_jobs() since bpy timers do not run in a
background bpy-module process."""

import os
import shutil
import sys
import time

import pytest
from helpers import copy_inputs, run_hps

SHORT = ["--set", "fit.steps=5"]


@pytest.fixture(autouse=True)
def no_fit_left():
    yield
    from hps_blender import ops_fit

    ops_fit.stop_all_jobs()


@pytest.fixture
def start_job():
    """FitJob(...).start(), with every job it started cancelled after the test."""
    from hps_blender.jobs import FitJob

    jobs = []

    def start(*args, **kwargs):
        jobs.append(FitJob(*args, **kwargs).start())
        return jobs[-1]

    yield start
    for job in jobs:
        job.cancel(wait=True)


@pytest.fixture(scope="module")
def fit_inputs(tiny_capture, tmp_path_factory):
    """The tiny capture with what `hps fit` reads: work/imu.npz and a simulated
    work/localization.json, as tests/core/stages/test_fit.py prepares them."""
    from hps_core.synth.localization import simulate_capture_localization

    cap = copy_inputs(tiny_capture, tmp_path_factory.mktemp("fitjob") / "capture")
    simulate_capture_localization(cap, seed=4)
    result = run_hps("imu", str(cap))
    assert result.returncode == 0, result.stderr
    return cap


def clone(cap, dst):
    """A fresh copy of a prepared capture (no earlier fit, no checkpoints)."""
    for part in ("scene", "gt", "sensors", "capture.toml"):
        (shutil.copytree if (cap / part).is_dir() else shutil.copyfile)(cap / part, dst / part)
    (dst / "work").mkdir()
    for name in ("imu.npz", "localization.json", "sync.json"):
        shutil.copy2(cap / "work" / name, dst / "work" / name)
    return dst


def gone(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_parse_progress_reads_the_fits_lines():
    from hps_blender.jobs import parse_progress

    assert parse_progress("fitting 299 frames in 4 window(s) of 100, 5 Adam steps each, algorithm main", None) == (0, 4)
    line = "fit main: 3/19 windows done; window 5 (frames 360-459) in 0.2 s, checkpoint batched_window_0004.npz"
    assert parse_progress(line, 19) == (3, 19)
    assert parse_progress("resumed 2 window(s) from /x/work/fit/main", 4) == (None, 4)
    assert parse_progress("filter: 284 of 299 frames localized", None) == (None, None)
    # The timed progress line names the window under way, not a finished one.
    assert parse_progress("fit main: 450/1200 steps (38%), 31.2 steps/s, about 24 s left [window 2/4]", 4) == (None, 4)


def test_a_capture_without_inputs_fails_with_the_cli_error(start_job, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    job = start_job(empty, "main")
    assert job.wait(120) == "failed"
    assert job.returncode == 2
    cli = run_hps("fit", str(empty), "--algorithm", "main")
    assert cli.returncode == 2
    error = cli.stderr.strip().splitlines()[-1]
    assert error.startswith("hps: error: ") and str(empty) in error and "missing" in error
    assert job.message == error.removeprefix("hps: error: ")
    assert job.describe() == f"failed: {job.message}"
    log = (empty / "work" / "logs" / "fit_main.log").read_text()
    assert error in log and "# exit status 2" in log
    assert gone(job.pid)


def test_a_short_fit_reports_progress_from_its_log(start_job, fit_inputs, tmp_path):
    from hps_blender.jobs import parse_progress

    cap = clone(fit_inputs, tmp_path / "capture")
    job = start_job(cap, "main", extra_args=SHORT)
    seen = set()
    deadline = time.monotonic() + 180
    while job.poll() == "running" and time.monotonic() < deadline:
        seen.add(job.describe())
        time.sleep(0.02)
    assert job.status == "done", job.lines[-5:]
    assert job.progress == 1.0 and job.windows == 4 and job.windows_done == 4
    assert job.message.startswith("wrote ") and "result.npz" in job.message
    assert (cap / "work" / "result.npz").exists()
    # the fit's real lines, as the log keeps them, give 0/4, 1/4 ... 4/4 in order
    log = (cap / "work" / "logs" / "fit_main.log").read_text().splitlines()
    steps, total = [], None
    for line in log:
        done, total = parse_progress(line, total)
        if done is not None:
            steps.append((done, total))
    assert steps == [(0, 4), (1, 4), (2, 4), (3, 4), (4, 4)]
    assert all(s.startswith("running: ") for s in seen)
    assert log[-1].startswith("# exit status 0")


def test_cancel_a_running_fit_keeps_its_checkpoints(start_job, fit_inputs, tmp_path):
    cap = clone(fit_inputs, tmp_path / "capture")
    job = start_job(cap, "modified", extra_args=["--set", "fit.steps=200"])
    deadline = time.monotonic() + 180
    while job.poll() == "running" and job.windows_done < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert job.status == "running" and job.windows_done == 1, job.lines[-5:]
    assert job.describe() == "running: window 2/4" and job.progress == 0.25
    job.cancel()
    assert job.describe() == "running: cancelling"
    assert job.wait(30) == "cancelled"
    assert gone(job.pid)
    assert job.returncode == 130  # interrupted like Ctrl-C, not killed
    assert job.describe().startswith("cancelled: ")
    assert not (cap / "work" / "result.npz").exists()
    assert len(list((cap / "work" / "fit" / "modified").glob("batched_window_*.npz"))) >= 1
    assert not list((cap / "work").rglob("*.tmp*"))  # no half-written output
    assert "hps: interrupted" in (cap / "work" / "logs" / "fit_modified.log").read_text()


def test_cancel_kills_a_process_that_ignores_the_interrupt(start_job, tmp_path):
    stubborn = [
        sys.executable,
        "-c",
        "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
        "print('fitting 10 frames in 2 window(s) of 8', flush=True); time.sleep(120)",
    ]
    job = start_job(tmp_path, "main", command=stubborn, grace_s=0.5)
    deadline = time.monotonic() + 30
    while job.poll() == "running" and job.windows is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert job.windows == 2 and job.describe() == "running: window 1/2"
    t0 = time.monotonic()
    job.cancel()
    assert job.wait(15) == "cancelled"
    assert time.monotonic() - t0 < 10 and gone(job.pid) and job.returncode == -9


def test_run_fit_needs_a_capture(blender):
    from hps_blender import ops_fit

    with pytest.raises(RuntimeError, match="Capture folder"):
        blender.ops.hps.run_fit()
    blender.context.scene.hps.capture_dir = "/nonexistent/hps_capture"
    with pytest.raises(RuntimeError, match="does not exist"):
        blender.ops.hps.run_fit()
    assert ops_fit.current_job() is None
    assert blender.ops.hps.cancel_fit() == {"CANCELLED"}  # a warning: nothing to cancel


def poll_until_done(ops_fit, timeout=180):
    deadline = time.monotonic() + timeout
    while ops_fit.poll_jobs() is not None:
        assert time.monotonic() < deadline, "the fit did not end"
        time.sleep(0.05)


def test_run_fit_on_a_bad_capture_ends_failed(blender, tmp_path):
    from hps_blender import ops_fit

    for cls in (ops_fit.HPS_OT_run_fit, ops_fit.HPS_OT_cancel_fit):
        assert {"REGISTER", "UNDO"} <= cls.bl_options
    (tmp_path / "scene").mkdir()
    (tmp_path / "scene" / "scan.ply").write_bytes(b"ply\n")  # there, but no work/imu.npz
    s = blender.context.scene.hps
    s.capture_dir = str(tmp_path)
    assert blender.ops.hps.run_fit() == {"FINISHED"}
    assert s.fit_status.startswith("running")
    assert blender.app.timers.is_registered(ops_fit.poll_jobs)
    with pytest.raises(RuntimeError, match="already running"):
        blender.ops.hps.run_fit()
    poll_until_done(ops_fit)
    assert s.fit_status.startswith("failed: ") and "imu.npz" in s.fit_status and "hps imu" in s.fit_status
    assert s.fit_progress == 0.0 and ops_fit.current_job() is None
    ops_fit.stop_all_jobs()
    assert not blender.app.timers.is_registered(ops_fit.poll_jobs)


def test_run_fit_imports_the_result_when_done(blender, fit_inputs, anny_body, tmp_path):
    from hps_blender import ops_fit
    from hps_core.body.vertex_sets import save_vertex_sets

    cap = clone(fit_inputs, tmp_path / "capture")
    s = blender.context.scene.hps
    s.capture_dir, s.fit_algorithm = str(cap), "main"
    sets = tmp_path / "painted.json"  # the panel's saved sets go to the fit
    save_vertex_sets(sets, anny_body.vertex_sets, "anny", anny_body.num_vertices)
    s.vertex_sets_path = str(sets)
    assert blender.ops.hps.run_fit(steps=5) == {"FINISHED"}
    job = ops_fit.current_job()
    assert job.argv[-4:] == ["--steps", "5", "--set", f"body.vertex_sets={sets}"]
    poll_until_done(ops_fit)
    assert s.fit_status.startswith("done: wrote ") and "fail" not in s.fit_status, s.fit_status
    assert s.fit_progress == 1.0
    assert (cap / "work" / "fit" / "main" / "result.npz").exists()
    # The real hps.import_result ran: the body is animated with every frame.
    (arm,) = [o for o in blender.data.objects if o.type == "ARMATURE"]
    assert arm.animation_data.action.name.startswith("HPS_fit")
    # An import that fails is reported in the status line.
    s.result_path = str(tmp_path / "missing.npz")
    note = ops_fit._import_result(blender.context.scene, job)
    assert note.startswith("; importing the result failed: ") and "missing.npz" in note, note


def test_stop_all_jobs_cancels_a_running_fit(blender, fit_inputs, tmp_path):
    from hps_blender import ops_fit

    cap = clone(fit_inputs, tmp_path / "capture")
    blender.context.scene.hps.capture_dir = str(cap)
    blender.ops.hps.run_fit()
    job = ops_fit.current_job()
    time.sleep(0.5)
    assert job.poll() == "running"
    blender.ops.hps.cancel_fit()
    assert blender.context.scene.hps.fit_status == "running: cancelling"
    ops_fit.stop_all_jobs()
    assert job.status == "cancelled" and gone(job.pid)
    assert ops_fit.current_job() is None and not blender.app.timers.is_registered(ops_fit.poll_jobs)
    assert not (cap / "work" / "result.npz").exists()
