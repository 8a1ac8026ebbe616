import os
import time

import pytest

from hps_core.atomic import atomic_path, write_atomic
from hps_core.capture import Capture
from hps_core.errors import InputError


def make_capture(root):
    (root / "scene" / "database").mkdir(parents=True)
    (root / "sensors").mkdir()
    (root / "scene" / "scan.ply").write_text("ply")
    (root / "scene" / "mesh.obj").write_text("v 0 0 0")
    (root / "sensors" / "walk.mvnx").write_text("<mvnx/>")
    (root / "sensors" / "head.mp4").write_bytes(b"\0")
    return Capture.open(root)


def test_finds_conventional_inputs(tmp_path):
    cap = make_capture(tmp_path)
    assert cap.input("scan") == tmp_path / "scene" / "scan.ply"
    assert cap.input("mesh") == tmp_path / "scene" / "mesh.obj"
    assert cap.input("imu") == tmp_path / "sensors" / "walk.mvnx"
    assert cap.input("headcam") == tmp_path / "sensors" / "head.mp4"
    assert cap.input("database").is_dir()
    assert cap.find_input("calibration") is None


def test_capture_toml_moves_an_input(tmp_path):
    make_capture(tmp_path)
    (tmp_path / "other.bvh").write_text("HIERARCHY")
    (tmp_path / "capture.toml").write_text('[inputs]\nimu = "other.bvh"\n[capture]\nfps = 60\n')
    cap = Capture.open(tmp_path)
    assert cap.input("imu") == tmp_path / "other.bvh"
    assert cap.config.capture.fps == 60.0


def test_missing_input_is_an_input_error_naming_the_path(tmp_path):
    cap = Capture.open(tmp_path)
    with pytest.raises(InputError, match="missing scan input") as info:
        cap.input("scan")
    assert str(tmp_path / "scene" / "scan.ply") in str(info.value)


def test_missing_capture_folder(tmp_path):
    with pytest.raises(InputError, match="capture folder does not exist"):
        Capture.open(tmp_path / "nope")


def test_outputs_live_in_work(tmp_path):
    cap = Capture.open(tmp_path)
    assert cap.output("fit") == tmp_path / "work" / "result.npz"
    assert cap.output("localize") == tmp_path / "work" / "localization.json"


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "work" / "result.npz"
    write_atomic(target, b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half-written")
            assert tmp.suffix == ".npz"  # writers that choose a format by suffix still work
            raise RuntimeError("crash mid-write")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in target.parent.iterdir()) == ["result.npz"]


def test_up_to_date_follows_inputs_and_config(tmp_path):
    cap = make_capture(tmp_path)
    scan = cap.input("scan")
    out = cap.output("map")
    assert not cap.is_up_to_date(out, [scan], "abc")
    past = time.time() - 100
    os.utime(scan, (past, past))
    write_atomic(out, b"db")
    assert not cap.is_up_to_date(out, [scan], "abc")  # no stamp yet: never ran to completion
    cap.mark_done(out, "abc")
    assert cap.is_up_to_date(out, [scan], "abc")
    assert cap.is_up_to_date(out, [cap.input("database")], "abc")  # an empty folder of inputs
    assert not cap.is_up_to_date(out, [scan], "changed-config")
    assert not cap.is_up_to_date(out, [tmp_path / "missing.ply"], "abc")
    future = time.time() + 100
    os.utime(scan, (future, future))
    assert not cap.is_up_to_date(out, [scan], "abc")  # the input changed after the output


def test_atomic_outputs_get_the_usual_permissions(tmp_path):
    import os
    import stat

    from hps_core.atomic import write_atomic

    umask = os.umask(0o022)
    try:
        write_atomic(tmp_path / "out.json", "{}")
    finally:
        os.umask(umask)
    assert stat.S_IMODE((tmp_path / "out.json").stat().st_mode) == 0o644
