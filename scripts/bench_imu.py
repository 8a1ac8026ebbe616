"""IMU ingestion speed: read, retarget and resample a one-hour, 60 Hz, 23-segment
MVNX recording.

    python scripts/bench_imu.py [--minutes 60] [--file PATH] [--keep]

The recording is a real Xsens export (MVN 4.2.4, every channel MVN writes; by default
the one in the tests' real-data folder, ``REAL_DATA`` in tests/helpers) tiled to the requested length at 60 Hz, written once to a
temporary file (or --file). Prints the time of each step, the total, and the
peak memory. Target: the total under 60 s on a 2-core machine, with bounded memory.
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
REAL = ROOT.parent / "shared" / "data" / "real" / "xsens_mvnx_full_body" / "Meri-020.mvnx"


def peak_rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def tiled_recording(minutes: float, path: Path) -> None:
    from hps_core.io.mvnx import read_mvnx, write_mvnx

    real = read_mvnx(REAL)
    frames = int(minutes * 60 * 60)
    tile = np.arange(frames) % real.num_frames
    rec = dataclasses.replace(
        real,
        frame_rate=60.0,
        time_ms=np.arange(frames) * (1000.0 / 60.0),
        timecode=[""] * frames,
        index=np.arange(frames),
        ms=None,
        channels={k: v[tile] for k, v in real.channels.items()},
    )
    write_mvnx(path, rec, version="3")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--file", type=Path, help="where to write the tiled recording (default: a temp file)")
    parser.add_argument("--keep", action="store_true", help="keep the tiled recording")
    parser.add_argument("--write-only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.write_only:
        tiled_recording(args.minutes, args.file)
        return 0

    from hps_core.body.anny_model import load_anny
    from hps_core.imu.resample import resample_motion
    from hps_core.imu.source import load_mvnx
    from hps_core.io.mvnx import read_mvnx

    model = load_anny()
    tmpdir = tempfile.TemporaryDirectory()
    path = args.file or Path(tmpdir.name) / "tiled.mvnx"
    if not path.exists():
        t0 = time.perf_counter()
        # In a child process, so this process's peak memory is the ingestion's alone.
        import subprocess

        subprocess.run(
            [sys.executable, __file__, "--write-only", "--minutes", str(args.minutes), "--file", str(path)], check=True
        )
        print(f"wrote {path} ({path.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - t0:.1f} s (not timed)")
    base_rss = peak_rss_mb()

    rows = []
    t0 = time.perf_counter()
    rec = read_mvnx(path, channels=("orientation", "position", "acceleration", "footContacts"))
    rows.append(("read MVNX (orientation, position, acceleration)", time.perf_counter() - t0))
    del rec
    t0 = time.perf_counter()
    motion = load_mvnx(path, model)  # reads again, then retargets
    load_s = time.perf_counter() - t0
    rows.append(("retarget onto Anny (load_mvnx minus the read)", max(load_s - rows[0][1], 0.0)))
    frames = np.arange(0.0, motion.times_s[-1], 1.0 / 30.0)
    t0 = time.perf_counter()
    res = resample_motion(motion.times_s, motion.pose, motion.trans, frames, motion.foot_contacts)
    rows.append((f"resample {len(motion.times_s)} samples to {len(frames)} frames at 30 fps", time.perf_counter() - t0))
    total = sum(s for _, s in rows)
    peak = peak_rss_mb()

    print(
        f"{args.minutes:g} min at 60 Hz, 23 segments: {len(motion.times_s)} frames, {path.stat().st_size / 1e6:.0f} MB"
    )
    print(f"{'step':<62} {'seconds':>8}")
    for name, sec in rows:
        print(f"{name:<62} {sec:>8.2f}")
    print(f"{'total':<62} {total:>8.2f}")
    print(
        f"peak memory {peak:.0f} MB (before reading: {base_rss:.0f} MB); output {res.pose.nbytes / 1e6:.0f} MB of poses"
    )
    print(f"target: total < 60 s: {'PASS' if total < 60 else 'FAIL'}")
    if args.keep and args.file is None:
        kept = Path("bench_imu_tiled.mvnx")
        path.replace(kept)
        print(f"kept the recording as {kept}")
    tmpdir.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
