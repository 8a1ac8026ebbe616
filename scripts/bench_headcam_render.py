"""Workbench's anti-aliasing against the time of a synthetic head-camera frame.

    .venv/bin/python scripts/bench_headcam_render.py CAPTURE [--frames 100]

Renders ``--frames`` of CAPTURE's true head-camera poses (``gt/headcam_poses.json``, a
synthetic capture) through the covering pinhole of its camera, as ``hps synth`` does, with
each of Workbench's ``render_aa`` settings, and prints the milliseconds per frame and the
ratio to the 8-sample setting (the old default) measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("capture", type=Path)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--oversample", type=float, default=0.75, help="the demo preset's render_oversample")
    args = parser.parse_args(argv)

    from hps_blender.render import render_pinhole_views
    from hps_core.geometry.camera import Camera
    from hps_core.outputs import pose_from_json
    from hps_core.synth.headcam import covering_pinhole

    gt = json.loads((args.capture / "gt" / "headcam_poses.json").read_text())
    step = max(1, len(gt) // args.frames)
    poses = np.stack([pose_from_json(gt[str(k)]) for k in range(0, len(gt), step)][: args.frames])
    pinhole = covering_pinhole(Camera.load(args.capture / "gt" / "camera.json"), oversample=args.oversample)
    times = {}
    next(iter(render_pinhole_views(args.capture / "scene" / "mesh.glb", poses[:1], 64, 36, 40.0)))  # Blender's start-up
    for aa in ("8", "5", "FXAA", "OFF"):
        t0 = time.perf_counter()
        n = sum(
            1
            for _ in render_pinhole_views(
                args.capture / "scene" / "mesh.glb", poses, pinhole.width, pinhole.height, pinhole.f, antialias=aa
            )
        )
        times[aa] = (time.perf_counter() - t0) / n
    print(f"{len(poses)} head-camera frames of {args.capture}, pinhole {pinhole.width}x{pinhole.height}")
    print(f"{'render_aa':<10}{'ms/frame':>10}{'vs 8':>8}")
    for aa, sec in times.items():
        print(f"{aa:<10}{1000 * sec:>10.0f}{sec / times['8']:>8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
