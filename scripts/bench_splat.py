"""Benchmark of point-cloud splatting (hps_core.geometry.splat.render_splats): a 2M-point textured
room rendered into 1000 x 1000 index maps from its middle, by a pinhole, a wide OPENCV, a
fisheye and an OCAM camera. Prints seconds per render (median of --runs, with the stage
split) and the ratio against the 0.5 s target for 2 CPU cores.

    python scripts/bench_splat.py [--points 2000000] [--size 1000] [--runs 7] [--scan CAPTURE/scene/scan.ply]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "2")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from hps_core.geometry.camera import Camera, equidistant_ocam  # noqa: E402
from hps_core.geometry.splat import render_splats  # noqa: E402

TARGET_S = 0.5


def textured_room(n: int, size=(6.0, 5.0, 3.0), seed: int = 0) -> tuple[np.ndarray, np.ndarray, float]:
    """(n, 3) float32 points on the six faces of a box room, area-weighted, with a
    procedural colour pattern, and their mean spacing (m)."""
    rng = np.random.default_rng(seed)
    sx, sy, sz = size
    faces = [(sx * sy, 2), (sx * sy, 2), (sx * sz, 1), (sx * sz, 1), (sy * sz, 0), (sy * sz, 0)]
    area = np.array([a for a, _ in faces])
    which = rng.choice(6, n, p=area / area.sum())
    p = rng.random((n, 3)) * np.array(size)
    for f, (_, axis) in enumerate(faces):
        p[which == f, axis] = 0.0 if f % 2 == 0 else size[axis]
    p -= np.array(size) / 2
    s = np.sin(p * 7.0) + np.sin(p[:, [1, 2, 0]] * 23.0)
    colors = (np.clip(0.5 + 0.25 * s, 0, 1) * 255).astype(np.uint8)
    return p.astype(np.float32), colors, float(np.sqrt(area.sum() / n))


def cameras(size: int) -> dict[str, Camera]:
    c = (size - 1) / 2
    f_fish = size / 2 / np.radians(80)  # equidistant, 160 degrees across, 226 along the diagonal
    return {
        "PINHOLE 90 deg": Camera("PINHOLE", size, size, [size / 2, size / 2, c, c]),
        "OPENCV 100 deg": Camera("OPENCV", size, size, [0.42 * size, 0.42 * size, c, c, -0.25, 0.065, 0.0006, -0.0004]),
        "FISHEYE 160 deg": Camera("OPENCV_FISHEYE", size, size, [f_fish, f_fish, c, c, 0.02, -0.01, 0.002, 0.0]),
        "OCAM 160 deg": equidistant_ocam(size, size, 160.0),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=2_000_000)
    ap.add_argument("--size", type=int, default=1000, help="image side in pixels")
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--scan", type=Path, help="render this scan.ply instead of the synthetic room")
    args = ap.parse_args(argv)
    try:
        import torch

        torch.set_num_threads(2)  # the splatter is numpy-only; keep any torch import to the budget too
    except ImportError:
        pass

    pose = np.eye(4)
    if args.scan:
        import trimesh

        cloud = trimesh.load(args.scan)
        points = np.asarray(cloud.vertices, np.float32)
        colors = np.asarray(cloud.colors)[:, :3].copy()
        spacing = 0.01
        centre = (points.min(0) + points.max(0)) / 2
        pose[:3, :3] = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # looking along +x, z up
        pose[:3, 3] = [centre[0], centre[1], 1.5]
    else:
        points, colors, spacing = textured_room(args.points)
        pose[:3, :3] = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
        pose[:3, 3] = [-1.0, 0.3, 0.2]
    print(
        f"{len(points):,} points, spacing {spacing * 100:.2f} cm, {args.size} x {args.size} px, "
        f"median of {args.runs} runs, {os.cpu_count()} CPUs visible"
    )
    header = (
        f"{'camera':<17} {'visible px':>10} {'project':>8} {'z-buffer':>8} {'gather':>8} {'total s':>8} {'/ 0.5 s':>8}"
    )
    print(header)
    print("-" * len(header))
    worst = 0.0
    for name, cam in cameras(args.size).items():
        render_splats(points, colors, cam, pose, point_size=spacing)  # warm the camera's caches
        rows = []
        for _ in range(args.runs):
            t = {}
            start = time.perf_counter()
            out = render_splats(points, colors, cam, pose, point_size=spacing, timings=t)
            rows.append([t["project"], t["zbuffer"], t["gather"], time.perf_counter() - start])
        med = np.median(np.array(rows), axis=0)
        worst = max(worst, med[3])
        print(
            f"{name:<17} {(out.index >= 0).mean():>10.1%} {med[0]:>8.3f} {med[1]:>8.3f} {med[2]:>8.3f} "
            f"{med[3]:>8.3f} {med[3] / TARGET_S:>8.2f}"
        )
    print(
        f"slowest: {worst:.3f} s per render, {worst / TARGET_S:.2f} x the {TARGET_S} s target "
        f"({'meets' if worst < TARGET_S else 'misses'} it)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
