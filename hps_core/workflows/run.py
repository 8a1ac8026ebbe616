"""``hps run CAPTURE``: every stage in order, each skipped when its output is up to date,
so that a rerun after a crash or Ctrl-C resumes where the work stopped.

    calibrate -> map -> localize -> sync -> imu -> fit -> evaluate

- calibrate, map, localize and sync need the head-camera video. A capture without one
  (the synthetic ``bench`` preset, or localizations made elsewhere) must bring
  ``work/localization.json`` (and ``work/sync.json``, or the clocks are taken to start
  together).
- fit runs ``fit.algorithm``; when the capture has ground truth it also runs the other
  algorithm, so that ``hps evaluate`` can compare them (``work/result.npz`` is the
  configured one).
- evaluate runs when ``gt/motion.npz`` exists.

``hps demo`` writes the synthetic ``demo`` capture with ``hps synth`` (once), runs
this pipeline on it, and renders the fit's video (:func:`render_result`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from hps_core.capture import Capture
from hps_core.errors import InputError
from hps_core.outputs import render_output
from hps_core.stages import calibrate, evaluate, fit, imu, localize, sync
from hps_core.stages import mapping as map_stage
from hps_core.stages.render import render_video
from hps_core.synth.generate import synthesize

STAGES = ("calibrate", "map", "localize", "sync", "imu", "fit", "evaluate")


def run_pipeline(capture, log=print) -> dict:
    """Run every stage of ``capture``; returns {stage: seconds, or "skipped: why"}."""

    video = capture.find_input("headcam")
    has_gt = (capture.root / "gt" / "motion.npz").exists()
    report: dict[str, float | str] = {}

    def stage(name: str, fn, *args, **kwargs):
        log(f"== {name} ==")
        t0 = time.perf_counter()
        fn(*args, log=log, **kwargs)
        report[name] = round(time.perf_counter() - t0, 2)

    if video is not None:
        stage("calibrate", calibrate.run_capture, capture)
        stage("map", map_stage.run_capture, capture)
        stage("localize", localize.run_capture, capture)
        stage("sync", sync.run_capture, capture)
    else:
        if not capture.output("localize").exists():
            raise InputError(
                capture.root / "sensors", "no head-camera video, and no work/localization.json to fit against"
            )
        for name in ("calibrate", "map", "localize", "sync"):
            report[name] = "skipped: no head-camera video"
    stage("imu", imu.run_capture, capture)
    algorithms = [capture.config.fit.algorithm]
    if has_gt:
        algorithms += [a for a in fit.ALGORITHMS if a not in algorithms]
    for algorithm in reversed(algorithms):  # the configured one last: it is work/result.npz
        stage(f"fit {algorithm}", fit.run_capture, capture, algorithm=algorithm)
    if has_gt:
        stage("evaluate", evaluate.run_capture, capture)
    else:
        report["evaluate"] = "skipped: no ground truth (gt/motion.npz)"
    return report


def render_result(capture, overrides=(), last: int = -1, width: int = 640, height: int = 360, log=print) -> Path:
    """``work/render_fit.mp4``: the fit's video through Blender (``hps render``), split
    screen when the capture has its head-camera video; skipped when it is newer than
    ``work/result.npz`` and was made with the same settings. ``overrides``: the config
    values ``capture`` was opened with."""
    result = capture.output("fit")
    if not result.exists():
        raise InputError(result, "no fit to render (run `hps fit` first)")
    split = capture.find_input("headcam") is not None
    out = render_output(capture.root, "fit")
    digest = capture.config.digest("body") + f"render split={split} last={last} size={width}x{height}"
    if capture.is_up_to_date(out, [result], digest):
        log(f"{out} is up to date")
        return out

    render_video(
        capture.root,
        out,
        source="fit",
        split=split,
        last=last,
        width=width,
        height=height,
        log=log,
        overrides=tuple(overrides),
    )
    capture.mark_done(out, digest)
    return out


def run_demo(out: Path, seed: int = 0, overrides=(), log=print) -> dict:
    """``hps synth --preset demo`` into ``out`` (unless it is already there), then
    :func:`run_pipeline`."""

    out = Path(out)
    t_start = time.perf_counter()
    report: dict = {}
    seeds = out / "gt" / "seeds.json"
    if seeds.exists():
        made = json.loads(seeds.read_text())
        if (made.get("preset"), made.get("seed")) != ("demo", seed):
            raise InputError(
                out,
                f"holds a {made.get('preset')} capture with seed {made.get('seed')}, not the "
                f"demo with seed {seed}; choose another --out",
            )
        log(f"using the synthetic capture already in {out}")
    else:
        # A synth that was interrupted left some of these; it is deterministic, so it is redone.
        own = {"scene", "sensors", "gt", "work", "capture.toml"}
        if out.exists() and any(p.name not in own for p in out.iterdir()):
            raise InputError(out, "is not empty and holds no synthetic capture; choose another --out")
        log(f"== synth: the demo capture into {out} ==")
        report["synth"] = {k: round(v, 2) for k, v in synthesize(out, preset="demo", seed=seed, log=log).items()}
    # Two localization processes: the demo's 1,800 frames are most of its run time.
    overrides = ["localize.workers=2", *overrides]
    capture = Capture.open(out, overrides)
    report.update(run_pipeline(capture, log=log))
    log("== render ==")
    t0 = time.perf_counter()
    # 480x270 a panel (1440x270 split screen): 0.62 of the time of 640x360 (README, the demo).
    render_result(capture, overrides, width=480, height=270, log=log)
    report["render"] = round(time.perf_counter() - t0, 2)
    report["total"] = round(time.perf_counter() - t_start, 2)
    return report
