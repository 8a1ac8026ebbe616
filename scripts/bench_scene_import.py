"""Scene import speed: a scan of millions of points into Blender, and database cameras.

    python scripts/bench_scene_import.py [--scan PLY | --points 4.5] [--cameras 500] [--repeats 3]
    blender -b --python scripts/bench_scene_import.py -- [same arguments]

Times, in one run (median of ``--repeats``), with the bpy module or a Blender binary:

- read: the worker thread's part of ``hps.import_scene`` (``scene_import.read_scan``: the
  binary PLY read straight from the file into (N, 3) points and colours);
- build: the main thread's part (the point object through ``foreach_set``, the colour
  attribute, the geometry-nodes point display), the only time the UI waits;
- operator: ``bpy.ops.hps.import_scene()`` end to end (execute, synchronous), re-importing
  over the previous import as an artist would;
- baseline: the same scan through ``hps_core.geometry.scene_io.load_scan`` (trimesh), the core's
  other PLY reader, for the ratio;
- cameras: ``--cameras`` posed database cameras built into ``HPS_database``.

The scan is ``--scan`` (default: the demo capture's, /tmp/demo_run/scene/scan.ply, when it
exists), or a synthetic coloured cloud of ``--points`` million points. Reads are from the
page cache after the first repeat; the first repeat's read is reported too.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

DEMO_SCAN = Path("/tmp/demo_run/scene/scan.ply")


def script_args() -> list[str]:
    """The arguments: after ``--`` when Blender runs the script, else the command line's."""
    return sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]


def write_synthetic_scan(path: Path, millions: float) -> Path:
    """A binary PLY of ``millions`` of coloured points (x, y, z, nx, ny, nz, r, g, b, like a
    synthetic HPS scan)."""
    n = int(millions * 1_000_000)
    rng = np.random.default_rng(0)
    rec = np.zeros(
        n,
        [
            ("x", "<f4"),
            ("y", "<f4"),
            ("z", "<f4"),
            ("nx", "<f4"),
            ("ny", "<f4"),
            ("nz", "<f4"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
        ],
    )
    for k, hi in (("x", 10.0), ("y", 8.0), ("z", 3.0)):
        rec[k] = rng.uniform(0, hi, n)
    rec["nz"] = 1.0
    for k in ("red", "green", "blue"):
        rec[k] = rng.integers(0, 256, n)
    props = [f"property {'uchar' if rec.dtype[k] == np.uint8 else 'float'} {k}" for k in rec.dtype.names]
    header = "\n".join(["ply", "format binary_little_endian 1.0", f"element vertex {n}", *props, "end_header"])
    with open(path, "wb") as f:
        f.write((header + "\n").encode())
        f.write(rec.tobytes())
    return path


def write_database(root: Path, count: int) -> None:
    from scipy.spatial.transform import Rotation

    db = root / "scene" / "database"
    db.mkdir(parents=True, exist_ok=True)
    cameras = {
        "front": {
            "model": "OPENCV",
            "width": 480,
            "height": 360,
            "params": [240.0, 240.0, 239.5, 179.5, -0.05, 0.01, 0.0, 0.0],
        }
    }
    rng = np.random.default_rng(1)
    q = Rotation.random(count, random_state=2).as_quat()[:, [3, 0, 1, 2]]
    poses = {
        f"front_{i:05d}.jpg": {
            "camera": "front",
            "position": rng.uniform(0, 10, 3).tolist(),
            "quaternion": q[i].tolist(),
        }
        for i in range(count)
    }
    (db / "cameras.json").write_text(json.dumps(cameras))
    (db / "poses.json").write_text(json.dumps(poses))


def timed(fn, repeats: int) -> tuple[float, float, object]:
    """(median seconds, first call's seconds, last result)."""
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times[0], out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scan", type=Path, help="a scan PLY (default: the demo capture's, if present)")
    parser.add_argument("--points", type=float, help="millions of points of a synthetic scan instead")
    parser.add_argument("--cameras", type=int, default=500, help="database cameras to build (default 500)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-baseline", action="store_true", help="skip the trimesh read")
    args = parser.parse_args(script_args() if argv is None else argv)
    tmp = Path(tempfile.mkdtemp(prefix="hps_bench_scene_"))
    try:
        return run(args, tmp, parser)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run(args, tmp: Path, parser) -> int:
    import bpy

    import hps_blender
    from hps_blender import scene_import
    from hps_core.geometry.scene_io import load_scan

    scan = args.scan
    if args.points:
        scan = write_synthetic_scan(tmp / "scan.ply", args.points)
    elif scan is None:
        if not DEMO_SCAN.exists():
            parser.error(f"{DEMO_SCAN} is not there: pass --scan PLY or --points MILLIONS")
        scan = DEMO_SCAN
    size_mb = scan.stat().st_size / 1e6

    if not hasattr(bpy.types.Scene, "hps"):
        hps_blender.register()
    bpy.ops.wm.read_homefile(use_empty=True)

    rows = []
    read_s, read_first, (points, colors, total) = timed(lambda: scene_import.read_scan(scan), args.repeats)
    rows.append(("read (worker thread)", read_s, read_first))
    data = scene_import.SceneData(scene_import.SceneSources(scan=scan), points, colors, total)

    def build():
        return scene_import.build_scene(data, 0.006)

    build_s, build_first, _ = timed(build, args.repeats)
    rows.append(("build (main thread)", build_s, build_first))

    s = bpy.context.scene.hps
    s.scan_path, s.import_mesh, s.import_database, s.max_points = str(scan), False, False, 0
    op_s, op_first, _ = timed(lambda: bpy.ops.hps.import_scene(), args.repeats)
    rows.append(("hps.import_scene (execute)", op_s, op_first))
    n_vertices = len(bpy.data.objects[scene_import.SCAN_OBJECT].data.vertices)
    assert n_vertices == len(points), (n_vertices, len(points))

    base_s = None
    if not args.no_baseline:
        base_s, base_first, (base_points, _) = timed(lambda: load_scan(scan), 1)
        assert len(base_points) == total
        rows.append(("baseline read: scene_io.load_scan (trimesh)", base_s, base_first))

    cam_s = None
    if args.cameras:
        root = tmp / "capture"
        write_database(root, args.cameras)
        views, cameras = scene_import.read_database(
            root / "scene" / "database" / "poses.json", root / "scene" / "database" / "cameras.json"
        )
        cam_data = scene_import.SceneData(scene_import.SceneSources(), views=views, cameras=cameras)
        cam_s, cam_first, _ = timed(lambda: scene_import.build_scene(cam_data), args.repeats)
        rows.append((f"{args.cameras} database cameras (build)", cam_s, cam_first))

    print(
        f"\nscan {scan}: {total:,} points, {size_mb:.0f} MB; bpy {bpy.app.version_string}; median of {args.repeats}\n"
    )
    print(f"| {'step':<42} | {'seconds':>8} | {'first run':>9} |")
    print(f"|{'-' * 44}|{'-' * 10}|{'-' * 11}|")
    for name, sec, first in rows:
        print(f"| {name:<42} | {sec:8.3f} | {first:9.3f} |")
    print(
        f"\nscan import: {read_s + build_s:.2f} s for {total / 1e6:.2f} million points "
        f"({(read_s + build_s) / (total / 1e6):.3f} s per million); the UI waits {build_s:.2f} s of it"
    )
    if base_s:
        print(f"read vs trimesh baseline: {base_s / read_s:.1f}x faster")
    if cam_s:
        print(f"database cameras: {1000 * cam_s / args.cameras:.2f} ms each")
    return 0


if __name__ == "__main__":
    sys.exit(main())
