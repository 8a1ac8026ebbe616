"""Tracking between keyframes (`localize.track`): a walk of consecutive frames near the
database photos of the tiny capture, localized in full and with tracking."""

import json

import numpy as np
import pytest
from helpers import localize_images, walk_queries

from hps_core.stages.localize import _runs_of
from hps_core.synth.queries import frame_errors


def test_runs_are_consecutive_frames_of_at_most_the_given_length():
    frames = [(i, str(i), None) for i in (0, 2, 4, 6, 8, 12, 14, 16)]
    runs = [[key for _, key, _ in run] for run in _runs_of(iter(frames), 3, 2)]
    assert runs == [["0", "2", "4"], ["6", "8"], ["12", "14", "16"]]
    assert list(_runs_of(iter([]), 3, 1)) == []


@pytest.fixture(scope="module")
def walk(tiny_capture, tmp_path_factory):
    """20 frames walking 1.5 cm and turning 0.4 degrees per frame from a database station."""
    return walk_queries(tiny_capture, tmp_path_factory.mktemp("walk"))


@pytest.mark.slow
def test_tracked_frames_are_as_accurate_as_full_localization(walk, tmp_path):
    db, queries = walk
    truth = json.loads((queries / "query_poses.json").read_text())
    runs = {}
    for name, extra in (("full", ()), ("tracked", ("--set", "localize.track=9"))):
        out = tmp_path / name / "localization.json"
        result = localize_images(db, queries / "query_camera.json", queries / "images", out, *extra)
        assert result.returncode == 0, result.stderr
        runs[name] = (json.loads(out.read_text()), json.loads((out.parent / "localization_stats.json").read_text()))
    full, tracked = runs["full"][0], runs["tracked"][0]
    assert set(full) == set(tracked) == set(truth)
    stats = runs["tracked"][1]["frames"]
    keyframes = [k for k, s in stats.items() if not s.get("tracked")]
    assert {"000000", "000010"} <= set(keyframes)
    followed = [k for k, s in stats.items() if s.get("tracked")]
    assert len(followed) >= 15, stats  # 18 frames after the two keyframes; few fall back
    assert all(stats[k]["tracked_points"] >= stats[k]["inliers"] >= 30 for k in followed)
    assert all(set(stats[k]["seconds"]) == {"undistort", "tracking", "pose"} for k in followed)
    _, dp_full, dr_full = frame_errors(full, truth)
    found, dp, dr = frame_errors({k: tracked[k] for k in followed}, truth)
    assert len(found) == len(followed)
    assert np.median(dp) < max(0.02, 2 * np.median(dp_full)) and np.median(dr) < max(0.3, 2 * np.median(dr_full))
    assert dp.max() < 0.1 and dr.max() < 1.0

    # The same output with two processes (each takes whole runs of frames), and a rerun
    # skips everything.
    out = tmp_path / "two" / "localization.json"
    extra = ("--set", "localize.track=9", "--workers", "2")
    result = localize_images(db, queries / "query_camera.json", queries / "images", out, *extra)
    assert result.returncode == 0, result.stderr
    assert json.loads(out.read_text()) == tracked
    again = localize_images(db, queries / "query_camera.json", queries / "images", out, *extra)
    assert again.returncode == 0 and "0 new, 20 from the last run" in again.stdout


@pytest.mark.slow
def test_a_negative_track_is_an_input_error(walk, tmp_path):
    db, queries = walk
    out = tmp_path / "l.json"
    result = localize_images(db, queries / "query_camera.json", queries / "images", out, "--set", "localize.track=-1")
    assert result.returncode == 2 and "localize.track" in result.stderr and not out.exists()
