"""The synthetic Kinects' recording window and placement (hps_core.synth.kinect.place_recording)
over many seeds of the tiny preset: geometry only (the scene mesh and the subject's motion),
nothing rendered and nothing written. Issue 17: `hps synth --preset tiny --kinects` failed on
the seeds whose subject stands by a wall or in a corner at mid-capture."""

import numpy as np
import pytest

from hps_core.errors import InputError

SEEDS = range(24)
# Seeds of `hps synth --preset tiny --kinects --seed N` whose centred window has no three free
# views, so they failed before (of 0 to 10: 3, 6, 8, 9, 10). Seed 3 finds room a window earlier;
# seed 9's subject keeps to a wall of a 4 x 5 m room, where only the fallback rules find room.
FAILED_CENTRED = (3, 9)
SECONDS = 1.0  # write_kinects' default, as `hps synth --kinects` records


def _tiny_inputs(seed: int, model, ik_iters: int = 400) -> tuple[dict, int]:
    """What place_recording needs of `hps synth --preset tiny --seed SEED`, made in memory: the
    scene's mesh and layout and the subject's motion (``ik_iters``: the leg IK's iterations;
    0 leaves the planned motion, the same path and timing, its feet not locked to the floor);
    and the Kinects' seed."""
    from hps_core.synth.generate import PRESETS, _step_seeds
    from hps_core.synth.motion import make_motion
    from hps_core.synth.scene.build import generate_scene

    seeds = _step_seeds(seed, kinects=True)
    p = PRESETS["tiny"]
    mesh, layout = generate_scene(seeds["scene"], "tiny")
    motion = make_motion(model, layout, p.seconds, seeds["motion"], fps=float(p.fps), ik_iters=ik_iters)
    inputs = {
        "files": {"layout": "gt/scene.json", "motion": "gt/motion.npz"},
        "layout": layout,
        "scene_vertices": np.asarray(mesh.vertices, np.float64),
        "scene_faces": np.asarray(mesh.faces, np.int64),
        "motion": {  # as gt/motion.npz holds it
            "pose": motion.pose.astype(np.float32),
            "trans": motion.trans.astype(np.float32),
            "frame_times": np.arange(len(motion.pose)) / float(p.fps),
            "body_model": np.array(model.name),
        },
    }
    return inputs, seeds["kinects"]


@pytest.fixture(scope="module")
def one_gait():
    """make_motion's gait cycle, retargeted once for the module rather than once per seed."""
    import hps_core.synth.motion

    load_gait, cache = hps_core.synth.motion.load_gait, {}

    def once(model, walk=None, rate=60.0):
        key = (id(model), walk, rate)
        if key not in cache:
            cache[key] = (model, load_gait(model, walk, rate))  # the model kept: its id stays its own
        return cache[key][1]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(hps_core.synth.motion, "load_gait", once)
        yield


def _check(recording, inputs, n_frames: int) -> None:
    from hps_core.synth.kinect import CAMERA_NAMES, FPS, _angle_gap, placement_rules, window_starts

    t = inputs["motion"]["frame_times"]
    assert recording.start_s == window_starts(t[0], t[-1], n_frames)[recording.window]
    assert recording.rules == placement_rules(recording.tier)
    np.testing.assert_allclose(recording.times, recording.start_s + np.arange(n_frames) / FPS)
    assert t[0] - 1e-9 <= recording.times[0] and recording.times[-1] <= t[-1] + 1e-9
    assert [k.name for k in recording.kinects] == list(CAMERA_NAMES)
    az = [k.placement["azimuth_deg"] for k in recording.kinects]
    assert min(_angle_gap(a, b) for n, a in enumerate(az) for b in az[n + 1 :]) >= recording.rules["min_separation_deg"]
    lo, hi = recording.rules["distance_m"]
    assert all(lo <= k.placement["distance_m"] <= hi for k in recording.kinects)


def _centred(inputs: dict, n_frames: int) -> float:
    from hps_core.synth.kinect import window_starts

    t = inputs["motion"]["frame_times"]
    return window_starts(t[0], t[-1], n_frames)[0]


@pytest.mark.slow
def test_kinects_are_placed_on_every_seed(anny_body, one_gait):
    """24 seeds' scenes and planned motions (the leg IK left out: it moves the feet by
    centimetres and takes most of the motion's time): every one finds a window with three
    views, the centred one by the first rules wherever it has room. About 5 to 8 s a seed."""
    from hps_core.synth.kinect import Caster, NoFreeViews, place_recording

    n_frames = int(round(SECONDS * 30))
    chosen = {}
    for seed in SEEDS:
        inputs, kseed = _tiny_inputs(seed, anny_body, ik_iters=0)
        scene = Caster(inputs["scene_vertices"], inputs["scene_faces"])
        recording = place_recording(inputs, scene, anny_body, n_frames, kseed, log=lambda *_: None)
        _check(recording, inputs, n_frames)
        chosen[seed] = (recording.window, recording.tier)
        if chosen[seed] != (0, 0):  # the centred window has no room by the first rules: it failed before
            with pytest.raises(NoFreeViews, match="try another start time"):
                place_recording(inputs, scene, anny_body, n_frames, kseed, start_s=_centred(inputs, n_frames))
    # Some seeds need the search, a few the fallback rules (with today's scene generator).
    assert any(w for w, _ in chosen.values()) and any(t for _, t in chosen.values()), chosen


@pytest.mark.slow
@pytest.mark.parametrize("seed", FAILED_CENTRED)
def test_seeds_that_failed_place_their_kinects(seed, anny_body, tmp_path):
    """Seeds that failed: `hps synth --preset tiny --seed SEED` without renders, read as
    write_kinects reads it. The centred window still has no room (an explicit start time keeps
    its error); without one, another window does, the same on every run."""
    from hps_core.synth.generate import _step_seeds, synthesize
    from hps_core.synth.kinect import Caster, NoFreeViews, _load_inputs, place_recording

    root = tmp_path / "capture"
    synthesize(root, preset="tiny", seed=seed, render=False, log=lambda *_: None)
    inputs = _load_inputs(root)
    kseed = _step_seeds(seed, kinects=True)["kinects"]
    scene = Caster(inputs["scene_vertices"], inputs["scene_faces"])
    n_frames = int(round(SECONDS * 30))
    with pytest.raises(NoFreeViews, match="try another start time"):
        place_recording(inputs, scene, anny_body, n_frames, kseed, start_s=_centred(inputs, n_frames))
    lines = []
    recording = place_recording(inputs, scene, anny_body, n_frames, kseed, log=lines.append)
    _check(recording, inputs, n_frames)
    assert (recording.window, recording.tier) != (0, 0)
    assert any("no three free views for the recording" in line for line in lines)
    again = place_recording(inputs, scene, anny_body, n_frames, kseed, log=lambda *_: None)
    assert (again.start_s, again.tier) == (recording.start_s, recording.tier)
    for a, b in zip(again.kinects, recording.kinects):
        np.testing.assert_array_equal(a.depth_to_world, b.depth_to_world)


# --------------------------------------------------------------------------- the windows, without a scene


def test_window_starts_centred_first_then_outwards():
    from hps_core.synth.kinect import FPS, window_starts

    starts = window_starts(0.0, 9.977, 30)
    span = 29 / FPS
    assert starts[0] == round(0.5 * (9.977 - span), 3)  # today's centred window
    assert starts[1] < starts[0] < starts[2]  # then earlier, later, ...
    dist = np.abs(np.array(starts[:-2]) - starts[0])
    assert np.all(np.diff(dist) >= -1e-9)  # ever farther out
    assert len(set(starts)) == len(starts)
    assert min(starts) == 0.0 and max(starts) == pytest.approx(9.977 - span, abs=1e-3)
    assert all(0.0 <= s <= 9.977 - span for s in starts)
    assert all(s == round(s, 3) for s in starts)
    # Long recordings step by half their length; a recording longer than the motion has none.
    assert window_starts(0.0, 180.0, 1800) == [60.017, 30.034, 90.0, 0.05, 119.984, 0.0, 120.033]
    assert window_starts(0.0, 0.5, 30) == []


def test_no_window_with_room_is_an_input_error_that_says_so(monkeypatch):
    """Every window tried in order by the first rules, then by each fallback, then an input
    error that says no window of the motion has room (not a start time the user cannot give);
    a start time given is tried by the first rules alone, with the error it had."""
    import hps_core.synth.kinect as kinect

    tried = []

    def no_room(inputs, scene, body, pelvis, seed, log=print, rules=None):
        tried.append((float(body[0, 0, 0]), rules))
        raise kinect.NoFreeViews("gt/scene.json", "no three free views ...: try another start time")

    monkeypatch.setattr(kinect, "_place_kinects", no_room)
    monkeypatch.setattr(
        kinect, "_posed_body", lambda model, motion, times: (None, np.full((len(times), 1, 3), times[0]))
    )
    inputs = {"files": {"layout": "gt/scene.json"}, "motion": {"frame_times": np.arange(300) / 30.0}}
    with pytest.raises(InputError, match="in any of the 19 recording windows") as err:
        kinect.place_recording(inputs, None, None, 30, seed=0, log=lambda *_: None)
    assert "start time" not in str(err.value) and err.value.source == "gt/scene.json"
    starts = kinect.window_starts(0.0, 299 / 30.0, 30)
    tiers = [kinect.placement_rules(k) for k in range(1 + len(kinect.PLACEMENT_FALLBACKS))]
    assert tiers[0] == kinect.PLACEMENT and len(tiers) == 3
    assert tried == [(s, rules) for rules in tiers for s in starts]
    tried.clear()
    with pytest.raises(InputError, match="try another start time"):
        kinect.place_recording(inputs, None, None, 30, seed=0, start_s=2.0, log=lambda *_: None)
    assert tried == [(2.0, kinect.PLACEMENT)]
