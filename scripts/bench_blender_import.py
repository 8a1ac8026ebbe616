"""Benchmark of the Blender result import (the target: at least 10,000 frames in under 10 s).

    python scripts/bench_blender_import.py [--frames 10000] [--capture DIR]

Without --capture it writes a capture-like folder in a temporary directory with a smooth
random motion of --frames frames at 29.97 fps (work/result.npz with a camera mount,
work/init.npz, work/imu.npz contacts, work/localization.json), so that the import does all
its work: the body armature's 99 F-curves, the head camera, three trajectories and the
contact markers. Then it times `bpy.ops.hps.import_result()` (the Anny body is built and
cached before the clock starts) and prints the seconds, split into loading + forward pass
and the Blender side.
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


def write_capture(root: Path, frames: int, fps: float = 30000 / 1001, seed: int = 0) -> Path:
    from scipy.ndimage import gaussian_filter1d

    rng = np.random.default_rng(seed)
    work = root / "work"
    work.mkdir(parents=True)
    pose = gaussian_filter1d(rng.normal(0, 2.0, (frames, 24, 3)), 15, axis=0).astype(np.float32)
    pose[:, 0] += np.array([1.4, 0.0, 0.0], np.float32)
    speed = gaussian_filter1d(rng.normal(0, 1.0, (frames, 2)), 60, axis=0)
    trans = np.zeros((frames, 3), np.float32)
    trans[:, :2] = np.cumsum(speed, axis=0) / fps
    trans[:, 2] = 0.95
    times = np.arange(frames) / fps
    common = dict(
        body_model=np.array("anny"),
        fps=np.float64(fps),
        frame_times=times,
        camera_offset_rotation=np.eye(3),
        camera_offset_translation=np.array([0.0, -0.09, 0.11]),
    )
    np.savez(work / "result.npz", pose=pose, trans=trans, algorithm=np.array("modified"), **common)
    np.savez(work / "init.npz", pose=pose, trans=trans, imu_only_pose=pose, imu_only_trans=trans + 0.1, **common)
    contacts = gaussian_filter1d(rng.normal(0, 1, (frames, 5)), 5, axis=0) > 0.1
    np.savez(work / "imu.npz", contacts=contacts)
    loc = {
        str(k): ({"position": (trans[k] + [0, 0, 0.7]).tolist(), "quaternion": [1.0, 0.0, 0.0, 0.0]} if k % 7 else None)
        for k in range(frames)
    }
    (work / "localization.json").write_text(json.dumps(loc))
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10000)
    parser.add_argument("--capture", help="a capture with work/result.npz (default: a synthetic one)")
    args = parser.parse_args()

    import bpy

    import hps_blender
    from hps_core.body.anny_model import load_anny
    from hps_core.render.playback import load_playback

    hps_blender.register()
    bpy.ops.wm.read_homefile(use_empty=True)
    load_anny()  # built and cached before the clock starts
    with tempfile.TemporaryDirectory() as tmp:
        capture = Path(args.capture) if args.capture else write_capture(Path(tmp) / "capture", args.frames)
        settings = bpy.context.scene.hps
        settings.capture_dir = str(capture)
        t0 = time.perf_counter()
        playback = load_playback(capture, load_anny(), "fit")
        t_core = time.perf_counter() - t0
        t0 = time.perf_counter()
        assert bpy.ops.hps.import_result() == {"FINISHED"}
        total = time.perf_counter() - t0
    print(f"frames: {playback.frames}")
    print(
        f"import_result: {total:.2f} s (loading + forward pass alone: {t_core:.2f} s) "
        f"-> {'PASS' if total < 10 and playback.frames >= 10000 else 'FAIL'} (target: 10,000 frames under 10 s)"
    )


if __name__ == "__main__":
    main()
