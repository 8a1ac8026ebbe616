"""Speed and accuracy of the RGB-D ground truth (`hps gt`) on a synthetic Kinect capture.

    python scripts/bench_rgbd.py [--capture DIR] [--out DIR] [--seconds 1.0] [--seed 3]

Without ``--capture``: ``hps synth --preset tiny`` into ``--out`` (default a temporary
folder), three synthetic Kinects on it (:func:`hps_core.synth.kinect.write_kinects`,
``--seconds`` at 30 fps); then ``hps map``.
With ``--capture``: a capture that already has ``sensors/rgbd`` (``hps map`` is run when
``work/database.h5`` is missing). Then:

1. **Registration** (``hps gt register``): seconds, and per camera the position and rotation
   error of each stage against ``gt/rgbd.json`` (when present).
2. **Cloud extraction** (``hps gt cloud``): ms per frame of the 3-camera cloud (PNG reading,
   background subtraction, unprojection, DBSCAN), against the 30 fps target.
3. **DBSCAN**: ms per 3-camera frame with the configured voxel reduction, and plain DBSCAN
   on every point (on ``--plain-frames`` frames: it takes seconds a frame), frames per
   second against the 30 fps target.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def build(out: Path, seed: int, seconds: float) -> None:
    from hps_core.cli import main as hps
    from hps_core.synth.kinect import write_kinects

    if not (out / "gt" / "motion.npz").exists():
        assert hps(["synth", "--preset", "tiny", "--seed", "1", "--out", str(out), "--force"]) == 0
    if not (out / "sensors" / "rgbd" / "rig.json").exists():
        t = time.perf_counter()
        write_kinects(out, seed=seed, seconds=seconds, empty_frames=8, log=lambda *_: None)
        print(f"synthetic Kinects: {time.perf_counter() - t:.1f} s")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--capture", type=Path, help="reuse this capture (with sensors/rgbd)")
    parser.add_argument("--out", type=Path, help="where to build the synthetic capture (default: a temporary folder)")
    parser.add_argument("--seconds", type=float, default=1.0, help="Kinect recording length (default 1 s)")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--plain-frames", type=int, default=2, help="frames for plain DBSCAN on every point")
    args = parser.parse_args(argv)

    from hps_core.capture import Capture
    from hps_core.cli import main as hps
    from hps_core.evaluation import rgbd
    from hps_core.stages import gt

    if args.capture is not None:
        root = args.capture
    else:
        root = args.out or Path(tempfile.mkdtemp(prefix="bench_rgbd_")) / "capture"
        build(root, args.seed, args.seconds)
    if not (root / "work" / "database.h5").exists():
        assert hps(["map", str(root)]) == 0
    capture = Capture.open(root)
    quiet = lambda *_: None  # noqa: E731
    for name in ("registration.json", "clouds.npz"):
        gt.output(capture, name).unlink(missing_ok=True)

    t = time.perf_counter()
    gt.run_register(capture, log=quiet)
    reg_s = time.perf_counter() - t
    reg = json.loads(gt.output(capture, "registration.json").read_text())["cameras"]
    print(f"\nregistration: {reg_s:.1f} s for {len(reg)} cameras")
    truth_path = root / "gt" / "rgbd.json"
    if truth_path.exists():
        truth = json.loads(truth_path.read_text())["cameras"]
        for name, cam in reg.items():
            m = np.asarray(truth[name]["depth_to_world"])
            errs = [
                f"{stage} {1000 * d[0]:.1f} mm / {d[1]:.3f} deg"
                for stage in ("localize", "icp", "final_icp")
                for d in [rgbd.pose_difference(np.asarray(cam["stages"][stage]["depth_to_world"]), m)]
            ]
            print(f"  {name}: " + ", ".join(errs) + f" (fitness {cam['stages']['final_icp']['fitness']:.3f})")

    t = time.perf_counter()
    gt.run_cloud(capture, log=quiet)
    cloud_s = time.perf_counter() - t
    with np.load(gt.output(capture, "clouds.npz")) as z:
        offsets, points, dbscan_ms = z["offsets"], z["points"], z["dbscan_ms"]
        before, frame_ms = z["count_foreground"], z["frame_ms"]
    frames = len(offsets) - 1
    per_frame = float(np.median(frame_ms))
    print(
        f"\ncloud extraction: {per_frame:.1f} ms per 3-camera frame (median; {1000 / per_frame:.1f} frames/s "
        f"against 30; {frames} frames, {before.mean():.0f} foreground points a frame); the whole step "
        f"{cloud_s:.1f} s ({1000 * cloud_s / frames:.0f} ms a frame with the empty-scene models, the pixel rays and "
        f"the compressed output)"
    )

    # DBSCAN again, on the foreground of each frame (before the clustering), timed alone
    conf = capture.config.rgbd
    rig = rgbd.load_rig(root / "sensors" / "rgbd" / "rig.json")
    poses = gt.read_registration(gt.output(capture, "registration.json"), rig)
    empties = {n: m[0] for n, m in gt._empty_models(rig).items()}
    paths = rgbd.capture_frames(rig)
    clouds = []
    for k in range(frames):
        depths = {
            n: rgbd.read_depth(paths[n][k], rig.cameras[n].depth).astype(np.float32) * rig.depth_unit_m
            for n in rig.names
        }
        clouds.append(rgbd.frame_cloud(rig, poses, empties, depths, conf.tolerance_m)[0])
    rgbd.largest_cluster(clouds[0], conf.cluster_eps_m, conf.min_samples, conf.cluster_voxel_m)  # warm-up
    times = []
    for pts in clouds:
        t = time.perf_counter()
        rgbd.largest_cluster(pts, conf.cluster_eps_m, conf.min_samples, conf.cluster_voxel_m)
        times.append(1000 * (time.perf_counter() - t))
    ms = float(np.median(times))
    print(
        f"\nDBSCAN, {conf.cluster_voxel_m * 100:.0f} cm voxel means weighted by points: {ms:.1f} ms per 3-camera "
        f"frame (median of {frames}; {1000 / ms:.0f} frames/s against 30)"
    )
    plain = []
    for pts in clouds[: args.plain_frames]:
        t = time.perf_counter()
        rgbd.largest_cluster(pts, conf.cluster_eps_m, conf.min_samples, 0.0)
        plain.append(1000 * (time.perf_counter() - t))
    if plain:
        print(
            f"DBSCAN on every point: {np.mean(plain):.0f} ms per frame ({1000 / np.mean(plain):.2f} frames/s; "
            f"{len(plain)} frames)"
        )
    print(f"(stage's own timing: median {np.median(dbscan_ms):.1f} ms; {len(points)} points kept in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
