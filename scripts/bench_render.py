"""Benchmark of result-video rendering (hps_blender.video.render_capture_video): the 10 s
`tiny` capture (300 frames) at 640x360 in Workbench, end to end (scene, body, keys,
render, MP4 with audio), against the 60 s budget on 2 CPU cores; and, as the baseline in
the same run, the same render with Blender's default Workbench anti-aliasing (8 samples)
over the first --baseline-frames frames. Prints a table, seconds per frame and the ratio.

    python scripts/bench_render.py [--capture CAPTURE] [--source gt] [--width 640 --height 360]
                                   [--last -1] [--split] [--baseline-frames 60]

Without --capture it writes the tiny capture first (`hps synth --preset tiny --seed 1`, about
a minute, not timed). The ground truth (--source gt) needs no fit.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "2")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BUDGET_S = 60.0


def _frames(path: Path) -> int:
    import av

    with av.open(str(path)) as c:
        return c.streams.video[0].frames


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--capture", type=Path, help="capture folder (default: a fresh tiny synthetic capture)")
    ap.add_argument("--source", default="gt", help="motion source (default gt: needs no fit)")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--last", type=int, default=-1, help="last frame (default: all)")
    ap.add_argument("--split", action="store_true", help="time the split screen too")
    ap.add_argument("--baseline-frames", type=int, default=60, help="frames of the baseline render (0: none)")
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="hps_bench_render_") as tmp:
        tmp = Path(tmp)
        capture = args.capture
        if capture is None:
            capture = tmp / "tiny"
            print("writing the tiny capture (hps synth --preset tiny --seed 1) ...", flush=True)
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "hps_core.cli",
                    "synth",
                    "--preset",
                    "tiny",
                    "--seed",
                    "1",
                    "--out",
                    str(capture),
                ],
                check=True,
                capture_output=True,
            )

        from hps_blender import video

        quiet = lambda line: None  # noqa: E731
        rows = []

        def timed(name, **kwargs):
            out = tmp / f"{name.replace(' ', '_')}.mp4"
            t0 = time.perf_counter()
            video.render_capture_video(
                capture, out, source=args.source, width=args.width, height=args.height, log=quiet, **kwargs
            )
            seconds = time.perf_counter() - t0
            frames = _frames(out)
            rows.append((name, frames, seconds))
            print(f"  {name}: {frames} frames in {seconds:.1f} s", flush=True)
            return frames, seconds

        frames, seconds = timed("workbench fast", last=args.last)
        if args.split:
            timed("workbench split", last=args.last, split=True)
        if args.baseline_frames > 0:
            fast_configure = video.configure_engine

            def default_aa(scene, engine, width, height):
                fast_configure(scene, engine, width, height)
                scene.display.render_aa = "8"  # Blender's default for Workbench renders

            video.configure_engine = default_aa
            try:
                timed("baseline (AA 8)", last=args.baseline_frames - 1)
            finally:
                video.configure_engine = fast_configure

    print(f"\n{'render':<18} {'frames':>6} {'seconds':>8} {'s/frame':>8} {'vs baseline':>12}")
    base = rows[-1][2] / rows[-1][1] if args.baseline_frames > 0 else None
    for name, n, s in rows:
        ratio = f"{(s / n) / base:.2f}x" if base else "-"
        print(f"{name:<18} {n:>6} {s:>8.1f} {s / n:>8.3f} {ratio:>12}")
    verdict = "within" if seconds <= BUDGET_S else "OVER"
    print(
        f"\n{frames} frames at {args.width}x{args.height}, Workbench: {seconds:.1f} s end to end, "
        f"{verdict} the {BUDGET_S:.0f} s budget ({seconds / BUDGET_S:.2f} of it) on {os.cpu_count()} cores"
    )
    return 0 if seconds <= BUDGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
