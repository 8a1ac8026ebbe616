"""``hps localize --ray``: Localizer actors on the session's local Ray give the output of
one process, resume, survive a killed actor, name a chunk that fails, stop on Ctrl-C
keeping what was done, and refuse a bad address or a path the cluster does not see."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from helpers import ROOT, localize_images, run_hps, walk_queries

from hps_core.config import LocalizeSection
from hps_core.errors import InputError
from hps_core.stages.localize import run_localize

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def walk(tiny_capture, tmp_path_factory):
    """20 consecutive frames near the tiny capture's database photos (test_tracking's walk),
    and their localization by one process, in full and with tracking."""
    db, out = walk_queries(tiny_capture, tmp_path_factory.mktemp("ray_walk"))
    single = {}
    for name, extra in (("full", ()), ("tracked", ("--set", "localize.track=4"))):
        path = out / name / "localization.json"
        result = localize(db, out, path, *extra)
        assert result.returncode == 0, result.stderr
        single[name] = json.loads(path.read_text())
    assert sum(v is not None for v in single["full"].values()) >= 15
    return db, out, single


def localize(db, queries, out, *extra):
    return localize_images(db, queries / "query_camera.json", queries / "images", out, *extra)


def test_ray_gives_the_poses_of_one_process_and_resumes(walk, ray_address, tmp_path):
    """Chunks of 6 frames on 2 actors: the same poses as one process, in full and with
    tracking (whole runs per chunk); a run over the first 9 frames, then over all 20,
    localizes only the 11 new ones, and its output is the same."""
    db, queries, single = walk
    for name, extra in (("full", ()), ("tracked", ("--set", "localize.track=4"))):
        out = tmp_path / name / "localization.json"
        more = ("--set", "localize.ray_actors=5")  # no more actors than the 2 CPUs hold
        result = localize(db, queries, out, "--ray", ray_address, "--set", "localize.ray_chunk=6", *more, *extra)
        assert result.returncode == 0, result.stderr
        assert "2 Localizer actor(s)" in result.stdout + result.stderr
        assert json.loads(out.read_text()) == single[name], name
        stats = json.loads((out.parent / "localization_stats.json").read_text())
        assert set(stats["frames"]) == set(single[name]) and "failed_chunks" not in stats
    out = tmp_path / "resumed" / "localization.json"
    first = localize(db, queries, out, "--ray", ray_address, "--last", "8", "--set", "localize.ray_chunk=4")
    assert first.returncode == 0, first.stderr
    assert len(json.loads(out.read_text())) == 9
    again = localize(db, queries, out, "--ray", ray_address, "--set", "localize.ray_chunk=4")
    assert again.returncode == 0, again.stderr
    assert "11 new, 9 from the last run" in again.stdout
    assert json.loads(out.read_text()) == single["full"]
    rerun = localize(db, queries, out, "--ray", ray_address)
    assert rerun.returncode == 0 and "0 new, 20 from the last run" in rerun.stdout


def _kill_an_actor_once_working(lines: list, restart: bool, killed: list) -> None:
    """Once the run's first chunk is done (the others in flight, two per actor), kill the
    first actor (Ray restarts it when ``restart``)."""
    import ray

    deadline = time.monotonic() + 120
    while not any(line.startswith("ray: frames ") for line in lines) and time.monotonic() < deadline:
        time.sleep(0.01)
    (name,) = [
        a["name"]
        for a in ray.util.list_named_actors(all_namespaces=True)
        if a["name"].startswith("hps-localize-") and a["name"].endswith("-0")
    ]
    ray.kill(ray.get_actor(name, namespace=ray.get_runtime_context().namespace), no_restart=not restart)
    killed.append(name)


def _run_in_process(db, queries, out, conf, kill_restart: bool):
    lines, killed = [], []
    killer = threading.Thread(target=_kill_an_actor_once_working, args=(lines, kill_restart, killed), daemon=True)
    killer.start()
    summary = run_localize(
        db, queries / "query_camera.json", out, conf, images=queries / "images", log=lambda line: lines.append(line)
    )
    killer.join(timeout=60)
    return summary, killed, lines


def test_a_killed_actor_is_restarted_and_its_chunk_retried(walk, ray_address, tmp_path):
    """An actor killed in the middle of the run (this process's Ray: the session's):
    Ray restarts it and retries its chunk, and the output is that of one process."""
    db, queries, single = walk
    conf = LocalizeSection(ray=ray_address, ray_chunk=2)
    out = tmp_path / "localization.json"
    summary, killed, lines = _run_in_process(db, queries, out, conf, kill_restart=True)
    assert killed, lines
    assert summary["failed_chunks"] == [] and summary["new"] == 20, lines
    assert json.loads(out.read_text()) == single["full"]


def test_a_chunk_that_still_fails_is_named_and_the_rest_is_kept(walk, ray_address, tmp_path):
    """An actor killed for good: its chunks are named in the log and in the stats, the other
    actor localizes the rest, and a rerun localizes the failed chunks' frames only."""
    db, queries, single = walk
    conf = LocalizeSection(ray=ray_address, ray_chunk=2)
    out = tmp_path / "localization.json"
    summary, killed, lines = _run_in_process(db, queries, out, conf, kill_restart=False)
    assert killed, lines
    failed = summary["failed_chunks"]
    assert failed and all("its actor died" in c["error"] for c in failed), failed
    assert any("failed: its actor died" in line for line in lines)
    stats = json.loads((tmp_path / "localization_stats.json").read_text())
    assert stats["failed_chunks"] == failed
    done = json.loads(out.read_text())
    lost = {f"{i:06d}" for c in failed for i in range(int(c["frames"][0]), int(c["frames"][1]) + 1)}
    assert set(done) == set(single["full"]) - lost and all(done[k] == single["full"][k] for k in done)
    again = localize(db, queries, out, "--ray", ray_address)
    assert again.returncode == 0, again.stderr
    assert f"{len(lost)} new, {20 - len(lost)} from the last run" in again.stdout
    assert json.loads(out.read_text()) == single["full"]


def test_ctrl_c_stops_the_actors_and_keeps_the_finished_chunks(walk, ray_address, tmp_path):
    """SIGINT once two chunks are done: exit 130, the finished chunks kept (as one process
    localized them), no actor left, and a rerun localizes the rest only."""
    import ray

    db, queries, single = walk
    out = tmp_path / "localization.json"
    args = ["--db", str(db), "--camera", str(queries / "query_camera.json"), "--images", str(queries / "images")]
    proc = subprocess.Popen(
        [sys.executable, "-m", "hps_core.cli", "localize", *args, "--out", str(out), "--ray", ray_address]
        + ["--set", "localize.ray_chunk=2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    finished = 0
    for line in proc.stdout:
        finished += line.startswith("ray: frames ")
        if finished == 2:  # the generator resumed after the first chunk's frames were taken in
            proc.send_signal(signal.SIGINT)
            break
    rest = proc.communicate(timeout=120)[0]
    assert proc.returncode == 130, rest
    done = json.loads(out.read_text())
    assert 2 <= len(done) < 20 and all(done[k] == single["full"][k] for k in done)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(
        a["name"].startswith("hps-localize-") for a in ray.util.list_named_actors(all_namespaces=True)
    ):
        time.sleep(0.2)
    assert not [a for a in ray.util.list_named_actors(all_namespaces=True) if a["name"].startswith("hps-localize-")]
    again = localize(db, queries, out, "--ray", ray_address)
    assert again.returncode == 0, again.stderr
    assert f"{20 - len(done)} new, {len(done)} from the last run" in again.stdout
    assert json.loads(out.read_text()) == single["full"]


def test_a_bad_address_or_a_path_the_cluster_does_not_see_is_an_input_error(walk, ray_address, tmp_path):
    """Nothing answers at the address, or it is no address: exit 2, one line that says so,
    and no output; a path missing on a node is named with the node."""
    from hps_core.cluster import require_shared_paths

    db, queries, _ = walk
    out = tmp_path / "localization.json"
    for address, problem in (("127.0.0.1:1", "no Ray cluster answers there"), ("nowhere", "not a Ray address")):
        result = localize(db, queries, out, "--ray", address)
        assert result.returncode == 2, result.stderr
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and f"--ray {address}" in lines[0] and problem in lines[0], result.stderr
        assert not out.exists()
    with pytest.raises(InputError, match="3 CPUs per actor, but the cluster has 2"):
        run_localize(
            db,
            queries / "query_camera.json",
            out,
            LocalizeSection(ray=ray_address, ray_cpus_per_actor=3),
            images=queries / "images",
            log=lambda _: None,
        )
    assert not out.exists()
    with pytest.raises(InputError, match="not found on Ray node .*shared folder"):
        require_shared_paths([db, tmp_path / "not_on_any_node"])
    require_shared_paths([db, queries / "images"])


def test_ray_reads_the_video_frames_it_is_given(tiny_capture, walk, ray_address, tmp_path):
    """Frames of the tiny capture's video, each actor seeking to its chunks: the output of
    one process decoding from the start."""
    db, _, _ = walk
    video = next((tiny_capture / "sensors").glob("*.mp4"))
    outs = {}
    for name, extra in (("single", ()), ("ray", ("--ray", ray_address, "--set", "localize.ray_chunk=3"))):
        out = tmp_path / name / "localization.json"
        args = ("--db", str(db), "--camera", str(tiny_capture / "gt" / "camera.json"), "--video", str(video))
        result = run_hps("localize", *args, "--out", str(out), "--every", "25", "--last", "240", *extra)
        assert result.returncode == 0, result.stderr
        outs[name] = json.loads(out.read_text())
    assert list(outs["ray"]) == [str(i) for i in range(0, 241, 25)]
    assert outs["ray"] == outs["single"]
