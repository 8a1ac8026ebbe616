"""scripts/hps_batch.py: several captures and globs, one log per capture, the exit status
and summary when one fails; the arguments after `--` (Blender's command line)."""

import importlib.util
import subprocess
import sys

import numpy as np
import pytest
from helpers import ROOT, copy_inputs, run_hps

SCRIPT = ROOT / "scripts" / "hps_batch.py"


@pytest.fixture(scope="module")
def batch():
    spec = importlib.util.spec_from_file_location("hps_batch", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_batch(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=ROOT, timeout=600)


def test_arguments_after_the_double_dash(batch):
    blender_argv = ["blender", "-b", "--factory-startup", "--python", "scripts/hps_batch.py", "--", "fit", "a", "b"]
    assert batch.script_args(blender_argv) == ["fit", "a", "b"]
    assert batch.script_args(["scripts/hps_batch.py", "render", "a", "--out", "x.mp4"]) == [
        "render",
        "a",
        "--out",
        "x.mp4",
    ]
    args = batch.build_parser().parse_args(batch.script_args(blender_argv + ["--algorithm", "main", "--steps", "3"]))
    assert (args.command, args.captures, args.algorithm, args.steps) == ("fit", ["a", "b"], "main", 3)


def test_globs_expand_to_capture_folders(batch, tmp_path):
    for name in ("cap_b", "cap_a", "other"):
        (tmp_path / name).mkdir()
    (tmp_path / "cap_file").write_text("not a folder")
    captures, unmatched = batch.expand_captures(
        [str(tmp_path / "cap_*"), str(tmp_path / "other"), str(tmp_path / "cap_a"), str(tmp_path / "none_*")]
    )
    assert captures == [tmp_path / "cap_a", tmp_path / "cap_b", tmp_path / "other"]  # sorted, no duplicates
    assert unmatched == [str(tmp_path / "none_*")]


def test_output_per_capture(batch, tmp_path):
    cap = tmp_path / "walk1"
    assert batch.output_for(None, cap, 3) is None
    assert batch.output_for(str(tmp_path / "v" / "{name}_fit.mp4"), cap, 3) == str(tmp_path / "v" / "walk1_fit.mp4")
    assert batch.output_for(str(tmp_path) + "/", cap, 2) == str(tmp_path / "walk1.mp4")
    assert batch.output_for(str(tmp_path / "one.mp4"), cap, 1) == str(tmp_path / "one.mp4")
    with pytest.raises(ValueError, match=r"\{name\}"):
        batch.output_for(str(tmp_path / "one.mp4"), cap, 2)


def test_child_runs_in_the_same_kind_of_process(batch, monkeypatch, tmp_path):
    args = batch.build_parser().parse_args(["render", "c", "--source", "gt", "--split", "--set", "body.model=anny"])
    command = batch.child_command(args, tmp_path / "c", str(tmp_path / "c.mp4"))
    assert command[:2] == [sys.executable, str(SCRIPT)]
    own = command[2:]
    assert own[:3] == ["--child", "render", str(tmp_path / "c")] and "--split" in own and "--no-audio" not in own
    assert own[own.index("--out") + 1] == str(tmp_path / "c.mp4") and own[-2:] == ["--set", "body.model=anny"]
    monkeypatch.setattr(batch, "blender_binary", lambda: "/opt/blender/blender")
    command = batch.child_command(args, tmp_path / "c", None)
    assert command[: command.index("--") + 1] == [
        "/opt/blender/blender",
        "-b",
        "--factory-startup",
        "--python-exit-code",
        "1",
        "--python",
        str(SCRIPT),
        "--",
    ]
    assert "--out" not in command


def test_exit_status_and_summary_of_mixed_failures(batch, monkeypatch, tmp_path, capsys):
    caps = [tmp_path / n for n in ("good", "bad", "broken")]
    for c in caps:
        c.mkdir()
    outcomes = {"good": (0, ""), "bad": (2, "bad/x.npz: broken"), "broken": (1, "internal error: ZeroDivisionError")}
    monkeypatch.setattr(batch, "run_child", lambda command, log, name: outcomes[name])
    args = batch.build_parser().parse_args(["fit", str(tmp_path / "*")])
    assert batch.run_batch(args) == 1  # an internal failure outweighs bad input
    out = capsys.readouterr().out
    assert "1 ok, 2 failed" in out and "bad/x.npz: broken" in out and "ZeroDivisionError" in out
    args = batch.build_parser().parse_args(["fit", str(caps[0]), str(caps[1])])
    assert batch.run_batch(args) == 2
    args = batch.build_parser().parse_args(["fit", str(caps[0])])
    assert batch.run_batch(args) == 0


def test_batch_render_runs_the_good_capture_and_names_the_bad(tiny_capture, tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    videos = tmp_path / "videos"
    result = run_batch(
        "-b",
        "--",
        "render",
        str(tiny_capture),
        str(bad),
        str(tmp_path / "nothing_*"),
        "--source",
        "gt",
        "--out",
        str(videos / "{name}.mp4"),
        "--width",
        "64",
        "--height",
        "48",
        "--last",
        "5",
        "--no-audio",
    )
    assert result.returncode == 2, result.stdout + result.stderr
    import av

    with av.open(str(videos / f"{tiny_capture.name}.mp4")) as c:
        assert c.streams.video[0].frames == 6 and not c.streams.audio
    good_log = tiny_capture / "work" / "logs" / "batch_render.log"
    assert "render: wrote" in good_log.read_text() and "100%" in good_log.read_text()
    bad_log = (bad / "work" / "logs" / "batch_render.log").read_text()
    assert "hps_batch: error:" in bad_log and "motion.npz" in bad_log
    summary = result.stdout[result.stdout.index("hps_batch render:") :]
    assert "1 ok, 2 failed" in summary
    assert f"FAILED  {bad}: {bad / 'gt' / 'motion.npz'}" in summary
    assert "no capture folder matches" in summary
    assert f"[{tiny_capture.name}] render: follow frame 6/6" in result.stdout  # the children's output, prefixed


@pytest.fixture(scope="module")
def fit_inputs(tiny_capture, tmp_path_factory):
    """A tiny capture ready to fit (IMU processed, localization simulated), and one without
    work/imu.npz."""
    from hps_core.synth.localization import simulate_capture_localization

    root = tmp_path_factory.mktemp("batch_fit")
    good = copy_inputs(tiny_capture, root / "walk_good")
    simulate_capture_localization(good, seed=4)
    assert run_hps("imu", str(good)).returncode == 0
    bad = copy_inputs(tiny_capture, root / "walk_bad")
    simulate_capture_localization(bad, seed=4)
    return good, bad


def test_batch_fit_glob_one_bad_capture(fit_inputs):
    good, bad = fit_inputs
    result = run_batch("fit", str(good.parent / "walk_*"), "--steps", "5", "--algorithm", "main")
    assert result.returncode == 2, result.stdout + result.stderr
    z = np.load(good / "work" / "result.npz")
    assert str(z["algorithm"]) == "main" and z["pose"].shape[1:] == (24, 3)
    assert "windows done; window 1 " in (good / "work" / "logs" / "batch_fit.log").read_text()
    assert "imu.npz" in (bad / "work" / "logs" / "batch_fit.log").read_text()
    assert not (bad / "work" / "result.npz").exists()
    summary = result.stdout[result.stdout.index("hps_batch fit:") :]
    assert "1 ok, 1 failed" in summary and f"FAILED  {bad}: " in summary and "imu.npz" in summary
    assert f"ok      {good}" in summary


@pytest.mark.slow
def test_batch_fit_on_ray_runs_a_task_per_capture_with_the_same_summary_and_result(fit_inputs, ray_address):
    """Two captures as two Ray tasks on the session's Ray: the summary and exit status of a
    batch without Ray, each log in its capture's folder, and the fitted poses of a run
    without Ray; an address where nothing answers exits 2 before any work."""
    good, bad = fit_inputs
    args = ("fit", str(good), str(bad), "--steps", "5", "--algorithm", "main")
    result = run_batch(*args, "--ray", ray_address, "--ray-cpus", "1")
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stdout.count("(a Ray task)") == 2
    summary = result.stdout[result.stdout.index("hps_batch fit:") :]
    assert "1 ok, 1 failed" in summary and f"FAILED  {bad}: " in summary and "imu.npz" in summary
    assert "imu.npz" in (bad / "work" / "logs" / "batch_fit.log").read_text()
    on_ray = np.load(good / "work" / "result.npz")["pose"]
    alone = run_batch("fit", str(good), "--steps", "5", "--algorithm", "main")
    assert alone.returncode == 0, alone.stdout + alone.stderr
    np.testing.assert_array_equal(np.load(good / "work" / "result.npz")["pose"], on_ray)

    nowhere = run_batch("fit", str(good), "--ray", "127.0.0.1:1")
    assert nowhere.returncode == 2
    assert "hps_batch: error: --ray 127.0.0.1:1: no Ray cluster answers there" in nowhere.stderr
